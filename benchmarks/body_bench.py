"""Posed frames per second of the default body: our forward against smplx's own (the yardstick).

Both sides pose the same random arrays; they alternate A B A B ... and the median of the
per-round ratios is printed last, since these machines' timings wander from run to run.

    python benchmarks/body_bench.py [--rounds 7] [--batches 64 256]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _time(fn, *args, repeats: int) -> float:
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn(*args)
    return (time.perf_counter() - t0) / repeats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7, help="A/B rounds (at least 5)")
    ap.add_argument("--batches", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.rounds < 5:
        ap.error("--rounds must be at least 5")
    import torch

    from simlidar.body import load_body

    body = load_body()
    rng = np.random.default_rng(args.seed)
    print(f"body: {body.source.kind}, {body.num_vertices} vertices; torch threads {torch.get_num_threads()}")
    ratios_all = []
    for batch in args.batches:
        pose = rng.normal(0, 0.3, (batch, 24, 3)).astype(np.float32)
        betas = np.tile(rng.normal(0, 1, (1, 10)).astype(np.float32), (batch, 1))
        trans = rng.normal(0, 1, (batch, 3)).astype(np.float32)
        body.forward(pose, betas, trans), body.forward_smplx(pose, betas, trans)  # warm-up
        repeats = max(1, 512 // batch)
        ours, ref, ratios = [], [], []
        for _ in range(args.rounds):
            a = _time(body.forward, pose, betas, trans, repeats=repeats)
            b = _time(body.forward_smplx, pose, betas, trans, repeats=repeats)
            ours.append(batch / a)
            ref.append(batch / b)
            ratios.append(b / a)
        ratios_all.append(statistics.median(ratios))
        print(f"batch {batch:4d}: ours {statistics.median(ours):8.0f} frames/s   "
              f"smplx {statistics.median(ref):8.0f} frames/s   ratio {statistics.median(ratios):.2f}")
    print(f"target: >= 1000 posed frames/s; ours at batch {args.batches[-1]}: {statistics.median(ours):.0f}")
    print(f"ratio ours/smplx (median over rounds, per batch {args.batches}): "
          + " ".join(f"{r:.2f}" for r in ratios_all))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
