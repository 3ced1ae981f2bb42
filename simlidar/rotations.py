"""Rotation helpers: axis-angle, unit quaternions, rotation matrices, slerp.

Plain numpy functions over arrays of any leading shape ``(...)``. Conventions:

- axis-angle ``(..., 3)``: the rotation axis times the angle in radians (SMPL's format);
- quaternion ``(..., 4)``: unit, scalar first ``(w, x, y, z)``;
- matrix ``(..., 3, 3)``: acts on column vectors, ``v' = R @ v``.

Angles are radians; ``rot_x(a)`` turns by ``a`` counter-clockwise about +x (right-handed).

Which code does the work. ``scipy.spatial.transform.Rotation`` computes the matrices from
axis-angle and quaternions (``axis_angle_to_matrix``, ``quat_to_matrix``, and through them
``rotation_between``): it is 2-5x faster there. The rest stays hand-written numpy because
scipy was measured slower on the paths that call them per frame (``benchmarks/
rotations_bench.py``, alternating old and new; medians of new/old on a shared 2-core machine):
``slerp`` 4.4x (24 joints) to 6.6x (300 x 24), which ``Motion.sample`` runs for every person
at every sweep; ``axis_angle_to_quat`` 1.8x for 24 joints (the same per-sweep path);
``quat_to_axis_angle`` 4.2x, ``matrix_to_quat`` 2.4x and ``matrix_to_axis_angle`` 2.1x on
clips of 300 x 24 (the motion planners'); ``rot_x/y/z`` 8-35x for the scalar angles the
planners pass. Each kept function has its twin test against scipy in ``tests/simlidar/test_rotations.py``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _scipy_input(x, tail: int) -> np.ndarray:
    """x as a writeable float64 (-1, tail) stack: scipy's Cython refuses read-only buffers
    (a np.broadcast_to view, say)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, tail)
    return x if x.flags.writeable else x.copy()


# Below this angle (radians) the series expansions replace sin(a)/a, which loses precision.
_SMALL_ANGLE = 1e-6


def axis_angle_to_quat(aa: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 4) unit quaternion (w, x, y, z)."""
    aa = np.asarray(aa, dtype=np.float64)
    angle = np.linalg.norm(aa, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a, with its Taylor series near zero so tiny rotations stay exact.
    small = angle < _SMALL_ANGLE
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), aa * k], axis=-1)


def quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion (w, x, y, z) -> (..., 3) axis-angle with angle in [0, pi]."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # q and -q are the same rotation; w >= 0 picks the angle in [0, pi].
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < _SMALL_ANGLE
    safe = np.where(small, 1.0, s)
    k = np.where(small, 2.0 / np.maximum(w, _SMALL_ANGLE), angle / safe)
    return xyz * k


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion (w, x, y, z) -> (..., 3, 3) rotation matrix (q need not be unit)."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(_scipy_input(q, 4), scalar_first=True).as_matrix().reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion (w, x, y, z), w >= 0.

    Uses the largest of the four diagonal combinations as the pivot (Shepperd's method),
    so it stays accurate near 180-degree rotations where the trace is about -1.
    """
    m = np.asarray(m, dtype=np.float64)
    lead = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    pivot = np.argmax(cand, axis=-1)
    r = 0.5 * np.sqrt(np.maximum(cand[np.arange(len(m)), pivot], 1e-300))
    inv = 0.25 / r
    q = np.empty((len(m), 4))
    rows = [
        (r, (m[:, 2, 1] - m[:, 1, 2]) * inv, (m[:, 0, 2] - m[:, 2, 0]) * inv, (m[:, 1, 0] - m[:, 0, 1]) * inv),
        ((m[:, 2, 1] - m[:, 1, 2]) * inv, r, (m[:, 0, 1] + m[:, 1, 0]) * inv, (m[:, 0, 2] + m[:, 2, 0]) * inv),
        ((m[:, 0, 2] - m[:, 2, 0]) * inv, (m[:, 0, 1] + m[:, 1, 0]) * inv, r, (m[:, 1, 2] + m[:, 2, 1]) * inv),
        ((m[:, 1, 0] - m[:, 0, 1]) * inv, (m[:, 0, 2] + m[:, 2, 0]) * inv, (m[:, 1, 2] + m[:, 2, 1]) * inv, r),
    ]
    for p, row in enumerate(rows):
        sel = pivot == p
        q[sel] = np.stack([c[sel] for c in row], axis=-1)
    q = np.where(q[:, :1] < 0, -q, q)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.reshape(lead + (4,))


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3) rotation matrix."""
    aa = np.asarray(aa, dtype=np.float64)
    return Rotation.from_rotvec(_scipy_input(aa, 3)).as_matrix().reshape(aa.shape[:-1] + (3, 3))


def matrix_to_axis_angle(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 3) axis-angle with angle in [0, pi]."""
    return quat_to_axis_angle(matrix_to_quat(m))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (..., 4) quaternions: the rotation b, then a."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 4): the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions along the shorter arc.

    q0, q1 : (..., 4) quaternions (w, x, y, z); t : broadcastable to (...), 0 gives q0, 1 gives q1.
    Returns (..., 4) unit quaternions, turning at constant angular speed from q0 to q1.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    # q and -q are one rotation: flip q1 so the path is the short one.
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-8
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _axis_rotation(angle: np.ndarray | float, axis: int) -> np.ndarray:
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


def rot_x(angle: np.ndarray | float) -> np.ndarray:
    """(...) angles in radians -> (..., 3, 3) rotations about +x."""
    return _axis_rotation(angle, 0)


def rot_y(angle: np.ndarray | float) -> np.ndarray:
    """(...) angles in radians -> (..., 3, 3) rotations about +y."""
    return _axis_rotation(angle, 1)


def rot_z(angle: np.ndarray | float) -> np.ndarray:
    """(...) angles in radians -> (..., 3, 3) rotations about +z."""
    return _axis_rotation(angle, 2)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction a to direction b.

    a, b : (..., 3) non-zero vectors (lengths ignored). Returns (..., 3, 3) R with
    R @ a/|a| = b/|b|, turning about a x b. Opposite vectors turn by pi about an axis
    perpendicular to a.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    c = np.sum(a * b, axis=-1, keepdims=True)
    angle = np.arctan2(s, c)
    # For (anti)parallel vectors the cross product vanishes: pick any perpendicular axis.
    fallback = np.cross(a, np.array([1.0, 0.0, 0.0]))
    fallback = np.where(np.linalg.norm(fallback, axis=-1, keepdims=True) < 1e-6,
                        np.cross(a, np.array([0.0, 1.0, 0.0])), fallback)
    fallback /= np.linalg.norm(fallback, axis=-1, keepdims=True)
    unit = np.where(s < 1e-9, fallback, axis / np.where(s < 1e-9, 1.0, s))
    return axis_angle_to_matrix(unit * angle)
