"""Does the small LiDARCap learn articulation? An overfit probe of the network and its ST-GCN IK.

Trains the small model on one tiny, clean dataset (no augmentation) for a fixed number of steps
on one thread and scores it on the same file, so a network that can learn at all must beat the
trivial baseline (the mean pose at the point centroid) there by a wide margin. Reports, per
scoring step:

- PA-MPJPE (mm) of the model's joints (forward kinematics of the IK's rotations, ground-truth
  betas), of the regressed joints (before the IK) and of the trivial baseline;
- the same model score with BatchNorm in batch-statistics mode (train mode, no dropout), and
  every figure again after recalibrating its running statistics on one pass over the training
  windows (``recalibrated``, what ``bmlicap.train`` validates): the gaps to the plain eval-mode
  score are what BatchNorm's lagging running statistics cost;
- ``|R_left - R_right|`` (Frobenius, mean over frames) of the hips and elbows, predicted and true:
  an IK that cannot tell left from right gives equal rotations to both sides;

and at the end, on the recalibrated network, the IK's sensitivity: how far its 6-D output moves under 30 cm of noise on its
joint input, and under another window's frame features in place of its own; and PA-MPJPE with
ground-truth joints fed to the IK in place of the regressed ones.

Command line::

    python -m studies.ik_overfit --data /tmp/lab/dataset.h5 --steps 120 [--every 20]
        [--seed 0] [--set net.ik.joint_embedding=0 ...] [--out result.json]
    python -m studies.ik_overfit --ckpt runs/x/best.pt --data TEST.h5 [--out result.json]

``--ckpt``: no training; a trained checkpoint of any model (eval mode, as saved) is scored on
``--data``'s non-overlapping windows with the same figures (PA-MPJPE of the model, its regressed
joints and the trivial baseline of the checkpoint's mean pose; the left/right gaps), so a model
trained elsewhere (a study's) can be checked to articulate before its curves are trusted.

``--set`` takes ``bmlicap.train`` configuration overrides (over the small preset).
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from dataclasses import replace

import numpy as np
import torch

from bmlicap import data as bdata
from bmlicap.baselines import LiDARCap, mean_pose, trivial_joints
from bmlicap.configs import override, to_dict
from bmlicap.losses import lidarcap_loss
from bmlicap.metrics import pa_mpjpe
from bmlicap.norm import recalibrate_batchnorm
from bmlicap.rotation6d import axis_angle_to_matrix
from bmlicap.train import TrainConfig, _schedule, model_joints, preset

__all__ = ["overfit_config", "Probe", "main"]

# SMPL joint indices of the left/right pairs the probe compares
PAIRS = {"hips": (1, 2), "elbows": (18, 19)}


def overfit_config(overrides=()) -> TrainConfig:
    """The small LiDARCap preset without augmentation (10 warm-up steps, then a cosine to 5 % of
    the learning rate over the run's steps)."""
    cfg = preset("lidarcap", "small")
    cfg = replace(cfg, augment=None, optim=replace(cfg.optim, schedule="cosine", warmup_steps=10, min_lr_ratio=0.05))
    return override(cfg, list(overrides)) if overrides else cfg


def _lr_gap(R: torch.Tensor) -> dict:
    """R (N, T, 24, 3, 3) -> {pair: mean Frobenius |R_left - R_right|}."""
    return {k: float((R[..., a, :, :] - R[..., b, :, :]).flatten(-2).norm(dim=-1).mean()) for k, (a, b) in PAIRS.items()}


def _batch_stat_mode(net: torch.nn.Module) -> torch.nn.Module:
    """A copy of ``net`` whose norm layers use batch statistics (train mode) and nothing else is random."""
    m = copy.deepcopy(net).eval()
    for mod in m.modules():
        if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
            mod.train()
    return m


def _recalibrated(net: torch.nn.Module, windows, batch_size: int) -> torch.nn.Module:
    """A copy of ``net`` in eval mode, its BatchNorm statistics recomputed over one pass of
    ``windows`` (a WindowDataset), as ``bmlicap.train`` does before each validation."""
    m = copy.deepcopy(net).eval()
    recalibrate_batchnorm(m, (bdata.collate([windows.window(i) for i in range(a, min(a + batch_size, len(windows)))])
                              ["points"] for a in range(0, len(windows), batch_size)))
    return m


class Probe:
    """The model, its optimiser and the fixed train / score windows of one overfit run."""

    def __init__(self, path: str, cfg: TrainConfig, seed: int = 0, body=None, steps: int = 100):
        from simlidar.body import load_body

        self.cfg, self.body = cfg, body if body is not None else load_body()
        seqs = bdata.read(path)
        self.train = bdata.WindowDataset(seqs, cfg.window, augment=None, seed=seed)
        score = bdata.WindowDataset(seqs, replace(cfg.window, stride=None), augment=None, seed=seed)
        self.score_batch = bdata.collate([score.window(i) for i in range(len(score))])
        self.rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        self.net = LiDARCap(cfg.net)
        o = cfg.optim
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=o.lr, weight_decay=o.weight_decay)
        # the training schedule, spanning ``steps`` as one epoch
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, _schedule(replace(o, epochs=1), steps))
        self.mpose = mean_pose(torch.from_numpy(np.concatenate([s.pose for s in self.train.sequences])))
        self.step = 0

    def train_steps(self, n: int) -> float:
        """``n`` optimiser steps on random batches of the training windows; the last loss."""
        self.net.train()
        B = self.cfg.optim.batch_size
        loss = torch.tensor(float("nan"))
        for _ in range(n):
            idx = self.rng.choice(len(self.train), min(B, len(self.train)), replace=False)
            b = bdata.collate([self.train.window(int(i)) for i in idx])
            out = self.net(b["points"])
            loss, _ = lidarcap_loss(out, b, self.cfg.loss, body=self.body)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            if self.cfg.optim.clip_grad > 0:
                torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.optim.clip_grad)
            self.opt.step()
            self.sched.step()
            self.step += 1
        return float(loss.detach())

    @torch.no_grad()
    def score(self, net=None) -> dict:
        """PA-MPJPE (mm) of the model, its regressed joints and the trivial baseline on the score
        windows, and the left/right rotation gaps, predicted and true."""
        net = self.net.eval() if net is None else net
        b = self.score_batch
        out = net(b["points"])
        gt = b["joints"]
        triv = trivial_joints(self.mpose, b["betas"], b["points"], b["mask"], self.body)
        return {"step": self.step,
                "model_pa": float(pa_mpjpe(model_joints(out, b["betas"], self.body), gt).mean()),
                "regressed_pa": float(pa_mpjpe(out.joints, gt).mean()),
                "trivial_pa": float(pa_mpjpe(triv, gt).mean()),
                "lr_gap_pred": _lr_gap(out.rotmats), "lr_gap_true": _lr_gap(axis_angle_to_matrix(b["pose"]))}

    @torch.no_grad()
    def sensitivity(self, noise: float = 0.3) -> dict:
        """How much the IK's 6-D output moves (mean |delta|, over all joints and frames) under
        ``noise`` metres of Gaussian noise on its joints, and under features of another window
        (rolled by one in the batch); and the model's PA-MPJPE with ground-truth joints fed to
        the IK in place of the regressed ones."""
        net = self.net.eval()
        b = self.score_batch
        feats = net.encode(b["points"])
        out = net.decode(feats)
        g = torch.Generator().manual_seed(0)
        base = out.rot6d
        ik_feats = feats if net.ik.cfg.feature_dim else None

        def six(joints, f):
            return net.ik(joints, f).rot6d

        res = {"joint_noise": float((six(out.joints + noise * torch.randn(out.joints.shape, generator=g), ik_feats)
                                     - base).abs().mean())}
        res["feature_swap"] = (float((six(out.joints, feats.roll(1, 0)) - base).abs().mean())
                               if ik_feats is not None else 0.0)
        gt_ik = net.ik(b["joints"], ik_feats)
        J = model_joints(out._replace(rotmats=gt_ik.rotmats), b["betas"], self.body)
        res["gt_joints_pa"] = float(pa_mpjpe(J, b["joints"]).mean())
        res["regressed_joints_pa"] = float(pa_mpjpe(model_joints(out, b["betas"], self.body), b["joints"]).mean())
        return res


@torch.no_grad()
def checkpoint_score(ckpt_path, data_path, seed: int = 0, body=None, batch_size: int = 8) -> dict:
    """:meth:`Probe.score`'s figures for a trained checkpoint on ``data_path`` (non-overlapping
    windows, the checkpoint's window), the left/right gaps averaged over the windows."""
    from bmlicap.evaluate import load_model
    from simlidar.body import load_body

    body = body if body is not None else load_body()
    net, cfg, ckpt = load_model(ckpt_path)
    ds = bdata.WindowDataset(bdata.read(data_path), replace(cfg.window, stride=None), augment=None, seed=seed)
    if len(ds) == 0:
        raise ValueError(f"--data {data_path}: no window of {cfg.window.frames} frames")
    mpose = ckpt["mean_pose"].float()
    acc = {k: [] for k in ("model_pa", "regressed_pa", "trivial_pa")}
    Rp, Rt = [], []
    for a in range(0, len(ds), batch_size):
        b = bdata.collate([ds.window(i) for i in range(a, min(a + batch_size, len(ds)))])
        out = net(b["points"])
        gt = b["joints"]
        acc["model_pa"].append(pa_mpjpe(model_joints(out, b["betas"], body), gt).reshape(-1))
        acc["regressed_pa"].append(pa_mpjpe(out.joints.float(), gt).reshape(-1))
        acc["trivial_pa"].append(pa_mpjpe(trivial_joints(mpose, b["betas"], b["points"], b["mask"], body),
                                          gt).reshape(-1))
        Rp.append(out.rotmats.float())
        Rt.append(axis_angle_to_matrix(b["pose"]))
    res = {k: float(torch.cat([torch.as_tensor(x) for x in v]).mean()) for k, v in acc.items()}
    return {"model": cfg.model, "windows": len(ds), **res,
            "lr_gap_pred": _lr_gap(torch.cat(Rp)), "lr_gap_true": _lr_gap(torch.cat(Rt))}


def run(args) -> dict:
    if args.ckpt:
        res = checkpoint_score(args.ckpt, args.data, args.seed)
        print(f"{res['model']} on {res['windows']} windows: PA model {res['model_pa']:.1f}  regressed "
              f"{res['regressed_pa']:.1f}  trivial {res['trivial_pa']:.1f}  |L-R| hips "
              f"{res['lr_gap_pred']['hips']:.2f}/{res['lr_gap_true']['hips']:.2f} elbows "
              f"{res['lr_gap_pred']['elbows']:.2f}/{res['lr_gap_true']['elbows']:.2f} (predicted/true)")
        if args.out:
            from simlidar.atomic import atomic_path
            with atomic_path(args.out) as tmp:
                tmp.write_text(json.dumps({"ckpt": str(args.ckpt), "data": args.data, **res}, indent=1) + "\n")
        return res
    if args.steps < 1 or args.every < 1:
        raise ValueError(f"--steps {args.steps} and --every {args.every} must be >= 1")
    cfg = overfit_config(args.overrides)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the check is sized for one thread; restored on the way out
    try:
        return _run(args, cfg)
    finally:
        torch.set_num_threads(threads)


def _run(args, cfg: TrainConfig) -> dict:
    probe = Probe(args.data, cfg, args.seed, steps=args.steps)
    t0 = time.monotonic()
    B = cfg.optim.batch_size

    def scored(loss):
        s = probe.score()
        s["batch_stat_pa"] = probe.score(_batch_stat_mode(probe.net))["model_pa"]
        s["recalibrated"] = probe.score(_recalibrated(probe.net, probe.train, B))
        s["loss"] = loss
        return s

    curve = [scored(float("nan"))]
    while probe.step < args.steps:
        loss = probe.train_steps(min(args.every, args.steps - probe.step))
        s = scored(loss)
        curve.append(s)
        print(f"step {s['step']:4d}  loss {loss:.4f}  PA model {s['model_pa']:.1f} (batch stats "
              f"{s['batch_stat_pa']:.1f}, recalibrated {s['recalibrated']['model_pa']:.1f})  regressed {s['regressed_pa']:.1f}  trivial {s['trivial_pa']:.1f}  "
              f"|L-R| hips {s['lr_gap_pred']['hips']:.2f}/{s['lr_gap_true']['hips']:.2f} elbows "
              f"{s['lr_gap_pred']['elbows']:.2f}/{s['lr_gap_true']['elbows']:.2f}  "
              f"{time.monotonic() - t0:.0f} s", flush=True)
    probe.net = _recalibrated(probe.net, probe.train, B)  # the figures of the network as validation sees it
    sens = probe.sensitivity()
    print("sensitivity: " + "  ".join(f"{k} {v:.3f}" for k, v in sens.items()))
    res = {"config": to_dict(cfg), "seed": args.seed, "data": args.data, "steps": args.steps,
           "overrides": list(args.overrides), "curve": curve, "sensitivity": sens,
           "seconds": time.monotonic() - t0}
    if args.out:
        from simlidar.atomic import atomic_path
        with atomic_path(args.out) as tmp:
            tmp.write_text(json.dumps(res, indent=1) + "\n")
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.ik_overfit", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a small clean dataset file (e.g. the lab scene, 2 x 32 frames)")
    p.add_argument("--steps", type=int, default=120)
    p.add_argument("--every", type=int, default=20, help="score every this many steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=None, help="JSON file for the curve and figures")
    p.add_argument("--ckpt", default=None, help="score this trained checkpoint on --data instead of training")
    from bmlicap.cli import run_command
    return run_command(p, run, argv)


if __name__ == "__main__":
    sys.exit(main())
