"""How many measured points a LiDARHuman26M reader recovers from frames packed as LiDARCap packs them.

Each frame of a simlidar dataset file (its distinct measured crop points: the first
``min(points_num, P)`` rows) is packed the way LiDARCap's packer does
(``datasets/preprocess/lidarcap.py``, restated: n < 512 points become each point repeated
``512 // n`` times in a row, then the first ``512 % n`` rows of that; n >= 512 become 512 draws
with replacement; ``points_num = min(512, n)``), written as LiDARCap's HDF5, and read back two ways:

- ``before``: the first ``points_num`` rows of each frame (the reader up to this study);
- ``after``: :func:`bmlicap.readers.lidarhuman26m.read_lidarcap_hdf5` (the distinct rows).

Per way: the median number of distinct points recovered per frame (next to the median packed
frame's distinct count), their share of the frame's distinct points, and the share of the
slots a window marks as measured (``bmlicap.data.fix_point_count``'s mask, P = 512) that hold a
distinct point rather than a repeat of another measured slot. Prints a markdown table and, with
``--out DIR``, writes ``recovery.json`` (figures, configuration, seed)::

    python -m studies.lidarcap_recovery --data data/street/dataset.h5 [--out DIR] [--seed 0]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def lidarcap_pack(points: np.ndarray, rng: np.random.Generator, num_points: int = 512) -> np.ndarray:
    """(n, 3) -> (num_points, 3) as LiDARCap's packer pads or draws (restated)."""
    n = len(points)
    if n >= num_points:
        return points[rng.choice(n, num_points)]
    rep = points.repeat(num_points // n, axis=0)
    return np.vstack((rep, rep[:num_points % n]))


def _distinct(a: np.ndarray) -> int:
    return len(np.unique(a.reshape(-1, 3), axis=0)) if len(a) else 0


def measure(frames: list[np.ndarray], rng: np.random.Generator, P: int = 512) -> dict:
    """Recovery figures of the two reading ways over ``frames`` (each (n >= 1, 3) distinct points)."""
    import h5py

    from bmlicap import data as bdata
    from bmlicap.readers.lidarhuman26m import read_lidarcap_hdf5

    packed = np.stack([lidarcap_pack(f, rng) for f in frames])
    num = np.array([min(512, len(f)) for f in frames], np.float64)
    truth = np.array([_distinct(p) for p in packed])  # what a frame holds once packed
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lidarcap_test.hdf5"
        n = len(frames)
        with h5py.File(path, "w") as f:
            for k, v in {"pose": np.zeros((n, 72)), "shape": np.zeros((n, 10)), "trans": np.zeros((n, 3)),
                         "full_joints": np.zeros((n, 24, 3)), "point_clouds": packed, "points_num": num}.items():
                f[k] = v
        after = read_lidarcap_hdf5(path).points
    before = [packed[t, :int(num[t])].astype(np.float32) for t in range(n)]
    out = {"frames": n, "median_distinct_packed": float(np.median(truth))}
    for name, pts in (("before", before), ("after", after)):
        kept = np.array([_distinct(p) for p in pts])
        true_slots = []
        for p in pts:
            fixed, mask = bdata.fix_point_count(p, P, rng)
            m = fixed[mask]
            true_slots.append(_distinct(m) / max(len(m), 1))
        out[name] = {"median_distinct": float(np.median(kept)), "share_of_distinct": float((kept / truth).mean()),
                     "median_share_of_distinct": float(np.median(kept / truth)),
                     "true_mask_share": float(np.mean(true_slots))}
    return out


def _frames_from(path: str) -> list[np.ndarray]:
    from simlidar.dataset import open_dataset

    with open_dataset(path) as ds:
        clouds, num = ds.array("point_clouds"), ds.array("points_num")
    P = clouds.shape[1]
    frames = [np.unique(clouds[t, :min(int(num[t]), P)], axis=0) for t in range(len(num)) if num[t] > 0]
    return [f for f in frames if len(f)]


def to_markdown(r: dict) -> str:
    lines = ["| reader | median distinct points kept | share of the frame's distinct points | "
             "share of measured mask slots that are distinct |", "|---|---:|---:|---:|"]
    for name in ("before", "after"):
        x = r[name]
        lines.append(f"| {name} | {x['median_distinct']:.0f} of {r['median_distinct_packed']:.0f} | "
                     f"{100 * x['share_of_distinct']:.1f} % | {100 * x['true_mask_share']:.1f} % |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.lidarcap_recovery", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a simlidar dataset file (its crops are repacked)")
    p.add_argument("--out", default=None, help="folder for recovery.json")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from simlidar.dataset import DatasetError
    try:
        frames = _frames_from(args.data)
    except (DatasetError, OSError) as e:
        print(f"error: --data {args.data}: {e}", file=sys.stderr)
        return 2
    if not frames:
        print(f"error: --data {args.data}: no frame with measured points", file=sys.stderr)
        return 2
    print(f"repacking {len(frames)} frames as LiDARCap's packer does", file=sys.stderr)
    res = measure(frames, np.random.default_rng(args.seed))
    print(to_markdown(res), end="")
    if args.out:
        from simlidar.atomic import atomic_path
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "recovery.json") as tmp:
            tmp.write_text(json.dumps({"config": {"data": str(args.data), "P": 512}, "seed": args.seed, **res},
                                      indent=2) + "\n")
        print(f"wrote {out / 'recovery.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
