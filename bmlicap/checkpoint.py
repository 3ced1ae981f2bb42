"""Checkpoint files: atomic saves, safe loads, one clear line when a file does not fit.

A checkpoint is a dict of tensors and plain data (configs as dicts and lists, no pickled
classes), so ``torch.load(path, weights_only=True)`` reads it. Keys every file has:
``format`` ("bmlicap-checkpoint"), ``version``, ``kind`` ("train" or "encoder").

Train checkpoints (``bmlicap.train``): ``model_name``, ``config`` (the whole TrainConfig as a
dict), ``seed``, ``data`` (the data specs), ``model`` (state dict), ``optimizer``,
``scheduler``, ``scaler``, ``rng`` (torch and CUDA generator states), ``epoch`` and ``batch``
(where training stands: ``batch`` batches of epoch ``epoch`` are done), ``global_step``,
``world_size`` (processes that trained it), ``best`` (best validation MPJPE, mm), ``val_mpjpe``
(this one's), ``mean_pose`` (24, 3) axis-angle and ``mean_betas`` (10,) of the training frames
(the trivial baseline), ``partial`` (the running loss sums of an unfinished epoch).

Encoder checkpoints (``bmlicap.pretrain``): ``encoder_config`` (a PointNet2Config dict) and
``encoder`` (the PointNet2Encoder's state dict).
"""
from __future__ import annotations

import os
import pathlib

import torch

from simlidar.atomic import atomic_path

__all__ = ["FORMAT", "VERSION", "save_checkpoint", "load_checkpoint", "load_state_strict"]

FORMAT = "bmlicap-checkpoint"
VERSION = 1
# The keys each kind must hold (the module docstring's lists), checked on load so a damaged
# file is one line rather than a KeyError deep in a command.
REQUIRED = {"train": ("config", "seed", "data", "model", "optimizer", "scheduler", "scaler", "rng", "epoch",
                      "batch", "global_step", "best", "mean_pose", "mean_betas"),
            "encoder": ("encoder_config", "encoder")}
STATE_KEYS = {"train": ("model", "optimizer"), "encoder": ("encoder",)}


def save_checkpoint(path: str | os.PathLike, payload: dict) -> pathlib.Path:
    """Write ``payload`` (with format and version added) to ``path`` atomically
    (``simlidar.atomic.atomic_path``: pid-tagged temp file, fsync, rename), so a reader never
    sees half a checkpoint."""
    path = pathlib.Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save({"format": FORMAT, "version": VERSION, **payload}, f)
    return path


def load_checkpoint(path: str | os.PathLike, kind: str | None = None, map_location="cpu") -> dict:
    """Load a checkpoint with ``weights_only=True``; ValueError (one line, naming the file) when it
    is missing, unreadable, not a bmlicap checkpoint, or not of ``kind``."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001  (torch raises many types for a foreign or torn file)
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{path}: not a readable checkpoint ({first})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(f"{path}: not a bmlicap checkpoint (no format={FORMAT!r})")
    if ckpt.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {ckpt.get('version')!r}, this code reads {VERSION}")
    if kind is not None and ckpt.get("kind") != kind:
        raise ValueError(f"{path}: a {ckpt.get('kind')!r} checkpoint, expected a {kind!r} one")
    missing = [k for k in REQUIRED.get(ckpt.get("kind"), ()) if k not in ckpt]
    if missing:
        raise ValueError(f"{path}: a {ckpt.get('kind')!r} checkpoint without {', '.join(map(repr, missing))} "
                         "(damaged or not written by bmlicap)")
    for k in STATE_KEYS.get(ckpt.get("kind"), ()):
        if not isinstance(ckpt[k], dict):
            raise ValueError(f"{path}: {k!r} is a {type(ckpt[k]).__name__}, expected a state dict")
    return ckpt


def load_state_strict(module: torch.nn.Module, state: dict, what: str) -> None:
    """``module.load_state_dict(state)`` that fails with one line saying how they differ."""
    own = module.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
        if shapes:
            k = shapes[0]
            parts.append(f"{len(shapes)} of another shape (e.g. {k}: {tuple(state[k].shape)} vs "
                         f"{tuple(own[k].shape)})")
        raise ValueError(f"{what} does not match the model: " + ", ".join(parts))
    module.load_state_dict(state)
