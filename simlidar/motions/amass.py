"""AMASS ``.npz`` files (SMPL-H / SMPL-X poses, z-up) read into a ``Motion``."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from simlidar.motions.record import Motion
from simlidar.skeleton import NUM_BETAS, NUM_JOINTS


_AMASS_FPS_KEYS = ("mocap_framerate", "mocap_frame_rate")


def load_amass(path: str | os.PathLike, fps: float | None = None) -> Motion:
    """Read one AMASS sequence (.npz) as a Motion, resampled to `fps` (None keeps the file's).

    Accepts both layouts found in the wild:
      - ``poses`` (T, 156) SMPL-H (or (T, 72) SMPL) axis-angle: the first 66 values are the
        global orientation and 21 body joints;
      - ``root_orient`` (T, 3) + ``pose_body`` (T, 63) (+ ``pose_hand`` (T, 90), unused).
    plus ``trans`` (T, 3) and ``mocap_framerate`` (or ``mocap_frame_rate``); ``betas``
    (first 10 of 16) when present, else zeros. SMPL's two hand joints (22, 23) are zeroed
    unless the file is plain SMPL (T, 72), since SMPL-H replaces them by finger joints.

    No axis conversion is needed: AMASS's world is z up like ours, and its global
    orientation already maps the y-up canonical body into it.
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"path: cannot read {path} as an AMASS .npz ({exc})") from None
    with data:
        keys = set(data.files)
        fps_key = next((k for k in _AMASS_FPS_KEYS if k in keys), None)
        has_poses = "poses" in keys
        has_split = {"root_orient", "pose_body"} <= keys
        if not (has_poses or has_split) or "trans" not in keys or fps_key is None:
            raise ValueError(
                f"path: {path} has keys {sorted(keys)}, expected 'poses' (T,156) or 'root_orient' (T,3) + "
                f"'pose_body' (T,63), plus 'trans' (T,3) and 'mocap_framerate' (AMASS layout)")
        trans = np.asarray(data["trans"], dtype=np.float64)
        T = trans.shape[0] if trans.ndim == 2 else -1
        pose = np.zeros((max(T, 0), NUM_JOINTS * 3))
        if has_poses:
            poses = np.asarray(data["poses"], dtype=np.float64)
            if poses.ndim != 2 or poses.shape[0] != T or poses.shape[1] < 66:
                raise ValueError(f"poses: got shape {poses.shape} in {path}, expected ({T}, 156) or ({T}, 72)")
            ncopy = 72 if poses.shape[1] == 72 else 66
            pose[:, :ncopy] = poses[:, :ncopy]
        else:
            root = np.asarray(data["root_orient"], dtype=np.float64)
            body = np.asarray(data["pose_body"], dtype=np.float64)
            if root.shape != (T, 3) or body.ndim != 2 or body.shape[0] != T or body.shape[1] < 63:
                raise ValueError(f"root_orient/pose_body: got shapes {root.shape}/{body.shape} in {path}, expected ({T}, 3)/({T}, 63)")
            pose[:, :3] = root
            pose[:, 3:66] = body[:, :63]
        betas = np.zeros(NUM_BETAS)
        if "betas" in keys:
            b = np.asarray(data["betas"], dtype=np.float64).reshape(-1)[:NUM_BETAS]
            betas[: len(b)] = b
        src_fps = float(np.asarray(data[fps_key]))
    motion = Motion(pose=pose, trans=trans, betas=betas, fps=src_fps, name=path.stem)
    return motion if fps is None else motion.resample(fps)
