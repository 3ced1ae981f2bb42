"""Hierarchical cubic Bezier motion representation (paper section 3.1).

A *chain* is a sequence of anchors, each with a backward and a forward handle:
``chain[..., i, 0]`` the anchor, ``chain[..., i, 1]`` the backward handle C1,
``chain[..., i, 2]`` the forward handle C2, so ``chain`` is ``(..., M, 3, 3)``.
Anchor ``i`` sits at the integer frame time ``knots[i]``; segment ``i`` is the cubic
with control points ``(A_i, C2_i, C1_{i+1}, A_{i+1})`` over ``[knots[i], knots[i+1]]``.
Times are in frames (not seconds), so velocities come out per frame and
accelerations per frame squared; positions keep the input's units (metres).

- :func:`fit` gives the finest chain through every frame: the natural cubic spline on
  uniform knots, solved by a batched Thomas sweep.
- :func:`degrade` keeps ``M`` anchors and fits the handle lengths by the closed-form
  least squares of the paper's equation (4) (trajectory-aware degradation, TAD), or sets
  them without it (``method="uniform"``, the ablation "without TAD").
- :func:`pack` builds the multi-level representation ``[(..., M_l, K, 9)]``, coarse to fine;
  :func:`decode` turns a level back into joint trajectories.
- :func:`resample` re-expresses a chain at other anchor times by de Casteljau subdivision.

Every function takes numpy arrays or torch tensors and answers in kind; the torch path is
differentiable in the trajectories and runs on the tensors' device. Knot times and sample
layouts depend only on ``(T, M)`` and are computed once in numpy and cached.

A note on the paper's equation for the tangent: it writes the direction as
``J C1 / |J C1|`` (pointing backwards) and then ``C1 = J - l d``, which contradict each
other; we take the forward tangent ``d = (C2 - J) / |C2 - J|`` so that both handles
follow the motion with non-negative lengths.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as np
import torch

__all__ = [
    "fit", "evaluate", "anchor_times", "degrade", "pack", "decode", "resample", "validate_schedule",
]

# Below this speed (input units per frame, i.e. 1 nm/frame for metres) a joint counts as
# standing still: its tangent has no direction and both handles collapse onto the anchor.
_STILL = 1e-9
# A 2x2 normal matrix whose determinant is below this fraction of G11*G22 is treated as
# singular (tangents parallel and too few samples to tell the two handles apart).
_SINGULAR_REL = 1e-10


# ----------------------------------------------------------------------------- backends

def _is_torch(x) -> bool:
    return isinstance(x, torch.Tensor)


def _stack(xs, axis, like):
    return torch.stack(xs, dim=axis) if _is_torch(like) else np.stack(xs, axis=axis)


def _where(cond, a, b, like):
    return torch.where(cond, a, b) if _is_torch(like) else np.where(cond, a, b)


def _const(a: np.ndarray, like):
    """Constant array ``a`` in the backend, dtype (if floating) and device of ``like``."""
    if _is_torch(like):
        dtype = like.dtype if np.issubdtype(a.dtype, np.floating) else None
        return torch.as_tensor(a, dtype=dtype, device=like.device)
    if np.issubdtype(a.dtype, np.floating):
        return a.astype(like.dtype, copy=False)
    return a


def _index(idx: np.ndarray, like):
    """Integer index array usable on ``like``'s backend and device."""
    return torch.as_tensor(idx, device=like.device) if _is_torch(like) else idx


def _as_float(x, name: str):
    """``x`` as a floating array of its backend; numpy integers and lists become float64."""
    if _is_torch(x):
        return x if x.is_floating_point() else x.to(torch.float64)
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        if not np.issubdtype(x.dtype, np.number):
            raise ValueError(f"{name}: dtype was {x.dtype}, expected a real number array")
        x = x.astype(np.float64)
    return x


def _check_finite(x, name: str) -> None:
    ok = bool(torch.isfinite(x).all()) if _is_torch(x) else bool(np.isfinite(x).all())
    if not ok:
        raise ValueError(f"{name}: contains NaN or infinite values, expected finite numbers")


def _check_chain(chain, name: str = "chain"):
    chain = _as_float(chain, name)
    if chain.ndim < 3 or tuple(chain.shape[-2:]) != (3, 3):
        raise ValueError(f"{name}: shape was {tuple(chain.shape)}, expected (..., M, 3, 3)")
    if chain.shape[-3] < 2:
        raise ValueError(f"{name}: had {chain.shape[-3]} anchors, expected at least 2")
    _check_finite(chain, name)
    return chain


# ----------------------------------------------------------------------------- fitting

@lru_cache(maxsize=64)
def _thomas_coefficients(T: int) -> tuple[np.ndarray, np.ndarray]:
    """Forward-sweep constants of the natural-spline system for ``T`` uniform knots.

    The system for the per-frame derivatives ``D`` is tridiagonal with sub- and
    super-diagonal 1 and diagonal ``[2, 4, ..., 4, 2]``; it does not depend on the data,
    so the modified super-diagonal ``c'`` and the pivots' inverses are computed once.
    Returns ``(c_prime (T,), inv_pivot (T,))`` float64.
    """
    diag = np.full(T, 4.0)
    diag[0] = diag[-1] = 2.0
    c_prime = np.zeros(T)
    inv_pivot = np.zeros(T)
    inv_pivot[0] = 1.0 / diag[0]
    c_prime[0] = inv_pivot[0]
    for i in range(1, T):
        inv_pivot[i] = 1.0 / (diag[i] - c_prime[i - 1])
        c_prime[i] = inv_pivot[i] if i < T - 1 else 0.0
    return c_prime, inv_pivot


def _natural_derivatives(J):
    """Per-frame derivatives ``(T, ...)`` of the natural spline through ``J`` ``(T, ...)``.

    Time leads so that each Thomas step works on one contiguous slab of everything else.
    """
    T = J.shape[0]
    c_prime, inv_pivot = _thomas_coefficients(T)
    # Right-hand side 3 (J[i+1] - J[i-1]), one-sided at the ends (zero end acceleration).
    rhs = [3.0 * (J[1] - J[0])]
    rhs += [3.0 * (J[i + 1] - J[i - 1]) for i in range(1, T - 1)]
    rhs.append(3.0 * (J[T - 1] - J[T - 2]))
    sweep = [rhs[0] * float(inv_pivot[0])]
    for i in range(1, T):
        sweep.append((rhs[i] - sweep[i - 1]) * float(inv_pivot[i]))
    D = [None] * T
    D[T - 1] = sweep[T - 1]
    for i in range(T - 2, -1, -1):
        D[i] = sweep[i] - float(c_prime[i]) * D[i + 1]
    return _stack(D, 0, J)


def fit(J):
    """The finest cubic Bezier chain through every frame of a joint trajectory.

    Parameters
    ----------
    J : (..., T, 3) float array or tensor, positions (metres) at frames 0..T-1, T >= 2.

    Returns
    -------
    chain : (..., T, 3, 3), [anchor, backward handle C1, forward handle C2] per frame.
        Handles are mirrored about each anchor (C1 continuity), second derivatives agree at
        interior anchors and vanish at both ends: the natural cubic spline on uniform knots,
        with ``C2 - J = J - C1 = D / 3`` for the per-frame derivative ``D``.
    """
    J = _as_float(J, "J")
    if J.ndim < 2 or J.shape[-1] != 3:
        raise ValueError(f"J: shape was {tuple(J.shape)}, expected (..., T, 3)")
    T = J.shape[-2]
    if T < 2:
        raise ValueError(f"J: had T={T} frames, expected at least 2")
    _check_finite(J, "J")
    if _is_torch(J):
        D = _natural_derivatives(J.movedim(-2, 0)).movedim(0, -2)  # (..., T, 3)
        third = D / 3.0
        return torch.stack([J, J - third, J + third], dim=-2)  # (..., T, 3, 3)
    return _fit_numpy(J)


def _fit_numpy(J: np.ndarray) -> np.ndarray:
    """:func:`fit` for numpy: the same sweep done in place on time-major contiguous slabs."""
    T = J.shape[-2]
    c_prime, inv_pivot = _thomas_coefficients(T)
    J_t = np.ascontiguousarray(np.moveaxis(J, -2, 0))  # (T, ..., 3)
    D_t = np.empty_like(J_t)  # holds the right-hand side, then the sweep, then D / 3
    np.subtract(J_t[2:], J_t[:-2], out=D_t[1:-1])
    np.subtract(J_t[1], J_t[0], out=D_t[0])
    np.subtract(J_t[-1], J_t[-2], out=D_t[-1])
    D_t *= 3.0
    D_t[0] *= inv_pivot[0]
    for i in range(1, T):
        D_t[i] -= D_t[i - 1]
        D_t[i] *= inv_pivot[i]
    tmp = np.empty_like(D_t[0])
    for i in range(T - 2, -1, -1):
        np.multiply(D_t[i + 1], c_prime[i], out=tmp)
        D_t[i] -= tmp
    D_t *= 1.0 / 3.0
    out = np.empty(J.shape[:-1] + (3, 3), dtype=J.dtype)  # (..., T, 3, 3)
    out_t = np.moveaxis(out, -3, 0)  # (T, ..., 3, 3) view
    out_t[..., 0, :] = J_t
    np.subtract(J_t, D_t, out=out_t[..., 1, :])
    np.add(J_t, D_t, out=out_t[..., 2, :])
    return out


# ----------------------------------------------------------------------------- evaluation

def anchor_times(T: int, M: int) -> np.ndarray:
    """Frame indices of ``M`` anchors spread over ``T`` frames: ``round(linspace(0, T-1, M))``.

    Halves round up (``floor(x + 0.5)``) rather than to even, so the layout is easy to state.
    For ``2 <= M <= T`` the spacing is at least one frame, so the indices strictly increase.
    Returns ``(M,)`` int64.
    """
    if not (isinstance(T, (int, np.integer)) and T >= 2):
        raise ValueError(f"T: was {T!r}, expected an integer >= 2")
    if not (isinstance(M, (int, np.integer)) and 2 <= M <= T):
        raise ValueError(f"M: was {M!r}, expected an integer in [2, T={T}]")
    return np.floor(np.linspace(0.0, T - 1, int(M)) + 0.5).astype(np.int64)


def _segments(chain):
    """Control points of every segment: ``(..., M-1, 4, 3)``."""
    return _stack([chain[..., :-1, 0, :], chain[..., :-1, 2, :],
                   chain[..., 1:, 1, :], chain[..., 1:, 0, :]], -2, chain)


def _bernstein(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cubic Bernstein weights and their first and second u-derivatives, each (N, 4)."""
    v = 1.0 - u
    b = np.stack([v ** 3, 3 * v * v * u, 3 * v * u * u, u ** 3], -1)
    db = np.stack([-3 * v * v, 3 * v * v - 6 * u * v, 6 * u * v - 3 * u * u, 3 * u * u], -1)
    ddb = np.stack([6 * v, 6 * u - 12 * v, 6 * v - 12 * u, 6 * u], -1)
    return b, db, ddb


def _locate(knots: np.ndarray, t: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment index, local parameter u in [0, 1] and segment duration for times ``t``.

    ``side="right"`` puts a time that sits on an interior knot at the start of the next
    segment, ``"left"`` at the end of the previous one (they differ for derivatives of a
    chain that is only G1 at its knots).
    """
    M = len(knots)
    seg = np.searchsorted(knots, t, side="right" if side == "right" else "left") - 1
    seg = np.clip(seg, 0, M - 2)
    h = (knots[seg + 1] - knots[seg]).astype(np.float64)
    u = (t - knots[seg]) / h
    return seg, u, h


def _check_knots(knots, M: int) -> np.ndarray:
    if knots is None:
        return np.arange(M, dtype=np.float64)
    knots = np.asarray(knots, dtype=np.float64)
    if knots.shape != (M,):
        raise ValueError(f"knots: shape was {knots.shape}, expected ({M},) to match the chain")
    if not np.all(np.isfinite(knots)) or not np.all(np.diff(knots) > 0):
        raise ValueError("knots: were not finite and strictly increasing, expected anchor times")
    return knots


def _check_times(t, knots: np.ndarray, name: str = "t") -> np.ndarray:
    t = np.asarray(t.detach().cpu().numpy() if _is_torch(t) else t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"{name}: shape was {t.shape}, expected (N,) times in frames")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: contains NaN or infinite values, expected finite times")
    # A little slack so that times computed in floating point at the ends still count.
    tol = 1e-9 * max(1.0, abs(knots[-1]))
    if t.size and (t.min() < knots[0] - tol or t.max() > knots[-1] + tol):
        raise ValueError(f"{name}: ranged over [{t.min():g}, {t.max():g}], expected times within "
                         f"[{knots[0]:g}, {knots[-1]:g}]")
    return np.clip(t, knots[0], knots[-1])


def _evaluate(chain, t: np.ndarray, knots: np.ndarray, side: str = "right"):
    seg, u, h = _locate(knots, t, side)
    b, db, ddb = _bernstein(u)
    P = _segments(chain)[..., _index(seg, chain), :, :]  # (..., N, 4, 3)
    b, db, ddb, h = (_const(a, chain) for a in (b, db, ddb, h))
    pos = (b[:, :, None] * P).sum(-2)
    vel = (db[:, :, None] * P).sum(-2) / h[:, None]
    acc = (ddb[:, :, None] * P).sum(-2) / (h * h)[:, None]
    return pos, vel, acc


def evaluate(chain, t, knots=None):
    """Positions, velocities and accelerations of a chain at real times.

    Parameters
    ----------
    chain : (..., M, 3, 3) chain as made by :func:`fit` or :func:`degrade`.
    t : (N,) times in frames within ``[knots[0], knots[-1]]``.
    knots : (M,) strictly increasing anchor times in frames; default ``0..M-1`` (the finest
        chain). For a degraded chain pass ``anchor_times(T, M)``.

    Returns
    -------
    pos (..., N, 3), vel (..., N, 3) per frame, acc (..., N, 3) per frame squared.
    At an interior knot the derivatives are those of the segment that starts there.
    """
    chain = _check_chain(chain)
    knots = _check_knots(knots, chain.shape[-3])
    t = _check_times(t, knots)
    return _evaluate(chain, t, knots)


# ----------------------------------------------------------------------------- degradation

@lru_cache(maxsize=256)
def _tad_layout(T: int, M: int, subsamples: int):
    """Sample layout and constant sums of the handle-length least squares for ``(T, M)``.

    Each segment is sampled strictly inside, at every ``1/subsamples`` frame; the samples at
    the anchors carry no information (both handle weights vanish there).
    Returns a dict of numpy arrays: ``knots (M,)``, ``times (S,)``, ``W1, W2 (M-1, S)``
    (the handle basis weights b1, b2 per segment, zero outside it) and per-segment sums
    ``G11 = sum b1^2``, ``G22 = sum b2^2``, ``G12 = sum b1 b2``, and ``A10, A13, A20, A23``
    (sums of b1, b2 against the anchor weights ``b0 + b1`` and ``b2 + b3``), each ``(M-1,)``.
    """
    knots = anchor_times(T, M)
    times, segs, us = [], [], []
    for i in range(M - 1):
        n = int(knots[i + 1] - knots[i]) * subsamples
        k = np.arange(1, n)
        times.append(knots[i] + k / subsamples)
        segs.append(np.full(len(k), i))
        us.append(k / n)
    times = np.concatenate(times) if times else np.zeros(0)
    segs = np.concatenate(segs).astype(np.int64)
    u = np.concatenate(us)
    b, _, _ = _bernstein(u)
    W1 = np.zeros((M - 1, len(u)))
    W2 = np.zeros((M - 1, len(u)))
    W1[segs, np.arange(len(u))] = b[:, 1]
    W2[segs, np.arange(len(u))] = b[:, 2]
    start = b[:, 0] + b[:, 1]
    end = b[:, 2] + b[:, 3]
    # The residual sums s_j = sum_m b_j(u_m) (Y_m - base_m) are linear in the samples and the
    # anchors, so fold both into one matrix over the sampling grid (every 1/subsamples frame,
    # anchors included): s = S @ Y_grid, rows [segment j=1 ..., segment j=2 ...].
    grid_col = np.rint(times * subsamples).astype(np.int64)
    n_grid = (T - 1) * subsamples + 1
    S = np.zeros((2 * (M - 1), n_grid))
    S[:M - 1, grid_col] = W1[:, np.arange(len(u))] if len(u) else 0.0
    S[M - 1:, grid_col] = W2[:, np.arange(len(u))] if len(u) else 0.0
    seg_i = np.arange(M - 1)
    for rows, Wj in ((slice(0, M - 1), W1), (slice(M - 1, None), W2)):
        S[rows][seg_i, knots[:-1] * subsamples] -= Wj @ start
        S[rows][seg_i, knots[1:] * subsamples] -= Wj @ end
    return dict(
        knots=knots, times=times, integer=(subsamples == 1), W1=W1, W2=W2, S=S,
        grid=np.arange(n_grid) / subsamples,
        G11=W1 @ b[:, 1], G22=W2 @ b[:, 2], G12=W1 @ b[:, 2],
        A10=W1 @ start, A13=W1 @ end, A20=W2 @ start, A23=W2 @ end,
    )


def _unit_tangent(D):
    """Unit vectors along ``D`` (..., 3) and a mask of the moving ones; zero where still."""
    n2 = _dot(D, D)
    if not _is_torch(D):
        moving = n2 > _STILL * _STILL
        n = np.sqrt(n2, out=n2)
        n[~moving] = 1.0
        d = D / n[..., None]
        if not moving.all():
            d[~moving] = 0.0
        return d, moving
    moving = n2 > _STILL * _STILL
    n = _where(moving, n2, n2 * 0 + 1, D) ** 0.5  # safe: no 0/0 in either branch or gradient
    d = D / n[..., None] * moving[..., None]
    return d, moving


def _handle_lengths_numpy(G11, G22, G12, g1, g2, fallback1, fallback2):
    """:func:`_handle_lengths` for numpy: the unconstrained solve everywhere, then the careful
    path only where it is singular, infeasible or uninformed (a small minority)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        det = G11 * G22 - G12 * G12
        a = (G22 * g1 - G12 * g2) / det
        b = (G11 * g2 - G12 * g1) / det
        good = (det > _SINGULAR_REL * G11 * G22) & (a >= 0) & (b >= 0) & (G11 > 0) & (G22 > 0)
    bad = np.nonzero(~good)
    if len(bad[0]):
        a[bad], b[bad] = _handle_lengths(G11[bad], G22[bad], G12[bad], g1[bad], g2[bad],
                                         fallback1[bad], fallback2[bad], G11)
    return a, b


def _handle_lengths(G11, G22, G12, g1, g2, fallback1, fallback2, like):
    """Non-negative least-squares minimiser of ``x^T G x - 2 g^T x`` over ``x = (a, b) >= 0``.

    ``G = [[G11, G12], [G12, G22]]`` is positive semi-definite. The unconstrained solution is
    taken when it is feasible; a singular (rank-one) system, whose minimisers form a line,
    takes the minimiser nearest the fallback lengths; otherwise the better of the two
    one-sided solutions (one length at zero, the other optimal and clamped) is the
    constrained optimum. Where a handle has no
    information at all (``G11 == 0``: a still joint, or no samples inside the segment) it
    takes its fallback length. All arguments broadcast; returns ``(a, b)``.
    """
    zero = G11 * 0
    has1 = G11 > 0
    has2 = G22 > 0
    det = G11 * G22 - G12 * G12
    regular = has1 & has2 & (det > _SINGULAR_REL * G11 * G22)
    det_s = _where(regular, det, zero + 1, like)
    a_full = (G22 * g1 - G12 * g2) / det_s
    b_full = (G11 * g2 - G12 * g1) / det_s
    # Rank one: of all minimisers take the one nearest the fallback (uniform) lengths,
    # x = x_u + pinv(G) (g - G x_u), with pinv(G) = G / trace(G)^2.
    tr2 = (G11 + G22) ** 2
    tr2_s = _where(tr2 > 0, tr2, zero + 1, like)
    e1 = g1 - (G11 * fallback1 + G12 * fallback2)
    e2 = g2 - (G12 * fallback1 + G22 * fallback2)
    a_pinv = fallback1 + (G11 * e1 + G12 * e2) / tr2_s
    b_pinv = fallback2 + (G12 * e1 + G22 * e2) / tr2_s
    a_both = _where(regular, a_full, a_pinv, like)
    b_both = _where(regular, b_full, b_pinv, like)
    both_ok = has1 & has2 & (a_both >= 0) & (b_both >= 0)

    a_only = g1 / _where(has1, G11, zero + 1, like)
    a_only = _where(a_only > 0, a_only, zero, like)
    b_only = g2 / _where(has2, G22, zero + 1, like)
    b_only = _where(b_only > 0, b_only, zero, like)
    f_a = G11 * a_only * a_only - 2 * g1 * a_only  # objective with b = 0
    f_b = G22 * b_only * b_only - 2 * g2 * b_only  # objective with a = 0
    pick_a = f_a <= f_b
    a = _where(both_ok, a_both, _where(pick_a, a_only, zero, like), like)
    b = _where(both_ok, b_both, _where(pick_a, zero, b_only, like), like)
    a = _where(has1, a, fallback1, like)
    b = _where(has2, b, fallback2, like)
    return a, b


def degrade(chain, M: int, method: str = "tad", subsamples: int = 1):
    """A coarser chain with ``M`` anchors that follows the finest chain.

    Parameters
    ----------
    chain : (..., T, 3, 3) the finest chain from :func:`fit` (anchors at frames 0..T-1).
    M : number of anchors, ``2 <= M <= T``; they sit at ``anchor_times(T, M)``.
    method : ``"tad"`` (trajectory-aware: handle lengths from the least squares of the
        paper's equation (4) against the finest curve inside each segment, constrained to be
        non-negative) or ``"uniform"`` (no least squares: each handle is a third of the
        segment's duration times the finest chain's speed at the anchor, i.e. cubic Hermite
        interpolation with the true anchor velocities).
    subsamples : samples of the finest curve per frame inside each segment (1: every frame).
        With 1, segments of one frame have no interior sample and take the uniform lengths,
        which reproduce the finest segment exactly.

    Returns
    -------
    (..., M, 3, 3) chain; the tangent directions at the anchors are the finest chain's.
    The end handles (C1 of the first anchor, C2 of the last) mirror their partners.
    """
    chain = _check_chain(chain)
    T = chain.shape[-3]
    if not (isinstance(M, (int, np.integer)) and 2 <= M <= T):
        raise ValueError(f"M: was {M!r}, expected an integer in [2, T={T}]")
    if method not in ("tad", "uniform"):
        raise ValueError(f"method: was {method!r}, expected 'tad' or 'uniform'")
    if not (isinstance(subsamples, (int, np.integer)) and subsamples >= 1):
        raise ValueError(f"subsamples: was {subsamples!r}, expected an integer >= 1")
    return _degrade(chain, int(M), method, int(subsamples))


def _dot(a, b, spec: str = "...i,...i->..."):
    return torch.einsum(spec, a, b) if _is_torch(a) else np.einsum(spec, a, b)


def _degrade(chain, M: int, method: str, subsamples: int):
    """:func:`degrade` without the argument checks (for :func:`pack`)."""
    T = chain.shape[-3]
    lay = _tad_layout(T, M, subsamples)
    knots = _index(lay["knots"], chain)
    at = (torch.index_select(chain, -3, knots) if _is_torch(chain)
          else np.take(chain, knots, axis=-3))  # (..., M, 3, 3) the finest chain at the anchors
    A = at[..., 0, :]  # (..., M, 3) anchors
    D = 3.0 * (at[..., 2, :] - A)  # (..., M, 3) finest derivative per frame
    d, moving = _unit_tangent(D)
    speed = _dot(d, D)  # (..., M) |D| where moving, 0 where still
    h3 = _const((lay["knots"][1:] - lay["knots"][:-1]) / 3.0, chain)  # (M-1,) frames / 3
    len2_u = h3 * speed[..., :-1]  # (..., M-1) forward handle of each segment's start
    len1_u = h3 * speed[..., 1:]  # (..., M-1) backward handle of each segment's end
    if method == "uniform":
        len2, len1 = len2_u, len1_u
    else:
        if lay["integer"]:
            Y = chain[..., 0, :]  # (..., T, 3) every frame
        else:
            Y = _evaluate(chain, lay["grid"], np.arange(T, dtype=np.float64))[0]  # (..., G, 3)
        # Many tiny products rather than one big GEMM: a big one goes multi-threaded in
        # BLAS and, on a shared machine, its spinning threads cost more than they give.
        s = _const(lay["S"], chain) @ Y  # (2(M-1), G) @ (..., G, 3) -> (..., 2(M-1), 3)
        d0, d1 = d[..., :-1, :], d[..., 1:, :]  # (..., M-1, 3)
        m0 = moving[..., :-1]
        m1 = moving[..., 1:]
        # Basis v1 = b1 d0 (forward handle of the start), v2 = -b2 d1 (backward handle of
        # the end); unit tangents make d.d the moving mask.
        G11 = _const(lay["G11"], chain) * m0
        G22 = _const(lay["G22"], chain) * m1
        G12 = -_const(lay["G12"], chain) * _dot(d0, d1)
        g1 = _dot(d0, s[..., : M - 1, :])
        g2 = -_dot(d1, s[..., M - 1:, :])
        if _is_torch(chain):
            len2, len1 = _handle_lengths(G11, G22, G12, g1, g2, len2_u, len1_u, chain)
        else:
            len2, len1 = _handle_lengths_numpy(G11, G22, G12, g1, g2, len2_u, len1_u)
    # Per anchor: backward length from the segment before, forward from the one after; the
    # ends mirror their only handle.
    back = _stack_cat([len2[..., :1], len1], chain)  # (..., M)
    fwd = _stack_cat([len2, len1[..., -1:]], chain)  # (..., M)
    if _is_torch(chain):
        return torch.stack([A, A - back[..., None] * d, A + fwd[..., None] * d], dim=-2)
    out = np.empty(A.shape[:-1] + (3, 3), dtype=A.dtype)  # (..., M, 3, 3)
    out[..., 0, :] = A
    np.multiply(back[..., None], d, out=out[..., 1, :])
    np.subtract(A, out[..., 1, :], out=out[..., 1, :])
    np.multiply(fwd[..., None], d, out=out[..., 2, :])
    out[..., 2, :] += A
    return out


def _stack_cat(xs, like):
    return torch.cat(xs, dim=-1) if _is_torch(like) else np.concatenate(xs, axis=-1)


# ----------------------------------------------------------------------------- levels

def validate_schedule(schedule: Sequence[int], T: int) -> tuple[int, ...]:
    """Check a schedule of anchor counts: integers >= 2, strictly increasing, ending at ``T``."""
    try:
        sched = tuple(int(m) for m in schedule)
    except (TypeError, ValueError):
        raise ValueError(f"schedule: was {schedule!r}, expected a sequence of anchor counts") from None
    if not sched or any(int(m) != m for m in schedule):
        raise ValueError(f"schedule: was {schedule!r}, expected a non-empty sequence of integers")
    if sched[0] < 2 or any(b <= a for a, b in zip(sched, sched[1:])):
        raise ValueError(f"schedule: was {sched}, expected strictly increasing anchor counts >= 2")
    if sched[-1] != T:
        raise ValueError(f"schedule: was {sched}, expected it to end at T={T} (the full fit)")
    return sched


def pack(J, schedule: Sequence[int], method: str = "tad", subsamples: int = 1):
    """The multi-level Bezier representation of joint trajectories, coarse to fine.

    Parameters
    ----------
    J : (..., T, K, 3) joint positions (metres) at frames 0..T-1.
    schedule : anchor counts per level, strictly increasing and ending at T, e.g.
        ``(4, 8, 16)`` for T = 16 or ``(8, 16, 32)`` for T = 32 (the paper's S = {32, 16, 8}).
    method, subsamples : as :func:`degrade`.

    Returns
    -------
    list of (..., M_l, K, 9): per anchor and joint ``[anchor xyz, C1 xyz, C2 xyz]``; anchors
    of level l at ``anchor_times(T, M_l)``; the last level is the full fit.
    """
    J = _as_float(J, "J")
    if J.ndim < 3 or J.shape[-1] != 3:
        raise ValueError(f"J: shape was {tuple(J.shape)}, expected (..., T, K, 3)")
    T = J.shape[-3]
    sched = validate_schedule(schedule, T)
    if method not in ("tad", "uniform"):
        raise ValueError(f"method: was {method!r}, expected 'tad' or 'uniform'")
    if not (isinstance(subsamples, (int, np.integer)) and subsamples >= 1):
        raise ValueError(f"subsamples: was {subsamples!r}, expected an integer >= 1")
    chain = fit(J.swapaxes(-3, -2))  # (..., K, T, 3, 3)
    levels = []
    for M in sched:
        lvl = chain if M == T else _degrade(chain, M, method, int(subsamples))
        lvl = lvl.swapaxes(-4, -3)  # (..., M, K, 3, 3)
        levels.append(lvl.reshape(*lvl.shape[:-2], 9))
    return levels


def decode(level, T: int):
    """Joint trajectories at frames 0..T-1 from one packed level ``(..., M, K, 9)``.

    Returns ``(..., T, K, 3)``, the level's curves evaluated at every frame.
    """
    level = _as_float(level, "level")
    if level.ndim < 3 or level.shape[-1] != 9:
        raise ValueError(f"level: shape was {tuple(level.shape)}, expected (..., M, K, 9)")
    M = level.shape[-3]
    knots = anchor_times(T, M).astype(np.float64)
    chain = level.reshape(*level.shape[:-1], 3, 3).swapaxes(-4, -3)  # (..., K, M, 3, 3)
    pos, _, _ = _evaluate(_check_chain(chain, "level"), np.arange(T, dtype=np.float64), knots)
    return pos.swapaxes(-3, -2)  # (..., T, K, 3)


def resample(chain, times, knots=None):
    """The same curve expressed with anchors at other times, by de Casteljau subdivision.

    Parameters
    ----------
    chain : (..., M, 3, 3) chain with anchors at ``knots``.
    times : (N,) strictly increasing new anchor times in frames, N >= 2, within
        ``[knots[0], knots[-1]]``.
    knots : (M,) anchor times of ``chain``; default ``0..M-1``.

    Returns
    -------
    (..., N, 3, 3). A new segment that lies inside one old segment is that segment's exact
    restriction (de Casteljau: ``B(u0)``, ``B(u0) + du/3 B'(u0)``, ``B(u1) - du/3 B'(u1)``,
    ``B(u1)``), so when ``times`` contains every old knot in its range (for instance the
    full frame grid) the new chain traces the very same curve. A new segment that straddles
    an old knot cannot be one cubic; it keeps the exact end positions and one-sided
    velocities (cubic Hermite). The first anchor's backward handle and the last anchor's
    forward handle continue the old curve's end velocities.
    """
    chain = _check_chain(chain)
    knots = _check_knots(knots, chain.shape[-3])
    times = _check_times(times, knots, "times")
    if len(times) < 2 or not np.all(np.diff(times) > 0):
        raise ValueError(f"times: were {times.tolist()}, expected at least 2 strictly increasing times")
    pos, vel_right, _ = _evaluate(chain, times, knots, side="right")
    _, vel_left, _ = _evaluate(chain, times, knots, side="left")
    dt = _const(np.diff(times), chain)  # (N-1,)
    back_dt = _stack_cat([dt[:1], dt], chain)  # (N,) duration of the segment before
    fwd_dt = _stack_cat([dt, dt[-1:]], chain)  # (N,) duration of the segment after
    c1 = pos - vel_left * (back_dt[:, None] / 3.0)
    c2 = pos + vel_right * (fwd_dt[:, None] / 3.0)
    return _stack([pos, c1, c2], -2, chain)
