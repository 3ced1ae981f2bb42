"""SMPL kinematics and linear blend skinning in numpy: the body's route for numpy inputs.

The same steps as smplx's ``lbs`` (``batch_rodrigues``, ``batch_rigid_transform``, the weighted
sum of joint transforms), written so that the simulator needs no torch: importing torch costs
every start of the generator about 1.3 s, and a frame poses only a handful of bodies.

Every step is each row's own arithmetic, whatever the batch and whatever the machine's thread
count: elementwise numpy (no fused multiply-adds across ufunc calls) and scipy's sparse product,
a single-threaded loop in a fixed order. No BLAS: OpenBLAS splits a product otherwise with two
threads than with one (the same rows measured different bits), and its threads spin against the
ray caster's. The capture relies on this: a body posed the same in two places of a sweep is
skinned once.

The rotations and the joint chain run in float64 (small arrays); the per-vertex work in float32,
as torch's route does. The two routes differ by float32 rounding only; ``tests/simlidar/test_body.py``
bounds the difference over many poses and shapes.
"""
from __future__ import annotations

import functools

import numpy as np
import scipy.sparse


def rodrigues(aa_N3: np.ndarray) -> np.ndarray:
    """(N, 3) axis-angle radians -> (N, 3, 3) float64 rotation matrices.

    smplx's formula, its 1e-8 included (added to each component before the norm, so a zero
    rotation has a unit axis and comes out as the identity to 1e-8)."""
    aa = np.asarray(aa_N3, np.float64)
    angle = np.sqrt(((aa + 1e-8) ** 2).sum(axis=1, keepdims=True))  # (N, 1)
    rx, ry, rz = np.moveaxis(aa / angle, 1, 0)  # (N,) each
    zero = np.zeros_like(rx)
    k = np.stack([zero, -rz, ry, rz, zero, -rx, -ry, rx, zero], axis=1).reshape(-1, 3, 3)  # (N, 3, 3)
    s, c = np.sin(angle)[:, :, None], np.cos(angle)[:, :, None]
    return np.eye(3) + s * k + (1.0 - c) * _mm(k, k)


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) @ (..., 3, K) written out: a[..., i, j] * b[..., j, k] summed over j in order."""
    return (a[..., :, 0, None] * b[..., None, 0, :] + a[..., :, 1, None] * b[..., None, 1, :]
            + a[..., :, 2, None] * b[..., None, 2, :])


@functools.lru_cache(maxsize=8)
def _levels(parents: tuple[int, ...]) -> list[np.ndarray]:
    """The joints by depth in the tree, below the root: each level's parents lie in earlier levels."""
    depth = np.zeros(len(parents), np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(1, int(depth.max()) + 1)]


def rigid_chain(rot_BJ33: np.ndarray, joints_BJ3: np.ndarray, parents: np.ndarray):
    """Pose the kinematic tree (smplx's ``batch_rigid_transform``), in float64.

    rot_BJ33 : (B, J, 3, 3) each joint's rotation relative to its parent
    joints_BJ3 : (B, J, 3) rest joints, metres
    parents : (J,) int, -1 for the root (joint 0)

    Returns posed joints (B, J, 3) and the skinning transforms (B, J, 3, 4): the rows of each
    joint's world transform less its rest position (rest vertex -> posed vertex). Both are
    views of joint-major arrays (not contiguous).
    """
    parents = np.asarray(parents, np.int64)
    # Joint-major (J, B, ...) views, so a level's rows gather as contiguous blocks.
    rot = np.asarray(rot_BJ33, np.float64).transpose(1, 0, 2, 3)
    rest = np.asarray(joints_BJ3, np.float64).transpose(1, 0, 2)
    rel = rest.copy()
    rel[1:] -= rest[parents[1:]]
    r_world = np.empty(rot.shape)
    t_world = np.empty(rest.shape)
    r_world[0], t_world[0] = rot[0], rel[0]
    # A level at a time: its parents are all posed, so a level is one batched product.
    for idx in _levels(tuple(parents.tolist())):
        par = parents[idx]
        r_par = r_world[par]
        r_world[idx] = _mm(r_par, rot[idx])
        t_world[idx] = _mm(r_par, rel[idx, :, :, None])[..., 0] + t_world[par]
    shift = t_world - _mm(r_world, rest[..., None])[..., 0]  # (J, B, 3)
    transforms = np.concatenate([r_world, shift[..., None]], axis=-1)  # (J, B, 3, 4)
    return t_world.transpose(1, 0, 2), transforms.transpose(1, 0, 2, 3)


class Skinner:
    """Linear blend skinning with a body's (V, J) weights, kept sparse (most vertices follow
    one or two joints: 22k of the default body's 329k weights are nonzero)."""

    def __init__(self, weights_VJ: np.ndarray):
        self.weights = scipy.sparse.csr_matrix(np.asarray(weights_VJ, np.float32))  # (V, J)
        self.num_vertices, self.num_joints = self.weights.shape

    def __call__(self, transforms_BJ34: np.ndarray, v_posed_BV3: np.ndarray, trans_B3: np.ndarray | None = None,
                 out: np.ndarray | None = None) -> np.ndarray:
        """transforms (B, J, 3, 4) from ``rigid_chain``, v_posed (B, V, 3) rest-pose vertices and
        trans (B, 3) metres (None: none) -> (B, V, 3) float32 posed vertices, written into
        ``out`` when given. Per vertex: ((T0 x + T1 y) + T2 z) + T3, then + trans, in float32."""
        B, J = transforms_BJ34.shape[:2]
        V = self.num_vertices
        a_J12B = np.ascontiguousarray(np.asarray(transforms_BJ34, np.float32).reshape(B, J, 12).transpose(1, 2, 0))
        # W[v, j] * A[j, (i, c, b)] -> T[v, (i, c, b)]: each vertex's blended 3x4 transform
        t = self.weights @ a_J12B.reshape(J, 12 * B)  # (V, 12 B) float32
        # A strided view, read once by the sums below: copying it to (12 B, V) first cost more
        # than the sums (3.8-6x the whole call at 3-7 bodies, measured; the same bits).
        t_34BV = t.T.reshape(3, 4, B, V)
        p_3BV = np.ascontiguousarray(np.asarray(v_posed_BV3, np.float32).transpose(2, 0, 1))  # (3, B, V)
        # In place, in the order written above: two (3, B, V) buffers rather than seven.
        acc = np.multiply(t_34BV[:, 0], p_3BV[0])
        term = np.multiply(t_34BV[:, 1], p_3BV[1])
        acc += term
        np.multiply(t_34BV[:, 2], p_3BV[2], out=term)
        acc += term
        acc += t_34BV[:, 3]
        if trans_B3 is not None:
            acc += np.asarray(trans_B3, np.float32).T[:, :, None]
        if out is None:
            return np.ascontiguousarray(acc.transpose(1, 2, 0))
        out[...] = acc.transpose(1, 2, 0)
        return out
