"""The command line of ``python -m simlidar.motions`` (and of the older ``python -m simlidar.motion``)::

    python -m simlidar.motions preview walk --out walk.gif   # or .png for a strip of frames

Entry points: ``simlidar/motions/__main__.py`` and ``simlidar/motion.py``. Bad input: one line on
stderr, exit status 2, checked before anything is rendered.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from simlidar.motions.library import ACTIONS, make
from simlidar.motions.preview import render_preview


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m simlidar.motions",
                                description="Preview the procedural motion library.")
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
        if args.action not in ACTIONS:
            raise ValueError(f"action: got {args.action!r}, expected one of {', '.join(ACTIONS)}")
        _check_preview_args(args)
        motion = make(args.action, np.random.default_rng(args.seed), fps=args.fps,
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
