"""Posed frames per second of the default body: our two routes against smplx's own (the yardstick),
and the numpy route against the torch route at the batch sizes a capture poses.

``Body.forward`` takes the numpy route for numpy inputs (what the simulator calls, without torch)
and the torch route for tensors (what bmlicap trains through). Every side poses the same random
arrays; they alternate A B A B ... and the median of the per-round ratios is printed, since these
machines' timings wander from run to run. Torch runs with one thread, as the capture runs it.

    python benchmarks/body_bench.py [--rounds 7] [--batches 64 256] [--capture-batches 1 3 5 7]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _time(fn, *args, repeats: int, **kwargs) -> float:
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn(*args, **kwargs)
    return (time.perf_counter() - t0) / repeats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7, help="A/B rounds (at least 5)")
    ap.add_argument("--batches", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--capture-batches", type=int, nargs="+", default=[1, 3, 5, 7],
                    help="bodies skinned at once in a capture (a sweep's people); joints-only at 50")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.rounds < 5:
        ap.error("--rounds must be at least 5")
    import torch

    from simlidar.body import load_body
    from simlidar.threads import torch_threads

    body = load_body()
    rng = np.random.default_rng(args.seed)
    with torch_threads(1), torch.inference_mode():
        print(f"body: {body.source.kind}, {body.num_vertices} vertices; torch threads {torch.get_num_threads()}")
        ratios_all, last = [], {}
        for batch in args.batches:
            pose = rng.normal(0, 0.3, (batch, 24, 3)).astype(np.float32)
            betas = np.tile(rng.normal(0, 1, (1, 10)).astype(np.float32), (batch, 1))
            trans = rng.normal(0, 1, (batch, 3)).astype(np.float32)
            pose_t, betas_t, trans_t = (torch.from_numpy(a) for a in (pose, betas, trans))
            sides = {"numpy": (body.forward, (pose, betas, trans)), "torch": (body.forward, (pose_t, betas_t, trans_t)),
                     "smplx": (body.forward_smplx, (pose, betas, trans))}
            for fn, a in sides.values():
                fn(*a)  # warm-up
            repeats = max(1, 512 // batch)
            rates = {k: [] for k in sides}
            ratios = {k: [] for k in ("numpy", "torch")}
            for _ in range(args.rounds):
                took = {k: _time(fn, *a, repeats=repeats) for k, (fn, a) in sides.items()}
                for k in sides:
                    rates[k].append(batch / took[k])
                for k in ratios:
                    ratios[k].append(took["smplx"] / took[k])
            last = {k: statistics.median(v) for k, v in rates.items()}
            ratios_all.append(statistics.median(ratios["numpy"]))
            print(f"batch {batch:4d}: numpy route {last['numpy']:8.0f} frames/s ({statistics.median(ratios['numpy']):.2f}x "
                  f"smplx), torch route {last['torch']:8.0f} ({statistics.median(ratios['torch']):.2f}x), "
                  f"smplx {last['smplx']:8.0f}")
        print(f"target: >= 1000 posed frames/s; the numpy route at batch {args.batches[-1]}: {last['numpy']:.0f}")

        # A capture's sizes: a sweep's people skinned at once (forward), everyone at every
        # sector's time from joints alone (joints, 50 rows), from bodies shaped once.
        shaped = body.shape(rng.normal(0, 1, (7, 10)).astype(np.float32))
        cases = [(f"forward {b}", "forward", b) for b in args.capture_batches] + [("joints 50", "joints", 50)]
        cap_ratios = []
        for label, kind, b in cases:
            who = np.arange(b) % 7
            sh = shaped.take(who, vertices=kind == "forward")
            sh_t = sh.torch()
            pose = rng.normal(0, 0.3, (b, 24, 3)).astype(np.float32)
            trans = rng.normal(0, 5, (b, 3)).astype(np.float32)
            fn = getattr(body, kind)
            a_np, a_t = (pose, trans, sh), (torch.from_numpy(pose), torch.from_numpy(trans), sh_t)
            fn(a_np[0], trans=a_np[1], shaped=a_np[2]), fn(a_t[0], trans=a_t[1], shaped=a_t[2])
            repeats = max(5, 200 // b)
            nps, tos, rr = [], [], []
            for _ in range(args.rounds):
                x = _time(fn, a_np[0], trans=a_np[1], shaped=a_np[2], repeats=repeats)
                y = _time(fn, a_t[0], trans=a_t[1], shaped=a_t[2], repeats=repeats)
                nps.append(x), tos.append(y), rr.append(y / x)
            cap_ratios.append(statistics.median(rr))
            print(f"capture {label:10s}: numpy route {1e3 * statistics.median(nps):6.2f} ms, torch route "
                  f"{1e3 * statistics.median(tos):6.2f} ms, torch / numpy {statistics.median(rr):.2f}")
    print(f"ratio numpy route / smplx (median over rounds, per batch {args.batches}): "
          + " ".join(f"{r:.2f}" for r in ratios_all))
    print("ratio torch route / numpy route, a capture's sizes (median over rounds, "
          + ", ".join(c[0] for c in cases) + "): " + " ".join(f"{r:.2f}" for r in cap_ratios))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
