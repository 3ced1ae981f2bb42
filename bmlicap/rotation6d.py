"""Rotation conversions in torch: the 6-D continuous representation, matrices, axis-angle.

The 6-D representation (Zhou et al., "On the Continuity of Rotation Representations in Neural
Networks", CVPR 2019) holds the first two *columns* of the rotation matrix. Decoding runs
Gram-Schmidt on the two 3-vectors and takes their cross product as the third column, so any
6-vector with non-parallel halves maps to a rotation. Two layouts of the six numbers:

- ``"concat"`` (the default, this project's): ``[R[:, 0], R[:, 1]]``, the columns one after the other;
- ``"lidarcap"``: ``R[:, :2]`` read row by row, ``[R00, R01, R10, R11, R20, R21]``: the layout of
  LiDARCap's (and SPIN's) ``rot6d_to_rotmat``, which views the 6-vector as (3, 2). Use it to
  load LiDARCap's weights, whose output layer emits that order.

All functions take tensors of any leading shape ``(...)``, stay on the input's device and dtype,
and are differentiable. Matrices act on column vectors (``v' = R @ v``); axis-angle is the axis
times the angle in radians (SMPL's pose format). ``roma`` does the work (Gram-Schmidt,
rotation vectors, quaternion to rotation vector); roma's quaternions are scalar *last*, ours
scalar first ``(w, x, y, z)``, as ``simlidar.rotations``. ``matrix_to_quat`` stays
hand-written: roma's ``rotmat_to_unitquat`` was 1.37x slower on a training batch (32 x 16 x 24
matrices, one thread, median of 7 alternations), and the IK's pose output runs it every step.
The tests hold all of them equal to scipy and to ``simlidar.rotations``.
"""
from __future__ import annotations

import roma
import torch
import torch.nn.functional as F

__all__ = [
    "rot6d_to_matrix", "matrix_to_rot6d", "axis_angle_to_matrix", "matrix_to_axis_angle",
    "matrix_to_quat", "quat_to_axis_angle", "LAYOUTS",
]

LAYOUTS = ("concat", "lidarcap")
# Keeps normalisations finite for degenerate 6-D inputs (parallel or zero halves).
_EPS = 1e-8


def _check_last(x: torch.Tensor, name: str, shape: tuple[int, ...]) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.ndim - len(shape):]) != shape or x.ndim < len(shape):
        raise ValueError(f"{name} has shape {tuple(x.shape)}, expected (..., {', '.join(map(str, shape))})")


def _check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise ValueError(f"layout is {layout!r}, expected one of {', '.join(LAYOUTS)}")


def rot6d_to_matrix(r6: torch.Tensor, layout: str = "concat") -> torch.Tensor:
    """(..., 6) 6-D rotations -> (..., 3, 3) rotation matrices (Gram-Schmidt)."""
    _check_last(r6, "r6", (6,))
    _check_layout(layout)
    cols = r6.unflatten(-1, (3, 2)) if layout == "lidarcap" else r6.unflatten(-1, (2, 3)).transpose(-1, -2)
    return roma.special_gramschmidt(cols, epsilon=_EPS)


def matrix_to_rot6d(m: torch.Tensor, layout: str = "concat") -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 6): the first two columns in ``layout``."""
    _check_last(m, "m", (3, 3))
    _check_layout(layout)
    cols = m[..., :, :2]  # (..., 3, 2)
    return cols.flatten(-2) if layout == "lidarcap" else cols.transpose(-1, -2).flatten(-2)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle (radians) -> (..., 3, 3) rotation matrix (Rodrigues)."""
    _check_last(aa, "aa", (3,))
    return roma.rotvec_to_rotmat(aa)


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
    return roma.unitquat_to_rotvec(roma.quat_wxyz_to_xyzw(q), shortest_arc=True)


def matrix_to_axis_angle(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 3) axis-angle (radians, angle in [0, pi])."""
    return quat_to_axis_angle(matrix_to_quat(m))
