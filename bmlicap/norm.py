"""The normalisation layer of a convolution stack, chosen by name.

``batch`` is BatchNorm (LiDARCap's, in PointNet++ and the ST-GCN): its running statistics lag the
weights early in training, so eval mode can score far worse than train mode at the same step.
``group`` (GroupNorm, up to 8 groups) and ``layer`` (GroupNorm with one group: every channel and
position of one sample) use only the sample's own statistics, so train and eval mode compute the
same function and a batch of one behaves like any other.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn

__all__ = ["NORMS", "check_norm", "norm2d", "recalibrate_batchnorm"]

NORMS = ("batch", "group", "layer")


def check_norm(kind: str, where: str = "norm") -> None:
    if kind not in NORMS:
        raise ValueError(f"{where} is {kind!r}, expected one of {NORMS}")


def norm2d(kind: str, channels: int, groups: int = 8) -> nn.Module:
    """A norm layer for (N, C, H, W) tensors: ``batch`` | ``group`` | ``layer``."""
    check_norm(kind)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "layer":
        return nn.GroupNorm(1, channels)
    return nn.GroupNorm(math.gcd(groups, channels), channels)  # the most groups <= 8 that divide C


@torch.no_grad()
def recalibrate_batchnorm(net: nn.Module, inputs) -> int:
    """Recompute every BatchNorm's running statistics of ``net`` as plain means over ``inputs``.

    ``inputs`` : an iterable of arguments for ``net`` (tensors, or tuples of them). Only the
    BatchNorm layers run in train mode (dropout and the rest stay in eval mode, so nothing random
    is drawn); the modes and momenta are restored. Early in training the running statistics (an
    exponential average, momentum 0.1) lag the weights, so eval mode can score twice as badly as
    the weights deserve; this makes eval mode match the current weights before validation.

    Returns the number of BatchNorm layers (0: nothing to do, ``inputs`` untouched).
    """
    bns = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats]
    if not bns:
        return 0
    modes = {m: m.training for m in net.modules()}
    momenta = [bn.momentum for bn in bns]
    try:
        net.eval()
        for bn in bns:
            bn.reset_running_stats()
            bn.momentum = None  # cumulative average over the passes
            bn.train()
        for x in inputs:
            net(*x) if isinstance(x, tuple) else net(x)
    finally:
        for bn, mom in zip(bns, momenta):
            bn.momentum = mom
        for m, was in modes.items():
            m.train(was)
    return len(bns)
