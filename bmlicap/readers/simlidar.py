"""Reader of the simulator's own dataset files (``simlidar.dataset``, root attribute
``format == "simlidar-dataset"``) into one :class:`Sequence` per stored sequence.

The file keeps LiDARCap's flat per-frame keys, so a plain LiDARCap reader would see all
sequences as one; this one cuts the flat arrays with the file's ``sequences`` table, so a
window never straddles two sequences.

Points. Each frame's crop holds P rows; the first ``min(points_num, P)`` are distinct measured
points (the dataset's "real points" rule, which its writer checks: every real point first, then
repeats of them when there are fewer than P), a hidden frame (``points_num`` 0) holds none. Those rows become ``Sequence.points[t]``:
what a segmentation would hand a model, the subject's returns plus whatever else fell inside its
box. ``subject_only=True`` keeps only the rows with ``body_label`` 1 (an oracle segmentation,
for ablations; it uses ground truth).

Extras (per frame, N rows): ``body_label`` (N, P) uint8 and ``body_part`` (N, P) int8, aligned
with the stored crop rows (so ``points[t]`` is row-aligned with their first entries unless
``subject_only``); ``visible_share`` (N,), ``joint_visibility`` (N, 24), ``timestamp`` (N,)
seconds, ``frame_index`` (N,), ``sequence_index`` (N,), ``crop_points_num`` (N,) the crop's real
points before resampling (more than P: the generator kept P of them; files older than generator
0.2.0 read it as ``points_num``).
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

from bmlicap.readers.base import DatasetFormatError, Sequence, clean_points, require_finite

__all__ = ["FORMAT", "is_simlidar_hdf5", "read_simlidar_hdf5"]

FORMAT = "simlidar-dataset"
_EXTRAS = ("body_label", "body_part", "visible_share", "joint_visibility", "timestamp", "frame_index",
           "sequence_index", "crop_points_num")


def is_simlidar_hdf5(attrs) -> bool:
    """Whether HDF5 root attributes mark a simlidar dataset file."""
    fmt = attrs.get("format") if hasattr(attrs, "get") else None
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    return fmt == FORMAT


def read_simlidar_hdf5(path: str | os.PathLike, subject_only: bool = False) -> list[Sequence]:
    """Read every sequence of a simlidar dataset file, in file order.

    Sequence names are ``"<file stem>/<global sequence index, 4 digits>"``; ``source`` is
    ``"simlidar"``; fps comes from the sequence table; joints are ``full_joints + trans`` (the
    sensor frame, as the points), or None when the file's ``full_joints_betas`` is "zero" (then
    ``betas_convention`` is "zero" too). Padding rows between sequences are never read. The file is
    validated by ``simlidar.dataset.open_dataset``; any problem is a :class:`DatasetFormatError` naming
    the file, and so is NaN or inf in the ground truth or in a measured point (naming the sequence, key
    and frame).
    """
    from simlidar.dataset import DatasetError, open_dataset

    path = pathlib.Path(path)
    try:
        ds = open_dataset(path)
    except DatasetError as e:
        raise DatasetFormatError(str(e)) from None
    with ds:
        try:
            arr = {k: ds.array(k) for k in ("pose", "shape", "trans", "full_joints", "point_clouds", "points_num")
                   + _EXTRAS}
        except DatasetError as e:
            raise DatasetFormatError(str(e)) from None
        infos = list(ds.sequences)
        zero = ds.full_joints_betas == "zero"
    P = arr["point_clouds"].shape[1]
    out = []
    for s in infos:
        rows = slice(s.start, s.start + s.length)
        clouds = arr["point_clouds"][rows]  # (n, P, 3)
        num = np.minimum(arr["points_num"][rows].astype(np.int64), P)  # (n,)
        labels = arr["body_label"][rows]  # (n, P)
        # The simulator writes only finite values (its writer refuses others), so a NaN here is
        # a damaged or hand-made file: refused, not silently dropped or trained on.
        where = f"{path}: sequence {s.index}"
        for key in ("pose", "shape", "trans", "full_joints"):
            require_finite(where, key, arr[key][rows])
        measured = np.arange(P)[None] < num[:, None]  # (n, P)
        require_finite(where, "point_clouds (measured rows)",
                       np.where(measured[..., None], clouds, 0.0))
        points = []
        for t in range(s.length):
            keep = np.arange(P) < num[t]
            if subject_only:
                keep &= labels[t] > 0
            points.append(clean_points(clouds[t][keep]))
        trans = arr["trans"][rows]
        out.append(Sequence(
            name=f"{path.stem}/{s.index:04d}", source="simlidar", fps=float(s.fps),
            pose=arr["pose"][rows], betas=arr["shape"][rows], trans=trans, points=points,
            # zero-beta full_joints are not the joints of the file's betas: forward kinematics
            # (bmlicap.data.with_joints) recomputes those, and scoring follows the file's convention
            joints=None if zero else arr["full_joints"][rows] + trans[:, None],
            extras={k: arr[k][rows] for k in _EXTRAS}, betas_convention="zero" if zero else "file"))
    return out
