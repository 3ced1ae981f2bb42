"""SLOPER4D label pickles (``<seq>_labels.pkl``), read as the official loader reads them.

The official loader (github climbingdaily/SLOPER4D, ``src/data_loader.py``), restated:

- length: ``total_frames`` when the file has it, else ``len(frame_num)``; everything is cut to
  that many frames;
- poses: ``second_person['opt_pose']`` / ``['opt_trans']`` (the optimised ones) cut to the
  length, ``beta`` (10,), ``gender``;
- points: cloud ``i`` (world frame) belongs to the frame at ``frame_num.index(point_frame[i])``
  and is kept only when that index is below the length; other frames have none.

This reader does the same and refuses a file without ``opt_pose`` / ``opt_trans`` rather than
reading the un-optimised baseline ``pose`` / ``trans`` in their place (a silent swap would
score against the wrong ground truth). A file without ``frame_num`` has its clouds matched to
``first_person['lidar_traj']`` column 0 when that has one row per pose, else taken as row
indices. ``framerate`` (20) sets fps; ``lidar_traj`` (N, 9: frame, xyz, qx qy qz qw, time) is
kept in ``extras`` cut to the length. Everything stays in SLOPER4D's world frame.

Body: the ground truth is the SMPL of the subject's ``gender``. When the licensed SMPL folder
(``SMPL_MODEL_DIR``) holds that gender's model (:func:`gendered_smpl_path`), the joints are
posed with it (``Sequence.joints_body``); otherwise they are left to the loaded body.
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

from bmlicap.readers.base import DatasetFormatError, Sequence, clean_points, safe_pickle_load

__all__ = ["read_sloper4d", "gendered_smpl_path", "FPS"]

FPS = 20.0
_GENDER_NAMES = {
    "male": ("SMPL_MALE.pkl", "SMPL_MALE.npz", "basicmodel_m_lbs_10_207_0_v1.1.0.pkl",
             "basicModel_m_lbs_10_207_0_v1.0.0.pkl"),
    "female": ("SMPL_FEMALE.pkl", "SMPL_FEMALE.npz", "basicmodel_f_lbs_10_207_0_v1.1.0.pkl",
               "basicModel_f_lbs_10_207_0_v1.0.0.pkl"),
}


def gendered_smpl_path(gender: str, root: str | os.PathLike | None = None) -> pathlib.Path | None:
    """The licensed SMPL file of ``gender`` ("male" / "female") in ``root`` (default
    ``$SMPL_MODEL_DIR``: a folder, or a file whose folder is searched, and their ``smpl/``), or None."""
    names = _GENDER_NAMES.get(str(gender).lower())
    root = root if root is not None else os.environ.get("SMPL_MODEL_DIR")
    if not names or not root:
        return None
    base = pathlib.Path(root).expanduser()
    base = base if base.is_dir() else base.parent
    for folder in (base, base / "smpl", base / "SMPL"):
        for name in names:
            if (folder / name).is_file():
                return folder / name
    return None


def read_sloper4d(path: str | os.PathLike, name: str | None = None) -> Sequence:
    """Read one SLOPER4D label pickle into a :class:`Sequence` (see the module docstring)."""
    path = pathlib.Path(path)
    data = safe_pickle_load(path)
    try:
        if not isinstance(data, dict):
            raise TypeError(f"top level is {type(data).__name__}, expected dict")
        sp = data["second_person"]
        if "opt_pose" not in sp or "opt_trans" not in sp:
            raise DatasetFormatError(
                f"{path}: second_person has no opt_pose / opt_trans (keys {sorted(sp)}); the official loader reads "
                "only the optimised poses, and the baseline pose / trans are not a substitute")
        pose = np.asarray(sp["opt_pose"], np.float32)
        trans = np.asarray(sp["opt_trans"], np.float32)
        beta = np.asarray(sp.get("beta", np.zeros(10)), np.float32).reshape(-1)
        clouds = list(sp.get("point_clouds", []))
        ids = np.asarray(sp.get("point_frame", np.arange(len(clouds))), np.int64).reshape(-1)
        fps = float(data.get("framerate", FPS))
        fp = data.get("first_person")
        traj = fp.get("lidar_traj") if isinstance(fp, dict) else None
        frame_num = data.get("frame_num")
        frame_num = None if frame_num is None else [int(x) for x in np.asarray(frame_num).reshape(-1)]
        length = int(data["total_frames"]) if "total_frames" in data else \
            (len(frame_num) if frame_num is not None else len(pose))
        gender = str(sp.get("gender", "neutral"))
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetFormatError(f"{path}: not a SLOPER4D label pickle (missing or malformed {e}; expected "
                                 "second_person with opt_pose, opt_trans, point_clouds, point_frame)") from e
    if pose.ndim != 2 or pose.shape[1:] != (72,) or trans.shape != (len(pose), 3):
        raise DatasetFormatError(f"{path}: second_person opt_pose {pose.shape} / opt_trans {trans.shape}, "
                                 "expected (n, 72) / (n, 3)")
    if not 0 < length <= len(pose) or (frame_num is not None and length > len(frame_num)):
        raise DatasetFormatError(f"{path}: total_frames {length} but {len(pose)} poses and "
                                 f"{'no' if frame_num is None else len(frame_num)} frame_num entries")
    if len(ids) != len(clouds):
        raise DatasetFormatError(f"{path}: {len(clouds)} point_clouds but {len(ids)} point_frame ids")
    n = length
    pose, trans = pose[:n], trans[:n]
    extras = {}
    if frame_num is not None:
        lookup = {fr: i for i, fr in enumerate(frame_num)}  # the first, as list.index finds
        missing = [int(i) for i in ids if int(i) not in lookup]
        if missing:
            raise DatasetFormatError(f"{path}: point_frame ids {missing[:5]} are not in frame_num")
        rows = np.array([lookup[int(i)] for i in ids], np.int64)
        extras["frame_num"] = np.asarray(frame_num[:n], np.int64)
    else:
        rows = ids
        if traj is not None and np.ndim(traj) == 2 and len(traj) == len(pose):
            lookup = {int(fr): i for i, fr in enumerate(np.asarray(traj)[:, 0])}
            if all(int(i) in lookup for i in ids):
                rows = np.array([lookup[int(i)] for i in ids], np.int64)
        if len(rows) and (rows.min() < 0 or rows.max() >= len(pose)):
            raise DatasetFormatError(f"{path}: point_frame ids reach {int(rows.max())}, beyond the {len(pose)} "
                                     "pose rows (and the file has no frame_num to map them)")
    if traj is not None:
        extras["lidar_traj"] = np.asarray(traj, np.float64)[:n]
    points = [np.zeros((0, 3), np.float32) for _ in range(n)]
    for r, c in zip(rows, clouds):
        if int(r) < n:  # clouds past the length are dropped, as the official loader does
            points[int(r)] = clean_points(c)
    joints, joints_body = None, None
    smpl = gendered_smpl_path(gender)
    if smpl is not None:
        from simlidar.body import load_body
        _, joints = load_body(smpl).forward(pose.reshape(n, 24, 3), np.tile(beta[:10], (n, 1)), trans)
        joints, joints_body = np.asarray(joints, np.float32), str(smpl)
    return Sequence(name or path.stem.removesuffix("_labels"), "sloper4d", fps, pose, beta, trans, points,
                    joints, extras, joints_body=joints_body)
