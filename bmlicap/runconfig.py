"""A training run's configuration, and the model a run's checkpoint holds.

- :class:`TrainConfig` (with :class:`OptimConfig`): everything a run depends on besides its data
  paths and seed; :func:`preset` gives the named ones, :func:`config_from_flags` the one a
  command line asks for (a name or a YAML file, then ``--set`` overrides and ``--epochs``).
- :func:`load_model`: the network of a training checkpoint, in eval mode, with its configuration.

``bmlicap.train`` runs a configuration; ``bmlicap.evaluate`` and ``bmlicap.infer`` load what a run
saved. Neither of those needs the trainer.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch

from bmlicap import data as bdata
from bmlicap.augment import AugmentConfig
from bmlicap.baselines import LiDARCapConfig
from bmlicap.checkpoint import load_checkpoint, load_state_strict
from bmlicap.configs import from_dict, load_yaml, override, to_dict
from bmlicap.configs.presets import PROTOCOLS, protocol
from bmlicap.losses import BMLiCapLossConfig, LossConfig
from bmlicap.model import BMLiCapConfig
from bmlicap.models import MODELS, SIZES, build_model, make_config

__all__ = ["SCHEDULES", "OPTIMIZERS", "SELECTIONS", "PROTOCOL_NAMES", "OptimConfig", "TrainConfig", "preset",
           "config_from_flags", "load_model"]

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
    shared_lr : the learning rate of the parts every model of the registry shares, the PointNet++
        encoder and the ST-GCN IK (0: ``lr``); the rest (the temporal model) keeps ``lr``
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
    shared_lr: float = 0.0

    def __post_init__(self):
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optim.optimizer is {self.optimizer!r}, expected one of {OPTIMIZERS}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"optim.schedule is {self.schedule!r}, expected one of {SCHEDULES}")
        if self.batch_size < 1 or self.epochs < 1:
            raise ValueError(f"optim.batch_size {self.batch_size} and optim.epochs {self.epochs} must be >= 1")
        if not self.lr > 0:
            raise ValueError(f"optim.lr is {self.lr}, expected > 0")
        if not self.shared_lr >= 0:
            raise ValueError(f"optim.shared_lr is {self.shared_lr}, expected > 0 (or 0: lr)")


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
    as the baselines, but its temporal model at lr 3e-4; paper and paper32 (32-frame windows) as section 4.1 (AdamW,
    lr 2.5e-4, 50 epochs).
    """
    if size in PROTOCOLS:
        base, raw = protocol(size, LiDARCapConfig)

        return from_dict(TrainConfig, _merge(to_dict(preset(model, base)), {**raw, "size": size}))
    net = make_config(model, size)
    if model == "bmlicap":
        loss = BMLiCapLossConfig()
        if size == "small":
            # The temporal model at 3e-4, the encoder and IK at the baselines' 1e-3. With everything at
            # 1e-3 the small TMT's validation error fell for two epochs, then jumped above the trivial
            # pose's for good (the studies' quick runs of 2026-12-18); with everything at 3e-4 the IK
            # lagged (benchmark quick data, 80 steps: validation 277 mm, Accel 170 after the IK
            # against 32 before it); split, 263 mm (1e-3 for all: 266). The paper trains at 2.5e-4.
            return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(16, 4, 256), loss=loss,
                               optim=OptimConfig(lr=3e-4, shared_lr=1e-3, weight_decay=1e-4, batch_size=8, epochs=30,
                                                 warmup_steps=20))
        return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(net.frames, None, 512),
                           loss=loss, optim=OptimConfig(lr=2.5e-4, weight_decay=1e-4, batch_size=8, epochs=50))
    if size == "paper":
        return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(16, None, 512),
                           optim=OptimConfig(lr=1e-4, weight_decay=1e-4, batch_size=8, epochs=200))
    return TrainConfig(model=model, size=size, net=net, window=bdata.WindowConfig(16, 4, 256),
                       optim=OptimConfig(lr=1e-3, weight_decay=1e-4, batch_size=8, epochs=30, warmup_steps=20))


def _merge(a: dict, b: dict) -> dict:
    """``b`` laid over ``a``, nested mappings merged key by key (in place; returns ``a``)."""
    for k, v in b.items():
        a[k] = _merge(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
    return a


def config_from_flags(model: str | None, config: str | None, overrides=(), epochs: int | None = None) -> TrainConfig:
    """The configuration a command line names: ``--model`` (default lidarcap), ``--config`` (a preset
    name, default small, or a YAML file laid over its model's and size's preset), then the ``--set``
    overrides and ``--epochs``. ValueError on a contradiction or a bad field."""
    name = config or "small"
    if name in SIZES or name in PROTOCOLS:
        cfg = preset(model or "lidarcap", name)
    else:
        raw = load_yaml(name)
        base = to_dict(preset(raw.get("model", model or "lidarcap"), raw.get("size", "small")))
        cfg = from_dict(TrainConfig, _merge(base, raw))
        if model and cfg.model != model:
            raise ValueError(f"--model {model} but {name} says model {cfg.model!r}")
    if overrides:
        cfg = override(cfg, list(overrides))
    if epochs is not None:
        cfg = replace(cfg, optim=replace(cfg.optim, epochs=epochs))
    if cfg.net.ik.feature_dim not in (0, cfg.net.encoder.out_features):
        raise ValueError("net.ik.feature_dim must equal the encoder's output width, or be 0 (joints only)")
    return cfg


def load_model(path, device="cpu") -> tuple[torch.nn.Module, TrainConfig, dict]:
    """(network in eval mode, its TrainConfig, the checkpoint dict) from a training checkpoint."""
    ckpt = load_checkpoint(path, kind="train")
    try:
        cfg = from_dict(TrainConfig, ckpt["config"])
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path}: its configuration does not fit this code ({e})") from None
    net = build_model(cfg.net)
    load_state_strict(net, ckpt["model"], str(path))
    bad = [k for k, v in ckpt["model"].items() if torch.is_tensor(v) and v.is_floating_point()
           and not torch.isfinite(v).all()]
    if bad:
        raise ValueError(f"{path}: the model's weights hold NaN or inf ({len(bad)} tensors, e.g. {bad[0]}); "
                         "the run diverged before it was saved")
    return net.to(device).eval(), cfg, ckpt
