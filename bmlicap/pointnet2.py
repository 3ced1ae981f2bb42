"""PointNet++ (Qi et al. 2017) in plain PyTorch: farthest-point sampling, ball query, grouping,
set abstraction, and the per-frame encoder LiDARCap uses (REFERENCE.md section 3).

No compiled extension: every op is batched tensor code that runs on the CPU and on CUDA alike.
Each fast op has a plain loop twin (``*_naive``) that the tests compare it against.

Semantics follow the reference CUDA ops that LiDARCap was trained with:

- :func:`farthest_point_sample` starts from point 0 (or a given start per cloud) and repeatedly
  takes the point farthest from those already chosen; ties go to the lowest index.
- :func:`ball_query` returns, for each centre, the first ``nsample`` point indices (in index
  order) within ``radius``; when fewer exist the first one found fills the remaining slots.
  A centre with no neighbour at all gets index 0 everywhere and ``count`` 0.
- Grouped coordinates are relative to their centre and not divided by the radius.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from bmlicap.norm import check_norm, norm2d

__all__ = [
    "farthest_point_sample", "farthest_point_sample_naive", "BallQuery", "ball_query",
    "ball_query_naive", "gather_points", "SAConfig", "PointNet2Config", "SetAbstraction",
    "GlobalSetAbstraction", "PointNet2Encoder", "apply_shared_mlp",
]


def _check_xyz(xyz: torch.Tensor, name: str = "xyz") -> None:
    if not isinstance(xyz, torch.Tensor) or xyz.ndim != 3 or xyz.shape[-1] != 3:
        shape = tuple(xyz.shape) if isinstance(xyz, torch.Tensor) else type(xyz).__name__
        raise ValueError(f"{name} has shape {shape}, expected a (B, N, 3) tensor")


# ----------------------------------------------------------------------------- sampling

@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, npoint: int, start: torch.Tensor | None = None) -> torch.Tensor:
    """Farthest-point sampling, batched.

    Parameters
    ----------
    xyz : (B, N, 3) float, metres
    npoint : number of points to pick, 1 <= npoint <= N
    start : (B,) int64, optional: the first index per cloud (default 0)

    Returns
    -------
    (B, npoint) int64 indices into N; the i-th is the point farthest (Euclidean) from the
    first i picks.
    """
    _check_xyz(xyz)
    B, N, _ = xyz.shape
    if not 1 <= npoint <= N:
        raise ValueError(f"npoint is {npoint}, expected 1 <= npoint <= N = {N}")
    far = (torch.zeros(B, dtype=torch.long, device=xyz.device) if start is None
           else start.to(device=xyz.device, dtype=torch.long))
    if far.shape != (B,) or bool(((far < 0) | (far >= N)).any()):
        raise ValueError(f"start has shape {tuple(far.shape)} or values outside [0, {N}); expected (B,) = ({B},)")
    if xyz.device.type == "cpu":
        return torch.from_numpy(_fps_numpy(xyz.detach().numpy(), npoint, far.numpy()))
    return _fps_torch(xyz, npoint, far)


def _fps_torch(xyz: torch.Tensor, npoint: int, far: torch.Tensor) -> torch.Tensor:
    """The accelerator route of :func:`farthest_point_sample`; ``far`` (B,) the first picks."""
    B, N, _ = xyz.shape
    idx = torch.empty(B, npoint, dtype=torch.long, device=xyz.device)
    coords = [xyz[..., c].contiguous() for c in range(3)]  # (B, N) each
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    for i in range(npoint):
        idx[:, i] = far
        dist = torch.minimum(dist, _squared_distance_to(coords, lambda c: c.gather(1, far[:, None])))
        far = dist.argmax(-1)  # first maximum: ties go to the lowest index
    return idx


def _squared_distance_to(coords, pick):
    """(x - x_c)^2 + (y - y_c)^2 + (z - z_c)^2 in that order, for (B, N) coordinate arrays and the
    centre's coordinates ``pick(c)`` (B, 1). One summation order for the torch and numpy routes, so
    they pick the same indices bit for bit."""
    d = None
    for c in coords:
        e = c - pick(c)
        e = e * e
        d = e if d is None else d + e
    return d


def _fps_numpy(xyz: np.ndarray, npoint: int, start: np.ndarray) -> np.ndarray:
    """The CPU route of :func:`farthest_point_sample`: the same arithmetic in numpy, whose per-call
    cost is a few microseconds where torch's is tens; the loop runs ``npoint`` small steps, so the
    dispatch is the whole cost (3-4x faster at the small configuration's 16 x 256 points)."""
    B, N, _ = xyz.shape
    coords = [np.ascontiguousarray(xyz[..., c]) for c in range(3)]  # (B, N) each
    rows = np.arange(B)
    idx = np.empty((B, npoint), np.int64)
    dist = np.full((B, N), np.inf, xyz.dtype)
    far = start.astype(np.int64)
    for i in range(npoint):
        idx[:, i] = far
        np.minimum(dist, _squared_distance_to(coords, lambda c: c[rows, far][:, None]), out=dist)
        far = dist.argmax(-1)  # first maximum, as torch's
    return idx


def farthest_point_sample_naive(xyz: torch.Tensor, npoint: int, start: torch.Tensor | None = None) -> torch.Tensor:
    """The obviously right twin of :func:`farthest_point_sample`: Python loops, one cloud at a time."""
    B, N, _ = xyz.shape
    out = torch.empty(B, npoint, dtype=torch.long)
    for b in range(B):
        pts = xyz[b].tolist()
        chosen = [0 if start is None else int(start[b])]
        while len(chosen) < npoint:
            best, best_d = -1, -1.0
            for j in range(N):
                d = min(sum((pts[j][c] - pts[k][c]) ** 2 for c in range(3)) for k in chosen)
                if d > best_d:
                    best, best_d = j, d
            chosen.append(best)
        out[b] = torch.tensor(chosen)
    return out


# ----------------------------------------------------------------------------- ball query

class BallQuery(NamedTuple):
    idx: torch.Tensor    # (B, S, K) int64 indices into N
    count: torch.Tensor  # (B, S) int64: how many of the K are distinct real neighbours


@torch.no_grad()
def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, nsample: int) -> BallQuery:
    """Neighbours within a radius, the first ``nsample`` in index order, padded with the first.

    Parameters
    ----------
    xyz : (B, N, 3) float, metres: the points searched
    centres : (B, S, 3) float, metres
    radius : metres, > 0; a point at distance < radius is a neighbour
    nsample : K, the slots per centre

    Returns
    -------
    BallQuery(idx (B, S, K) int64, count (B, S) int64)
    """
    _check_xyz(xyz)
    _check_xyz(centres, "centres")
    if centres.shape[0] != xyz.shape[0]:
        raise ValueError(f"centres has batch {centres.shape[0]}, expected xyz's {xyz.shape[0]}")
    if not radius > 0:
        raise ValueError(f"radius is {radius}, expected > 0 metres")
    if nsample < 1:
        raise ValueError(f"nsample is {nsample}, expected >= 1")
    B, N, _ = xyz.shape
    # Explicit differences rather than cdist's matmul form, whose cancellation error would move
    # points across the radius.
    d2 = ((centres[:, :, None] - xyz[:, None]) ** 2).sum(-1)  # (B, S, N)
    inside = d2 < radius * radius
    # Rank neighbours by index, non-neighbours after all of them; the K smallest ranks are the
    # first K neighbours in index order (the reference CUDA op's scan order).
    ar = torch.arange(N, device=xyz.device)
    rank = torch.where(inside, ar, N + ar)  # (B, S, N)
    k = min(nsample, N)
    first = rank.topk(k, dim=-1, largest=False, sorted=True).values  # (B, S, k)
    count = inside.sum(-1).clamp_max(nsample)  # (B, S)
    first = torch.where(first >= N, N, first)  # mark the non-neighbours
    fill = torch.where(first[..., :1] < N, first[..., :1], 0)  # (B, S, 1)
    idx = torch.where(first < N, first, fill)
    if k < nsample:
        idx = torch.cat((idx, fill.expand(-1, -1, nsample - k)), -1)
    return BallQuery(idx, count)


def ball_query_naive(xyz: torch.Tensor, centres: torch.Tensor, radius: float, nsample: int) -> BallQuery:
    """The loop twin of :func:`ball_query`."""
    B, N, _ = xyz.shape
    S = centres.shape[1]
    idx = torch.zeros(B, S, nsample, dtype=torch.long)
    count = torch.zeros(B, S, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            found = []
            for j in range(N):
                if float(((xyz[b, j] - centres[b, s]) ** 2).sum()) < radius * radius:
                    found.append(j)
                    if len(found) == nsample:
                        break
            count[b, s] = len(found)
            row = found + [found[0] if found else 0] * (nsample - len(found))
            idx[b, s] = torch.tensor(row)
    return BallQuery(idx, count)


def gather_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Pick rows of per-point data.

    Parameters
    ----------
    points : (B, N, C)
    idx : (B, ...) int64 indices into N

    Returns
    -------
    (B, ..., C)
    """
    B, N, C = points.shape
    flat = idx.reshape(B, -1)  # (B, M)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, C))  # (B, M, C)
    return out.reshape(idx.shape + (C,))


# ----------------------------------------------------------------------------- layers

@dataclass(frozen=True)
class SAConfig:
    """One set-abstraction level: ``npoint`` centres, ``nsample`` neighbours within ``radius`` (m)."""
    npoint: int
    radius: float
    nsample: int
    mlp: tuple[int, ...]


@dataclass(frozen=True)
class PointNet2Config:
    """The encoder: set-abstraction levels, then a global level (MLP over all, max-pooled).

    The default is LiDARCap's: SA(256, 0.2, 32, 64-64-128), SA(128, 0.4, 32, 128-128-256),
    global SA(256-512-1024), so each frame becomes a 1024-d feature.
    """
    levels: tuple[SAConfig, ...] = (SAConfig(256, 0.2, 32, (64, 64, 128)),
                                    SAConfig(128, 0.4, 32, (128, 128, 256)))
    global_mlp: tuple[int, ...] = (256, 512, 1024)
    in_features: int = 0  # per-point channels besides xyz (0: xyz only)
    norm: str = "batch"   # "batch" (LiDARCap's) | "group" | "layer": see bmlicap.norm

    def __post_init__(self):
        check_norm(self.norm, "encoder.norm")

    @property
    def out_features(self) -> int:
        return self.global_mlp[-1]

    def scaled(self, width: float) -> "PointNet2Config":
        """The same geometry with every MLP's width multiplied by ``width`` (e.g. 0.25)."""
        if not width > 0:
            raise ValueError(f"width is {width}, expected > 0")
        w = lambda c: max(1, int(round(c * width)))  # noqa: E731
        return replace(self, levels=tuple(replace(l, mlp=tuple(map(w, l.mlp))) for l in self.levels),
                       global_mlp=tuple(map(w, self.global_mlp)))


def _shared_mlp(channels: Sequence[int], norm: str = "batch") -> nn.Sequential:
    """1x1 convolutions with a norm layer (``bmlicap.norm``) and ReLU, shared by every point (and
    neighbour). GroupNorm normalises each cloud (each frame) over its own points. Run it with
    :func:`apply_shared_mlp`, not as a module."""
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:]):
        layers += [nn.Conv2d(c_in, c_out, 1, bias=False), norm2d(norm, c_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def apply_shared_mlp(mlp: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """A :func:`_shared_mlp` on channels-last input: (B, S, K, C_in) -> (B, S, K, C_out).

    The same function as ``mlp(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)`` (a test holds it to
    float tolerance, in train and eval mode, gradients too), computed faster on the CPU. The
    permuted view is NCHW in channels-last memory, which mkldnn's convolutions and the norm layers
    keep; so the result comes back as a contiguous (B, S, K, C) and the max-pool over the K
    neighbours that follows reduces over a middle axis, 20x faster than over the last axis of a
    channels-last NCHW tensor. In eval mode a BatchNorm is folded into the convolution.
    """
    x = x.permute(0, 3, 1, 2)  # (B, C_in, S, K), channels-last memory
    mods = list(mlp)
    for conv, norm in zip(mods[0::3], mods[1::3]):
        if isinstance(norm, nn.BatchNorm2d) and not norm.training and norm.running_var is not None:
            scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
            x = F.conv2d(x, conv.weight * scale[:, None, None, None], norm.bias - norm.running_mean * scale)
        else:
            x = norm(conv(x))
        # In place when nothing is recorded (a fresh buffer costs page faults as large as the ReLU).
        x = F.relu(x) if torch.is_grad_enabled() else x.relu_()
    return x.permute(0, 2, 3, 1)


class SetAbstraction(nn.Module):
    """FPS centres, ball-query neighbourhoods, a shared MLP on (relative xyz, features), max-pool."""

    def __init__(self, cfg: SAConfig, in_features: int, norm: str = "batch"):
        super().__init__()
        self.cfg = cfg
        self.mlp = _shared_mlp((in_features + 3,) + tuple(cfg.mlp), norm)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3), feats (B, N, C) or None -> centres (B, S, 3), feats (B, S, C')."""
        B, N, _ = xyz.shape
        S, K = self.cfg.npoint, self.cfg.nsample
        centre_idx = farthest_point_sample(xyz, min(S, N))  # (B, S)
        centres = gather_points(xyz, centre_idx)  # (B, S, 3)
        nb = ball_query(xyz, centres, self.cfg.radius, K).idx  # (B, S, K)
        grouped = gather_points(xyz, nb) - centres[:, :, None]  # (B, S, K, 3) relative
        if feats is not None:
            grouped = torch.cat((grouped, gather_points(feats, nb)), -1)  # (B, S, K, 3+C)
        return centres, apply_shared_mlp(self.mlp, grouped).amax(2)  # (B, S, C')


class GlobalSetAbstraction(nn.Module):
    """The last level: one group holding every point, absolute xyz with the features."""

    def __init__(self, mlp: Sequence[int], in_features: int, norm: str = "batch"):
        super().__init__()
        self.mlp = _shared_mlp((in_features + 3,) + tuple(mlp), norm)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None) -> torch.Tensor:
        """xyz (B, N, 3), feats (B, N, C) or None -> (B, C')."""
        x = xyz if feats is None else torch.cat((xyz, feats), -1)  # (B, N, 3+C)
        return apply_shared_mlp(self.mlp, x[:, :, None]).amax((1, 2))  # (B, C')


class PointNet2Encoder(nn.Module):
    """Per-frame PointNet++ encoder.

    ``forward(points)`` takes ``(B, N, 3+F)`` or ``(B, T, N, 3+F)`` (metres, xyz first, then
    ``cfg.in_features`` channels) and returns ``(B, D)`` or ``(B, T, D)``, ``D = cfg.out_features``.
    Frames are encoded independently, so a streaming caller may encode each frame once.
    """

    def __init__(self, cfg: PointNet2Config = PointNet2Config()):
        super().__init__()
        self.cfg = cfg
        c = cfg.in_features
        self.levels = nn.ModuleList()
        for level in cfg.levels:
            self.levels.append(SetAbstraction(level, c, cfg.norm))
            c = level.mlp[-1]
        self.head = GlobalSetAbstraction(cfg.global_mlp, c, cfg.norm)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        lead = points.shape[:-2]
        if points.ndim not in (3, 4) or points.shape[-1] != 3 + self.cfg.in_features:
            raise ValueError(f"points has shape {tuple(points.shape)}, expected (B, N, {3 + self.cfg.in_features})"
                             f" or (B, T, N, {3 + self.cfg.in_features})")
        N, C = points.shape[-2:]
        x = points.reshape(-1, N, C)  # (B*T, N, 3+F)
        xyz = x[..., :3].contiguous()
        feats = x[..., 3:] if C > 3 else None
        for level in self.levels:
            xyz, feats = level(xyz, feats)
        return self.head(xyz, feats).reshape(lead + (-1,))  # (B[, T], D)
