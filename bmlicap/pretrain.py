"""Pretrain the PointNet++ encoder on single synthetic frames (after DAPT): joint regression and
body-part segmentation from simlidar's labels, saving an encoder checkpoint that
``python -m bmlicap.train --init-encoder`` loads.

Command line::

    python -m bmlicap.pretrain --data A.h5 [--data B.h5 ...] --out runs/P [--encoder small|paper|paper32]
        [--model lidarcap|lidarcap-transformer|bmlicap] [--points 256] [--epochs 10] [--batch-size 32] [--lr 1e-3] [--seg-weight 0.1]
        [--max-minutes M] [--seed 0] [--quiet]

Data: simlidar dataset files only (they carry ``body_part``). Each frame with measured points is
one sample: its measured crop rows (``bmlicap.readers.simlidar``) fixed to P points (random
subset, or all then random repeats), centred on their centroid; targets the frame's 24 joints
minus that centroid (metres) and each point's SMPL part (0..23, 24 for points off the body).
Augmentation: a random turn about the vertical (points and joints together) and 1 cm jitter.

Network: the encoder's global feature (B, D) feeds a joint head (Linear D -> 72) and a per-point
segmentation head (a shared MLP over each point's xyz concatenated with the global feature,
25 classes). The segmentation head is lighter than a PointNet++ feature-propagation decoder: the
point of it is to make the *global* feature carry where each body part is, which is what the
temporal model downstream reads. Loss: MSE on joints + ``seg_weight`` x cross-entropy.

Optimiser: AdamW with a one-cycle learning rate (:func:`one_cycle`). A loss or gradient that
turns non-finite stops the run in one line, writing no encoder.

Writes ``encoder.pt`` (``kind="encoder"``: ``encoder_config``, ``encoder``; see
``bmlicap.checkpoint``), ``log.csv`` and ``config.json`` into ``--out``; the encoder of the
last epoch is kept. Bad input: one line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from bmlicap.models import MODELS, make_config
from bmlicap.checkpoint import save_checkpoint
from bmlicap.configs import to_dict
from bmlicap.pointnet2 import PointNet2Config, PointNet2Encoder
from bmlicap.cli import RunError, check_out_dir, non_negative, positive, run_command, sweep_temporaries
from simlidar.atomic import atomic_path
from simlidar.crop import resample_indices
from simlidar.skeleton import NUM_JOINTS

__all__ = ["PretrainConfig", "FrameSet", "PretrainNet", "pretrain_loss", "one_cycle", "main"]

NUM_PARTS = NUM_JOINTS + 1  # SMPL parts, then "off the body"


@dataclass(frozen=True)
class PretrainConfig:
    encoder: str = "small"  # "small" | "paper" (| "paper32" for bmlicap): the encoder of that configuration
    model: str = "lidarcap"  # whose configuration (bmlicap.models): the encoder train --model uses
    points: int = 256
    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seg_weight: float = 0.1
    jitter: float = 0.01  # metres

    def encoder_config(self) -> PointNet2Config:
        return make_config(self.model, self.encoder).encoder


class FrameSet:
    """Single frames of simlidar files with joints and per-point parts.

    ``sample(i, rng)`` -> points (P, 3) float32 centred, joints (24, 3) float32 centred, parts
    (P,) int64 in [0, 24]; ``len`` counts the frames with at least one measured point.
    """

    def __init__(self, paths, points: int):
        from bmlicap.readers.simlidar import is_simlidar_hdf5, read_simlidar_hdf5
        import h5py

        self.P = int(points)
        self.frames = []  # (points (n, 3), parts (n,), joints (24, 3))
        for path in paths:
            try:
                with h5py.File(path, "r") as f:
                    ok = is_simlidar_hdf5(dict(f.attrs))
            except (OSError, ValueError) as e:
                raise ValueError(f"{path}: not a readable HDF5 file ({e})") from None
            if not ok:
                raise ValueError(f"{path}: not a simlidar dataset (pretraining needs its body_part labels)")
            for s in read_simlidar_hdf5(path):
                for t, pts in enumerate(s.points):
                    if len(pts):
                        parts = s.extras["body_part"][t, :len(pts)].astype(np.int64)
                        self.frames.append((pts, np.where(parts < 0, NUM_JOINTS, parts), s.joints[t]))
        if not self.frames:
            raise ValueError(f"{', '.join(map(str, paths))}: no frame with measured points")

    def __len__(self):
        return len(self.frames)

    def sample(self, i: int, rng: np.random.Generator, augment: bool = True):
        pts, parts, joints = self.frames[i]
        n = len(pts)
        idx = resample_indices(n, self.P, pts, "random", rng)
        p, lab = pts[idx], parts[idx]
        c = pts.mean(0)
        p, j = p - c, joints - c
        if augment:
            a = rng.uniform(0, 2 * np.pi)
            R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]], np.float32)
            p, j = p @ R.T, j @ R.T
        return p.astype(np.float32), j.astype(np.float32), lab


class PretrainNet(nn.Module):
    """Encoder + joint head + per-point segmentation head (see the module docstring).

    ``forward(points)``: (B, N, 3) -> joints (B, 24, 3), part logits (B, N, 25).
    """

    def __init__(self, enc: PointNet2Config):
        super().__init__()
        self.encoder = PointNet2Encoder(enc)
        D = enc.out_features
        self.joint_head = nn.Sequential(nn.Linear(D, D), nn.ReLU(inplace=True), nn.Linear(D, NUM_JOINTS * 3))
        self.seg_head = nn.Sequential(nn.Linear(D + 3, 128), nn.ReLU(inplace=True), nn.Linear(128, NUM_PARTS))

    def forward(self, points: torch.Tensor):
        B, N, _ = points.shape
        g = self.encoder(points)  # (B, D)
        joints = self.joint_head(g).view(B, NUM_JOINTS, 3)
        x = torch.cat((points, g[:, None].expand(-1, N, -1)), -1)  # (B, N, 3 + D)
        return joints, self.seg_head(x)  # (B, N, 25)


def pretrain_loss(joints, logits, gt_joints, gt_parts, seg_weight: float):
    """(total, {"joints": MSE m^2, "seg": cross-entropy, "acc": part accuracy})."""
    mse = F.mse_loss(joints, gt_joints)
    ce = F.cross_entropy(logits.reshape(-1, NUM_PARTS), gt_parts.reshape(-1))
    acc = (logits.argmax(-1) == gt_parts).float().mean()
    return mse + seg_weight * ce, {"joints": mse.detach(), "seg": ce.detach(), "acc": acc.detach()}


def one_cycle(total_steps: int, pct_start: float = 0.1, div_factor: float = 25.0,
              final_div_factor: float = 1e4):
    """The learning-rate factor of step ``k`` (0-based) of a one-cycle schedule, for LambdaLR.

    A cosine rise from ``1 / div_factor`` to 1 at step ``p = round(pct_start * total_steps) - 1``
    (kept in ``[1, total_steps - 2]``), then a cosine fall to ``1 / (div_factor *
    final_div_factor)`` at the last step: torch's OneCycleLR (without its momentum cycling),
    defined for every ``total_steps >= 1``. OneCycleLR divides by zero when ``pct_start *
    total_steps`` is 1 (10 steps at 0.1). One or two steps have no rise: 1, then the end.
    """
    total = int(total_steps)
    if total < 1:
        raise ValueError(f"total_steps is {total_steps}, expected >= 1")
    peak = 0 if total <= 2 else min(max(int(round(pct_start * total)) - 1, 1), total - 2)
    start, end = 1.0 / div_factor, 1.0 / (div_factor * final_div_factor)

    def cos(a: float, b: float, t: float) -> float:
        return b + (a - b) * 0.5 * (1.0 + math.cos(math.pi * t))

    def f(k: int) -> float:
        if k < peak:
            return cos(start, 1.0, k / peak)
        return cos(1.0, end, min(1.0, (k - peak) / max(1, total - 1 - peak)))
    return f


def _parser():
    p = argparse.ArgumentParser(prog="python -m bmlicap.pretrain", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", action="append", required=True, help="simlidar dataset file, repeatable")
    p.add_argument("--out", required=True)
    d = PretrainConfig()
    p.add_argument("--encoder", choices=("small", "paper", "paper32"), default=d.encoder,
                   help="the encoder of this size of --model (paper32: bmlicap only)")
    p.add_argument("--model", choices=MODELS, default=d.model, help="the model whose encoder to pretrain")
    p.add_argument("--points", type=int, default=d.points)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--seg-weight", type=float, default=d.seg_weight)
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    return p


def run(args) -> dict:
    cfg = PretrainConfig(encoder=args.encoder, model=args.model, points=args.points, epochs=args.epochs,
                         batch_size=args.batch_size, lr=args.lr, seg_weight=args.seg_weight)
    cfg.encoder_config()  # an unknown size of that model fails here, before any output
    if cfg.points < 1 or cfg.epochs < 1:
        raise ValueError(f"--points {cfg.points} and --epochs {cfg.epochs}: expected whole numbers >= 1")
    if cfg.batch_size < 2:
        raise ValueError(f"--batch-size is {cfg.batch_size}, expected >= 2 (batch norm needs two samples)")
    positive("--lr", cfg.lr)
    non_negative("--seg-weight", cfg.seg_weight)
    if args.seed is not None and not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed is {args.seed}, expected a whole number in [0, 2**63)")
    positive("--max-minutes", args.max_minutes)
    out = check_out_dir(args.out)
    frames = FrameSet(args.data, cfg.points)
    if len(frames) < 2:
        raise ValueError(f"{', '.join(map(str, args.data))}: {len(frames)} frame(s) with measured points, "
                         "expected at least 2 (batch norm needs two samples)")
    torch.manual_seed(args.seed)
    net = PretrainNet(cfg.encoder_config())
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * -(-len(frames) // cfg.batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, one_cycle(steps, pct_start=0.1))
    out.mkdir(parents=True, exist_ok=True)
    sweep_temporaries(out)  # what a killed run's writers left
    with atomic_path(out / "config.json") as tmp:
        tmp.write_text(json.dumps({"config": to_dict(cfg), "seed": args.seed, "data": args.data,
                                   "frames": len(frames), "schedule": "one-cycle (pct_start 0.1, no momentum cycling)",
                                   "argv": sys.argv}, indent=2) + "\n")
    from tqdm import tqdm
    t0 = time.monotonic()
    log = []
    for epoch in range(cfg.epochs):
        rng = np.random.default_rng((args.seed, epoch))
        order = rng.permutation(len(frames))
        sums, count = {"loss": 0.0, "joints": 0.0, "seg": 0.0, "acc": 0.0}, 0
        net.train()
        for a in tqdm(range(0, len(order), cfg.batch_size), disable=True if args.quiet else None, leave=False,
                      desc=f"pretrain epoch {epoch + 1}/{cfg.epochs}"):
            items = [frames.sample(int(i), rng) for i in order[a:a + cfg.batch_size]]
            if len(items) < 2:
                continue  # batch norm needs two samples
            pts, jts, parts = (torch.from_numpy(np.stack(x)) for x in zip(*items))
            loss, terms = pretrain_loss(*net(pts), jts, parts, cfg.seg_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            if not (math.isfinite(loss.item()) and math.isfinite(norm.item())):
                # nothing is saved: an encoder.pt holding NaN would poison every run started from it
                what = f"the loss is {loss.item()}" if not math.isfinite(loss.item()) else "the gradient is not finite"
                raise RunError(f"pretrain epoch {epoch + 1} batch {a // cfg.batch_size + 1}: {what}; stopped, "
                               "no encoder written (try a lower --lr)")
            opt.step()
            sched.step()
            sums["loss"] += loss.item()
            for k, v in terms.items():
                sums[k] += v.item()
            count += 1
        means = {k: v / max(count, 1) for k, v in sums.items()}
        minutes = (time.monotonic() - t0) / 60
        log.append({"epoch": epoch + 1, **means, "minutes": round(minutes, 3)})
        print(f"pretrain epoch {epoch + 1}/{cfg.epochs}  loss {means['loss']:.4f}  joints RMSE "
              f"{1000 * means['joints'] ** 0.5:.0f} mm  part accuracy {means['acc']:.3f}  {minutes:.1f} min")
        if args.max_minutes is not None and minutes > args.max_minutes:
            print(f"stopped by --max-minutes after epoch {epoch + 1}")
            break
    state = net.encoder.state_dict()
    bad = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise RunError(f"the trained encoder holds NaN or inf (e.g. {bad[0]}); no encoder written (try a lower --lr)")
    with atomic_path(out / "log.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(log[0]))
        w.writeheader()
        w.writerows(log)
    save_checkpoint(out / "encoder.pt", {"kind": "encoder", "encoder_config": to_dict(cfg.encoder_config()),
                                         "encoder": state, "pretrain_config": to_dict(cfg),
                                         "seed": args.seed, "epochs_done": len(log), "log": log})
    print(f"wrote {out / 'encoder.pt'}")
    return log[-1]


def main(argv=None) -> int:
    return run_command(_parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
