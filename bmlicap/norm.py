"""The normalisation layer of a convolution stack, chosen by name.

``batch`` is BatchNorm (LiDARCap's, in PointNet++ and the ST-GCN): its running statistics lag the
weights early in training, so eval mode can score far worse than train mode at the same step.
``group`` (GroupNorm, up to 8 groups) and ``layer`` (GroupNorm with one group: every channel and
position of one sample) use only the sample's own statistics, so train and eval mode compute the
same function and a batch of one behaves like any other.
"""
from __future__ import annotations

import math

import torch.nn as nn

__all__ = ["NORMS", "check_norm", "norm2d"]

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
