"""Rotation conversions in torch: the 6-D continuous representation, matrices, axis-angle.

The 6-D representation (Zhou et al., "On the Continuity of Rotation Representations in Neural
Networks", CVPR 2019) is the first two *columns* of the rotation matrix, concatenated:
``r6 = [R[:, 0], R[:, 1]]``. Decoding runs Gram-Schmidt on the two 3-vectors and takes their
cross product as the third column, so any 6-vector with non-parallel halves maps to a rotation.

All functions take tensors of any leading shape ``(...)``, stay on the input's device and dtype,
and are differentiable. Matrices act on column vectors (``v' = R @ v``); axis-angle is the axis
times the angle in radians (SMPL's pose format). These are the torch twins of the numpy helpers in
``simlidar.rotations``; the tests hold them equal.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "rot6d_to_matrix", "matrix_to_rot6d", "axis_angle_to_matrix", "matrix_to_axis_angle",
    "matrix_to_quat", "quat_to_axis_angle",
]

# Below this angle (radians) sin(a)/a and its kin switch to their Taylor series.
_SMALL_ANGLE = 1e-4
# Keeps normalisations finite for degenerate 6-D inputs (parallel or zero halves).
_EPS = 1e-8


def _check_last(x: torch.Tensor, name: str, shape: tuple[int, ...]) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.ndim - len(shape):]) != shape or x.ndim < len(shape):
        raise ValueError(f"{name} has shape {tuple(x.shape)}, expected (..., {', '.join(map(str, shape))})")


def rot6d_to_matrix(r6: torch.Tensor) -> torch.Tensor:
    """(..., 6) 6-D rotations -> (..., 3, 3) rotation matrices (Gram-Schmidt)."""
    _check_last(r6, "r6", (6,))
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = F.normalize(a1, dim=-1, eps=_EPS)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=_EPS)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)  # columns


def matrix_to_rot6d(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 6): the first two columns, concatenated."""
    _check_last(m, "m", (3, 3))
    return torch.cat((m[..., :, 0], m[..., :, 1]), dim=-1)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle (radians) -> (..., 3, 3) rotation matrix (Rodrigues)."""
    _check_last(aa, "aa", (3,))
    theta2 = (aa * aa).sum(-1, keepdim=True)  # (..., 1)
    small = theta2 < _SMALL_ANGLE ** 2
    # Guarding the sqrt keeps the gradient finite at exactly zero rotation.
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)           # sin t / t
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(_EPS))  # (1-cos t)/t^2
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), -1).reshape(aa.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(K.shape)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion (w, x, y, z), w >= 0.

    Each of the four candidate formulas divides by one of 4w, 4x, 4y, 4z; the one with the
    largest denominator is taken per element, so no branch divides by a small number.
    """
    _check_last(m, "m", (3, 3))
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 q_i^2 for i = w, x, y, z
    sq = torch.stack((1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                      1 - m00 + m11 - m22, 1 - m00 - m11 + m22), -1)
    root = torch.sqrt(sq.clamp_min(_EPS))  # 2 |q_i|
    # Row i: the quaternion scaled by 4 q_i, written from the entries of m.
    cand = torch.stack((
        torch.stack((sq[..., 0], m21 - m12, m02 - m20, m10 - m01), -1),
        torch.stack((m21 - m12, sq[..., 1], m10 + m01, m02 + m20), -1),
        torch.stack((m02 - m20, m10 + m01, sq[..., 2], m12 + m21), -1),
        torch.stack((m10 - m01, m02 + m20, m12 + m21, sq[..., 3]), -1),
    ), -2) / (2 * root[..., None])  # (..., 4, 4)
    best = sq.argmax(-1)  # (...)
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = torch.where(q[..., :1] < 0, -q, q)
    return F.normalize(q, dim=-1)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternion (w, x, y, z) -> (..., 3) axis-angle with angle in [0, pi]."""
    _check_last(q, "q", (4,))
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    s2 = (v * v).sum(-1, keepdim=True)
    small = s2 < _SMALL_ANGLE ** 2
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    angle = 2 * torch.atan2(s, w)
    # angle / |v| = 2 atan(s/w) / s ~ (2/w) (1 - s^2 / (3 w^2)) near zero (w ~ 1 there)
    wc = w.clamp_min(_EPS)
    scale = torch.where(small, 2 / wc * (1 - s2 / (3 * wc ** 2)), angle / s)
    return v * scale


def matrix_to_axis_angle(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 3) axis-angle (radians, angle in [0, pi])."""
    return quat_to_axis_angle(matrix_to_quat(m))
