"""The Motion record: an SMPL pose sequence in the z-up world, resampling, saving and loading.

World convention (the same as AMASS): z up, ground at z = 0. A Motion's global
orientation ``pose[:, 0]`` and ``trans`` carry the canonical SMPL body (y up, facing +z,
its left at +x) into the world, exactly as smplx applies them: the body is rotated about
its pelvis joint J0, then shifted by ``trans``, so the pelvis sits at ``J0(betas) + trans``.
The root rotation therefore contains the y-up -> z-up turn: standing upright facing world
-y is root axis-angle ``(pi/2, 0, 0)``.

Time: frame ``i`` is at ``i / fps`` seconds; ``duration = (T - 1) / fps`` spans first to
last frame. ``sample(times)`` interpolates any time in between (slerp for each joint
rotation, linear for ``trans``).

AMASS files: ``simlidar.motions.amass``; the procedural library: ``simlidar.motions.make``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simlidar import rotations as rot
from simlidar.atomic import atomic_path
from simlidar.skeleton import NUM_BETAS, NUM_JOINTS


@dataclass(frozen=True, eq=False)
class Motion:
    """An SMPL motion in the z-up world.

    pose  : (T, 24, 3) float64, axis-angle radians; joint 0 is the global orientation.
    trans : (T, 3) float64, metres, smplx's translation (pelvis = J0(betas) + trans).
    betas : (10,) float64, shape coefficients, constant over the motion.
    fps   : frames per second, > 0.
    name  : a label, e.g. the action that made it.

    The arrays are copied and made read-only; methods return new Motions.
    """

    pose: np.ndarray
    trans: np.ndarray
    betas: np.ndarray = field(default_factory=lambda: np.zeros(NUM_BETAS))
    fps: float = 30.0
    name: str = ""

    def __post_init__(self) -> None:
        pose = np.array(self.pose, dtype=np.float64)
        if pose.ndim == 2 and pose.shape[1] == 3 * NUM_JOINTS:
            pose = pose.reshape(-1, NUM_JOINTS, 3)
        if pose.ndim != 3 or pose.shape[1:] != (NUM_JOINTS, 3) or pose.shape[0] < 1:
            raise ValueError(f"pose: got shape {np.shape(self.pose)}, expected (T, 24, 3) or (T, 72) with T >= 1")
        trans = np.array(self.trans, dtype=np.float64)
        if trans.shape != (pose.shape[0], 3):
            raise ValueError(f"trans: got shape {trans.shape}, expected ({pose.shape[0]}, 3) to match pose")
        betas = np.array(self.betas, dtype=np.float64).reshape(-1)
        if betas.shape != (NUM_BETAS,):
            raise ValueError(f"betas: got shape {np.shape(self.betas)}, expected ({NUM_BETAS},)")
        for label, arr in (("pose", pose), ("trans", trans), ("betas", betas)):
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(arr))[0]
                raise ValueError(f"{label}: contains NaN or inf (first at index {tuple(int(i) for i in bad)}), expected finite values")
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps: got {self.fps!r}, expected a finite number > 0")
        for arr in (pose, trans, betas):
            arr.flags.writeable = False
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "trans", trans)
        object.__setattr__(self, "betas", betas)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "name", str(self.name))

    # ----------------------------------------------------------------- basics
    @property
    def num_frames(self) -> int:
        return int(self.pose.shape[0])

    def __len__(self) -> int:
        return self.num_frames

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame, (T - 1) / fps."""
        return (self.num_frames - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        """(T,) seconds of each frame."""
        return np.arange(self.num_frames) / self.fps

    def replace(self, **changes) -> "Motion":
        """A copy with some fields changed (validated again)."""
        fields = dict(pose=self.pose, trans=self.trans, betas=self.betas, fps=self.fps, name=self.name)
        fields.update(changes)
        return Motion(**fields)

    # ----------------------------------------------------------------- time
    def sample(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Pose and translation at arbitrary times.

        times : (N,) seconds from the first frame (a scalar gives N = 1). Times outside
                [0, duration] hold the first or last frame.
        Returns pose (N, 24, 3) axis-angle (slerp per joint between the two neighbouring
        frames) and trans (N, 3) metres (linear).
        """
        return sample_many([self], [times])[0]

    def resample(self, fps: float) -> "Motion":
        """The same motion at another frame rate (slerp for rotations, linear for trans).

        The new frames are at k / fps for k = 0 .. floor(duration * fps).
        """
        fps = float(fps)
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps: got {fps!r}, expected a finite number > 0")
        n = int(np.floor(self.duration * fps + 1e-9)) + 1
        pose, trans = self.sample(np.arange(n) / fps)
        return self.replace(pose=pose, trans=trans, fps=fps)

    def with_speed(self, factor: float) -> "Motion":
        """Played `factor` times faster (factor > 0), kept at the same fps.

        Everything moves `factor` times faster, so the duration is divided by it.
        """
        factor = float(factor)
        if not np.isfinite(factor) or factor <= 0:
            raise ValueError(f"factor: got {factor!r}, expected a finite number > 0")
        n = int(np.floor(self.duration * self.fps / factor + 1e-9)) + 1
        pose, trans = self.sample(np.arange(n) / self.fps * factor)
        return self.replace(pose=pose, trans=trans)

    def slice(self, start: int, stop: int | None = None) -> "Motion":
        """Frames start .. stop-1 (Python slice semantics, negative indices allowed)."""
        idx = range(self.num_frames)[slice(start, stop)]
        if len(idx) == 0:
            raise ValueError(f"slice: frames [{start}:{stop}] of a {self.num_frames}-frame motion are empty, expected at least one frame")
        return self.replace(pose=self.pose[idx.start:idx.stop], trans=self.trans[idx.start:idx.stop])

    # ----------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> Path:
        """Write an .npz (pose (T,24,3), trans, betas, fps, name); atomic (temp file, rename)."""
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, pose=self.pose, trans=self.trans, betas=self.betas,
                     fps=np.float64(self.fps), name=np.str_(self.name))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Motion":
        """Read a file written by `save`."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = set(data.files)
                need = {"pose", "trans", "betas", "fps"}
                if not need <= keys:
                    raise ValueError(f"path: {path} has keys {sorted(keys)}, expected {sorted(need | {'name'})} (a Motion .npz)")
                name = str(data["name"]) if "name" in keys else path.stem
                return cls(pose=data["pose"], trans=data["trans"], betas=data["betas"],
                           fps=float(data["fps"]), name=name)
        except (OSError, EOFError) as exc:
            raise ValueError(f"path: cannot read {path} as a Motion .npz ({exc})") from None


def sample_many(motions, times) -> list[tuple[np.ndarray, np.ndarray]]:
    """``Motion.sample`` of several motions in one go: [(pose (N_k, 24, 3), trans (N_k, 3))]
    of motion k at its times ``times[k]`` (N_k,) seconds from its first frame.

    The rotations of every motion's rows go through one slerp: a capture samples five people
    a few times each, twice a sweep, and each call's fixed cost (the quaternion conversions'
    dozen array operations) was most of it. Each row is its own elementwise arithmetic, so
    every motion's result equals a call of its own bit for bit (tests/simlidar/test_motion.py).
    """
    out: list = [None] * len(motions)
    rows = []  # (k, frame before each time (N,), its weight (N,)) of the motions of 2+ frames
    for k, (m, times_k) in enumerate(zip(motions, times)):
        t = np.atleast_1d(np.asarray(times_k, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"times: got shape {np.shape(times_k)}, expected (N,) seconds")
        if not np.all(np.isfinite(t)):
            raise ValueError("times: contains NaN or inf, expected finite seconds")
        T = m.num_frames
        if T == 1:
            out[k] = np.repeat(m.pose, len(t), 0), np.repeat(m.trans, len(t), 0)
            continue
        f = np.clip(t * m.fps, 0.0, T - 1)
        i0 = np.minimum(np.floor(f).astype(np.int64), T - 2)
        w = f - i0
        out[k] = (1.0 - w)[:, None] * m.trans[i0] + w[:, None] * m.trans[i0 + 1]
        rows.append((k, i0, w))
    if not rows:
        return out
    # Only the frames either side of each time: the capture samples a few times per sweep
    # from motions of hundreds of frames.
    q_a = rot.axis_angle_to_quat(np.concatenate([motions[k].pose[i0] for k, i0, _ in rows]))  # (N, 24, 4)
    q_b = rot.axis_angle_to_quat(np.concatenate([motions[k].pose[i0 + 1] for k, i0, _ in rows]))
    w = np.concatenate([w for *_, w in rows])
    pose = rot.quat_to_axis_angle(rot.slerp(q_a, q_b, w[:, None]))  # (N, 24, 3)
    at = 0
    for k, i0, _ in rows:
        out[k] = (pose[at:at + len(i0)], out[k])
        at += len(i0)
    return out


# --------------------------------------------------------------------- AMASS
