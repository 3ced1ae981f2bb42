"""SLOPER4D label pickles (``<seq>_labels.pkl``).

Keys read: ``framerate`` (20), ``second_person`` with ``opt_pose`` (n, 72) / ``opt_trans`` (n, 3)
(older loaders wrote ``pose`` / ``trans``: both spellings are accepted, ``opt_*`` preferred),
``beta`` (10,), ``gender``, ``point_clouds`` (list of (x_i, 3), world frame) and ``point_frame``
(the frame of each cloud). ``first_person['lidar_traj']`` (N, 9: frame, xyz, qx qy qz qw,
timestamp) is kept in ``extras`` as the sensor's trajectory.

Frame matching: a ``point_frame`` id is looked up among the frame numbers in column 0 of
``lidar_traj`` when that has one row per pose row; otherwise it is taken as the pose row index
(*unverified* beyond the published loaders). Everything stays in SLOPER4D's world frame.
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

from bmlicap.readers.base import DatasetFormatError, Sequence, clean_points, safe_pickle_load

__all__ = ["read_sloper4d", "FPS"]

FPS = 20.0


def _pick(d: dict, *keys):
    for k in keys:
        if k in d and d[k] is not None:
            return d[k]
    raise KeyError(" or ".join(keys))


def read_sloper4d(path: str | os.PathLike, name: str | None = None) -> Sequence:
    """Read one SLOPER4D label pickle into a :class:`Sequence` (joints None: not in the file)."""
    path = pathlib.Path(path)
    data = safe_pickle_load(path)
    try:
        if not isinstance(data, dict):
            raise TypeError(f"top level is {type(data).__name__}, expected dict")
        sp = data["second_person"]
        pose = np.asarray(_pick(sp, "opt_pose", "pose"), np.float32)
        trans = np.asarray(_pick(sp, "opt_trans", "trans"), np.float32)
        beta = np.asarray(sp.get("beta", np.zeros(10)), np.float32).reshape(-1)
        clouds = list(sp.get("point_clouds", []))
        ids = np.asarray(sp.get("point_frame", np.arange(len(clouds))), np.int64).reshape(-1)
        fps = float(data.get("framerate", FPS))
        traj = data.get("first_person", {}).get("lidar_traj") if isinstance(data.get("first_person"), dict) else None
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetFormatError(f"{path}: not a SLOPER4D label pickle (missing or malformed {e}; expected "
                                 "second_person with opt_pose/pose, opt_trans/trans, point_clouds, point_frame)") from e
    n = len(pose)
    if pose.shape != (n, 72) or trans.shape != (n, 3):
        raise DatasetFormatError(f"{path}: second_person pose {pose.shape} / trans {trans.shape}, "
                                 "expected (n, 72) / (n, 3)")
    if len(ids) != len(clouds):
        raise DatasetFormatError(f"{path}: {len(clouds)} point_clouds but {len(ids)} point_frame ids")
    rows = ids
    extras = {}
    if traj is not None:
        traj = np.asarray(traj, np.float64)
        extras["lidar_traj"] = traj
        if traj.ndim == 2 and len(traj) == n:
            lookup = {int(fr): i for i, fr in enumerate(traj[:, 0])}
            if all(int(i) in lookup for i in ids):
                rows = np.array([lookup[int(i)] for i in ids], np.int64)
    if len(rows) and (rows.min() < 0 or rows.max() >= n):
        raise DatasetFormatError(f"{path}: point_frame ids reach {int(rows.max())}, beyond the {n} pose rows")
    points = [np.zeros((0, 3), np.float32) for _ in range(n)]
    for r, c in zip(rows, clouds):
        points[int(r)] = clean_points(c)
    extras["gender"] = sp.get("gender", "neutral")
    return Sequence(name or path.stem.removesuffix("_labels"), "sloper4d", fps, pose, beta, trans, points,
                    None, extras)
