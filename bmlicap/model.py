"""BMLiCap (paper section 3.2): point tokens and multi-level motion tokens through the Time-scale
Motion Transformer, per-level heads, the Multi-level Motion Aggregator, then the ST-GCN IK.

Pipeline, for a window of T frames and a schedule ``(M_1 < ... < M_L = T)`` of anchor counts::

    points (B, T, N, 3) -> PointNet++ per frame -> feats (B, T, D_enc)
      -> MLP -> T point tokens (B, T, D)  + time embedding[t] + level embedding[0]
      motion tokens, level l = 1..L, coarse to fine: level embedding[l] + time embedding[anchor
        frame of each of its M_l anchors]   (the same time table, so levels line up in time)
      -> TMT (pre-norm transformer encoder, block-wise causal mask) -> (B, T + sum M_l, D)
      -> per-level head (MLP per token) -> levels[l] (B, M_l, 24, C)   (C = 9 Bezier, 3 otherwise)
      -> MMA: fused_1 = levels[1]; fused_{l+1} = levels[l+1] + MLP(Resample(fused_l), levels[l+1])
      -> joints (B, T, 24, 3): the anchors of the finest fused level (metres, the points' frame)
      -> ST-GCN IK (joints with the frame features) -> rot6d, rotmats, axis-angle

The block-wise causal mask (VAR's level-id trick): every token carries a level id (0 for point
tokens, l for level l) and query q may attend key k iff ``level[q] >= level[k]``. Point tokens
therefore see only point tokens, and a level-l motion token sees every point token and the
motion tokens of levels 1..l. The boolean (N, N) mask is built once from the schedule and kept as
a (non-persistent) buffer; attention runs through ``F.scaled_dot_product_attention``.

Targets (:meth:`BMLiCap.targets`): the window's ground-truth joints (the points' normalised
frame), as ``bmlicap.bezier.pack`` levels (TAD, or uniform handles with ``tad=False``), or, with
``representation`` "linear" / "dct" / "bspline" (Table 2), that representation's ``M_l``
control points per joint (``bmlicap.representations``' encoder matrices).

Switches (the paper's ablations), all in :class:`BMLiCapConfig` except the motion loss:

- Table 3: ``schedule`` (e.g. (16), (8, 16), (4, 8, 16), (2, 4, 8, 16) for T = 16; (8, 16, 32)
  for T = 32) and ``tad``.
- Table 2: ``representation``.
- Table 4: multi-level tokens = a schedule with more than one level (off: ``(T,)``);
  block mask = ``block_mask`` (off: full attention); aggregator = ``aggregator`` (off: the
  finest level's own prediction gives the joints); motion loss = the loss's ``motion`` weight
  (``bmlicap.losses.BMLiCapLossConfig``; off: ``motion=0`` with a joint term in its place).

Windows shorter than ``frames`` (the first frames of a stream, a sequence shorter than the
window) are padded in front by repeating their first frame's features, and only their own
frames' outputs are returned; longer windows are refused (the schedule spans ``frames``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from bmlicap import bezier
from bmlicap.ik import IKConfig, STGCNIK
from bmlicap.pointnet2 import PointNet2Config, PointNet2Encoder
from bmlicap.representations import bspline_matrices, dct_matrices, linear_matrices
from simlidar.skeleton import NUM_JOINTS

__all__ = ["MOTION_REPRESENTATIONS", "SIZES", "BMLiCapConfig", "BMLiCapOutput", "BMLiCap", "TMT",
           "make_config", "level_ids", "level_slices", "block_mask", "resample_level"]

MOTION_REPRESENTATIONS = ("bezier", "linear", "dct", "bspline")
SIZES = ("small", "paper", "paper32")
_MATRICES = {"linear": linear_matrices, "dct": dct_matrices, "bspline": bspline_matrices}


@dataclass(frozen=True)
class BMLiCapConfig:
    """One BMLiCap network.

    encoder : the per-frame PointNet++ (its ``out_features`` is D_enc)
    frames : T, the window the schedule spans
    schedule : anchor (control-point) counts per level, coarse to fine, strictly increasing,
        each >= 2, ending at ``frames``
    tad : Bezier targets with trajectory-aware degradation (False: uniform handle lengths)
    representation : "bezier" (anchor + two handles, 9 numbers per joint and control point) or
        "linear" / "dct" / "bspline" (3 numbers)
    block_mask : the block-wise causal mask (False: every token attends to every token)
    aggregator : the Multi-level Motion Aggregator (False: joints from the finest level alone)
    width, layers, heads, ff, dropout : the TMT (paper: 512, 12, 16; ff and dropout *unverified*)
    head_hidden : hidden width of each level's head and of the aggregator's MLPs (*unverified*)
    ik : the ST-GCN solver; its ``feature_dim`` is ``encoder.out_features`` or 0 (joints only)
    """
    encoder: PointNet2Config = field(default_factory=PointNet2Config)
    frames: int = 16
    schedule: tuple[int, ...] = (4, 8, 16)
    tad: bool = True
    representation: str = "bezier"
    block_mask: bool = True
    aggregator: bool = True
    width: int = 512
    layers: int = 12
    heads: int = 16
    ff: int = 2048
    dropout: float = 0.1
    head_hidden: int = 512
    ik: IKConfig = field(default_factory=IKConfig)

    def __post_init__(self):
        if self.representation not in MOTION_REPRESENTATIONS:
            raise ValueError(f"representation is {self.representation!r}, expected one of {MOTION_REPRESENTATIONS}")
        if not (isinstance(self.frames, int) and self.frames >= 2):
            raise ValueError(f"frames is {self.frames!r}, expected an integer >= 2")
        bezier.validate_schedule(self.schedule, self.frames)
        if self.width % self.heads:
            raise ValueError(f"width {self.width} is not divisible by heads {self.heads}")
        if self.layers < 1:
            raise ValueError(f"layers is {self.layers}, expected >= 1")
        if self.ik.feature_dim not in (0, self.encoder.out_features):
            raise ValueError(f"ik.feature_dim is {self.ik.feature_dim}, expected encoder.out_features "
                             f"{self.encoder.out_features} (the IK takes the frame features) or 0 (joints only)")

    @property
    def channels(self) -> int:
        """Numbers per joint and control point: 9 (Bezier anchor, C1, C2) or 3."""
        return 9 if self.representation == "bezier" else 3


def make_config(size: str = "small") -> BMLiCapConfig:
    """The named configuration: "small" (2 CPU cores: LiDARCap-small's encoder and IK, a 4-layer
    128-wide TMT), "paper" (T = 16, section 4.1's 12 x 512 x 16 TMT, LiDARCap's encoder and IK) or
    "paper32" (the same at T = 32 with the schedule (8, 16, 32))."""
    from bmlicap.baselines import make_config as lidarcap_config

    if size not in SIZES:
        raise ValueError(f"size is {size!r}, expected one of {SIZES}")
    if size == "small":
        base = lidarcap_config("lidarcap", "small")  # the same encoder and IK as the small baselines
        return BMLiCapConfig(encoder=base.encoder, frames=16, schedule=(4, 8, 16), width=128, layers=4, heads=4,
                             ff=256, dropout=0.1, head_hidden=128, ik=base.ik)
    base = lidarcap_config("lidarcap", "paper")
    if size == "paper":
        return BMLiCapConfig(encoder=base.encoder, frames=16, schedule=(4, 8, 16), ik=base.ik)
    return BMLiCapConfig(encoder=base.encoder, frames=32, schedule=(8, 16, 32), ik=base.ik)


# ----------------------------------------------------------------------------- token layout

def level_slices(T: int, schedule) -> list[tuple[int, int]]:
    """(begin, end) token indices of the point tokens (first entry) and of each level."""
    out, a = [(0, T)], T
    for M in schedule:
        out.append((a, a + int(M)))
        a += int(M)
    return out


def level_ids(T: int, schedule) -> torch.Tensor:
    """(T + sum M_l,) int64: 0 for point tokens, l (1-based) for level l's motion tokens."""
    return torch.cat([torch.zeros(T, dtype=torch.long)] +
                     [torch.full((int(M),), l + 1, dtype=torch.long) for l, M in enumerate(schedule)])


def block_mask(ids: torch.Tensor) -> torch.Tensor:
    """(N, N) bool, True where query q may attend key k: ``ids[q] >= ids[k]``."""
    return ids[:, None] >= ids[None, :]


def token_times(T: int, schedule) -> torch.Tensor:
    """(T + sum M_l,) int64 frame time of every token: its frame, or its anchor's frame."""
    return torch.cat([torch.arange(T)] + [torch.from_numpy(bezier.anchor_times(T, int(M))) for M in schedule])


# ----------------------------------------------------------------------------- the transformer

class _Block(nn.Module):
    """Pre-norm self-attention and MLP with residuals."""

    def __init__(self, D: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.ln1, self.ln2 = nn.LayerNorm(D), nn.LayerNorm(D)
        self.qkv = nn.Linear(D, 3 * D)
        self.proj = nn.Linear(D, D)
        self.mlp = nn.Sequential(nn.Linear(D, ff), nn.GELU(), nn.Linear(ff, D))
        self.drop = nn.Dropout(dropout)

    def _qkv(self, x):
        B, N, D = x.shape
        qkv = self.qkv(self.ln1(x)).view(B, N, 3, self.heads, D // self.heads)  # (B, N, 3, H, d)
        return qkv.permute(2, 0, 3, 1, 4).unbind(0)  # 3 x (B, H, N, d)

    def forward(self, x_BND: torch.Tensor, mask_NN: torch.Tensor | None) -> torch.Tensor:
        B, N, D = x_BND.shape
        q, k, v = self._qkv(x_BND)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask_NN,
                                           dropout_p=self.dropout if self.training else 0.0)  # (B, H, N, d)
        x_BND = x_BND + self.drop(self.proj(y.transpose(1, 2).reshape(B, N, D)))
        return x_BND + self.drop(self.mlp(self.ln2(x_BND)))

    def attention(self, x_BND: torch.Tensor, mask_NN: torch.Tensor | None) -> torch.Tensor:
        """The attention weights, written out (the slow twin of SDPA): (B, H, N, N)."""
        q, k, _ = self._qkv(x_BND)
        s = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])  # (B, H, N, N)
        if mask_NN is not None:
            s = s.masked_fill(~mask_NN, float("-inf"))
        return s.softmax(-1)


class TMT(nn.Module):
    """The Time-scale Motion Transformer: ``forward(x (B, N, D)) -> (B, N, D)`` over the token
    layout of ``(T, schedule)``; with ``masked`` the block-wise causal mask (buffer ``mask_NN``)."""

    def __init__(self, T: int, schedule, D: int, layers: int, heads: int, ff: int, dropout: float,
                 masked: bool = True):
        super().__init__()
        self.register_buffer("level_ids", level_ids(T, schedule), persistent=False)
        self.register_buffer("mask_NN", block_mask(self.level_ids) if masked else None, persistent=False)
        self.blocks = nn.ModuleList([_Block(D, heads, ff, dropout) for _ in range(layers)])
        self.norm = nn.LayerNorm(D)

    def forward(self, x_BND: torch.Tensor) -> torch.Tensor:
        if x_BND.shape[1] != len(self.level_ids):
            raise ValueError(f"x has {x_BND.shape[1]} tokens, the layout has {len(self.level_ids)}")
        for blk in self.blocks:
            x_BND = blk(x_BND, self.mask_NN)
        return self.norm(x_BND)

    @torch.no_grad()
    def attention_maps(self, x_BND: torch.Tensor) -> torch.Tensor:
        """(layers, B, H, N, N) attention weights of every layer for the input tokens."""
        maps = []
        for blk in self.blocks:
            maps.append(blk.attention(x_BND, self.mask_NN))
            x_BND = blk(x_BND, self.mask_NN)
        return torch.stack(maps)


# ----------------------------------------------------------------------------- levels

def _chain(level_BMKC: torch.Tensor) -> torch.Tensor:
    """(B, M, K, 9) packed level -> (B, K, M, 3, 3) Bezier chain."""
    B, M, K, _ = level_BMKC.shape
    return level_BMKC.reshape(B, M, K, 3, 3).permute(0, 2, 1, 3, 4)


def _unchain(chain_BKM33: torch.Tensor) -> torch.Tensor:
    B, K, M = chain_BKM33.shape[:3]
    return chain_BKM33.permute(0, 2, 1, 3, 4).reshape(B, M, K, 9)


def resample_level(level_BMKC: torch.Tensor, T: int, M_new: int, representation: str = "bezier") -> torch.Tensor:
    """A level re-expressed with ``M_new`` control points over the same T-frame window.

    Bezier: ``bmlicap.bezier.resample`` of the chain at ``anchor_times(T, M_new)`` (exact
    de Casteljau restriction where a new segment lies inside an old one; differentiable).
    Linear / DCT / B-spline: decode to T frames and encode again at ``M_new``.
    (B, M, K, C) -> (B, M_new, K, C).
    """
    M = level_BMKC.shape[1]
    if representation == "bezier":
        chain = _chain(level_BMKC)
        new = bezier.resample(chain, bezier.anchor_times(T, M_new).astype(np.float64),
                              bezier.anchor_times(T, M).astype(np.float64))
        return _unchain(new)
    _, D = _MATRICES[representation](T, M)  # (T, M)
    E, _ = _MATRICES[representation](T, M_new)  # (M_new, T)
    R = torch.as_tensor(E @ D, dtype=level_BMKC.dtype, device=level_BMKC.device)  # (M_new, M)
    return torch.einsum("nm,bmkc->bnkc", R, level_BMKC)


class BMLiCapOutput(NamedTuple):
    features: torch.Tensor  # (B, T, D_enc) per-frame PointNet++ features
    joints: torch.Tensor    # (B, T, 24, 3) metres, the finest fused level's anchors, frame of the points
    rot6d: torch.Tensor     # (B, T, 24, 6)
    rotmats: torch.Tensor   # (B, T, 24, 3, 3) local joint rotations, global orientation first
    pose: torch.Tensor      # (B, T, 24, 3) axis-angle, radians
    levels: tuple           # L x (B, M_l, 24, C): the TMT heads' predictions, coarse to fine
    fused: tuple            # L x (B, M_l, 24, C): the aggregator's fused levels (levels without it)


class BMLiCap(nn.Module):
    """``forward(points (B, T, N, 3) metres) -> BMLiCapOutput``; ``encode`` runs the per-frame
    encoder ((B, T, N, 3) -> (B, T, D_enc)) and ``decode`` the rest, for streaming callers."""

    def __init__(self, cfg: BMLiCapConfig = BMLiCapConfig()):
        super().__init__()
        self.cfg = cfg
        T, S, D, K, C = cfg.frames, cfg.schedule, cfg.width, NUM_JOINTS, cfg.channels
        De = cfg.encoder.out_features
        self.encoder = PointNet2Encoder(cfg.encoder)
        self.point_proj = nn.Sequential(nn.Linear(De, D), nn.GELU(), nn.Linear(D, D))
        self.time_emb = nn.Parameter(torch.randn(T, D) * 0.02)
        self.level_emb = nn.Parameter(torch.randn(len(S) + 1, D) * 0.02)  # row 0: point tokens
        self.register_buffer("token_times", token_times(T, S), persistent=False)
        self.tmt = TMT(T, S, D, cfg.layers, cfg.heads, cfg.ff, cfg.dropout, masked=cfg.block_mask)
        self.slices = level_slices(T, S)
        self.heads = nn.ModuleList([nn.Sequential(nn.Linear(D, cfg.head_hidden), nn.GELU(),
                                                  nn.Linear(cfg.head_hidden, K * C)) for _ in S])
        self.fuse = nn.ModuleList()
        if cfg.aggregator:
            for _ in S[1:]:
                mlp = nn.Sequential(nn.Linear(2 * K * C, cfg.head_hidden), nn.GELU(), nn.Linear(cfg.head_hidden, K * C))
                # zero last layer: the aggregator starts as the identity on the finer prediction
                nn.init.zeros_(mlp[-1].weight), nn.init.zeros_(mlp[-1].bias)
                self.fuse.append(mlp)
        self.ik = STGCNIK(cfg.ik)

    # -- targets and levels
    def targets(self, joints_BTK3: torch.Tensor) -> list[torch.Tensor]:
        """Ground-truth levels of the window's joints (B, T, 24, 3) metres: L x (B, M_l, 24, C)."""
        cfg = self.cfg
        J = joints_BTK3.float()
        if J.shape[1] != cfg.frames:
            raise ValueError(f"joints has {J.shape[1]} frames, the schedule spans {cfg.frames}")
        with torch.no_grad():
            if cfg.representation == "bezier":
                return bezier.pack(J, cfg.schedule, "tad" if cfg.tad else "uniform")
            out = []
            for M in cfg.schedule:
                E, _ = _MATRICES[cfg.representation](cfg.frames, int(M))  # (M, T)
                out.append(torch.einsum("mt,btkc->bmkc", torch.as_tensor(E, dtype=J.dtype, device=J.device), J))
            return out

    def level_joints(self, level_BMKC: torch.Tensor) -> torch.Tensor:
        """Joint positions (B, T, 24, 3) at every frame of a level of the finest count (M = T)."""
        if self.cfg.representation == "bezier":
            return level_BMKC[..., :3]  # anchors at every frame
        _, D = _MATRICES[self.cfg.representation](self.cfg.frames, level_BMKC.shape[1])  # (T, M)
        return torch.einsum("tm,bmkc->btkc", torch.as_tensor(D, dtype=level_BMKC.dtype, device=level_BMKC.device),
                            level_BMKC)

    def aggregate(self, levels: list[torch.Tensor]) -> list[torch.Tensor]:
        """The MMA: fused levels, coarse to fine (the input levels when the aggregator is off)."""
        if not self.cfg.aggregator:
            return list(levels)
        fused = [levels[0]]
        for l, mlp in enumerate(self.fuse):
            nxt = levels[l + 1]
            B, M, K, C = nxt.shape
            up = resample_level(fused[-1], self.cfg.frames, M, self.cfg.representation)  # (B, M, K, C)
            fused.append(nxt + mlp(torch.cat([up, nxt], -1).reshape(B, M, 2 * K * C)).view(B, M, K, C))
        return fused

    # -- forward
    def tokens(self, feats_BTD: torch.Tensor) -> torch.Tensor:
        """Initial tokens (B, T + sum M_l, D) of full-window frame features (B, T, D_enc)."""
        B, T, _ = feats_BTD.shape
        pt = self.point_proj(feats_BTD) + self.time_emb + self.level_emb[0]  # (B, T, D)
        ids = self.tmt.level_ids[T:]
        mo = self.time_emb[self.token_times[T:]] + self.level_emb[ids]  # (sum M, D)
        return torch.cat([pt, mo.expand(B, -1, -1)], 1)

    def _pad(self, feats_BTD: torch.Tensor) -> tuple[torch.Tensor, int]:
        B, T, De = feats_BTD.shape
        if feats_BTD.ndim != 3 or De != self.cfg.encoder.out_features:
            raise ValueError(f"features have shape {tuple(feats_BTD.shape)}, expected (B, T, "
                             f"{self.cfg.encoder.out_features})")
        if T > self.cfg.frames:
            raise ValueError(f"window has {T} frames, this BMLiCap's schedule spans {self.cfg.frames}")
        if T < self.cfg.frames:  # repeat the first frame in front (module docstring)
            feats_BTD = torch.cat([feats_BTD[:, :1].expand(-1, self.cfg.frames - T, -1), feats_BTD], 1)
        return feats_BTD, T

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        """(B, T, N, 3) metres -> (B, T, D_enc)."""
        if points.ndim != 4 or points.shape[-1] != 3:
            raise ValueError(f"points has shape {tuple(points.shape)}, expected (B, T, N, 3)")
        return self.encoder(points)

    def decode(self, feats_BTD: torch.Tensor) -> BMLiCapOutput:
        """(B, T, D_enc) frame features, T <= frames -> :class:`BMLiCapOutput` over those T frames."""
        full, T = self._pad(feats_BTD)
        x = self.tmt(self.tokens(full))  # (B, N, D)
        B, K, C = x.shape[0], NUM_JOINTS, self.cfg.channels
        levels = [head(x[:, a:b]).view(B, b - a, K, C) for head, (a, b) in zip(self.heads, self.slices[1:])]
        fused = self.aggregate(levels)
        joints = self.level_joints(fused[-1])[:, -T:]  # (B, T, 24, 3)
        ik = self.ik(joints, feats_BTD if self.cfg.ik.feature_dim else None)
        return BMLiCapOutput(feats_BTD, joints, ik.rot6d, ik.rotmats, ik.pose, tuple(levels), tuple(fused))

    def forward(self, points: torch.Tensor) -> BMLiCapOutput:
        return self.decode(self.encode(points))

    @torch.no_grad()
    def attention_maps(self, points: torch.Tensor) -> torch.Tensor:
        """(layers, B, H, N, N) TMT attention weights for a full window of points (B, T, N, 3)."""
        full, _ = self._pad(self.encode(points))
        return self.tmt.attention_maps(self.tokens(full))


def build(cfg: BMLiCapConfig) -> BMLiCap:
    return BMLiCap(cfg)


def with_encoder(cfg: BMLiCapConfig, encoder: PointNet2Config) -> BMLiCapConfig:
    """``cfg`` with another encoder, the IK's feature width following it."""
    return replace(cfg, encoder=encoder,
                   ik=replace(cfg.ik, feature_dim=encoder.out_features if cfg.ik.feature_dim else 0))
