"""The Motion record: an SMPL pose sequence in the z-up world, resampling, AMASS import.

World convention (the same as AMASS): z up, ground at z = 0. A Motion's global
orientation ``pose[:, 0]`` and ``trans`` carry the canonical SMPL body (y up, facing +z,
its left at +x) into the world, exactly as smplx applies them: the body is rotated about
its pelvis joint J0, then shifted by ``trans``, so the pelvis sits at ``J0(betas) + trans``.
The root rotation therefore contains the y-up -> z-up turn: standing upright facing world
-y is root axis-angle ``(pi/2, 0, 0)``.

Time: frame ``i`` is at ``i / fps`` seconds; ``duration = (T - 1) / fps`` spans first to
last frame. ``sample(times)`` interpolates any time in between (slerp for each joint
rotation, linear for ``trans``).

Command line::

    python -m simlidar.motion preview walk --out walk.gif   # or .png for a strip of frames
"""
from __future__ import annotations

import argparse
import os
import sys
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
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"times: got shape {np.shape(times)}, expected (N,) seconds")
        if not np.all(np.isfinite(t)):
            raise ValueError("times: contains NaN or inf, expected finite seconds")
        T = self.num_frames
        if T == 1:
            return np.repeat(self.pose, len(t), 0), np.repeat(self.trans, len(t), 0)
        f = np.clip(t * self.fps, 0.0, T - 1)
        i0 = np.minimum(np.floor(f).astype(np.int64), T - 2)
        w = f - i0
        # Only the frames either side of each time: the capture samples a few times per sweep
        # from motions of hundreds of frames.
        q_a = rot.axis_angle_to_quat(self.pose[i0])                 # (N, 24, 4)
        q_b = rot.axis_angle_to_quat(self.pose[i0 + 1])
        q_mid = rot.slerp(q_a, q_b, w[:, None])                     # (N, 24, 4)
        pose = rot.quat_to_axis_angle(q_mid)
        trans = (1.0 - w)[:, None] * self.trans[i0] + w[:, None] * self.trans[i0 + 1]
        return pose, trans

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


# --------------------------------------------------------------------- AMASS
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


# --------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m simlidar.motion", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    pv = sub.add_parser("preview", help="render the default body performing an action (.gif or .png strip)")
    pv.add_argument("action", help="an action of simlidar.motions.ACTIONS")
    pv.add_argument("--out", required=True, help="output .gif (animation) or .png (strip of frames)")
    pv.add_argument("--fps", type=float, default=30.0, help="motion frame rate (default 30)")
    pv.add_argument("--duration", type=float, default=None, help="seconds (default: the action's own)")
    pv.add_argument("--speed", type=float, default=None, help="m/s, locomotion actions only")
    pv.add_argument("--seed", type=int, default=0)
    pv.add_argument("--frames", type=int, default=6, help="frames in a .png strip (default 6)")
    pv.add_argument("--skeleton", action="store_true", help="draw the joints and bones instead of the mesh")
    return p


# A preview poses every motion frame at once and draws a figure per shown frame: bounded so that
# a typo (--duration 1e6) is one line rather than an out-of-memory kill or an hours-long render.
MAX_PREVIEW_FPS = 1000.0
MAX_PREVIEW_MOTION_FRAMES = 20_000  # duration x fps; about 3 GB of posed vertices
MAX_PREVIEW_STRIP = 64  # frames side by side in a .png


def _check_preview_args(args) -> None:
    if args.seed < 0:
        raise ValueError(f"seed: got {args.seed}, expected a whole number >= 0")
    if not (np.isfinite(args.fps) and 0 < args.fps <= MAX_PREVIEW_FPS):
        raise ValueError(f"fps: got {args.fps:g}, expected > 0 and at most {MAX_PREVIEW_FPS:g} (the limit)")
    if args.duration is not None:
        if not (np.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"duration: got {args.duration:g}, expected seconds > 0")
        if args.duration * args.fps > MAX_PREVIEW_MOTION_FRAMES:
            raise ValueError(f"duration: {args.duration:g} s at {args.fps:g} fps is {args.duration * args.fps:,.0f} "
                             f"frames, expected at most {MAX_PREVIEW_MOTION_FRAMES:,} (the limit)")
    if not 1 <= args.frames <= MAX_PREVIEW_STRIP:
        raise ValueError(f"frames: got {args.frames}, expected 1 to {MAX_PREVIEW_STRIP} frames in the strip")
    if args.speed is not None and not np.isfinite(args.speed):
        raise ValueError(f"speed: got {args.speed:g}, expected a finite speed in m/s")
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".gif"):
        raise ValueError(f"out: got {str(out)!r}, expected a .png or .gif path")
    folder = out.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"out: cannot create the folder of {out}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"out: the folder {folder} is not writable")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        from simlidar import motions
        from simlidar.motions.preview import render_preview

        if args.action not in motions.ACTIONS:
            raise ValueError(f"action: got {args.action!r}, expected one of {', '.join(motions.ACTIONS)}")
        _check_preview_args(args)
        motion = motions.make(args.action, np.random.default_rng(args.seed), fps=args.fps,
                              duration=args.duration, speed=args.speed)
        out = render_preview(motion, args.out, skeleton=args.skeleton, frames=args.frames)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({motion.name}, {motion.num_frames} frames at {motion.fps:g} fps, {motion.duration:.2f} s)")
    return 0


if __name__ == "__main__":
    # Under ``python -m`` this file runs as ``__main__``, a second copy whose classes are not
    # simlidar.motion's (isinstance checks and pickling would fail): run the package module's main.
    from simlidar.motion import main as _main
    raise SystemExit(_main())
