"""Inverse kinematics: an ST-GCN over the SMPL skeleton, and forward kinematics through
``simlidar.body``.

:class:`STGCNIK` is the solver LiDARCap uses (REFERENCE.md section 3), after Yan et al.'s
spatial-temporal graph convolution: three blocks (256, 128, 64 channels) of a graph convolution
over the 24-joint SMPL tree followed by a temporal convolution (kernel 5); learnable edge
importance; dropout 0.5; a 1x1 head giving a 6-D rotation per joint (:mod:`bmlicap.rotation6d`).

What each joint node reads (:class:`IKConfig`):

- LiDARCap's input (:data:`LIDARCAP_IK`): the joint's position concatenated with the whole
  frame feature, every (joint, channel) batch-normalised over time. The frame feature is the
  same on every node and outnumbers the 3 position channels (256 to 3 at the small size), and
  the per-joint normalisation removes the mean offset that tells a left joint from its right
  twin; the graph is left/right symmetric and its weights are shared by all joints, so a trained
  solver reads the feature, ignores the joints and gives mirror joints nearly equal rotations.
- The default: each joint's position relative to the root and its bone vector (from its parent),
  in units of ``joint_scale``; a learned per-joint embedding (node identity, so mirror joints may
  differ); and the frame feature projected down to ``feature_proj`` channels (layer-normed), so
  the joints stay most of the input while the features may still help.

The graph uses Yan et al.'s *spatial configuration* partition of each joint's neighbourhood
(the joint itself; its children, farther from the root; its parent, nearer the root), each
part normalised by the receiving joint's degree so every output averages its neighbours.

:func:`forward_kinematics` turns rotation matrices into joints (and optionally vertices) of the
body the simulator uses, so predicted rotations are scored against the same body the data
came from.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn

from bmlicap.norm import check_norm, norm2d
from bmlicap.rotation6d import matrix_to_axis_angle, rot6d_to_matrix
from simlidar.skeleton import NUM_BETAS, NUM_JOINTS, PARENTS

__all__ = ["smpl_partitions", "IKConfig", "LIDARCAP_IK", "IKOutput", "STGCNIK", "forward_kinematics", "RestJoints"]


def smpl_partitions(parents: np.ndarray = PARENTS) -> np.ndarray:
    """The spatial-configuration adjacency of a kinematic tree.

    Parameters
    ----------
    parents : (J,) int, -1 for the root

    Returns
    -------
    A : (3, J, J) float32, ``A[k, v, w]``: the weight of input joint ``v`` in output joint ``w``
        for partition ``k`` (0 self, 1 children, 2 parent). Each column ``w`` sums to 1 over
        ``k`` and ``v``: ``1 / (1 + number of neighbours of w)``.
    """
    J = len(parents)
    A = np.zeros((3, J, J), np.float32)
    degree = np.ones(J)  # the self link
    for child, parent in enumerate(parents):
        if parent >= 0:
            degree[child] += 1
            degree[parent] += 1
    for w in range(J):
        A[0, w, w] = 1.0 / degree[w]
    for child, parent in enumerate(parents):
        if parent >= 0:
            A[1, child, parent] = 1.0 / degree[parent]  # the parent receives from a child
            A[2, parent, child] = 1.0 / degree[child]   # the child receives from its parent
    return A


JOINT_INPUTS = ("xyz", "relative")
FUSIONS = ("input", "late")


@dataclass(frozen=True)
class IKConfig:
    """The ST-GCN solver. Sizes are LiDARCap's; the node input is the fixed one (module docstring),
    :data:`LIDARCAP_IK` is LiDARCap's own.

    feature_dim : width of the frame features ``forward`` takes (0: none, joints only)
    joint_dim : per-joint input channels (xyz, metres)
    joint_input : "relative" (root-relative position and bone vector over ``joint_scale``, 6
        channels) or "xyz" (the positions, every (joint, channel) batch-normalised over time,
        features included: LiDARCap's)
    joint_scale : metres, the unit of the "relative" channels (about a limb's length)
    joint_embedding : channels of a learned per-joint embedding (0: none)
    feature_proj : the features go through Linear(feature_dim, feature_proj) and LayerNorm first
        (0: the raw features)
    feature_fusion : "input" (concatenated to every node's input) or "late" (projected to the
        first block's width and added to its output: a joint-only first block)
    norm : "batch" | "group" | "layer" (:mod:`bmlicap.norm`) in the blocks
    """
    feature_dim: int = 1024
    joint_dim: int = 3
    channels: tuple[int, ...] = (256, 128, 64)
    temporal_kernel: int = 5         # odd, frames
    dropout: float = 0.5             # in every block but the first, as LiDARCap
    edge_importance: bool = True
    joint_input: str = "relative"
    joint_scale: float = 0.25
    joint_embedding: int = 16
    feature_proj: int = 32
    feature_fusion: str = "input"
    norm: str = "batch"

    def __post_init__(self):
        if self.joint_input not in JOINT_INPUTS:
            raise ValueError(f"ik.joint_input is {self.joint_input!r}, expected one of {JOINT_INPUTS}")
        if self.feature_fusion not in FUSIONS:
            raise ValueError(f"ik.feature_fusion is {self.feature_fusion!r}, expected one of {FUSIONS}")
        check_norm(self.norm, "ik.norm")
        if self.joint_input == "relative" and self.joint_dim != 3:
            raise ValueError(f"ik.joint_dim is {self.joint_dim}, expected 3 for joint_input 'relative'")
        if not self.joint_scale > 0:
            raise ValueError(f"ik.joint_scale is {self.joint_scale}, expected > 0 metres")
        if min(self.feature_dim, self.joint_embedding, self.feature_proj) < 0:
            raise ValueError("ik.feature_dim, ik.joint_embedding and ik.feature_proj must be >= 0")
        if self.temporal_kernel % 2 != 1:
            raise ValueError(f"temporal_kernel is {self.temporal_kernel}, expected an odd number of frames")

    def lidarcap(self) -> "IKConfig":
        """These sizes with LiDARCap's node input (positions and the raw feature, BatchNorm)."""
        return replace(self, joint_input="xyz", joint_embedding=0, feature_proj=0, feature_fusion="input",
                       norm="batch")


LIDARCAP_IK = IKConfig().lidarcap()  # the published solver, for parity runs


class IKOutput(NamedTuple):
    rot6d: torch.Tensor    # (B, T, 24, 6)
    rotmats: torch.Tensor  # (B, T, 24, 3, 3)
    pose: torch.Tensor     # (B, T, 24, 3) axis-angle, radians


class _STGCNBlock(nn.Module):
    """Graph convolution over joints, then a temporal convolution, with a residual path."""

    def __init__(self, c_in: int, c_out: int, kt: int, parts: int, dropout: float, residual: bool,
                 norm: str = "batch"):
        super().__init__()
        self.parts = parts
        self.gcn = nn.Conv2d(c_in, c_out * parts, 1)  # one projection per partition
        self.tcn = nn.Sequential(
            norm2d(norm, c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, (kt, 1), padding=((kt - 1) // 2, 0)),
            norm2d(norm, c_out), nn.Dropout(dropout),
        )
        if not residual:
            self.res = None
        elif c_in == c_out:
            self.res = nn.Identity()
        else:
            self.res = nn.Sequential(nn.Conv2d(c_in, c_out, 1), norm2d(norm, c_out))
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
        """x (B, C, T, V), A (K, V, V) -> (B, C', T, V)."""
        B, C, T, V = x.shape
        y = self.gcn(x).view(B, self.parts, -1, T, V)  # (B, K, C', T, V)
        y = torch.einsum("bkctv,kvw->bctw", y, A)  # sum over partitions and input joints
        y = self.tcn(y)
        if self.res is not None:
            y = y + self.res(x)
        return self.relu(y)


class STGCNIK(nn.Module):
    """Joints (and frame features) to per-joint 6-D rotations.

    ``forward(joints, features=None)``: joints (B, T, 24, 3) metres (any frame the training data
    used, typically root-relative or window-centred); features (B, T, D) with
    ``D = cfg.feature_dim`` (None when it is 0). Returns :class:`IKOutput` (6-D, matrices,
    axis-angle). T may be any length; the temporal convolutions pad to keep it.
    """

    def __init__(self, cfg: IKConfig = IKConfig()):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("A", torch.from_numpy(smpl_partitions()))  # (3, 24, 24)
        self.register_buffer("parents", torch.from_numpy(np.where(PARENTS < 0, 0, PARENTS).astype(np.int64)),
                             persistent=False)
        D = cfg.feature_dim
        c_joint = cfg.joint_dim if cfg.joint_input == "xyz" else 6
        c_feat = 0
        self.feat_proj = None
        if D and cfg.feature_proj:
            self.feat_proj = nn.Sequential(nn.Linear(D, cfg.feature_proj), nn.LayerNorm(cfg.feature_proj))
        if D and cfg.feature_fusion == "input":
            c_feat = cfg.feature_proj or D
        self.embedding = None
        if cfg.joint_embedding:
            self.embedding = nn.Parameter(torch.randn(NUM_JOINTS, cfg.joint_embedding) * 0.5)
        c_in = c_joint + c_feat + cfg.joint_embedding
        # LiDARCap's input BatchNorm, per (joint, channel) over time; the relative channels are
        # already in limb units, and normalising them per joint would erase what they say
        self.data_bn = nn.BatchNorm1d(c_in * NUM_JOINTS) if cfg.joint_input == "xyz" else None
        self.late = None
        if D and cfg.feature_fusion == "late":
            self.late = nn.Linear(cfg.feature_proj or D, cfg.channels[0])
        blocks, c = [], c_in
        for i, c_out in enumerate(cfg.channels):
            blocks.append(_STGCNBlock(c, c_out, cfg.temporal_kernel, self.A.shape[0],
                                      dropout=0.0 if i == 0 else cfg.dropout, residual=i > 0, norm=cfg.norm))
            c = c_out
        self.blocks = nn.ModuleList(blocks)
        self.importance = nn.ParameterList(
            [nn.Parameter(torch.ones_like(self.A), requires_grad=cfg.edge_importance) for _ in blocks])
        self.head = nn.Conv2d(c, 6, 1)

    def forward(self, joints: torch.Tensor, features: torch.Tensor | None = None) -> IKOutput:
        cfg = self.cfg
        if joints.ndim != 4 or joints.shape[2:] != (NUM_JOINTS, cfg.joint_dim):
            raise ValueError(f"joints has shape {tuple(joints.shape)}, expected (B, T, 24, {cfg.joint_dim})")
        B, T, V, _ = joints.shape
        if cfg.feature_dim:
            if features is None or features.shape != (B, T, cfg.feature_dim):
                got = None if features is None else tuple(features.shape)
                raise ValueError(f"features has shape {got}, expected ({B}, {T}, {cfg.feature_dim})")
            f = features if self.feat_proj is None else self.feat_proj(features)  # (B, T, F)
        if cfg.joint_input == "xyz":
            parts = [joints]
        else:
            rel = joints - joints[:, :, :1]  # (B, T, V, 3) root-relative
            bone = joints - joints[:, :, self.parents]  # (B, T, V, 3), zero at the root
            parts = [torch.cat((rel, bone), -1) / cfg.joint_scale]
        if self.embedding is not None:
            parts.append(self.embedding.to(joints.dtype).expand(B, T, -1, -1))
        if cfg.feature_dim and cfg.feature_fusion == "input":
            parts.append(f[:, :, None].expand(-1, -1, V, -1))
        x = torch.cat(parts, -1) if len(parts) > 1 else parts[0]  # (B, T, V, C)
        C = x.shape[-1]
        if self.data_bn is not None:
            x = self.data_bn(x.permute(0, 2, 3, 1).reshape(B, V * C, T))  # (B, V*C, T)
            x = x.view(B, V, C, T).permute(0, 2, 3, 1)  # (B, C, T, V)
        else:
            x = x.permute(0, 3, 1, 2)  # (B, C, T, V)
        for i, (block, imp) in enumerate(zip(self.blocks, self.importance)):
            x = block(x, self.A * imp)
            if i == 0 and self.late is not None:
                x = x + self.late(f).permute(0, 2, 1)[..., None]  # (B, C0, T, 1) on every joint
        r6 = self.head(x).permute(0, 2, 3, 1)  # (B, T, V, 6)
        R = rot6d_to_matrix(r6)  # (B, T, V, 3, 3)
        return IKOutput(r6, R, matrix_to_axis_angle(R))


# ----------------------------------------------------------------------------- kinematics

class RestJoints:
    """Rest-pose joints as an affine function of betas, read once from a body.

    The shape blend and the joint regressor are both linear, so ``J(b) = J0 + sum_k b_k dJ_k``
    exactly; this gives rest joints for a batch of betas in one product, differentiable in them.
    """

    def __init__(self, body):
        J0 = body.rest_joints(np.zeros(NUM_BETAS, np.float32))
        basis = [body.rest_joints(np.eye(NUM_BETAS, dtype=np.float32)[k]) - J0 for k in range(NUM_BETAS)]
        self.J0 = torch.from_numpy(np.asarray(J0, np.float32))  # (24, 3)
        self.dJ = torch.from_numpy(np.stack(basis).astype(np.float32))  # (10, 24, 3)

    def __call__(self, betas: torch.Tensor) -> torch.Tensor:
        """betas (B, 10) -> (B, 24, 3) metres, the canonical frame."""
        # b[B,k] * dJ[k,j,c] -> J[B,j,c]
        return self.J0.to(betas) + torch.einsum("bk,kjc->bjc", betas, self.dJ.to(betas))


_REST_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # body -> RestJoints


def forward_kinematics(rotmats: torch.Tensor, betas: torch.Tensor | None = None,
                       trans: torch.Tensor | None = None, body=None, vertices: bool = False):
    """SMPL forward kinematics from rotation matrices.

    Parameters
    ----------
    rotmats : (..., 24, 3, 3) float: per-joint local rotations, global orientation first
    betas : (..., 10) or (10,) float, or None for zeros
    trans : (..., 3) float metres, or None for zeros (LiDARCap's ``full_joints`` convention)
    body : a ``simlidar.body.Body``; None loads the default (``simlidar.body.load_body()``)
    vertices : also return the posed mesh (through ``body.forward``)

    Returns
    -------
    joints : (..., 24, 3) float metres, differentiable in rotmats, betas and trans
    verts : (..., V, 3) float metres, only when ``vertices`` (differentiable in rotmats and trans)

    Joints go through the kinematic chain directly (no skinning), so they are cheap enough for a
    training loss; vertices take the full body layer.
    """
    from smplx.lbs import batch_rigid_transform

    if body is None:
        from simlidar.body import load_body
        body = load_body()
    if rotmats.ndim < 3 or rotmats.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"rotmats has shape {tuple(rotmats.shape)}, expected (..., 24, 3, 3)")
    lead = rotmats.shape[:-3]
    R = rotmats.reshape(-1, NUM_JOINTS, 3, 3)
    B = R.shape[0]
    if betas is None:
        b = R.new_zeros(B, NUM_BETAS)
    else:
        b = torch.as_tensor(betas).to(R)
        if b.shape == (NUM_BETAS,):
            b = b.expand(B, -1)
        elif b.shape != lead + (NUM_BETAS,):
            raise ValueError(f"betas has shape {tuple(b.shape)}, expected {tuple(lead) + (NUM_BETAS,)} or (10,)")
        b = b.reshape(B, NUM_BETAS)
    t = R.new_zeros(B, 3) if trans is None else torch.as_tensor(trans).to(R)
    if trans is not None:
        if t.shape != lead + (3,):
            raise ValueError(f"trans has shape {tuple(t.shape)}, expected {tuple(lead) + (3,)}")
        t = t.reshape(B, 3)
    rest = _REST_CACHE.get(body)
    if rest is None:
        rest = _REST_CACHE[body] = RestJoints(body)
    parents = torch.from_numpy(PARENTS.copy()).to(R.device)
    joints, _ = batch_rigid_transform(R, rest(b), parents)  # (B, 24, 3)
    joints = (joints + t[:, None]).reshape(lead + (NUM_JOINTS, 3))
    if not vertices:
        return joints
    verts, _ = body.forward(matrix_to_axis_angle(R), b, t)
    return joints, verts.reshape(lead + verts.shape[-2:])
