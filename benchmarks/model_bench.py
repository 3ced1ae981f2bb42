"""Model throughput: training samples/s, inference windows/s, one-window latency, streaming
frames/s, PointNet++ ops, for LiDARCap, Base and BMLiCap.

CPU section, small configurations (``bmlicap.train.preset(model, "small")``: 16-frame windows
of 256 points, batch 8) of every ``--models`` entry (default all three), on ``--threads`` torch
threads (default 2, the issue's 2 cores); the models alternate inside every round:

- training: one optimiser step (forward, the model's loss, backward, AdamW) per batch -> samples/s
- inference: the batch model plus forward kinematics over a batch of windows -> windows/s
- latency: one 16-frame window (batch 1) through the model and forward kinematics -> ms
- streaming: ``bmlicap.infer.StreamingInference.push`` per frame (one frame's set abstraction,
  the global level over the window, the temporal model and IK) -> frames/s, against the
  yardstick of re-encoding the whole window for every new frame (the batch model on one window)
- PointNet++ farthest-point sampling and ball query against their loop twins
  (``*_naive`` in ``bmlicap.pointnet2``) on one small cloud (the twins are slow), plus the fast
  ops alone at the small configuration's first level (16 frames of 256 points, 128 centres).

Inputs are synthetic: per frame 60-200 points scattered (0.4 m) about a body 8 m away.
A and B alternate for ``--rounds`` rounds (at least 5); medians are printed, ratios last.
Paper-size CPU section (skip with ``--no-paper-cpu``): BMLiCap's paper configuration (12 x 512 x 16
TMT, LiDARCap's encoder, 16 x 512 points): latency and streaming only.
CUDA section (when ``torch.cuda.is_available()``): the paper configurations (16 x 512 points),
training / inference / streaming on the GPU, synchronised timings.

    python benchmarks/model_bench.py [--rounds 5] [--threads 2] [--models lidarcap,bmlicap] [--no-cuda]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


# time.perf_counter (wall clock), or time.process_time (--clock process: CPU seconds of this process,
# all its threads summed; on a machine shared with other jobs it estimates the cost on free cores)
_CLOCK = [time.perf_counter]


def _time(fn, repeats: int = 1, sync=None) -> float:
    """Seconds per call of ``fn`` (mean over ``repeats``)."""
    if sync:
        sync()
    t0 = _CLOCK[0]()
    for _ in range(repeats):
        fn()
    if sync:
        sync()
    return (_CLOCK[0]() - t0) / repeats


def _clouds(n: int, rng) -> list[np.ndarray]:
    out = []
    for t in range(n):
        c = np.array([8.0 + 0.02 * t, 1.0, 0.0])
        out.append((c + 0.4 * rng.normal(size=(int(rng.integers(60, 200)), 3))).astype(np.float32))
    return out


class Setup:
    """A network of one configuration with the inputs each measurement needs, on a device."""

    def __init__(self, size: str, device, seed: int = 0, model: str = "lidarcap"):
        import torch

        from bmlicap import infer
        from bmlicap.models import build_model
        from bmlicap.train import preset
        from simlidar.body import load_body

        torch.manual_seed(seed)
        self.torch, self.device = torch, torch.device(device)
        self.model = model
        self.cfg = preset(model, size)
        self.T, self.P, self.B = self.cfg.window.frames, self.cfg.window.points, self.cfg.optim.batch_size
        self.net = build_model(self.cfg.net).to(self.device)
        self.body = load_body()
        self.pred = infer.Predictor(self.net, np.zeros(10, np.float32), self.body, self.device)
        rng = np.random.default_rng(seed)
        self.clouds = _clouds(self.T * self.B, rng)
        r = np.random.default_rng(seed)
        self.frames = [infer.prepare_frame(c, self.P, r) for c in self.clouds]
        wins = [infer.window_points(self.frames[i * self.T:(i + 1) * self.T]) for i in range(self.B)]
        self.points = torch.from_numpy(np.stack([w[0] for w in wins])).to(self.device)  # (B, T, P, 3)
        self.centres = torch.from_numpy(np.stack([w[1] for w in wins])).to(self.device)
        self.gt = {"pose": torch.from_numpy((0.2 * rng.normal(size=(self.B, self.T, 24, 3))).astype(np.float32)),
                   "betas": torch.zeros(self.B, self.T, 10),
                   "joints": torch.from_numpy((0.3 * rng.normal(size=(self.B, self.T, 24, 3))).astype(np.float32))}
        self.gt = {k: v.to(self.device) for k, v in self.gt.items()}
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=1e-4)
        self.stream = infer.StreamingInference(self.pred, self.T, self.P, self.cfg.window.sampling)
        self.sync = torch.cuda.synchronize if self.device.type == "cuda" else None
        self.k = 0

    def train_step(self):
        from bmlicap.train import compute_loss

        self.net.train()
        loss, _ = compute_loss(self.net, self.net(self.points), self.gt, self.cfg, body=self.body)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()

    def infer_batch(self):
        self.net.eval()
        with self.torch.no_grad():
            self.pred.to_smpl(self.net(self.points), self.centres)

    def one_window(self):
        """Latency: the first window alone (batch 1) through the model and forward kinematics."""
        self.net.eval()
        with self.torch.no_grad():
            self.pred.to_smpl(self.net(self.points[:1]), self.centres[:1])

    def stream_frame(self):
        self.net.eval()
        self.stream.push_frame(self.frames[self.k % len(self.frames)])
        self.k += 1

    def reencode_frame(self):
        """The yardstick: the whole window ending at the new frame through the batch model."""
        from bmlicap import infer

        self.net.eval()
        s = self.k % (len(self.frames) - self.T)
        self.k += 1
        pts, c = infer.window_points(self.frames[s:s + self.T])
        with self.torch.no_grad():
            self.pred.to_smpl(self.net(self.torch.from_numpy(pts)[None].to(self.device)),
                              self.torch.from_numpy(c)[None].to(self.device))

    def fill_stream(self):
        self.net.eval()
        for f in self.frames[:self.T]:
            self.stream.push_frame(f)


def setups_small(setups: dict) -> bool:
    return all(s.cfg.size == "small" for s in setups.values())


def _model_section(setups: dict, rounds: int, label: str, train: bool = True) -> dict:
    """Every measurement of every setup, the setups alternating inside each round: {name: medians}.
    ``train=False`` (the paper size on the CPU): latency, streaming and re-encoding only, fewer repeats."""
    for s in setups.values():  # warm-up
        if train:
            s.train_step(), s.infer_batch()
        s.one_window(), s.fill_stream(), s.reencode_frame()
    keys = (["train", "infer"] if train else []) + ["latency", "stream", "reencode"]
    # latency repeats, streamed frames per window frame, re-encodings; the paper size on the CPU: fewer
    reps = (3, 2, 4) if train or setups_small(setups) else (1, 0, 1)
    res = {name: {k: [] for k in keys} for name in setups}
    for _ in range(rounds):
        for name, s in setups.items():
            n_stream = reps[1] * s.T or 4
            if train:
                res[name]["train"].append(s.B / _time(s.train_step, 1, s.sync))
                res[name]["infer"].append(s.B / _time(s.infer_batch, 1, s.sync))
            res[name]["latency"].append(1e3 * _time(s.one_window, reps[0], s.sync))
            res[name]["stream"].append(1.0 / _time(s.stream_frame, n_stream, s.sync))
            res[name]["reencode"].append(1.0 / _time(s.reencode_frame, reps[2], s.sync))
    out = {}
    for name, s in setups.items():
        r = res[name]
        med = {k: statistics.median(v) for k, v in r.items()}
        med["stream_vs_reencode"] = statistics.median(a / b for a, b in zip(r["stream"], r["reencode"]))
        med["_rounds"] = r
        print(f"[{label}, {name}] window {s.T} x {s.P} points, batch {s.B}, encoder "
              f"{s.cfg.net.encoder.out_features}-d, {sum(p.numel() for p in s.net.parameters()) / 1e6:.2f} M parameters")
        if train:
            print(f"  training      {med['train']:8.1f} samples/s (windows of {s.T} frames)")
            print(f"  inference     {med['infer']:8.1f} windows/s  ({med['infer'] * s.T:.0f} frames/s, non-overlapping)")
        print(f"  latency       {med['latency']:8.1f} ms per {s.T}-frame window (batch 1, with FK)")
        print(f"  streaming     {med['stream']:8.1f} frames/s  (StreamingInference.push, window {s.T})")
        print(f"  re-encoding   {med['reencode']:8.1f} frames/s  (whole window per new frame, the yardstick)")
        out[name] = med
    return out


def _ops_section(rounds: int, seed: int = 0) -> dict:
    import torch

    from bmlicap.pointnet2 import ball_query, ball_query_naive, farthest_point_sample, farthest_point_sample_naive

    g = torch.Generator().manual_seed(seed)
    small = torch.randn(1, 256, 3, generator=g) * 0.4  # (1, 256, 3) metres
    centres = small[:, :32]
    real = torch.randn(16, 256, 3, generator=g) * 0.4  # the small config's first level, one window
    fps, fpsn, bq, bqn, fps_real, bq_real = [], [], [], [], [], []
    farthest_point_sample(small, 32), ball_query(small, centres, 0.2, 32)
    for _ in range(rounds):
        fps.append(1.0 / _time(lambda: farthest_point_sample(small, 32), 10))
        fpsn.append(1.0 / _time(lambda: farthest_point_sample_naive(small, 32), 1))
        bq.append(1.0 / _time(lambda: ball_query(small, centres, 0.2, 32), 10))
        bqn.append(1.0 / _time(lambda: ball_query_naive(small, centres, 0.2, 32), 1))
        fps_real.append(16.0 / _time(lambda: farthest_point_sample(real, 128), 3))
        c = real[:, :128]
        bq_real.append(16.0 / _time(lambda: ball_query(real, c, 0.2, 32), 3))
    m = statistics.median
    print("[pointnet2 ops, CPU] one cloud of 256 points, 32 centres, radius 0.2 m, 32 neighbours")
    print(f"  FPS           {m(fps):10.1f} clouds/s   naive loop {m(fpsn):8.2f} clouds/s")
    print(f"  ball query    {m(bq):10.1f} clouds/s   naive loop {m(bqn):8.2f} clouds/s")
    print(f"  at the small config's first level (16 x 256 points, 128 centres): FPS {m(fps_real):.0f} frames/s, "
          f"ball query {m(bq_real):.0f} frames/s")
    return {"fps": m(a / b for a, b in zip(fps, fpsn)), "ball_query": m(a / b for a, b in zip(bq, bqn))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="A/B rounds (at least 5)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    ap.add_argument("--no-cuda", action="store_true", help="skip the CUDA section")
    ap.add_argument("--models", default="lidarcap,lidarcap-transformer,bmlicap",
                    help="comma-separated models of the CPU section (default all three)")
    ap.add_argument("--no-paper-cpu", action="store_true", help="skip BMLiCap's paper size on the CPU")
    ap.add_argument("--clock", choices=("wall", "process"), default="wall",
                    help="wall clock (default) or this process's CPU time (threads summed), for a shared machine")
    ap.add_argument("--no-train", action="store_true",
                    help="CPU section without the training and batch-inference throughput (latency and streaming only)")
    args = ap.parse_args(argv)
    if args.rounds < 5:
        ap.error("--rounds must be at least 5")
    if args.threads < 1:
        ap.error("--threads must be at least 1")
    from bmlicap.models import MODELS

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    bad = [m for m in models if m not in MODELS]
    if bad or not models:
        ap.error(f"--models: {bad[0] if bad else '(none)'} is not one of {', '.join(MODELS)}")
    import torch

    torch.set_num_threads(args.threads)
    if args.clock == "process":
        _CLOCK[0] = time.process_time
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, {args.rounds} rounds, {args.clock} clock "
          "(contention from other processes is not controlled: compare the ratios)")
    cpu = _model_section({m: Setup("small", "cpu", model=m) for m in models}, args.rounds, "small, CPU",
                         train=not args.no_train)
    ops = _ops_section(args.rounds)
    paper = None
    if "bmlicap" in models and not args.no_paper_cpu:
        paper = _model_section({"bmlicap": Setup("paper", "cpu", model="bmlicap")}, args.rounds, "paper, CPU",
                               train=False)["bmlicap"]
    gpu = None
    if torch.cuda.is_available() and not args.no_cuda:
        gpu = _model_section({m: Setup("paper", "cuda", model=m) for m in models}, args.rounds,
                             f"paper, CUDA {torch.cuda.get_device_name()}")
    else:
        print("[paper, CUDA] skipped (no CUDA device)" if not args.no_cuda else "[paper, CUDA] skipped (--no-cuda)")
    for m, r in cpu.items():
        goals = [f"streaming >= 10 frames/s: {r['stream']:.1f} ({'met' if r['stream'] >= 10 else 'NOT met'})"]
        if m == "bmlicap":
            goals.append(f"one window < 100 ms: {r['latency']:.1f} ms ({'met' if r['latency'] < 100 else 'NOT met'})")
        print(f"goals, {m} small on {args.threads} threads: " + "; ".join(goals))
    if paper:
        print(f"bmlicap paper size on the CPU: {paper['latency']:.0f} ms per window, {paper['stream']:.1f} streaming "
              "frames/s")
    ratios = [f"{m} streaming / re-encoding {r['stream_vs_reencode']:.2f}" for m, r in cpu.items()]
    if "bmlicap" in cpu:
        for m in cpu:
            if m != "bmlicap":
                b, o = cpu["bmlicap"]["_rounds"], cpu[m]["_rounds"]
                ratios.append(f"bmlicap / {m} latency {statistics.median(x / y for x, y in zip(b['latency'], o['latency'])):.2f}")
                if "train" in b:
                    ratios.append(f"bmlicap / {m} training "
                                  f"{statistics.median(x / y for x, y in zip(b['train'], o['train'])):.2f}")
    ratios += [f"FPS fast / naive {ops['fps']:.1f}", f"ball query fast / naive {ops['ball_query']:.1f}"]
    if gpu:
        ratios += [f"CUDA paper {m} streaming / re-encoding {r['stream_vs_reencode']:.2f}" for m, r in gpu.items()]
    print("ratios (median over rounds): " + ", ".join(ratios))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
