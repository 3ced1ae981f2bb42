"""Train LiDARCap, its transformer variant (Base) or BMLiCap on windows of one or several datasets.

Command line::

    python -m bmlicap.train --model lidarcap|lidarcap-transformer|bmlicap
        --config small|paper|paper32|lidarcap|livehps|FILE.yaml
        --data A.h5 [--data B.h5:0.3 ...] [--val V.h5 ...] [--init-encoder ENC.pt] --out runs/X
        [--epochs N] [--max-minutes M] [--stop-after E] [--resume] [--seed S] [--set KEY=VALUE ...]
        [--device cpu|cuda] [--quiet]

- ``--data PATH[:RATIO]``: any file or folder ``bmlicap.data.read`` reads; several are mixed by
  ratio (default 1 each) through ``bmlicap.data.MixedSampler``.
- Validation: ``--val`` files, else a held-out share (``val_fraction``) of each dataset's
  *sequences* (chosen with the seed; a dataset of one sequence gives its last frames instead).
  ``best.pt`` is the epoch with the lowest validation MPJPE (mm, root-aligned, joints by forward
  kinematics of the predicted rotations with the ground-truth betas).
- ``--config``: a named configuration (:func:`preset`) or a YAML file holding any part of a
  :class:`TrainConfig` as a mapping (over the named one of ``--model``'s small configuration);
  ``--set optim.lr=3e-4`` overrides one field (YAML value), repeatable; ``--epochs`` sets
  ``optim.epochs``.
- Run folder ``--out``: ``config.json`` (the whole configuration, model, seed, data, command),
  ``log.csv`` (one row per epoch), ``tb/`` (TensorBoard, when it imports), ``last.pt`` (after
  every epoch, and where ``--max-minutes`` / ``--stop-after`` stop), ``best.pt``. Checkpoints are
  written atomically and load with ``torch.load(..., weights_only=True)`` (``bmlicap.checkpoint``).
- ``--resume``: continue the run in ``--out`` from ``last.pt`` (model, optimiser, scheduler, AMP
  scaler, generator states, position inside the epoch), with the configuration stored there; the
  result is the same as a run never stopped. A flag that contradicts the stored run is refused.
- ``--max-minutes M`` (M > 0): stop after the step that passes M minutes (the schedule still
  spans ``optim.epochs``; ``--resume`` finishes it). ``--stop-after E``: stop after epoch E
  (1-based). Ctrl-C: stop after the step in progress, saving ``last.pt`` there (exit 130; a
  second Ctrl-C stops at once), so ``--resume`` continues exactly.
- Faults: a non-finite loss (or gradient) stops the run in one line before that step reaches
  the weights, keeping the last good ``last.pt`` / ``best.pt``; so does a non-finite validation
  MPJPE, which never becomes ``best.pt``. A start sweeps the temporaries a killed run's writers
  left in ``--out``; a resumed ``log.csv`` keeps only the epochs of its ``last.pt`` (so a run
  killed between its log row and its checkpoint writes no duplicate row).
- ``--model bmlicap`` (``bmlicap.model``, sizes small / paper / paper32): the loss is
  ``bmlicap.losses.bmlicap_loss`` (logged terms motion, theta, fk, joints in place of rot, fk,
  joints); ``window.frames`` must equal ``net.frames``, the window its schedule spans.
- Mixed precision (bfloat16 autocast, float16 with a gradient scaler where bf16 is missing) on
  CUDA only; gradient clipping by global norm.
- Under ``torchrun`` with ``WORLD_SIZE > 1``: DistributedDataParallel (NCCL on GPUs, Gloo on
  CPUs); each rank takes every WORLD_SIZE-th window of the epoch's draw, rank 0 validates, logs
  and saves. Alone it is a plain single process.

Bad input: one line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import pathlib
import random
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from bmlicap import data as bdata
from bmlicap.augment import AugmentConfig, Augment
from bmlicap.baselines import LiDARCap, LiDARCapConfig, mean_pose
from bmlicap.model import BMLiCapConfig
from bmlicap.models import MODELS, SIZES, build_model, make_config
from bmlicap.checkpoint import load_checkpoint, load_state_strict, save_checkpoint
from bmlicap.configs import diff, from_dict, load_yaml, override, to_dict
from bmlicap.configs.presets import PROTOCOLS, protocol
from bmlicap.losses import BMLiCapLossConfig, LossConfig, bmlicap_loss, lidarcap_loss
from bmlicap.norm import recalibrate_batchnorm
from simlidar.atomic import atomic_path
from bmlicap.cli import RunError, check_out_dir, positive, run_command, sweep_temporaries

__all__ = ["OptimConfig", "TrainConfig", "preset", "parse_data_spec", "split_sequences", "keep_observed",
           "build_datasets",
           "model_joints", "validate", "main"]

SCHEDULES = ("cosine", "step", "none", "plateau")
OPTIMIZERS = ("adamw", "adam")
SELECTIONS = ("val_mpjpe", "train_loss")


@dataclass(frozen=True)
class OptimConfig:
    """The optimiser and its schedule.

    optimizer : "adamw" (decoupled weight decay) or "adam" (L2 in the gradient, LiDARCap's)
    lr, weight_decay : its; batch_size : windows per step (per rank under DDP)
    epochs : passes over ``samples_per_epoch`` windows
    schedule : "cosine" (linear warm-up, then cosine to ``min_lr_ratio * lr``, per step),
        "step" (times ``gamma`` every ``step_epochs``), "none", or "plateau" (LiDARCap's
        ReduceLROnPlateau on the epoch's mean training loss: times ``plateau_factor`` after
        ``plateau_patience`` epochs without a relative improvement of ``plateau_threshold``,
        never below ``min_lr``)
    clip_grad : maximum global gradient norm (0: off); amp : mixed precision on CUDA
    """
    lr: float = 1e-4
    weight_decay: float = 1e-4
    batch_size: int = 8
    epochs: int = 200
    schedule: str = "cosine"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.01
    step_epochs: int = 50
    gamma: float = 0.5
    clip_grad: float = 1.0
    amp: bool = True
    optimizer: str = "adamw"
    plateau_factor: float = 0.9
    plateau_patience: int = 1
    plateau_threshold: float = 0.01
    min_lr: float = 0.0

    def __post_init__(self):
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optim.optimizer is {self.optimizer!r}, expected one of {OPTIMIZERS}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"optim.schedule is {self.schedule!r}, expected one of {SCHEDULES}")
        if self.batch_size < 1 or self.epochs < 1:
            raise ValueError(f"optim.batch_size {self.batch_size} and optim.epochs {self.epochs} must be >= 1")
        if not self.lr > 0:
            raise ValueError(f"optim.lr is {self.lr}, expected > 0")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on besides data paths and seed (both recorded beside it).

    model : "lidarcap" | "lidarcap-transformer" | "bmlicap"; size : the preset it started from
    net : the network (``LiDARCapConfig``, or ``BMLiCapConfig`` for bmlicap); window : how windows are cut (``window.stride`` for training windows;
        validation always uses non-overlapping ones); augment : training augmentation or None
    loss, optim : see their classes (``loss``: ``BMLiCapLossConfig`` for bmlicap)
    val_fraction : share of each dataset's sequences held out when no ``--val`` is given
    samples_per_epoch : windows drawn per epoch (None: as many as the training sets hold)
    min_observed : training windows need at least this share of frames with measured points (a
        window the subject is hidden in throughout has nothing to learn from, and its centroid
        is undefined: its joints would sit metres from the origin); 0 keeps all. Validation and
        evaluation keep every window.
    select : which epoch ``best.pt`` keeps: "val_mpjpe" (lowest validation MPJPE) or
        "train_loss" (lowest mean training loss, LiDARCap's ``best-train-loss.pth``)
    eval_views : the LiDAR views ``bmlicap.evaluate`` scores and averages on FreeMotion /
        NoiseMotion pickles (LiveHPS's test averages views 1, 2, 3)
    bn_recalibration : before each validation, BatchNorm running statistics are recomputed over
        this many of the epoch's training batches (``bmlicap.norm.recalibrate_batchnorm``), so
        ``best.pt`` is not picked on statistics that lag the weights; 0: off. No effect on a
        network without BatchNorm (``net.encoder.norm`` / ``net.ik.norm`` group or layer).
    """
    model: str = "lidarcap"
    size: str = "small"
    net: LiDARCapConfig | BMLiCapConfig = field(default_factory=LiDARCapConfig)
    window: bdata.WindowConfig = field(default_factory=bdata.WindowConfig)
    augment: AugmentConfig | None = field(default_factory=AugmentConfig)
    loss: LossConfig | BMLiCapLossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    val_fraction: float = 0.15
    samples_per_epoch: int | None = None
    min_observed: float = 0.5
    select: str = "val_mpjpe"
    eval_views: tuple[int, ...] = (1,)
    bn_recalibration: int = 8

    def __post_init__(self):
        if self.select not in SELECTIONS:
            raise ValueError(f"select is {self.select!r}, expected one of {SELECTIONS}")
        if not self.eval_views or any(v not in (1, 2, 3) for v in self.eval_views):
            raise ValueError(f"eval_views is {self.eval_views!r}, expected views among 1, 2, 3")
        if self.bn_recalibration < 0:
            raise ValueError(f"bn_recalibration is {self.bn_recalibration}, expected >= 0 batches")
        if self.model not in MODELS:
            raise ValueError(f"model is {self.model!r}, expected one of {MODELS}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction is {self.val_fraction}, expected in [0, 1)")
        if self.samples_per_epoch is not None and not self.samples_per_epoch >= 1:
            raise ValueError(f"samples_per_epoch is {self.samples_per_epoch}, expected >= 1 or null (all windows)")
        bml = self.model == "bmlicap"
        if bml != isinstance(self.net, BMLiCapConfig) or bml != isinstance(self.loss, BMLiCapLossConfig):
            raise ValueError(f"model {self.model!r} needs net and loss of its own kind (got "
                             f"{type(self.net).__name__}, {type(self.loss).__name__})")
        if bml and self.window.frames != self.net.frames:
            raise ValueError(f"window.frames is {self.window.frames}, the bmlicap schedule spans net.frames "
                             f"{self.net.frames}")


PROTOCOL_NAMES = tuple(PROTOCOLS)


def preset(model: str = "lidarcap", size: str = "small") -> TrainConfig:
    """The named training configuration.

    paper: REFERENCE.md section 3 (16 frames of 512 points, batch 8, lr 1e-4, weight decay 1e-4,
    200 epochs; AdamW in place of Adam). small: 16 frames of 256 points, windows every 4 frames,
    batch 8, lr 1e-3, 30 epochs, sized for 2 CPU cores. lidarcap, livehps: the protocols of
    those papers' code (``bmlicap.configs.presets``), laid over paper. bmlicap: the same small training
    as the baselines; paper and paper32 (32-frame windows) as section 4.1 (AdamW, lr 2.5e-4, 50 epochs).
    """
    if size in PROTOCOLS:
        base, raw = protocol(size, LiDARCapConfig)

        def merge(a, b):
            for k, v in b.items():
                a[k] = merge(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
            return a
        return from_dict(TrainConfig, merge(to_dict(preset(model, base)), {**raw, "size": size}))
    net = make_config(model, size)
    if model == "bmlicap":
        loss = BMLiCapLossConfig()
        if size == "small":
            return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(16, 4, 256), loss=loss,
                               optim=OptimConfig(lr=1e-3, weight_decay=1e-4, batch_size=8, epochs=30, warmup_steps=20))
        return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(net.frames, None, 512),
                           loss=loss, optim=OptimConfig(lr=2.5e-4, weight_decay=1e-4, batch_size=8, epochs=50))
    if size == "paper":
        return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(16, None, 512),
                           optim=OptimConfig(lr=1e-4, weight_decay=1e-4, batch_size=8, epochs=200))
    return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(16, 4, 256),
                       optim=OptimConfig(lr=1e-3, weight_decay=1e-4, batch_size=8, epochs=30, warmup_steps=20))


# ----------------------------------------------------------------------------- data

def parse_data_spec(text: str) -> tuple[str, float]:
    """"PATH" or "PATH:RATIO" -> (path, ratio)."""
    path, sep, tail = str(text).rpartition(":")
    if sep and path:
        try:
            ratio = float(tail)
        except ValueError:
            return str(text), 1.0  # a colon inside the path
        if not ratio >= 0 or not math.isfinite(ratio):
            raise ValueError(f"--data {text!r}: ratio {tail!r} must be a non-negative number")
        return path, ratio
    return str(text), 1.0


def split_sequences(seqs: list, fraction: float, rng: np.random.Generator) -> tuple[list, list]:
    """Hold out ``fraction`` of the sequences (at least one when there are two or more; none at
    fraction 0). A lone sequence is cut in time: its last ``fraction`` of frames validate."""
    if fraction <= 0 or not seqs:
        return list(seqs), []
    if len(seqs) == 1:
        s = seqs[0]
        cut = int(round(len(s) * (1 - fraction)))
        if cut <= 0 or cut >= len(s):
            return list(seqs), []

        def part(a, b, tag):
            return replace(s, name=f"{s.name}[{tag}]", pose=s.pose[a:b], betas=s.betas[a:b], trans=s.trans[a:b],
                           points=s.points[a:b], joints=None if s.joints is None else s.joints[a:b],
                           extras={k: v[a:b] for k, v in s.extras.items()})
        return [part(0, cut, "train")], [part(cut, len(s), "val")]
    n_val = min(len(seqs) - 1, max(1, int(round(fraction * len(seqs)))))
    order = rng.permutation(len(seqs))
    val = set(order[:n_val].tolist())
    return [s for i, s in enumerate(seqs) if i not in val], [s for i, s in enumerate(seqs) if i in val]


class _Concat:
    """Windows of several WindowDatasets laid end to end (MixedSampler's index order)."""

    def __init__(self, parts):
        self.parts = parts
        self.offsets = np.cumsum([0] + [len(p) for p in parts])

    def __len__(self):
        return int(self.offsets[-1])

    def set_epoch(self, e):
        for p in self.parts:
            p.set_epoch(e)

    def window(self, i):
        k = int(np.searchsorted(self.offsets, i, side="right") - 1)
        return self.parts[k].window(int(i - self.offsets[k]))


def keep_observed(ds: bdata.WindowDataset, share: float) -> None:
    """Drop from ``ds`` the windows with fewer than ``share`` of their frames holding points."""
    if share <= 0:
        return
    T = ds.cfg.frames
    seen = [np.array([len(p) > 0 for p in s.points]) for s in ds.sequences]
    ds.index = [(q, s) for q, s in ds.index if seen[q][s:s + T].mean() >= share]


def build_datasets(cfg: TrainConfig, data_specs, val_paths, seed: int, log=print):
    """(train _Concat, its ratios, val WindowDataset, training sequences) from the command's specs."""
    rng = np.random.default_rng(seed)
    train_parts, ratios, val_seqs, train_seqs = [], [], [], []
    aug = Augment(cfg.augment) if cfg.augment is not None else None
    for path, ratio in data_specs:
        seqs = bdata.read(path)
        tr, va = (seqs, []) if val_paths else split_sequences(seqs, cfg.val_fraction, rng)
        ds = bdata.WindowDataset(tr, cfg.window, augment=aug, seed=seed)
        before = len(ds)
        if before == 0:
            raise ValueError(f"--data {path}: no training window of {cfg.window.frames} frames (sequences too short)")
        keep_observed(ds, cfg.min_observed)
        if len(ds) < before:
            log(f"data {path}: {before - len(ds)} training windows dropped (under {cfg.min_observed:.0%} of "
                "frames observed)")
        if len(ds) == 0:
            n_frames = sum(len(q) for q in tr)
            empty = sum(len(p) == 0 for q in tr for p in q.points)
            raise ValueError(f"--data {path}: all {before} training windows have under {cfg.min_observed:.0%} of "
                             f"frames with a finite point ({empty} of {n_frames} frames hold none; NaN and inf "
                             "points are dropped)")
        log(f"data {path}: {len(seqs)} sequences, {len(tr)} train ({len(ds)} windows), {len(va)} held out, "
            f"ratio {ratio}")
        train_parts.append(ds), ratios.append(ratio), val_seqs.extend(va), train_seqs.extend(ds.sequences)
    for path in val_paths:
        val_seqs.extend(bdata.read(path))
    val = bdata.WindowDataset(val_seqs, replace(cfg.window, stride=None), augment=None, seed=seed)
    return _Concat(train_parts), ratios, val, train_seqs


# ----------------------------------------------------------------------------- model pieces

def loss_terms(cfg: TrainConfig) -> tuple[str, ...]:
    """Names of the loss terms the run logs, in order."""
    return ("motion", "theta", "fk", "joints") if cfg.model == "bmlicap" else ("rot", "fk", "joints")


def compute_loss(net, out, gt: dict, cfg: TrainConfig, body=None):
    """The model's training loss: (total, terms) of ``lidarcap_loss`` or ``bmlicap_loss``."""
    if cfg.model == "bmlicap":
        return bmlicap_loss(out, gt, net.targets(gt["joints"]), cfg.loss, body=body)
    return lidarcap_loss(out, gt, cfg.loss, body=body)


def model_joints(out, betas: torch.Tensor, body=None) -> torch.Tensor:
    """Joints of the predicted rotations (forward kinematics with ``betas`` (B, T, 10)), their root
    moved onto the regressed root joint: (B, T, 24, 3) metres in the frame of the points."""
    from bmlicap.ik import forward_kinematics

    J = forward_kinematics(out.rotmats.float(), betas.float(), body=body)  # (B, T, 24, 3)
    return J - J[:, :, :1] + out.joints[:, :, :1].float()


@torch.no_grad()
def validate(net, val, batch_size: int, device, body=None) -> float:
    """Mean per-joint error (mm, root-aligned) of ``model_joints`` over the validation windows."""
    from bmlicap.metrics import mpjpe

    if len(val) == 0:
        return float("nan")
    was = net.training
    net.eval()
    errs = []
    for a in range(0, len(val), batch_size):
        b = bdata.collate([val.window(i) for i in range(a, min(a + batch_size, len(val)))])
        out = net(b["points"].to(device))
        errs.append(mpjpe(model_joints(out, b["betas"].to(device), body), b["joints"]).reshape(-1))
    net.train(was)
    return float(np.concatenate(errs).mean())


def _schedule(cfg: OptimConfig, steps_per_epoch: int):
    total = max(1, cfg.epochs * steps_per_epoch)

    def f(step: int) -> float:
        if cfg.schedule in ("none", "plateau"):  # plateau: ReduceLROnPlateau sets the rate
            return 1.0
        if cfg.schedule == "step":
            return cfg.gamma ** (step // max(1, cfg.step_epochs * steps_per_epoch))
        if step < cfg.warmup_steps:
            return (step + 1) / cfg.warmup_steps
        t = min(1.0, (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps))
        return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))
    return f


def _load_encoder(net: LiDARCap, path: str, ckpt: dict | None = None) -> None:
    """Initialise ``net.encoder`` from an encoder checkpoint (``bmlicap.pretrain``) or a training one
    (``ckpt``: that file, already loaded)."""
    ckpt = load_checkpoint(path) if ckpt is None else ckpt
    if ckpt.get("kind") == "encoder":
        stored, state = ckpt["encoder_config"], ckpt["encoder"]
    elif ckpt.get("kind") == "train":
        stored = ckpt["config"]["net"]["encoder"]
        state = {k[len("encoder."):]: v for k, v in ckpt["model"].items() if k.startswith("encoder.")}
    else:
        raise ValueError(f"{path}: a {ckpt.get('kind')!r} checkpoint holds no encoder")
    d = diff(stored, to_dict(net.cfg.encoder))
    if d is not None:
        raise ValueError(f"--init-encoder {path}: its encoder differs from this model's at {d!r}")
    load_state_strict(net.encoder, state, f"--init-encoder {path}")


# ----------------------------------------------------------------------------- distributed

def _dist_setup(device_arg: str | None):
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available() and device_arg != "cpu"
    if device_arg == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    device = torch.device(f"cuda:{local}" if cuda else "cpu")
    if cuda:
        torch.cuda.set_device(device)
    if world > 1:
        import torch.distributed as dist
        dist.init_process_group("nccl" if cuda else "gloo")
    return world, rank, device


def _all_any(flag: bool, world: int, device) -> bool:
    """True on every rank when any rank says True (so all ranks stop at the same step)."""
    if world == 1:
        return flag
    import torch.distributed as dist
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def _broadcast_float(x: float, world: int, device) -> float:
    if world == 1:
        return x
    import torch.distributed as dist
    t = torch.tensor([x], dtype=torch.float64, device=device)
    dist.broadcast(t, 0)
    return float(t.item())


# ----------------------------------------------------------------------------- the command

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bmlicap.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", choices=MODELS, default=None, help="network (default lidarcap)")
    p.add_argument("--config", default=None,
                   help="small | paper | paper32 (bmlicap) | lidarcap | livehps (the peers' protocols) | a YAML "
                        "file (default small)")
    p.add_argument("--data", action="append", default=[], help="PATH[:RATIO], repeatable")
    p.add_argument("--val", action="append", default=[], help="validation file(s); default: held-out sequences")
    p.add_argument("--init-encoder", default=None, help="encoder checkpoint (bmlicap.pretrain) to start from")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--epochs", type=int, default=None, help="sets optim.epochs")
    p.add_argument("--max-minutes", type=float, default=None, help="stop after this much training time")
    p.add_argument("--stop-after", type=int, default=None, help="stop after this epoch (1-based), as if interrupted")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    p.add_argument("--seed", type=int, default=None, help="run seed (default 0)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one configuration field, e.g. optim.lr=3e-4 (repeatable)")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default: cuda when available")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _make_config(args) -> TrainConfig:
    model = args.model or "lidarcap"
    name = args.config or "small"
    if name in SIZES or name in PROTOCOLS:
        cfg = preset(model, name)
    else:
        raw = load_yaml(name)
        base = to_dict(preset(raw.get("model", model), raw.get("size", "small")))

        def merge(a, b):
            for k, v in b.items():
                a[k] = merge(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
            return a
        cfg = from_dict(TrainConfig, merge(base, raw))
        if args.model and cfg.model != args.model:
            raise ValueError(f"--model {args.model} but {name} says model {cfg.model!r}")
    if args.overrides:
        cfg = override(cfg, args.overrides)
    if args.epochs is not None:
        cfg = replace(cfg, optim=replace(cfg.optim, epochs=args.epochs))
    if cfg.net.ik.feature_dim not in (0, cfg.net.encoder.out_features):
        raise ValueError("net.ik.feature_dim must equal the encoder's output width, or be 0 (joints only)")
    return cfg


class _Interrupt:
    """A SIGINT handler (see :func:`main`): while ``armed`` (the training loop) Ctrl-C only sets
    ``asked``, so the loop stops after the current step with last.pt holding an exact place to
    resume from; before that, or on a second Ctrl-C, it interrupts at once."""

    def __init__(self):
        self.asked, self.armed = False, False

    def __call__(self, signum, frame):
        if self.asked or not self.armed:
            raise KeyboardInterrupt
        self.asked = True


def run(args, log=print, interrupt: _Interrupt | None = None) -> dict:
    positive("--max-minutes", args.max_minutes)
    if args.seed is not None and not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed is {args.seed}, expected a whole number in [0, 2**63)")
    if args.stop_after is not None and not args.stop_after >= 1:
        raise ValueError(f"--stop-after is {args.stop_after}, expected an epoch >= 1")
    out_dir = check_out_dir(args.out)
    last_path = out_dir / "last.pt"
    resume_ckpt = None
    if args.resume:
        if not last_path.is_file():
            raise ValueError(f"--resume: {last_path} does not exist")
        resume_ckpt = load_checkpoint(last_path, kind="train")
        cfg = from_dict(TrainConfig, resume_ckpt["config"])
        seed = int(resume_ckpt["seed"])
        data_specs = [tuple(x) for x in resume_ckpt["data"]["train"]]
        val_paths = list(resume_ckpt["data"]["val"])
        init_encoder = resume_ckpt["data"].get("init_encoder")
        # flags given again must agree with the stored run
        given = {"seed": args.seed, "init_encoder": args.init_encoder}
        if args.data:
            given["data"] = [list(parse_data_spec(d)) for d in args.data]
        # --config / --model name a whole configuration; --set / --epochs apply over the stored one
        again = _make_config(args) if (args.config or args.model) else override(cfg, args.overrides)
        if args.epochs is not None:
            again = replace(again, optim=replace(again.optim, epochs=args.epochs))
        d = diff(to_dict(again), to_dict(cfg))
        if d is not None:
            raise ValueError(f"--resume: the flags give another configuration than {last_path} (at {d!r})")
        if given["seed"] is not None and given["seed"] != seed:
            raise ValueError(f"--resume: --seed {args.seed} but the run used seed {seed}")
        if "data" in given and given["data"] != [list(x) for x in data_specs]:
            raise ValueError(f"--resume: --data differs from the run's {[f'{p}:{r}' for p, r in data_specs]}")
        if given["init_encoder"] is not None and given["init_encoder"] != init_encoder:
            raise ValueError(f"--resume: --init-encoder {args.init_encoder} but the run started from {init_encoder}")
        # the epoch's draw is split over ranks, so another world size would take other steps
        ran = int(resume_ckpt.get("world_size", 1))
        if ran != int(os.environ.get("WORLD_SIZE", "1")):
            raise ValueError(f"--resume: the run used {ran} process(es), this is {os.environ.get('WORLD_SIZE', '1')}"
                             " (WORLD_SIZE); resume it with the same number")
    else:
        if last_path.exists():
            raise ValueError(f"--out {out_dir}: holds a run already (last.pt); pass --resume or another --out")
        if not args.data:
            raise ValueError("--data: give at least one dataset")
        cfg = _make_config(args)
        seed = 0 if args.seed is None else args.seed
        data_specs = [parse_data_spec(d) for d in args.data]
        val_paths = list(args.val)
        init_encoder = args.init_encoder

    # a bad encoder file fails before the data are read
    enc_ckpt = load_checkpoint(init_encoder) if init_encoder and resume_ckpt is None else None
    world, rank, device = _dist_setup(args.device)
    main_rank = rank == 0
    if not main_rank:
        log = lambda *a, **k: None  # noqa: E731
    torch.manual_seed(seed)
    random.seed(seed)

    train_set, ratios, val_set, train_seqs = build_datasets(cfg, data_specs, val_paths, seed, log)
    n_samples = cfg.samples_per_epoch or len(train_set)
    sampler = bdata.MixedSampler([len(p) for p in train_set.parts], ratios, n_samples, seed=seed)
    B = cfg.optim.batch_size
    steps_per_epoch = math.ceil((n_samples // world) / B)

    from simlidar.body import load_body
    body = load_body()
    net = build_model(cfg.net).to(device)
    if init_encoder and resume_ckpt is None:
        _load_encoder(net, init_encoder, enc_ckpt)
        log(f"encoder initialised from {init_encoder}")
    Opt = torch.optim.Adam if cfg.optim.optimizer == "adam" else torch.optim.AdamW
    opt = Opt(net.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _schedule(cfg.optim, steps_per_epoch))
    # LiDARCap steps ReduceLROnPlateau once an epoch on the training loss; the per-step
    # LambdaLR is then never stepped, so the two never fight over the rate
    plateau = (torch.optim.lr_scheduler.ReduceLROnPlateau(
        opt, "min", factor=cfg.optim.plateau_factor, patience=cfg.optim.plateau_patience,
        threshold=cfg.optim.plateau_threshold, threshold_mode="rel", min_lr=cfg.optim.min_lr)
        if cfg.optim.schedule == "plateau" else None)
    amp = cfg.optim.amp and device.type == "cuda"
    amp_dtype = torch.float16 if amp and not torch.cuda.is_bf16_supported() else torch.bfloat16
    scaler = torch.amp.GradScaler("cuda", enabled=amp and amp_dtype == torch.float16)

    all_pose = torch.from_numpy(np.concatenate([s.pose for s in train_seqs]))
    mpose = mean_pose(all_pose)
    mbetas = torch.from_numpy(np.concatenate([s.betas for s in train_seqs]).mean(0))

    epoch, batch0, global_step, best = 0, 0, 0, float("inf")
    terms_names = loss_terms(cfg)
    sums, count = dict.fromkeys(("loss",) + terms_names, 0.0), 0  # the epoch's running loss sums
    if resume_ckpt is not None:
        load_state_strict(net, resume_ckpt["model"], f"{last_path}")
        opt.load_state_dict(resume_ckpt["optimizer"])
        sched.load_state_dict(resume_ckpt["scheduler"])
        if plateau is not None:
            plateau.load_state_dict(resume_ckpt["plateau"])
        scaler.load_state_dict(resume_ckpt["scaler"])
        epoch, batch0 = int(resume_ckpt["epoch"]), int(resume_ckpt["batch"])
        global_step, best = int(resume_ckpt["global_step"]), float(resume_ckpt["best"])
        rng = resume_ckpt["rng"]
        torch.set_rng_state(rng["torch"])
        if device.type == "cuda" and rng.get("cuda") is not None:
            torch.cuda.set_rng_state(rng["cuda"][min(rank, len(rng["cuda"]) - 1)], device)
        random.setstate(rng["python"])
        if batch0:  # the running means of the epoch it stopped in
            sums, count = dict(resume_ckpt["partial"]["sums"]), int(resume_ckpt["partial"]["count"])
        log(f"resumed {last_path}: epoch {epoch + 1}, batch {batch0}, step {global_step}, best {best:.1f} mm")

    model = net
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP
        model = DDP(net, device_ids=[device.index] if device.type == "cuda" else None)

    record = {"model": cfg.model, "seed": seed, "config": to_dict(cfg),
              "data": {"train": [[p, r] for p, r in data_specs], "val": val_paths, "init_encoder": init_encoder},
              "world_size": world, "device": str(device), "torch": torch.__version__, "argv": sys.argv}
    tb = None
    log_path = out_dir / "log.csv"
    fields = ["epoch", "step", "lr", "loss", *terms_names, "val_mpjpe_mm", "minutes"]
    if main_rank:
        out_dir.mkdir(parents=True, exist_ok=True)
        sweep_temporaries(out_dir)  # what a killed run's writers left
        if resume_ckpt is None:
            with atomic_path(out_dir / "config.json") as tmp:
                tmp.write_text(json.dumps(record, indent=2) + "\n")
        _reset_log(log_path, fields, None if resume_ckpt is None else epoch)
        try:
            from torch.utils.tensorboard import SummaryWriter
            tb = SummaryWriter(str(out_dir / "tb"))
        except Exception:  # noqa: BLE001  (tensorboard not installed: the CSV log is enough)
            tb = None

    def checkpoint(path, epoch_, batch_, val):
        cuda_states = None
        if device.type == "cuda":
            cuda_states = [torch.cuda.get_rng_state(device)]
        save_checkpoint(path, {
            "kind": "train", "model_name": cfg.model, "config": to_dict(cfg), "seed": seed, "data": record["data"],
            "model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
            "plateau": plateau.state_dict() if plateau is not None else None, "scaler": scaler.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "cuda": cuda_states, "python": random.getstate()},
            "epoch": epoch_, "batch": batch_, "global_step": global_step, "world_size": world,
            "best": best, "val_mpjpe": val,
            "mean_pose": mpose, "mean_betas": mbetas, "partial": {"sums": dict(sums), "count": count}})

    t0 = time.monotonic()
    deadline = None if args.max_minutes is None else t0 + 60.0 * args.max_minutes
    stopped = False
    val = float("nan")
    from tqdm import tqdm

    interrupt = interrupt if interrupt is not None else _Interrupt()
    interrupt.armed = True
    log(f"training: {steps_per_epoch} steps per epoch, epochs {epoch + 1}..{cfg.optim.epochs}")

    net.train()
    while epoch < cfg.optim.epochs and not stopped:
        sampler.set_epoch(epoch)
        train_set.set_epoch(epoch)
        idx = list(sampler)
        idx = idx[:len(idx) - len(idx) % world][rank::world]  # every rank takes as many steps (DDP syncs each)
        batches = [idx[a:a + B] for a in range(0, len(idx), B)]
        if batch0 == 0:
            sums, count = dict.fromkeys(("loss",) + terms_names, 0.0), 0
        bar = tqdm(total=len(batches), initial=batch0, desc=f"epoch {epoch + 1}/{cfg.optim.epochs}",
                   disable=True if (args.quiet or not main_rank) else None, leave=False)
        for k in range(batch0, len(batches)):
            b = bdata.collate([train_set.window(i) for i in batches[k]])
            with torch.autocast(device.type, dtype=amp_dtype, enabled=amp):
                out = model(b["points"].to(device, non_blocking=True))
            gt = {key: b[key].to(device) for key in ("pose", "betas", "joints")}
            loss, terms = compute_loss(net, out, gt, cfg, body)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            grad_norm = None
            if cfg.optim.clip_grad > 0:
                scaler.unscale_(opt)
                grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.optim.clip_grad)
            # Stop before a non-finite step reaches the weights (the float16 scaler skips its own
            # overflowing steps, so only its loss is checked).
            bad = not math.isfinite(loss.item()) or (
                grad_norm is not None and not scaler.is_enabled() and not math.isfinite(grad_norm.item()))
            if _all_any(bad, world, device):
                raise RunError(_diverged(loss.item(), epoch, k, global_step, last_path, main_rank))
            scaler.step(opt)
            scaler.update()
            if plateau is None:  # LambdaLR would reset the rate ReduceLROnPlateau lowered
                sched.step()
            global_step += 1
            sums["loss"] += loss.item()
            for key, v in terms.items():
                sums[key] += v.item()
            count += 1
            bar.update(1)
            bar.set_postfix(loss=f"{sums['loss'] / count:.4f}")
            over = (deadline is not None and time.monotonic() > deadline)
            if _all_any(over or interrupt.asked, world, device) and k + 1 < len(batches):
                stopped = True
                batch0 = k + 1
                break
        bar.close()
        if stopped:  # mid-epoch: keep the place, no validation (it belongs to whole epochs)
            if main_rank:
                checkpoint(last_path, epoch, batch0, float("nan"))
            why = "interrupted (Ctrl-C)" if interrupt.asked else "stopped by --max-minutes"
            if main_rank:
                print(f"{why} in epoch {epoch + 1} after batch {batch0}; {last_path} saved, --resume continues",
                      file=sys.stderr if interrupt.asked else sys.stdout)
            break
        batch0 = 0
        epoch += 1
        if main_rank and cfg.bn_recalibration:
            recalibrate_batchnorm(net, (bdata.collate([train_set.window(i) for i in bb])["points"].to(device)
                                        for bb in batches[:cfg.bn_recalibration]))
        val = validate(net, val_set, B, device, body) if main_rank else float("nan")
        val = _broadcast_float(val, world, device)
        if len(val_set) and not math.isfinite(val):
            raise RunError(f"epoch {epoch}: the validation MPJPE is {val} (the model's output is not finite); "
                           f"stopped, {_kept(last_path)}")
        minutes = (time.monotonic() - t0) / 60.0
        if plateau is not None:  # every rank steps it alike: the loss is the same mean on each
            plateau.step(_broadcast_float(sums["loss"] / max(count, 1), world, device))
        if main_rank:
            means = {key: v / max(count, 1) for key, v in sums.items()}
            row = [epoch, global_step, opt.param_groups[0]["lr"], means["loss"], *(means[t] for t in terms_names),
                   val, round(minutes, 3)]
            with open(log_path, "a", newline="") as f:
                csv.writer(f).writerow(row)
            if tb is not None:
                for key, v in means.items():
                    tb.add_scalar(f"train/{key}", v, global_step)
                tb.add_scalar("val/mpjpe_mm", val, global_step)
                tb.add_scalar("lr", opt.param_groups[0]["lr"], global_step)
            score = means["loss"] if cfg.select == "train_loss" else val
            best_unit = "(training loss)" if cfg.select == "train_loss" else "mm"
            improved = math.isfinite(score) and score < best
            # without validation windows, best is the last; a non-finite score never replaces a best
            if improved or (cfg.select != "train_loss" and len(val_set) == 0):
                best = score if improved else best
                checkpoint(out_dir / "best.pt", epoch, 0, val)
            checkpoint(last_path, epoch, 0, val)
            parts = " ".join(f"{t} {means[t]:.5f}" for t in terms_names)
            log(f"epoch {epoch}/{cfg.optim.epochs}  loss {means['loss']:.4f} ({parts})  val MPJPE {val:.1f} mm  "
                f"best {best:.4g} {best_unit}  {minutes:.1f} min")
        if _all_any(interrupt.asked, world, device) and epoch < cfg.optim.epochs:
            if main_rank:
                print(f"interrupted (Ctrl-C) after epoch {epoch}; {last_path} saved, --resume continues",
                      file=sys.stderr)
            stopped = True
        elif args.stop_after is not None and epoch >= args.stop_after and epoch < cfg.optim.epochs:
            log(f"stopped after epoch {epoch} (--stop-after); --resume continues")
            stopped = True
        elif deadline is not None and _all_any(time.monotonic() > deadline, world, device) \
                and epoch < cfg.optim.epochs:
            log(f"stopped by --max-minutes after epoch {epoch}; --resume continues")
            stopped = True
    interrupt.armed = False
    if tb is not None:
        tb.close()
    if world > 1:
        import torch.distributed as dist
        dist.barrier()
        dist.destroy_process_group()
    return {"epoch": epoch, "best": best, "val_mpjpe": val, "stopped": stopped, "out": str(out_dir),
            "interrupted": interrupt.asked and stopped}


def _kept(last_path: pathlib.Path) -> str:
    if last_path.is_file():
        return f"{last_path} (epoch {int(torch.load(last_path, weights_only=True)['epoch'])}) kept"
    return "no checkpoint was saved yet"


def _diverged(loss: float, epoch: int, k: int, step: int, last_path: pathlib.Path, main_rank: bool) -> str:
    what = f"the loss is {loss}" if not math.isfinite(loss) else "the gradient is not finite"
    return (f"epoch {epoch + 1} batch {k + 1} (step {step + 1}): {what}; stopped before it reached the weights, "
            f"{_kept(last_path) if main_rank else 'last.pt kept'} (try a lower optim.lr)")


def _reset_log(path: pathlib.Path, fields: list, done_epochs: int | None) -> None:
    """A new run's log.csv (header only), or a resumed run's: the rows of the ``done_epochs`` epochs
    its checkpoint holds, dropping any a killed run wrote after it (so no epoch appears twice)."""
    rows = []
    if done_epochs is not None and path.is_file():
        with open(path, newline="") as f:
            r = list(csv.reader(f))
        rows = [x for x in r[1:] if x and x[0].isdigit() and int(x[0]) <= done_epochs]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        w.writerows(rows)


def main(argv=None) -> int:
    """The command; Ctrl-C while training stops after the step in progress (exit 130)."""
    status = {}
    interrupt = _Interrupt()

    def go(args):
        status.update(run(args, interrupt=interrupt))
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, interrupt) if in_main else None
    try:
        rc = run_command(_parser(), go, argv)
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)
    return 130 if rc == 0 and status.get("interrupted") else rc


if __name__ == "__main__":
    sys.exit(main())
