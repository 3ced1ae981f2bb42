"""LiDARHuman26M readers: the HDF5 LiDARCap packs, and the raw ply/json release layout.

HDF5 (``lidarcap_train.hdf5``, ``lidarcap_test.hdf5``), flat per-frame arrays, N frames:
``pose`` (N, 72), ``shape`` (N, 10), ``trans`` (N, 3), ``full_joints`` (N, 24, 3) (SMPL joints
*without* the translation), ``point_clouds`` (N, 512, 3) or ``masked_point_clouds`` (preferred
when present), ``points_num`` (N,); optional ``rotmats``, ``lidar_to_mocap_RT``, ``body_label``,
``backgrounds``. Some preprocessing wrote (S, 16, ...) arrays: they are flattened to (S*16, ...).
All in the LiDAR frame.

Raw layout: ``<root>/labels/3d/segment/<seq>/NNNNNN.ply`` (human points) and
``<root>/labels/3d/pose/<seq>/NNNNNN.json`` (``beta``, ``pose``, ``trans``), matched by frame id.

Capture rate: 10 Hz (*unverified*: LiveHPS's jitter metric assumes it).
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib

import numpy as np

from bmlicap.readers.base import DatasetFormatError, Sequence, clean_points

__all__ = ["FPS", "BETAS_CONVENTION", "SEQLEN", "distinct_points", "split_at_seams", "read_lidarcap_hdf5", "read_lidarhuman26m_raw", "is_lidarcap_hdf5"]

FPS = 10.0  # unverified, see the module docstring
# LiDARCap's packer computes full_joints with zero betas, and its metrics (poses_to_joints,
# poses_to_vertices) run SMPL with zero betas on both sides: its numbers mean zero-beta bodies.
BETAS_CONVENTION = "zero"
# LiDARCap's packer pads every sequence to a multiple of its window (16 frames) with copies of
# the last frame, then lays the sequences end to end: seams fall on multiples of 16.
SEQLEN = 16
# Faster than any person moves in one frame (10 m/s at 10 Hz): a seam between two captures.
SEAM_STEP = 1.0
_OPTIONAL = ("rotmats", "lidar_to_mocap_RT", "body_label", "backgrounds")


def is_lidarcap_hdf5(keys) -> bool:
    keys = set(keys)
    return "pose" in keys and "trans" in keys and ("point_clouds" in keys or "masked_point_clouds" in keys)


def _flat(arr: np.ndarray, n_lead: int) -> np.ndarray:
    return arr.reshape((-1,) + arr.shape[n_lead:]) if n_lead == 2 else arr


def distinct_points(cloud: np.ndarray, num: int | None = None) -> np.ndarray:
    """The distinct measured points of one packed frame, whatever its padding.

    LiDARCap's packer turns a frame of n < 512 points into ``points.repeat(512 // n, axis=0)``
    (each point k times in a row: p0, p0, ..., p1, p1, ...) followed by the first ``512 % n``
    rows of that, and a frame of n >= 512 into 512 draws *with* replacement; other packers tile
    (p0, p1, ..., p0, p1, ...) or fill with random repeats. Taking the first ``points_num`` rows
    is right only for tiling: under repetition it keeps ``points_num / k`` distinct points.
    Every scheme only ever repeats measured points, so the distinct rows are the measured
    points; they are kept in order of first appearance, at most ``num`` of them (LiDARCap's
    ``points_num = min(512, n)``).

    Parameters
    ----------
    cloud : (P, 3) float metres, one frame's slots; non-finite rows are dropped
    num : the file's ``points_num`` for the frame, or None (no cap)

    Returns
    -------
    (m, 3) float32 metres, m <= min(P, num); (0, 3) when ``num`` is 0.
    """
    p = clean_points(cloud)
    if num is not None and num <= 0:
        return p[:0]
    _, first = np.unique(p, axis=0, return_index=True)
    p = p[np.sort(first)]
    return p if num is None else p[:int(num)]


def read_lidarcap_hdf5(path: str | os.PathLike, name: str | None = None) -> Sequence:
    """Read a LiDARCap-packed HDF5 into one :class:`Sequence` (the whole flat array, in order).

    Frame ``t``'s points are the distinct rows of its 512 slots, at most ``points_num[t]`` of
    them (:func:`distinct_points`: the packer pads by repeating real points, so the distinct
    rows are exactly the measured ones). NaN points are dropped. Joints are
    ``full_joints + trans``, the frame of the points. ``betas_convention`` is "zero":
    LiDARCap's packer makes ``full_joints`` through SMPL with zero betas and its metrics run
    SMPL with zero betas on both sides, so ``bmlicap.evaluate`` scores this data that way.
    """
    import h5py

    path = pathlib.Path(path)
    try:
        f = h5py.File(path, "r")
    except (OSError, ValueError) as e:
        raise DatasetFormatError(f"{path}: not a readable HDF5 file ({e})") from e
    with f:
        if not is_lidarcap_hdf5(f.keys()):
            raise DatasetFormatError(f"{path}: not a LiDARCap HDF5 (keys {sorted(f.keys())}; expected pose, "
                                     "shape, trans, full_joints, point_clouds or masked_point_clouds, points_num)")
        try:
            pose = np.asarray(f["pose"][()])
            n_lead = 2 if pose.ndim == 3 else 1  # (S, 16, 72) from some preprocessing scripts
            read = lambda k: _flat(np.asarray(f[k][()]), n_lead)  # noqa: E731
            pose = _flat(pose, n_lead)
            trans = read("trans")
            betas = read("shape") if "shape" in f else np.zeros((len(pose), 10), np.float32)
            key = "masked_point_clouds" if "masked_point_clouds" in f else "point_clouds"
            clouds = read(key)
            num = read("points_num").astype(np.int64) if "points_num" in f else np.full(len(pose), clouds.shape[1])
            joints = read("full_joints") if "full_joints" in f else None
            extras = {k: read(k) for k in _OPTIONAL if k in f}
        except (KeyError, OSError, ValueError, TypeError) as e:
            raise DatasetFormatError(f"{path}: corrupt LiDARCap HDF5 ({type(e).__name__}: {e})") from e
    n = len(pose)
    if pose.shape != (n, 72) or clouds.ndim != 3 or clouds.shape[0] != n or clouds.shape[2] != 3:
        raise DatasetFormatError(f"{path}: pose has shape {pose.shape} and {key} {clouds.shape}; "
                                 "expected (N, 72) and (N, P, 3)")
    if num.shape != (n,):
        raise DatasetFormatError(f"{path}: points_num has shape {num.shape}, expected ({n},)")
    points = [distinct_points(clouds[t], min(int(num[t]), clouds.shape[1])) for t in range(n)]
    if joints is not None:
        if joints.shape != (n, 24, 3):
            raise DatasetFormatError(f"{path}: full_joints has shape {joints.shape}, expected ({n}, 24, 3)")
        joints = joints + trans.reshape(n, 1, 3)
    return Sequence(name or path.stem, "lidarhuman26m", FPS, pose, betas, trans, points, joints, extras,
                    betas_convention=BETAS_CONVENTION)


def split_at_seams(seq: Sequence, seqlen: int = SEQLEN, max_step: float = SEAM_STEP) -> list[Sequence]:
    """Cut a LiDARCap file's flat frames back into its captures, dropping the packer's padding.

    The file does not mark where one capture ends, but the packer's layout does: a seam lies
    on a multiple of ``seqlen`` frames, and it shows either as padding (the frames before it
    repeat the last real frame exactly: pose, translation and points) or as a jump of the
    translation beyond ``max_step`` metres between two frames. Cut there, no window built from
    the pieces spans two captures. Names are ``"<name>/<k>"`` when there are several pieces.
    """
    n = len(seq)

    def same(a, b):
        return (np.array_equal(seq.pose[a], seq.pose[b]) and np.array_equal(seq.trans[a], seq.trans[b])
                and np.array_equal(seq.points[a], seq.points[b]))

    cuts, ends = [0], []
    for b in range(seqlen, n, seqlen):
        end = b
        while end - 1 > cuts[-1] and same(end - 1, end - 2):  # trailing copies of the last frame
            end -= 1
        jump = float(np.linalg.norm(seq.trans[b] - seq.trans[b - 1]))
        if end < b or jump > max_step:
            ends.append(end)
            cuts.append(b)
    end = n
    while end - 1 > cuts[-1] and same(end - 1, end - 2):
        end -= 1
    ends.append(end)
    if len(cuts) == 1 and ends[0] == n:
        return [seq]
    out = []
    for k, (a, e) in enumerate(zip(cuts, ends)):
        out.append(dataclasses.replace(
            seq, name=f"{seq.name}/{k}" if len(cuts) > 1 else seq.name, pose=seq.pose[a:e], betas=seq.betas[a:e],
            trans=seq.trans[a:e], points=seq.points[a:e], joints=None if seq.joints is None else seq.joints[a:e],
            extras={key: v[a:e] for key, v in seq.extras.items()}))
    return out


def _read_ply_points(path: pathlib.Path) -> np.ndarray:
    import trimesh

    try:
        geom = trimesh.load(path, file_type="ply", process=False)
    except Exception as e:  # noqa: BLE001  (trimesh raises many types on a bad file)
        raise DatasetFormatError(f"{path}: not a readable PLY ({type(e).__name__}: {e})") from e
    verts = getattr(geom, "vertices", None)
    if verts is None:
        raise DatasetFormatError(f"{path}: PLY holds no vertex element")
    return clean_points(verts)


def _read_pose_json(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        d = json.loads(path.read_text())
        pose = np.asarray(d["pose"], np.float32).reshape(72)
        beta = np.asarray(d["beta"], np.float32).reshape(-1)
        trans = np.asarray(d["trans"], np.float32).reshape(3)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise DatasetFormatError(f"{path}: not a LiDARHuman26M pose json with beta (10), pose (72), "
                                 f"trans (3) ({type(e).__name__}: {e})") from e
    return pose, beta, trans


def read_lidarhuman26m_raw(root: str | os.PathLike, seq: str | int) -> Sequence:
    """Read one sequence of the raw release layout.

    Frames are those with a pose json, in frame-id order; a frame whose ply is missing has no
    points (a frame the human left). Joints are not in the files (``joints`` is None).
    """
    root = pathlib.Path(root)
    seq = str(seq)
    pose_dir = root / "labels" / "3d" / "pose" / seq
    seg_dir = root / "labels" / "3d" / "segment" / seq
    if not pose_dir.is_dir():
        raise DatasetFormatError(f"{pose_dir}: no such folder (expected <root>/labels/3d/pose/<seq>/NNNNNN.json)")
    jsons = sorted(pose_dir.glob("*.json"), key=lambda p: (len(p.stem), p.stem))
    if not jsons:
        raise DatasetFormatError(f"{pose_dir}: holds no NNNNNN.json pose files")
    poses, betas, trans, points = [], [], [], []
    for j in jsons:
        p, b, t = _read_pose_json(j)
        poses.append(p), betas.append(b), trans.append(t)
        ply = seg_dir / f"{j.stem}.ply"
        points.append(_read_ply_points(ply) if ply.exists() else np.zeros((0, 3), np.float32))
    frames = np.array([int(j.stem) if j.stem.isdigit() else i for i, j in enumerate(jsons)])
    return Sequence(seq, "lidarhuman26m", FPS, np.stack(poses), np.stack(betas), np.stack(trans), points,
                    None, {"frame_id": frames})
