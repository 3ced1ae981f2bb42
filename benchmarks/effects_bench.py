"""Speed of ``simlidar.effects.combine_returns`` against its reference twin.

Workload: R beams of S=5 sub-rays shaped like a capture's: ranges on a few depth layers
(surfaces and silhouette edges, so echoes both merge and separate) with centimetre noise,
exact ties, 20 % missed sub-rays, 5 % beams that miss entirely, intensities in [0, 1), and the
six id arrays the capture carries (incidence, reflectivity float32; instance, triangle int32;
semantic, part int16). Two sizes: R=600 (a region of interest: per-call overhead) and
R=131072 (a whole Ouster OS1-128 frame). Yardstick: ``effects._combine_returns_reference``,
the earlier loop-over-echoes implementation. Sides alternate A B A B; every round prints its
times; per-size medians, then the median speed ratios, come last.

    python benchmarks/effects_bench.py [--rounds 7] [--mode strongest] [--no-mixed]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from simlidar import effects as fx

SIZES = (600, 131072)
N_SUB = 5


def workload(rng: np.random.Generator, n_beams: int, n_sub: int):
    layers = np.array([4.0, 4.1, 4.35, 9.0, 9.2, 25.0])
    r = rng.choice(layers, (n_beams, n_sub)) + rng.normal(0.0, 0.01, (n_beams, n_sub))
    flat = rng.random(n_beams) < 0.3  # flat surfaces: every sub-ray at the same range (ties)
    r[flat] = r[flat, :1]
    r[rng.random((n_beams, n_sub)) < 0.2] = np.inf
    r[rng.random(n_beams) < 0.05] = np.inf
    inten = rng.random((n_beams, n_sub))
    ids = (rng.uniform(0, 1.5, (n_beams, n_sub)).astype(np.float32),
           rng.uniform(0, 1, (n_beams, n_sub)).astype(np.float32),
           rng.integers(-1, 20, (n_beams, n_sub)).astype(np.int32),
           rng.integers(0, 30, (n_beams, n_sub)).astype(np.int16),
           rng.integers(-1, 24, (n_beams, n_sub)).astype(np.int16),
           rng.integers(-1, 10**6, (n_beams, n_sub)).astype(np.int32))
    return r, inten, ids


def time_call(fn, r, inten, ids, reps: int, **kw) -> float:
    """Seconds per call: the best of ``reps`` back-to-back calls (1 for large inputs)."""
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn(r, inten, *ids, **kw)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=7, help="A B rounds (at least 5)")
    p.add_argument("--mode", default="strongest", choices=fx.RETURN_MODES)
    p.add_argument("--no-mixed", action="store_true", help="mixed_pixel=False")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.rounds < 5:
        print(f"error: rounds: was {args.rounds}, expected >= 5", file=sys.stderr)
        return 2
    kw = dict(mode=args.mode, mixed_pixel=not args.no_mixed, range_resolution=0.3,
              edge_threshold=0.05)
    print(f"combine_returns bench: S={N_SUB}, sizes {SIZES}, mode {args.mode}, "
          f"mixed_pixel {kw['mixed_pixel']}, seed {args.seed}")
    sides = (("new", fx.combine_returns), ("reference", fx._combine_returns_reference))
    times = {(n, name): [] for n in SIZES for name, _ in sides}
    ratios = {n: [] for n in SIZES}
    for n in SIZES:
        r, inten, ids = workload(np.random.default_rng(args.seed), n, N_SUB)
        a, b = fx.combine_returns(r, inten, *ids, **kw), fx._combine_returns_reference(r, inten, *ids, **kw)
        for x, y in zip(a[:6], b[:6]):  # same answer before timing anything
            np.testing.assert_array_equal(x, y)
        reps = 20 if n < 10_000 else 1
        for rnd in range(args.rounds):
            t = {}
            for name, fn in sides:  # A B A B ...
                t[name] = time_call(fn, r, inten, ids, reps, **kw)
                times[(n, name)].append(t[name])
            ratios[n].append(t["reference"] / t["new"])
            print(f"  R={n:<7d} round {rnd}: new {t['new'] * 1e3:8.3f} ms   "
                  f"reference {t['reference'] * 1e3:8.3f} ms   x{ratios[n][-1]:.1f}")
    print("medians:")
    for n in SIZES:
        print(f"  R={n:<7d} new {np.median(times[(n, 'new')]) * 1e3:8.3f} ms   "
              f"reference {np.median(times[(n, 'reference')]) * 1e3:8.3f} ms")
    print("median speed-up (reference / new): "
          + "   ".join(f"R={n}: x{np.median(ratios[n]):.1f}" for n in SIZES))
    return 0


if __name__ == "__main__":
    sys.exit(main())
