"""Times simlidar.raycast on the street scene with a full Ouster OS1-128 sweep (1024 x 128).

Each comparison alternates its two sides A B A B (REPEATS times) and prints the median of
the per-pair ratios; the ratios come last. Numbers are wall-clock on a shared machine: noisy.

    python benchmarks/raycast_bench.py
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
import trimesh

from simlidar.labels import SUBJECT
from simlidar.raycast import EmbreeMesh, Mesh, RoiSelector, _build_embree, cast
from simlidar.scene import load_scene

REPEATS = 7
MAX_RANGE = 120.0


def os1_directions():
    try:
        from simlidar.sensors import get_sensor
        return get_sensor("ouster-os1-128").pattern(0).directions.astype(np.float32)
    except ImportError:
        el = np.radians(np.linspace(22.5, -22.5, 128))
        az = np.linspace(np.pi, -np.pi, 1024, endpoint=False)
        a, e = np.meshgrid(az, el, indexing="ij")
        return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)],
                        -1).reshape(-1, 3).astype(np.float32)


def stand_in_body(centre):
    """A 27k-triangle capsule person (until simlidar.body is wired in here), two parts."""
    cap = trimesh.creation.capsule(height=1.2, radius=0.25, count=[100, 136])
    v = cap.vertices + np.array([0.0, 0.0, 0.85]) + centre
    part = (v[cap.faces].mean(1)[:, 2] > centre[2] + 0.85).astype(np.int16)
    return Mesh.person(v, cap.faces, SUBJECT, part)


def timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def alternate(a, b, repeats=REPEATS):
    """Times of a and b, alternated; returns (median a, median b, median of b / a ratios)."""
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(timed(a))
        tb.append(timed(b))
    ta, tb = np.array(ta), np.array(tb)
    return float(np.median(ta)), float(np.median(tb)), float(np.median(tb / ta))


def stages(origin, dirs, static, repeats=REPEATS) -> dict[str, float]:
    """Median seconds of each stage of a one-thread cast(): checking the rays, casting them
    (embreex run(), then the dynamic meshes: none here), refining the exact primitives' hits,
    labelling."""
    from simlidar.raycast import casting as rc
    o, d32, d_in = rc._check_rays(origin, dirs)
    best = np.full(len(d32), np.float32(MAX_RANGE), np.float32)
    hits = rc._nearest(o, d32, best.copy(), [static], [0], 1)
    refined = rc._exact_primitives(o, d32, *(a.copy() for a in hits), [static], [0], MAX_RANGE, 1, d_in)
    steps = {"check": lambda: rc._check_rays(origin, dirs),
             "cast": lambda: rc._nearest(o, d32, best.copy(), [static], [0], 1),
             "primitives": lambda: rc._exact_primitives(o, d32, *(a.copy() for a in hits), [static], [0],
                                                        MAX_RANGE, 1, d_in),
             "labels": lambda: rc._gather(o, d32, *refined[:3], [static], [0], 1, refined[3])}
    return {k: float(np.median([timed(f) for _ in range(repeats)])) for k, f in steps.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=20, help="frames for the frames/s figure")
    args = p.parse_args(argv)

    scene = load_scene("street")
    rot, origin = scene.sensor_pose("lidar_tripod")
    dirs_s = os1_directions()
    dirs = np.ascontiguousarray(dirs_s @ rot.T.astype(np.float32))
    static = scene.static_scene()
    n = len(dirs)
    print(f"cpus {os.cpu_count()}, rays {n}, static triangles {len(static.mesh.faces)}")

    # 1. The pipeline against raw embreex run() on the same rays and the same triangles.
    o32 = np.ascontiguousarray(np.broadcast_to(origin.astype(np.float32), dirs.shape))
    raw = lambda: static.scene.run(o32, dirs, dists=MAX_RANGE, output=1)  # noqa: E731
    pipe1 = lambda: cast(origin, dirs, MAX_RANGE, static, threads=1)  # noqa: E731
    pipe = lambda: cast(origin, dirs, MAX_RANGE, static)  # noqa: E731
    t_p1, t_raw, r_p1 = alternate(pipe1, raw)
    t_p, _, r_p = alternate(pipe, raw)
    print(f"raw embreex run(), 1 thread: {t_raw * 1e3:.1f} ms ({n / t_raw / 1e6:.1f} Mrays/s)")
    print(f"pipeline cast(), 1 thread: {t_p1 * 1e3:.1f} ms; default threads: {t_p * 1e3:.1f} ms")
    print("pipeline stages, 1 thread (medians): " + ", ".join(
        f"{k} {v * 1e3:.2f} ms" for k, v in stages(origin, dirs, static).items()))

    # 2. Two threads against one (pipeline, static + the car).
    dyn = scene.dynamic_targets()
    t2, t1, r_threads = alternate(lambda: cast(origin, dirs, MAX_RANGE, static, dyn, threads=2),
                                  lambda: cast(origin, dirs, MAX_RANGE, static, dyn, threads=1))
    print(f"cast 1 thread {t1 * 1e3:.1f} ms, 2 threads {t2 * 1e3:.1f} ms")

    # 3. Dynamic geometry: building a 27k-triangle body.
    subject_at = np.array([0.0, 6.0 - 2.5, 0.0])  # 10 m in front of the tripod, on the road
    subject_at[2] = float(scene.ground_height(*subject_at[:2]))
    body = stand_in_body(subject_at)
    plain = lambda: _build_embree(body.vertices, body.faces, fast=False)  # noqa: E731
    fast = lambda: _build_embree(body.vertices, body.faces, fast=True)  # noqa: E731
    t_fast, t_plain, r_build = alternate(fast, plain)
    direct = lambda: _build_embree(body.vertices, body.faces, deforming=True)  # noqa: E731
    t_direct, _, r_direct = alternate(direct, fast)
    built = EmbreeMesh(body)
    t_moved = timed(lambda: built.moved(np.eye(3), [0.01, 0, 0]))
    t_full_mesh = np.median([timed(lambda: EmbreeMesh(body.with_vertices(body.vertices + 0.01)))
                             for _ in range(REPEATS)])
    print(f"body {len(body.faces)} triangles: embreex TriangleMesh + commit {t_plain * 1e3:.1f} ms, "
          f"object-index route {t_fast * 1e3:.1f} ms, EmbreeMesh incl. normals "
          f"{t_full_mesh * 1e3:.1f} ms, Embree directly (shared buffers, low-quality BVH) "
          f"{t_direct * 1e3:.1f} ms, rigid move of a built mesh {t_moved * 1e6:.0f} us")

    # 4. Region of interest: the subject 10 m away, against the full sweep. As the capture
    # does it: a selector of the sensor-frame directions (made once per pattern) picks the
    # rays into the subject's box, and only those are cast.
    selector = RoiSelector(dirs_s)
    targets = dyn + [built]
    box = built.world_bounds()
    full = lambda: cast(origin, dirs, MAX_RANGE, static, targets)  # noqa: E731

    def roi():
        index = selector.select(origin, box, np.radians(1.0), rotation=rot)
        return index, cast(origin, dirs[index], MAX_RANGE, static, targets)

    t_roi, t_full, r_roi = alternate(roi, full)
    idx, _ = roi()
    print(f"full sweep with body {t_full * 1e3:.1f} ms, ROI ({len(idx)} rays) {t_roi * 1e3:.2f} ms")

    # 5. Frames per second of the real capture: full OS1-128 sweeps of the street with the
    # subject walking, the scene's pedestrians walking their paths and the car driving past,
    # people re-posed per frame: clean effects (one sector, a frozen sweep), then realistic
    # (the goal: 9 sectors, person slices, 5 sub-rays a beam, signal noise, detection).
    from simlidar import effects as fx, motions
    from simlidar.body import load_body
    from simlidar.capture import Actor, Capture
    from simlidar.labels import person_instance
    from simlidar.sensors import get_sensor

    body_model = load_body()
    rng = np.random.default_rng(0)
    walk = motions.make("walk", rng, fps=30.0, duration=args.frames / 10 + 1, speed=1.4, heading=np.pi / 2,
                        start=(0.0, 6.0))
    lift = walk.trans.copy()
    lift[:, 2] += np.nan_to_num(scene.ground_height(lift[:, 0], lift[:, 1]))
    actors = [Actor(walk.replace(trans=lift), 1)] + [
        Actor(motions.make("walk", rng, fps=30.0, duration=args.frames / 10 + 1, speed=1.3), person_instance(i + 1),
              path=path) for i, path in enumerate(scene.people_paths)]
    fps = {}
    for preset in ("clean", "realistic"):
        cap = Capture(scene, get_sensor("ouster-os1-128"), body_model, actors, effects=fx.effects_preset(preset),
                      mount="lidar_tripod", start_time=3.0)
        cap.capture(0, np.random.default_rng(0))  # the first sweep fills the still sensor's caches
        cap.timing = dict.fromkeys(cap.timing, 0.0)
        frame_times = []
        for k in range(args.frames):
            t0 = time.perf_counter()
            scan = cap.capture(k, np.random.default_rng(k), truth_actors=[0])
            frame_times.append(time.perf_counter() - t0)
        ft = float(np.median(frame_times))
        fps[preset] = 1 / ft
        print(f"street full OS1-128 frames, {preset} (capture, {len(actors)} people, car moving): {1 / ft:.1f} "
              f"frames/s ({ft * 1e3:.1f} ms a frame; {len(scan)} points, {int((scan.instance == 1).sum())} on the "
              f"subject; stages {', '.join(f'{k} {1e3 * v / args.frames:.1f} ms' for k, v in cap.timing.items())})")

    print("ratios (median of alternated pairs):")
    print(f"  pipeline / raw run(), 1 thread each (speed, target >= 0.8): {r_p1:.2f}")
    print(f"  pipeline (default threads) / raw run() (1 thread): {r_p:.2f}")
    print(f"  two threads / one (target >= 1.7): {r_threads:.2f}")
    print(f"  body build, plain / object-index route: {r_build:.2f}")
    print(f"  body build, embreex object-index route / Embree directly: {r_direct:.2f}")
    print(f"  full-sweep capture frames/s, clean: {fps['clean']:.1f}; realistic (target >= 20): "
          f"{fps['realistic']:.1f}")
    print(f"  ROI / full sweep, subject 10 m away (speed, target >= 10): {r_roi:.1f}")


if __name__ == "__main__":
    main()
