"""The README's attention maps (the paper's Fig. 8): one trained BMLiCap checkpoint on a clean
window and on the same window heavily occluded.

    python -m studies.attention_maps --ckpt runs/benchmark/quick-e20/runs-e20/main/bmlicap/s0/best.pt \\
        [--out results/benchmark] [--work /tmp/attention] [--start 8]

The clean input is one ``street`` sequence made by ``simlidar.generate`` with the ``clean`` effects
preset and no pedestrians (seed 7, 32 frames). The occluded input is the same frames with the
lower half of every frame's points removed (points below the frame's median height) and frames
5-10 of the window emptied: the legs are gone everywhere and a third of the window sees nothing.
Both are written as folders of PLY frames and drawn by ``bmlicap.infer --attention`` (a
subprocess, as a user runs it) into ``attention_clean.png`` and ``attention_occluded.png``.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys

import numpy as np

from simlidar.atomic import atomic_path

__all__ = ["occlude", "write_ply_points", "main"]

EMPTY = range(5, 11)  # frames of the window left without points


def occlude(frames: list[np.ndarray], start: int) -> list[np.ndarray]:
    """The occluded twin of per-frame (n, 3) clouds (metres, z up): each frame keeps only its
    points above its median height, and window frames ``start + 5 .. start + 10`` keep none."""
    out = []
    for i, c in enumerate(frames):
        if i - start in EMPTY or len(c) == 0:
            out.append(c[:0])
        else:
            out.append(c[c[:, 2] > np.median(c[:, 2])])
    return out


def write_ply_points(path: pathlib.Path, xyz: np.ndarray) -> None:
    """An ASCII PLY of points (vertex x, y, z only), written atomically."""
    header = f"ply\nformat ascii 1.0\nelement vertex {len(xyz)}\nproperty float x\nproperty float y\n" \
             "property float z\nend_header\n"
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            f.write(header)
            np.savetxt(f, np.asarray(xyz, np.float64).reshape(-1, 3), fmt="%.6f")


def _run(argv: list[str]) -> None:
    env = dict(os.environ)
    root = str(pathlib.Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    r = subprocess.run([sys.executable, *argv], env=env, capture_output=True, text=True)
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"{argv[1]} failed (exit {r.returncode}): {tail[0]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.attention_maps", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", required=True, help="a bmlicap training checkpoint (best.pt)")
    ap.add_argument("--out", default="results/benchmark", help="folder of the two PNGs (default results/benchmark)")
    ap.add_argument("--work", default="/tmp/attention_maps", help="generated inputs (default /tmp/attention_maps)")
    ap.add_argument("--start", type=int, default=8, help="first frame of the drawn window (default 8)")
    args = ap.parse_args(argv)
    ckpt, out, work = pathlib.Path(args.ckpt), pathlib.Path(args.out), pathlib.Path(args.work)
    if not ckpt.is_file():
        print(f"error: --ckpt {ckpt}: no such file (expected a bmlicap best.pt)", file=sys.stderr)
        return 2
    if not 0 <= args.start <= 16:
        print(f"error: --start is {args.start}, expected 0..16 (a 16-frame window of 32 frames)", file=sys.stderr)
        return 2
    try:
        data = work / "clean_street"
        if not any(data.glob("*.h5")):
            _run(["-m", "simlidar.generate", "--scene", "street", "--sequences", "1", "--frames", "32", "--noise",
                  "clean", "--occluders", "0", "--seed", "7", "--out", str(data), "--quiet", "--overwrite"])
        from bmlicap import data as bdata
        frames = list(bdata.read(data)[0].points)
        for name, clouds in (("clean", frames), ("occluded", occlude(frames, args.start))):
            folder = work / name
            for i, c in enumerate(clouds):
                write_ply_points(folder / f"frame_{i:04d}.ply", c)
            _run(["-m", "bmlicap.infer", "--ckpt", str(ckpt), "--input", str(folder),
                  "--out", str(work / f"pred_{name}"),
                  "--attention", str(out / f"attention_{name}.png"), "--attention-start", str(args.start), "--quiet"])
            print(f"{name}: {np.mean([len(c) for c in clouds[args.start:args.start + 16]]):.0f} points/frame "
                  f"-> {out / f'attention_{name}.png'}")
    except (RuntimeError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
