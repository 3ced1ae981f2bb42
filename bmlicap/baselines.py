"""The LiDARCap baseline, and LiDARCap with a transformer in place of its GRU (the paper's Base).

Both share one pipeline (REFERENCE.md section 3)::

    points (B, T, N, 3) -> PointNet++ per frame -> feats (B, T, D)
      -> Linear D->H, dropout, ReLU -> temporal model (bidirectional GRU | TransformerEncoder)
      -> Linear -> joints (B, T, 24, 3)
      -> ST-GCN IK (joints with the frame features) -> rot6d (B, T, 24, 6) -> rotmats, axis-angle

The regressed joints live in the frame of the input points (the window-centred sensor frame
that ``bmlicap.data`` makes); rotations are SMPL's local joint rotations, global orientation
first, in that frame. Shape (betas) and translation are not predicted: LiDARCap scores poses.

Configurations: :func:`make_config` ``(model, size)`` with model ``"lidarcap"`` or
``"lidarcap-transformer"`` and size ``"small"`` (quarter-width PointNet++ with half the centres
per level, small hidden sizes, for 2 CPU cores) or ``"paper"`` (section 3's sizes). Sizes the paper does not give are marked
*unverified* beside their fields.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import torch
import torch.nn as nn

from bmlicap.ik import IKConfig, STGCNIK
from bmlicap.pointnet2 import PointNet2Config, PointNet2Encoder
from simlidar.skeleton import NUM_JOINTS

__all__ = ["MODELS", "SIZES", "LiDARCapConfig", "LiDARCapOutput", "LiDARCap", "make_config", "build_model",
           "with_encoder", "mean_pose", "trivial_joints"]

MODELS = ("lidarcap", "lidarcap-transformer")
SIZES = ("small", "paper")
TEMPORALS = ("gru", "transformer")


@dataclass(frozen=True)
class LiDARCapConfig:
    """One LiDARCap-family network.

    encoder : the per-frame PointNet++ (its ``out_features`` is D)
    hidden : H, width of the Linear after the encoder and of the temporal model's input
    dropout : after that Linear (*unverified*: the reference gives no rate)
    temporal : "gru" (LiDARCap) or "transformer" (the paper's Base)
    gru_hidden, gru_layers : the bidirectional GRU (output 2 * gru_hidden)
    tf_layers, tf_heads, tf_ff, tf_dropout : the TransformerEncoder over H-d frame tokens
        (*unverified*: the paper does not give its sizes)
    max_frames : the learned temporal position embedding's length (transformer only)
    ik : the ST-GCN solver; its ``feature_dim`` is ``encoder.out_features`` (it reads the frame
        features) or 0 (joints only)
    """
    encoder: PointNet2Config = field(default_factory=PointNet2Config)
    hidden: int = 1024
    dropout: float = 0.2
    temporal: str = "gru"
    gru_hidden: int = 1024
    gru_layers: int = 2
    tf_layers: int = 4
    tf_heads: int = 8
    tf_ff: int = 2048
    tf_dropout: float = 0.1
    max_frames: int = 64
    ik: IKConfig = field(default_factory=IKConfig)

    def __post_init__(self):
        if self.temporal not in TEMPORALS:
            raise ValueError(f"temporal is {self.temporal!r}, expected one of {TEMPORALS}")
        if self.ik.feature_dim not in (0, self.encoder.out_features):
            raise ValueError(f"ik.feature_dim is {self.ik.feature_dim}, expected encoder.out_features "
                             f"{self.encoder.out_features} (the IK takes the frame features) or 0 (joints only)")
        if self.temporal == "transformer" and self.hidden % self.tf_heads:
            raise ValueError(f"hidden {self.hidden} is not divisible by tf_heads {self.tf_heads}")


def make_config(model: str = "lidarcap", size: str = "small") -> LiDARCapConfig:
    """The named configuration of ``model`` ("lidarcap" | "lidarcap-transformer") at ``size``
    ("small" | "paper")."""
    if model not in MODELS:
        raise ValueError(f"model is {model!r}, expected one of {MODELS}")
    if size not in SIZES:
        raise ValueError(f"size is {size!r}, expected one of {SIZES}")
    temporal = "gru" if model == "lidarcap" else "transformer"
    if size == "paper":
        return LiDARCapConfig(temporal=temporal)
    # Quarter width, and half the centres of each level: a crop holds about a hundred measured
    # points, so 128 / 64 centres still cover it while FPS and grouping cost half as much.
    base = PointNet2Config().scaled(0.25)  # 256-d frame features
    enc = replace(base, levels=tuple(replace(l, npoint=l.npoint // 2) for l in base.levels))
    return LiDARCapConfig(encoder=enc, hidden=256, dropout=0.1, temporal=temporal, gru_hidden=128, gru_layers=2,
                          tf_layers=2, tf_heads=4, tf_ff=512, tf_dropout=0.1, max_frames=64,
                          ik=IKConfig(feature_dim=enc.out_features, channels=(64, 64, 32), dropout=0.1))


class LiDARCapOutput(NamedTuple):
    features: torch.Tensor  # (B, T, D) per-frame PointNet++ features
    joints: torch.Tensor    # (B, T, 24, 3) metres, regressed by the temporal model, frame of the points
    rot6d: torch.Tensor     # (B, T, 24, 6)
    rotmats: torch.Tensor   # (B, T, 24, 3, 3) local joint rotations, global orientation first
    pose: torch.Tensor      # (B, T, 24, 3) axis-angle, radians


class LiDARCap(nn.Module):
    """LiDARCap (``cfg.temporal == "gru"``) or its transformer variant.

    ``forward(points)``: points (B, T, N, 3) float metres -> :class:`LiDARCapOutput`.
    ``encode(points)`` runs only the per-frame encoder ((B, T, N, 3) -> (B, T, D)) and
    ``decode(features)`` the rest, so a streaming caller can cache frame features.
    """

    def __init__(self, cfg: LiDARCapConfig = LiDARCapConfig()):
        super().__init__()
        self.cfg = cfg
        D, H = cfg.encoder.out_features, cfg.hidden
        self.encoder = PointNet2Encoder(cfg.encoder)
        self.proj = nn.Sequential(nn.Linear(D, H), nn.Dropout(cfg.dropout), nn.ReLU(inplace=True))
        if cfg.temporal == "gru":
            self.gru = nn.GRU(H, cfg.gru_hidden, num_layers=cfg.gru_layers, batch_first=True, bidirectional=True)
            out = 2 * cfg.gru_hidden
        else:
            self.pos = nn.Parameter(torch.zeros(1, cfg.max_frames, H))
            nn.init.normal_(self.pos, std=0.02)
            layer = nn.TransformerEncoderLayer(H, cfg.tf_heads, cfg.tf_ff, cfg.tf_dropout, batch_first=True,
                                               norm_first=True)
            # enable_nested_tensor only matters for padding masks, which windows never have
            self.transformer = nn.TransformerEncoder(layer, cfg.tf_layers, norm=nn.LayerNorm(H),
                                                     enable_nested_tensor=False)
            out = H
        self.joint_head = nn.Linear(out, NUM_JOINTS * 3)
        self.ik = STGCNIK(cfg.ik)

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        """(B, T, N, 3) metres -> (B, T, D)."""
        if points.ndim != 4 or points.shape[-1] != 3:
            raise ValueError(f"points has shape {tuple(points.shape)}, expected (B, T, N, 3)")
        return self.encoder(points)

    def decode(self, feats: torch.Tensor) -> LiDARCapOutput:
        """(B, T, D) frame features -> :class:`LiDARCapOutput`."""
        B, T, D = feats.shape
        x = self.proj(feats)  # (B, T, H)
        if self.cfg.temporal == "gru":
            x, _ = self.gru(x)  # (B, T, 2 * gru_hidden)
        else:
            if T > self.cfg.max_frames:
                raise ValueError(f"window has {T} frames, the transformer's max_frames is {self.cfg.max_frames}")
            x = self.transformer(x + self.pos[:, :T])  # (B, T, H)
        joints = self.joint_head(x).view(B, T, NUM_JOINTS, 3)  # (B, T, 24, 3)
        ik = self.ik(joints, feats if self.cfg.ik.feature_dim else None)
        return LiDARCapOutput(feats, joints, ik.rot6d, ik.rotmats, ik.pose)

    def forward(self, points: torch.Tensor) -> LiDARCapOutput:
        return self.decode(self.encode(points))


def build_model(cfg: LiDARCapConfig) -> LiDARCap:
    return LiDARCap(cfg)


def with_encoder(cfg: LiDARCapConfig, encoder: PointNet2Config) -> LiDARCapConfig:
    """``cfg`` with another encoder, the IK's feature width following it."""
    return replace(cfg, encoder=encoder,
                   ik=replace(cfg.ik, feature_dim=encoder.out_features if cfg.ik.feature_dim else 0))


# ----------------------------------------------------------------------------- the trivial baseline

def mean_pose(pose: torch.Tensor) -> torch.Tensor:
    """The mean of many SMPL poses, joint by joint: the rotation nearest (Frobenius) to the mean of
    their rotation matrices (the chordal L2 mean; averaging axis-angle vectors would not be a
    rotation average).

    pose : (N, 24, 3) axis-angle radians -> (24, 3) axis-angle radians
    """
    from bmlicap.rotation6d import axis_angle_to_matrix, matrix_to_axis_angle

    if pose.ndim != 3 or pose.shape[1:] != (NUM_JOINTS, 3) or len(pose) == 0:
        raise ValueError(f"pose has shape {tuple(pose.shape)}, expected (N > 0, 24, 3)")
    M = axis_angle_to_matrix(pose.double()).mean(0)  # (24, 3, 3)
    U, _, Vh = torch.linalg.svd(M)
    d = torch.sign(torch.linalg.det(U @ Vh))  # keep a proper rotation
    S = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return matrix_to_axis_angle((U @ S @ Vh).float())


def trivial_joints(pose: torch.Tensor, betas: torch.Tensor, points: torch.Tensor, mask: torch.Tensor,
                   body=None) -> torch.Tensor:
    """The trivial baseline: one fixed pose with its pelvis placed at each frame's point centroid.

    pose : (24, 3) axis-angle (the mean training pose); betas : (..., T, 10)
    points : (..., T, N, 3) metres; mask : (..., T, N) bool, the measured points (a frame with
        none puts the pelvis at the origin of the points' frame)

    Returns (..., T, 24, 3) metres in the frame of the points.
    """
    from bmlicap.ik import forward_kinematics
    from bmlicap.rotation6d import axis_angle_to_matrix

    R = axis_angle_to_matrix(pose).expand(betas.shape[:-1] + (NUM_JOINTS, 3, 3))  # (..., T, 24, 3, 3)
    J = forward_kinematics(R, betas, body=body)  # (..., T, 24, 3)
    m = mask.to(points.dtype)[..., None]  # (..., T, N, 1)
    centroid = (points * m).sum(-2) / m.sum(-2).clamp(min=1.0)  # (..., T, 3)
    return J - J[..., :1, :] + centroid[..., None, :]
