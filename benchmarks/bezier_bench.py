"""Speed of the Bezier fit plus a three-level pack, against scipy's CubicSpline in a loop.

Workload: B=256 windows of T=32 frames and K=24 joints (float32, smooth motion-like
trajectories), ``bmlicap.bezier.pack(J, (8, 16, 32))`` = one natural-spline fit and two TAD
degradations. Yardstick: ``scipy.interpolate.CubicSpline(bc_type="natural")`` fitted to
each of the B*K joint trajectories in a Python loop (the fit alone, less work than ours).
Sides alternate A B A B; every round prints its times; the medians of the per-round
speed ratios come last. Target: at least 5 million joint-frames per second on 2 cores.

    python benchmarks/bezier_bench.py [--rounds 7] [--batch 256]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch
from scipy.interpolate import CubicSpline

from bmlicap import bezier

SCHEDULE = (8, 16, 32)
TARGET = 5e6  # joint-frames per second


def workload(rng: np.random.Generator, B: int, T: int, K: int) -> np.ndarray:
    """Smooth joint trajectories ``(B, T, K, 3)`` float32, metres: sinusoids plus jitter."""
    t = np.arange(T)[None, :, None, None]
    amp = rng.uniform(0.02, 0.3, size=(B, 1, K, 3))
    freq = rng.uniform(0.01, 0.15, size=(B, 1, K, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(B, 1, K, 3))
    J = amp * np.sin(2 * np.pi * freq * t + phase) + rng.normal(0, 0.003, size=(B, T, K, 3))
    return J.astype(np.float32)


def time_once(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=7, help="A B rounds (at least 5)")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--torch-threads", type=int, default=0,
                   help="torch intra-op threads (0: torch's default); on a shared machine 1 "
                        "avoids threads spinning while another process holds a core")
    args = p.parse_args(argv)
    if args.torch_threads > 0:
        torch.set_num_threads(args.torch_threads)
    if args.rounds < 5 or args.batch < 1:
        print(f"error: rounds/batch: were {args.rounds}/{args.batch}, expected >= 5 / >= 1", file=sys.stderr)
        return 2
    B, T, K = args.batch, 32, 24
    J = workload(np.random.default_rng(args.seed), B, T, K)
    J_t = torch.from_numpy(J)
    traj = np.ascontiguousarray(J.transpose(0, 2, 1, 3).reshape(B * K, T, 3)).astype(np.float64)
    x = np.arange(T, dtype=np.float64)
    jf = B * T * K
    print(f"bezier bench: B={B} T={T} K={K} ({jf} joint-frames), schedule {SCHEDULE}, "
          f"torch threads {torch.get_num_threads()}, seed {args.seed}")

    # Same answer first: our finest level against scipy's derivatives.
    fine = bezier.pack(J.astype(np.float64), SCHEDULE)[-1].reshape(B, T, K, 3, 3)
    cs = CubicSpline(x, traj[0], bc_type="natural")
    err = np.abs(3 * (fine[0, :, 0, 2] - fine[0, :, 0, 0]) - cs(x, 1)).max()
    print(f"check: first trajectory's derivatives vs scipy, max |diff| {err:.2e}")

    def scipy_loop():
        for tr in traj:
            CubicSpline(x, tr, bc_type="natural")

    sides = {
        "numpy": lambda: bezier.pack(J, SCHEDULE),
        "torch": lambda: bezier.pack(J_t, SCHEDULE),
        "scipy": scipy_loop,
    }
    for fn in sides.values():  # warm caches and lazy imports
        fn()
    ratios = {"numpy": [], "torch": []}
    times = {k: [] for k in sides}
    for r in range(args.rounds):
        for name in ("numpy", "scipy", "torch", "scipy"):
            times[name].append(time_once(sides[name]))
        # Pair each of ours with the scipy run that follows it (A B A B).
        sc_a, sc_b = times["scipy"][-2], times["scipy"][-1]
        ratios["numpy"].append(sc_a / times["numpy"][-1])
        ratios["torch"].append(sc_b / times["torch"][-1])
        print(f"round {r + 1}: numpy {times['numpy'][-1] * 1e3:7.2f} ms, scipy {sc_a * 1e3:7.1f} ms, "
              f"torch {times['torch'][-1] * 1e3:7.2f} ms, scipy {sc_b * 1e3:7.1f} ms", flush=True)
    for name in sides:
        med = float(np.median(times[name]))
        extra = "" if name == "scipy" else f" (target {TARGET / 1e6:.0f} M: {'met' if jf / med >= TARGET else 'NOT met'})"
        print(f"{name:>5}: median {med * 1e3:8.2f} ms = {jf / med / 1e6:7.2f} M joint-frames/s{extra}")
    print(f"ratio numpy pack / scipy CubicSpline loop (speed-up, median of {args.rounds}): "
          f"{np.median(ratios['numpy']):.1f}x")
    print(f"ratio torch pack / scipy CubicSpline loop (speed-up, median of {args.rounds}): "
          f"{np.median(ratios['torch']):.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
