"""What the sensor physics costs: full-sweep captures of this tree against another checkout.

The capture of raycast_bench.py's section 5 (street, full Ouster OS1-128 sweeps, the subject
walking, the scene's 4 pedestrians on their paths, the car driving past), here with an
effects preset (default: realistic, which exercises detection, signal noise, elliptical
sub-rays, sectors and person slices). Each round runs one worker process per tree, A B A B,
so both sides see the same machine load; a worker captures --frames frames and reports its
median frame time and the capture's stage breakdown (posing, building, casting, effects, ms
a frame). The per-round ratios baseline / this tree (> 1: this tree is faster) and their
median come last.

    python benchmarks/physics_bench.py --baseline /path/to/other/checkout [--rounds 5]
        [--frames 6] [--effects realistic]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys, time
import numpy as np
from simlidar import effects as fx, motions
from simlidar.body import load_body
from simlidar.capture import Actor, Capture
from simlidar.labels import person_instance
from simlidar.scene import load_scene
from simlidar.sensors import get_sensor
frames, preset = int(sys.argv[1]), sys.argv[2]
scene = load_scene("street")
rng = np.random.default_rng(0)
walk = motions.make("walk", rng, fps=30.0, duration=frames / 10 + 1, speed=1.4, heading=np.pi / 2,
                    start=(0.0, 6.0))
lift = walk.trans.copy()
lift[:, 2] += np.nan_to_num(scene.ground_height(lift[:, 0], lift[:, 1]))
actors = [Actor(walk.replace(trans=lift), 1)] + [
    Actor(motions.make("walk", rng, fps=30.0, duration=frames / 10 + 1, speed=1.3), person_instance(i + 1),
          path=path) for i, path in enumerate(scene.people_paths)]
cap = Capture(scene, get_sensor("ouster-os1-128"), load_body(), actors, effects=fx.effects_preset(preset),
              mount="lidar_tripod", start_time=3.0)
cap.capture(0, np.random.default_rng(0))  # warm: static scene, caches
for k in cap.timing:
    cap.timing[k] = 0.0
times = []
for k in range(frames):
    t0 = time.perf_counter()
    scan = cap.capture(k, np.random.default_rng(k), truth_actors=[0])
    times.append(time.perf_counter() - t0)
print(json.dumps({"frame_ms": 1e3 * float(np.median(times)), "points": len(scan),
                  "builds_per_frame": cap.builds / (frames + 1),
                  "stages_ms": {k: 1e3 * v / frames for k, v in cap.timing.items()}}))
"""


def run_worker(root: Path, frames: int, preset: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(root), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", WORKER, str(frames), preset], env=env, cwd=root,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="root of the checkout to compare with")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--effects", default="realistic")
    args = ap.parse_args(argv)
    base = Path(args.baseline).resolve()
    if not (base / "simlidar" / "capture.py").is_file():
        print(f"--baseline {args.baseline!r}: expected a checkout holding simlidar/capture.py",
              file=sys.stderr)
        return 2
    if args.rounds < 5 or args.frames < 1:
        print("--rounds must be at least 5 and --frames at least 1", file=sys.stderr)
        return 2
    print(f"street, OS1-128 full sweeps, 5 people, car, effects {args.effects}; "
          f"{args.rounds} rounds x {args.frames} frames, A = baseline {base}, B = {HERE}", flush=True)
    ratios, sides = [], {"baseline": [], "this": []}
    for i in range(args.rounds):
        a = run_worker(base, args.frames, args.effects)
        b = run_worker(HERE, args.frames, args.effects)
        sides["baseline"].append(a)
        sides["this"].append(b)
        ratios.append(a["frame_ms"] / b["frame_ms"])
        for name, r in (("baseline", a), ("this", b)):
            stages = ", ".join(f"{k} {v:.1f}" for k, v in r["stages_ms"].items())
            print(f"round {i}: {name:8s} {r['frame_ms']:.1f} ms a frame ({1e3 / r['frame_ms']:.1f} fps), "
                  f"{r['points']} points, {r['builds_per_frame']:.1f} builds a frame; stages ms: {stages}",
                  flush=True)
    for name, rs in sides.items():
        med = {k: statistics.median(r["stages_ms"][k] for r in rs) for k in rs[0]["stages_ms"]}
        print(f"median {name}: {statistics.median(r['frame_ms'] for r in rs):.1f} ms a frame; stages ms: "
              + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))
    print(f"ratio baseline / this tree, frame time (median of {len(ratios)} alternated pairs): "
          f"{statistics.median(ratios):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
