"""Real-time factor of the default generator job, run as ``make run`` runs it.

The yardstick is real time: the sensor's frame rate (10 Hz for the default OS1-128), so 384
frames must take 38.4 s or less, 3.84 s for 10x. Each round runs the whole command in a fresh
process, ``python -m simlidar.generate --scene street --workers 2 --overwrite`` (into a
temporary folder), and times it from launch to exit: interpreter, imports, the workers' start,
every frame, writing and the final file. That is what a user waits for; the command's own
"x real time" line starts its clock after the imports and the scene are loaded.

With ``--baseline DIR`` (a checkout of another tree) the rounds alternate the two trees, A B A
B ..., and the median ratio of their wall clocks (baseline / this tree) is printed before the
real-time factor. CPU seconds (user + system, all processes) are printed beside the wall
clock: on a shared machine they move less with load. The command's own frames/s (its summary
line, after start-up) is printed each round, and with ``--baseline`` its median ratio too.

    python benchmarks/generate_bench.py [--rounds 5] [--baseline DIR] [-- EXTRA GENERATOR FLAGS]
    python benchmarks/generate_bench.py -- --full-scans --workers 1 --sequences 1 --frames 30
"""
from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
JOB = ["--scene", "street", "--workers", "2", "--overwrite", "--quiet"]


def _round(tree: Path, extra: list[str]) -> dict:
    """One run of the command with ``tree`` first on the path: wall and CPU seconds, frames, shares."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "simlidar.generate", *JOB, *extra, "--out", tmp],
                              cwd=tree, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise SystemExit(f"generate_bench: the command failed in {tree}: {last}")
    frames = int(re.search(r"frames (\d+)", done.stdout).group(1))
    shares = re.search(r"time: (.*)", done.stdout)
    own = re.search(r"([\d.]+) frames/s", done.stdout)  # the command's own figure, after start-up
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return dict(wall=wall, cpu=cpu, frames=frames, shares=shares.group(1) if shares else "",
                own=float(own.group(1)) if own else float("nan"))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    ours = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="rounds per tree (at least 5)")
    ap.add_argument("--baseline", type=Path, help="another checkout to alternate with this tree")
    args = ap.parse_args(ours)
    if args.rounds < 5:
        return _refuse(f"--rounds is {args.rounds}: --rounds must be at least 5 (alternated pairs)")
    if args.baseline is not None and not (args.baseline / "simlidar" / "generate").is_dir():
        return _refuse(f"--baseline is {args.baseline}, expected a checkout holding simlidar/generate")
    sides = [("this tree", HERE)] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    # A warm-up of each side, untimed: the body cache and the page cache, so round 0 is not a cold start.
    for _, tree in sides:
        _round(tree, extra)
    runs = {name: [] for name, _ in sides}
    for r in range(args.rounds):
        for name, tree in (sides if r % 2 == 0 else sides[::-1]):
            res = _round(tree, extra)
            runs[name].append(res)
            print(f"round {r} {name}: {res['frames']} frames in {res['wall']:.2f} s wall, {res['cpu']:.1f} s CPU, "
                  f"load {os.getloadavg()[0]:.1f}; the command's own {res['own']:.1f} frames/s; {res['shares']}",
                  flush=True)
    frames = runs["this tree"][0]["frames"]
    rate = _frame_rate_of(extra)
    for name, _ in sides:
        w = statistics.median(x["wall"] for x in runs[name])
        c = statistics.median(x["cpu"] for x in runs[name])
        print(f"{name}: median {w:.2f} s wall ({frames / w:.1f} frames/s, {frames / w / rate:.2f}x real time), "
              f"{c:.1f} s CPU ({1000 * c / frames:.1f} ms of CPU a frame, start-up included)")
    if args.baseline:
        own = [a["own"] / b["own"] for a, b in zip(runs["this tree"], runs["baseline"])]
        print(f"the command's own frames/s (after start-up), this tree / baseline (median of {len(own)} "
              f"alternated pairs): {statistics.median(own):.2f} (pairs {min(own):.2f}-{max(own):.2f}); "
              f"this tree {statistics.median(x['own'] for x in runs['this tree']):.1f}, "
              f"baseline {statistics.median(x['own'] for x in runs['baseline']):.1f} frames/s")
        ratios = [b["wall"] / a["wall"] for a, b in zip(runs["this tree"], runs["baseline"])]
        print(f"baseline / this tree, wall clock (median of {len(ratios)} alternated pairs): "
              f"{statistics.median(ratios):.2f} (pairs {min(ratios):.2f}-{max(ratios):.2f})")
    median = statistics.median(x["wall"] for x in runs["this tree"])
    print(f"real-time factor (median over {args.rounds} rounds, whole command, target 10): {frames / median / rate:.2f}")
    return 0


def _refuse(message: str) -> int:
    print(f"generate_bench: {message}", file=sys.stderr)
    return 2


def _frame_rate_of(extra: list[str]) -> float:
    """The job's frame rate (the real-time yardstick), from the same flags the command parses."""
    sys.path.insert(0, str(HERE))
    from simlidar.generate import _frame_rate, _parser, build_config
    return _frame_rate(build_config(_parser().parse_args(JOB + extra)))


if __name__ == "__main__":
    raise SystemExit(main())
