"""Frames per second and real-time factor of the default generator job.

The yardstick is real time: the sensor's frame rate (10 Hz for the default OS1-128). Each
round generates the default job's sequences 0..k-1 (default effects, region-of-interest
casting) and writes them to a dataset file; the median over rounds is printed, the real-time
factor last. With ``--workers 2`` both cores make sequences, as ``python -m simlidar.generate
--workers 2`` does.

    python benchmarks/generate_bench.py [--rounds 5] [--sequences 2] [--workers 1]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--sequences", type=int, default=2, help="sequences per round (48 frames each)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--scene", default="street")
    args = ap.parse_args(argv)
    if args.rounds < 5:
        ap.error("--rounds must be at least 5")
    from simlidar.generate import GenerateConfig, Generator, _frame_rate, run

    config = GenerateConfig(scene=args.scene, sequences=args.sequences)
    Generator(config).sequence(0)  # warm-up: body cache, scene, ray patterns
    fps_runs, shares = [], []
    rate = _frame_rate(config)
    for r in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            summary = run(config, Path(tmp), workers=args.workers, quiet=True)
            elapsed = time.perf_counter() - t0
        frames = summary["frames"]
        fps_runs.append(frames / elapsed)
        shares.append(summary["timing"])
        print(f"round {r}: {frames} frames in {elapsed:.1f} s = {frames / elapsed:.1f} frames/s "
              f"({frames / elapsed / rate:.2f}x real time)")
    total = {k: sum(s[k] for s in shares) for k in shares[0]}
    whole = sum(total.values()) or 1.0
    print("time shares: " + ", ".join(f"{k} {100 * v / whole:.0f}%" for k, v in total.items()))
    median = statistics.median(fps_runs)
    print(f"median {median:.1f} frames/s with {args.workers} worker(s); target 5x real time = {5 * rate:.0f} frames/s")
    print(f"real-time factor (median over {args.rounds} rounds): {median / rate:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
