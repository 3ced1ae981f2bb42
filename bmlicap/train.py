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
  (1-based). Ctrl-C or SIGTERM: stop after the step in progress, saving ``last.pt`` there (exit
  130 or 143; a second signal stops at once), so ``--resume`` continues exactly.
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
from bmlicap.augment import Augment
from bmlicap.baselines import LiDARCap, mean_pose
from bmlicap.checkpoint import load_checkpoint, load_state_strict, save_checkpoint
from bmlicap.cli import RunError, check_out_dir, positive, run_command, sweep_temporaries
from bmlicap.configs import diff, from_dict, override, to_dict
from bmlicap.losses import bmlicap_loss, lidarcap_loss
from bmlicap.models import MODELS, build_model, model_joints
from bmlicap.norm import recalibrate_batchnorm
# The run configuration lives in bmlicap.runconfig; re-exported here, where callers first found it.
from bmlicap.runconfig import (OPTIMIZERS, PROTOCOL_NAMES, SCHEDULES, SELECTIONS, OptimConfig,  # noqa: F401
                               TrainConfig, config_from_flags, preset)
from simlidar.atomic import atomic_path

__all__ = ["OptimConfig", "TrainConfig", "preset", "parse_data_spec", "split_sequences", "keep_observed",
           "build_datasets", "model_joints", "validate", "run", "main"]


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
    return config_from_flags(args.model, args.config, args.overrides, args.epochs)


class _Interrupt:
    """The SIGINT and SIGTERM handler (see :func:`main`): while ``armed`` (the training loop)
    Ctrl-C or SIGTERM (a batch scheduler's stop or preemption) only sets ``asked``, so the loop
    stops after the current step with last.pt holding an exact place to resume from; before
    that, or on a second signal, it interrupts at once."""

    def __init__(self):
        self.asked, self.armed = False, False
        self.signum = signal.SIGINT

    def __call__(self, signum, frame):
        self.signum = signum
        if self.asked or not self.armed:
            raise KeyboardInterrupt
        self.asked = True

    @property
    def why(self) -> str:
        """How the stop was asked for, as the closing line names it."""
        return "terminated (SIGTERM)" if self.signum == signal.SIGTERM else "interrupted (Ctrl-C)"


@dataclass
class _Plan:
    """What a run trains: configuration, seed, data, and (resuming) the checkpoint it goes on from."""
    cfg: TrainConfig
    seed: int
    data_specs: list
    val_paths: list
    init_encoder: str | None
    resume: dict | None = None


def _check_flags(args) -> None:
    positive("--max-minutes", args.max_minutes)
    if args.seed is not None and not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed is {args.seed}, expected a whole number in [0, 2**63)")
    if args.stop_after is not None and not args.stop_after >= 1:
        raise ValueError(f"--stop-after is {args.stop_after}, expected an epoch >= 1")


def _new_plan(args, out_dir: pathlib.Path, last_path: pathlib.Path) -> _Plan:
    if last_path.exists():
        raise ValueError(f"--out {out_dir}: holds a run already (last.pt); pass --resume or another --out")
    if not args.data:
        raise ValueError("--data: give at least one dataset")
    return _Plan(_make_config(args), 0 if args.seed is None else args.seed,
                 [parse_data_spec(d) for d in args.data], list(args.val), args.init_encoder)


def _resumed_plan(args, last_path: pathlib.Path) -> _Plan:
    """The stored run of ``last_path``; flags given again must agree with it."""
    if not last_path.is_file():
        raise ValueError(f"--resume: {last_path} does not exist")
    ckpt = load_checkpoint(last_path, kind="train")
    plan = _Plan(from_dict(TrainConfig, ckpt["config"]), int(ckpt["seed"]), [tuple(x) for x in ckpt["data"]["train"]],
                 list(ckpt["data"]["val"]), ckpt["data"].get("init_encoder"), ckpt)
    # --config / --model name a whole configuration; --set / --epochs apply over the stored one
    again = _make_config(args) if (args.config or args.model) else override(plan.cfg, args.overrides)
    if args.epochs is not None:
        again = replace(again, optim=replace(again.optim, epochs=args.epochs))
    d = diff(to_dict(again), to_dict(plan.cfg))
    if d is not None:
        raise ValueError(f"--resume: the flags give another configuration than {last_path} (at {d!r})")
    if args.seed is not None and args.seed != plan.seed:
        raise ValueError(f"--resume: --seed {args.seed} but the run used seed {plan.seed}")
    if args.data and [list(parse_data_spec(d)) for d in args.data] != [list(x) for x in plan.data_specs]:
        raise ValueError(f"--resume: --data differs from the run's {[f'{p}:{r}' for p, r in plan.data_specs]}")
    if args.init_encoder is not None and args.init_encoder != plan.init_encoder:
        raise ValueError(f"--resume: --init-encoder {args.init_encoder} but the run started from {plan.init_encoder}")
    # the epoch's draw is split over ranks, so another world size would take other steps
    ran = int(ckpt.get("world_size", 1))
    if ran != int(os.environ.get("WORLD_SIZE", "1")):
        raise ValueError(f"--resume: the run used {ran} process(es), this is {os.environ.get('WORLD_SIZE', '1')}"
                         " (WORLD_SIZE); resume it with the same number")
    return plan


@dataclass
class _Progress:
    """Where a run is: the next epoch and batch in it, steps taken, the best score, and the running
    loss sums of the epoch in progress (``last.pt`` stores all of it)."""
    terms: tuple
    epoch: int = 0
    batch0: int = 0
    global_step: int = 0
    best: float = float("inf")
    sums: dict = field(default_factory=dict)
    count: int = 0

    def __post_init__(self):
        self.new_epoch()

    def new_epoch(self) -> None:
        self.sums, self.count = dict.fromkeys(("loss",) + self.terms, 0.0), 0

    def means(self) -> dict:
        return {key: v / max(self.count, 1) for key, v in self.sums.items()}


def parameter_groups(net: torch.nn.Module, o) -> list[dict]:
    """The optimiser's parameter groups: the temporal model at ``o.lr`` first (the rate logged), then,
    when ``o.shared_lr`` is set, the encoder and the IK at it, so that the parts all models share
    can train at one rate while a transformer needs a lower one."""
    if not o.shared_lr:
        return [{"params": list(net.parameters())}]
    shared = {id(p) for part in ("encoder", "ik") for p in getattr(net, part).parameters()}
    own = [p for p in net.parameters() if id(p) not in shared]
    return [{"params": own}, {"params": [p for p in net.parameters() if id(p) in shared], "lr": o.shared_lr}]


class _Trainer:
    """One run, in the stages :func:`run` calls in order: plan, process, data, model, restore,
    folder, then the epochs (train, validate and save, decide whether to stop)."""

    def __init__(self, args, log, interrupt: _Interrupt):
        self.args, self.log, self.interrupt = args, log, interrupt

    # -- stages ------------------------------------------------------------------------------

    def plan(self) -> None:
        """The configuration, seed and data of a new run, or the stored ones of a resumed run."""
        args = self.args
        _check_flags(args)
        self.out_dir = check_out_dir(args.out)
        self.last_path = self.out_dir / "last.pt"
        p = _resumed_plan(args, self.last_path) if args.resume else _new_plan(args, self.out_dir, self.last_path)
        self.p, self.cfg = p, p.cfg
        # a bad encoder file fails before the data are read
        self.enc_ckpt = load_checkpoint(p.init_encoder) if p.init_encoder and p.resume is None else None

    def process(self) -> None:
        """This process's rank and device (DDP under torchrun), and the run's seeds."""
        self.world, self.rank, self.device = _dist_setup(self.args.device)
        self.main_rank = self.rank == 0
        if not self.main_rank:
            self.log = lambda *a, **k: None  # noqa: E731
        torch.manual_seed(self.p.seed)
        random.seed(self.p.seed)

    def data(self) -> None:
        """Training and validation windows, the mixing sampler and the steps an epoch takes."""
        cfg, p = self.cfg, self.p
        self.train_set, ratios, self.val_set, train_seqs = build_datasets(cfg, p.data_specs, p.val_paths, p.seed,
                                                                          self.log)
        n_samples = cfg.samples_per_epoch or len(self.train_set)
        self.sampler = bdata.MixedSampler([len(q) for q in self.train_set.parts], ratios, n_samples, seed=p.seed)
        self.steps_per_epoch = math.ceil((n_samples // self.world) / cfg.optim.batch_size)
        # the trivial baseline evaluate scores: the training data's mean pose and shape
        self.mean_pose = mean_pose(torch.from_numpy(np.concatenate([s.pose for s in train_seqs])))
        self.mean_betas = torch.from_numpy(np.concatenate([s.betas for s in train_seqs]).mean(0))

    def model(self) -> None:
        """The network (its encoder from ``--init-encoder``), optimiser, schedules and AMP scaler."""
        from simlidar.body import load_body

        cfg, o = self.cfg, self.cfg.optim
        self.body = load_body()
        self.net = build_model(cfg.net).to(self.device)
        if self.p.init_encoder and self.p.resume is None:
            _load_encoder(self.net, self.p.init_encoder, self.enc_ckpt)
            self.log(f"encoder initialised from {self.p.init_encoder}")
        Opt = torch.optim.Adam if o.optimizer == "adam" else torch.optim.AdamW
        self.opt = Opt(parameter_groups(self.net, o), lr=o.lr, weight_decay=o.weight_decay)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, _schedule(o, self.steps_per_epoch))
        # LiDARCap steps ReduceLROnPlateau once an epoch on the training loss; the per-step
        # LambdaLR is then never stepped, so the two never fight over the rate
        self.plateau = (torch.optim.lr_scheduler.ReduceLROnPlateau(
            self.opt, "min", factor=o.plateau_factor, patience=o.plateau_patience,
            threshold=o.plateau_threshold, threshold_mode="rel", min_lr=o.min_lr)
            if o.schedule == "plateau" else None)
        self.amp = o.amp and self.device.type == "cuda"
        self.amp_dtype = torch.float16 if self.amp and not torch.cuda.is_bf16_supported() else torch.bfloat16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp and self.amp_dtype == torch.float16)

    def restore(self) -> None:
        """The resumed run's weights, optimiser, schedules, scaler, generators and place; then DDP."""
        self.at = at = _Progress(loss_terms(self.cfg))
        ckpt = self.p.resume
        if ckpt is not None:
            load_state_strict(self.net, ckpt["model"], f"{self.last_path}")
            self.opt.load_state_dict(ckpt["optimizer"])
            self.sched.load_state_dict(ckpt["scheduler"])
            if self.plateau is not None:
                self.plateau.load_state_dict(ckpt["plateau"])
            self.scaler.load_state_dict(ckpt["scaler"])
            at.epoch, at.batch0 = int(ckpt["epoch"]), int(ckpt["batch"])
            at.global_step, at.best = int(ckpt["global_step"]), float(ckpt["best"])
            rng = ckpt["rng"]
            torch.set_rng_state(rng["torch"])
            if self.device.type == "cuda" and rng.get("cuda") is not None:
                torch.cuda.set_rng_state(rng["cuda"][min(self.rank, len(rng["cuda"]) - 1)], self.device)
            random.setstate(rng["python"])
            if at.batch0:  # the running means of the epoch it stopped in
                at.sums, at.count = dict(ckpt["partial"]["sums"]), int(ckpt["partial"]["count"])
            self.log(f"resumed {self.last_path}: epoch {at.epoch + 1}, batch {at.batch0}, step {at.global_step}, "
                     f"best {at.best:.1f} mm")
        # after the restore: DDP starts every rank from rank 0's weights
        self.ddp = self.net
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP
            self.ddp = DDP(self.net, device_ids=[self.device.index] if self.device.type == "cuda" else None)

    def folder(self) -> None:
        """The run folder (main rank): temporaries swept, config.json, log.csv, TensorBoard."""
        p = self.p
        self.record = {"model": self.cfg.model, "seed": p.seed, "config": to_dict(self.cfg),
                       "data": {"train": [[q, r] for q, r in p.data_specs], "val": p.val_paths,
                                "init_encoder": p.init_encoder},
                       "world_size": self.world, "device": str(self.device), "torch": torch.__version__,
                       "argv": sys.argv}
        self.tb = None
        self.log_path = self.out_dir / "log.csv"
        if not self.main_rank:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        sweep_temporaries(self.out_dir)  # what a killed run's writers left
        if p.resume is None:
            with atomic_path(self.out_dir / "config.json") as tmp:
                tmp.write_text(json.dumps(self.record, indent=2) + "\n")
        fields = ["epoch", "step", "lr", "loss", *self.at.terms, "val_mpjpe_mm", "minutes"]
        _reset_log(self.log_path, fields, None if p.resume is None else self.at.epoch)
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(self.out_dir / "tb"))
        except Exception:  # noqa: BLE001  (tensorboard not installed: the CSV log is enough)
            self.tb = None

    def train(self) -> None:
        """The epochs, until the last one or a stop (--max-minutes, --stop-after, Ctrl-C)."""
        self.t0 = time.monotonic()
        self.deadline = None if self.args.max_minutes is None else self.t0 + 60.0 * self.args.max_minutes
        self.stopped = False
        self.val = float("nan")
        self.interrupt.armed = True
        at, epochs = self.at, self.cfg.optim.epochs
        self.log(f"training: {self.steps_per_epoch} steps per epoch, epochs {at.epoch + 1}..{epochs}")
        self.net.train()
        while at.epoch < epochs and not self.stopped:
            batches = self._epoch_batches()
            if self._train_epoch(batches):  # stopped mid-epoch: the place is kept, no validation
                self._save(self.last_path, at.epoch, at.batch0, float("nan"))
                why = self.interrupt.why if self.interrupt.asked else "stopped by --max-minutes"
                if self.main_rank:
                    print(f"{why} in epoch {at.epoch + 1} after batch {at.batch0}; {self.last_path} saved, "
                          "--resume continues", file=sys.stderr if self.interrupt.asked else sys.stdout)
                break
            at.batch0 = 0
            at.epoch += 1
            self._end_epoch(batches)
            self.stopped = self._stop_between_epochs()
        self.interrupt.armed = False

    def finish(self) -> dict:
        if self.tb is not None:
            self.tb.close()
        if self.world > 1:
            import torch.distributed as dist
            dist.barrier()
            dist.destroy_process_group()
        return {"epoch": self.at.epoch, "best": self.at.best, "val_mpjpe": self.val, "stopped": self.stopped,
                "out": str(self.out_dir), "interrupted": self.interrupt.asked and self.stopped}

    # -- inside the epochs -------------------------------------------------------------------

    def _epoch_batches(self) -> list:
        """This rank's batches of the epoch's draw (window indices)."""
        self.sampler.set_epoch(self.at.epoch)
        self.train_set.set_epoch(self.at.epoch)
        idx = list(self.sampler)
        idx = idx[:len(idx) - len(idx) % self.world][self.rank::self.world]  # every rank takes as many steps
        B = self.cfg.optim.batch_size
        return [idx[a:a + B] for a in range(0, len(idx), B)]

    def _train_epoch(self, batches: list) -> bool:
        """The epoch's steps from ``at.batch0`` on; True when a stop came before its last step."""
        from tqdm import tqdm

        at, cfg, device = self.at, self.cfg, self.device
        if at.batch0 == 0:
            at.new_epoch()
        bar = tqdm(total=len(batches), initial=at.batch0, desc=f"epoch {at.epoch + 1}/{cfg.optim.epochs}",
                   disable=True if (self.args.quiet or not self.main_rank) else None, leave=False)
        try:
            for k in range(at.batch0, len(batches)):
                self._step(batches[k], k)
                bar.update(1)
                bar.set_postfix(loss=f"{at.sums['loss'] / at.count:.4f}")
                over = (self.deadline is not None and time.monotonic() > self.deadline)
                if _all_any(over or self.interrupt.asked, self.world, device) and k + 1 < len(batches):
                    self.stopped = True
                    at.batch0 = k + 1
                    return True
            return False
        finally:
            bar.close()

    def _step(self, batch: list, k: int) -> None:
        """One optimiser step on the windows ``batch`` (the epoch's k-th)."""
        at, cfg, device, opt, scaler = self.at, self.cfg, self.device, self.opt, self.scaler
        b = bdata.collate([self.train_set.window(i) for i in batch])
        with torch.autocast(device.type, dtype=self.amp_dtype, enabled=self.amp):
            out = self.ddp(b["points"].to(device, non_blocking=True))
        gt = {key: b[key].to(device) for key in ("pose", "betas", "joints")}
        loss, terms = compute_loss(self.net, out, gt, cfg, self.body)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        grad_norm = None
        if cfg.optim.clip_grad > 0:
            scaler.unscale_(opt)
            grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), cfg.optim.clip_grad)
        # Stop before a non-finite step reaches the weights (the float16 scaler skips its own
        # overflowing steps, so only its loss is checked).
        bad = not math.isfinite(loss.item()) or (
            grad_norm is not None and not scaler.is_enabled() and not math.isfinite(grad_norm.item()))
        if _all_any(bad, self.world, device):
            raise RunError(_diverged(loss.item(), at.epoch, k, at.global_step, self.last_path, self.main_rank))
        scaler.step(opt)
        scaler.update()
        if self.plateau is None:  # LambdaLR would reset the rate ReduceLROnPlateau lowered
            self.sched.step()
        at.global_step += 1
        at.sums["loss"] += loss.item()
        for key, v in terms.items():
            at.sums[key] += v.item()
        at.count += 1

    def _end_epoch(self, batches: list) -> None:
        """After a whole epoch: BatchNorm recalibration, validation, the log row, best.pt and last.pt."""
        at, cfg, world, device = self.at, self.cfg, self.world, self.device
        if self.main_rank and cfg.bn_recalibration:
            recalibrate_batchnorm(self.net, (bdata.collate([self.train_set.window(i) for i in bb])["points"].to(device)
                                             for bb in batches[:cfg.bn_recalibration]))
        val = validate(self.net, self.val_set, cfg.optim.batch_size, device, self.body) if self.main_rank \
            else float("nan")
        self.val = val = _broadcast_float(val, world, device)
        if len(self.val_set) and not math.isfinite(val):
            raise RunError(f"epoch {at.epoch}: the validation MPJPE is {val} (the model's output is not finite); "
                           f"stopped, {_kept(self.last_path)}")
        minutes = (time.monotonic() - self.t0) / 60.0
        if self.plateau is not None:  # every rank steps it alike: the loss is the same mean on each
            self.plateau.step(_broadcast_float(at.sums["loss"] / max(at.count, 1), world, device))
        if not self.main_rank:
            return
        means = at.means()
        lr = self.opt.param_groups[0]["lr"]
        with open(self.log_path, "a", newline="") as f:
            csv.writer(f).writerow([at.epoch, at.global_step, lr, means["loss"], *(means[t] for t in at.terms),
                                    val, round(minutes, 3)])
        if self.tb is not None:
            for key, v in means.items():
                self.tb.add_scalar(f"train/{key}", v, at.global_step)
            self.tb.add_scalar("val/mpjpe_mm", val, at.global_step)
            self.tb.add_scalar("lr", lr, at.global_step)
        score = means["loss"] if cfg.select == "train_loss" else val
        best_unit = "(training loss)" if cfg.select == "train_loss" else "mm"
        improved = math.isfinite(score) and score < at.best
        # without validation windows, best is the last; a non-finite score never replaces a best
        if improved or (cfg.select != "train_loss" and len(self.val_set) == 0):
            at.best = score if improved else at.best
            self._save(self.out_dir / "best.pt", at.epoch, 0, val)
        self._save(self.last_path, at.epoch, 0, val)
        parts = " ".join(f"{t} {means[t]:.5f}" for t in at.terms)
        self.log(f"epoch {at.epoch}/{cfg.optim.epochs}  loss {means['loss']:.4f} ({parts})  val MPJPE {val:.1f} mm  "
                 f"best {at.best:.4g} {best_unit}  {minutes:.1f} min")

    def _stop_between_epochs(self) -> bool:
        """Whether Ctrl-C, --stop-after or --max-minutes ends the run after this epoch (not the last)."""
        epoch, world, device = self.at.epoch, self.world, self.device
        if _all_any(self.interrupt.asked, world, device) and epoch < self.cfg.optim.epochs:
            if self.main_rank:
                print(f"{self.interrupt.why} after epoch {epoch}; {self.last_path} saved, --resume continues",
                      file=sys.stderr)
            return True
        if self.args.stop_after is not None and epoch >= self.args.stop_after and epoch < self.cfg.optim.epochs:
            self.log(f"stopped after epoch {epoch} (--stop-after); --resume continues")
            return True
        if self.deadline is not None and _all_any(time.monotonic() > self.deadline, world, device) \
                and epoch < self.cfg.optim.epochs:
            self.log(f"stopped by --max-minutes after epoch {epoch}; --resume continues")
            return True
        return False

    def _save(self, path, epoch: int, batch: int, val: float) -> None:
        """A checkpoint of everything ``--resume`` needs to go on exactly (main rank only)."""
        if not self.main_rank:
            return
        at, device = self.at, self.device
        cuda_states = [torch.cuda.get_rng_state(device)] if device.type == "cuda" else None
        save_checkpoint(path, {
            "kind": "train", "model_name": self.cfg.model, "config": to_dict(self.cfg), "seed": self.p.seed,
            "data": self.record["data"], "model": self.net.state_dict(), "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "plateau": self.plateau.state_dict() if self.plateau is not None else None,
            "scaler": self.scaler.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "cuda": cuda_states, "python": random.getstate()},
            "epoch": epoch, "batch": batch, "global_step": at.global_step, "world_size": self.world,
            "best": at.best, "val_mpjpe": val,
            "mean_pose": self.mean_pose, "mean_betas": self.mean_betas,
            "partial": {"sums": dict(at.sums), "count": at.count}})


def run(args, log=print, interrupt: _Interrupt | None = None) -> dict:
    """Train as the command line ``args`` say; returns a summary (epoch reached, best, last validation
    MPJPE, whether it stopped early or was interrupted, the run folder)."""
    t = _Trainer(args, log, interrupt if interrupt is not None else _Interrupt())
    t.plan()
    t.process()
    t.data()
    t.model()
    t.restore()
    t.folder()
    t.train()
    return t.finish()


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
    """The command; Ctrl-C or SIGTERM while training stops after the step in progress (exit 130
    or 143)."""
    status = {}
    interrupt = _Interrupt()

    def go(args):
        status.update(run(args, interrupt=interrupt))
    in_main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, interrupt) for s in stops} if in_main else {}
    try:
        rc = run_command(_parser(), go, argv)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    stopped_by_signal = (rc == 0 and status.get("interrupted")) or rc == 130
    return 128 + int(interrupt.signum) if stopped_by_signal else rc


if __name__ == "__main__":
    sys.exit(main())

