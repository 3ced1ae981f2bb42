"""Motion representations compared with the Bezier chain (the rows of the paper's Table 2).

Every representation turns a trajectory ``J`` ``(..., T, 3)`` into a few parameters with
``encode(J, M)`` and back into ``(..., T, 3)`` with ``decode(params, T)``; ``M`` is the
number of control points (anchors, coefficients or B-spline control points) and
``floats_per_point`` the numbers each control point costs per joint, so that budgets can be
matched: a Bezier anchor carries 9 numbers (anchor and two handles), every other control
point 3.

- ``bezier_tad``: :func:`bmlicap.bezier.degrade` with trajectory-aware degradation.
- ``bezier_uniform``: the same anchors, handle lengths without the least squares
  (the ablation "without TAD").
- ``linear``: the trajectory at the same anchor frames, joined by straight lines.
- ``dct``: the first ``M`` coefficients of the orthonormal DCT-II along time.
- ``bspline``: the least-squares clamped uniform B-spline with ``M`` control points
  (cubic; degree ``M - 1`` when ``M < 4``).

The last three are linear maps, held as cached ``(M, T)`` encoder and ``(T, M)`` decoder
matrices; all five accept numpy arrays or torch tensors and answer in kind.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import torch

from bmlicap import bezier

__all__ = ["Representation", "REPRESENTATIONS", "get", "linear_matrices", "dct_matrices",
           "bspline_basis", "bspline_matrices"]


def _check_TM(T: int, M: int) -> None:
    if not (isinstance(T, (int, np.integer)) and T >= 2):
        raise ValueError(f"T: was {T!r}, expected an integer >= 2")
    if not (isinstance(M, (int, np.integer)) and 2 <= M <= T):
        raise ValueError(f"M: was {M!r}, expected an integer in [2, T={T}]")


@lru_cache(maxsize=256)
def linear_matrices(T: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear interpolation through the anchors ``anchor_times(T, M)``.

    Returns ``(E (M, T), D (T, M))`` float64: ``E`` picks the anchor frames, ``D`` holds the
    hat-function weights of every frame.
    """
    _check_TM(T, M)
    knots = bezier.anchor_times(T, M)
    E = np.zeros((M, T))
    E[np.arange(M), knots] = 1.0
    t = np.arange(T)
    seg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, M - 2)
    u = (t - knots[seg]) / (knots[seg + 1] - knots[seg])
    D = np.zeros((T, M))
    D[t, seg] = 1.0 - u
    D[t, seg + 1] += u
    return E, D


@lru_cache(maxsize=256)
def dct_matrices(T: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    """Truncated orthonormal DCT-II along time.

    ``C[k, t] = s_k cos(pi (t + 1/2) k / T)`` with ``s_0 = sqrt(1/T)``, else ``sqrt(2/T)``;
    returns ``(E = C[:M] (M, T), D = C[:M].T (T, M))`` float64.
    """
    _check_TM(T, M)
    k = np.arange(M)[:, None]
    t = np.arange(T)[None, :]
    C = np.cos(np.pi * (t + 0.5) * k / T) * np.sqrt(2.0 / T)
    C[0] *= np.sqrt(0.5)
    return C, C.T.copy()


def bspline_basis(T: int, M: int) -> np.ndarray:
    """Clamped uniform B-spline basis with ``M`` control points at frames ``0..T-1``.

    Degree ``p = min(3, M - 1)``; knots: ``p + 1`` copies of 0 and of ``T - 1`` and
    ``M - p - 1`` interior knots evenly spaced between. Cox-de Boor recursion.
    Returns ``B (T, M)`` float64 with rows summing to 1.
    """
    _check_TM(T, M)
    p = min(3, M - 1)
    interior = np.linspace(0.0, T - 1, M - p + 1)[1:-1]
    knots = np.concatenate([np.zeros(p + 1), interior, np.full(p + 1, T - 1.0)])
    t = np.arange(T, dtype=np.float64)
    # Degree 0: indicator of [k_i, k_{i+1}); the last frame belongs to the last real span.
    n_spans = len(knots) - 1
    N = np.zeros((T, n_spans))
    for i in range(n_spans):
        if knots[i + 1] > knots[i]:
            N[:, i] = (t >= knots[i]) & (t < knots[i + 1])
    last = max(i for i in range(n_spans) if knots[i + 1] > knots[i])
    N[t == knots[-1], last] = 1.0
    for d in range(1, p + 1):
        nxt = np.zeros((T, n_spans - d))
        for i in range(n_spans - d):
            left = knots[i + d] - knots[i]
            right = knots[i + d + 1] - knots[i + 1]
            if left > 0:
                nxt[:, i] += (t - knots[i]) / left * N[:, i]
            if right > 0:
                nxt[:, i] += (knots[i + d + 1] - t) / right * N[:, i + 1]
        N = nxt
    return N  # (T, M)


@lru_cache(maxsize=256)
def bspline_matrices(T: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares B-spline fit: ``(E = pinv(B) (M, T), D = B (T, M))`` float64."""
    B = bspline_basis(T, M)
    return np.linalg.pinv(B), B


def _apply(W: np.ndarray, X):
    """``W @ X`` over the time axis: ``W (P, Q)``, ``X (..., Q, 3)`` -> ``(..., P, 3)``."""
    if isinstance(X, torch.Tensor):
        return torch.as_tensor(W, dtype=X.dtype, device=X.device) @ X
    return W.astype(X.dtype, copy=False) @ X


def _as_traj(J, name: str = "J"):
    if isinstance(J, torch.Tensor):
        J = J if J.is_floating_point() else J.to(torch.float64)
        finite = bool(torch.isfinite(J).all())
    else:
        J = np.asarray(J, dtype=np.result_type(np.asarray(J).dtype, np.float32))
        finite = bool(np.isfinite(J).all())
    if J.ndim < 2 or J.shape[-1] != 3:
        raise ValueError(f"{name}: shape was {tuple(J.shape)}, expected (..., T, 3)")
    if not finite:
        raise ValueError(f"{name}: contains NaN or infinite values, expected finite numbers")
    return J


@dataclass(frozen=True)
class Representation:
    """One representation: ``encode(J (..., T, 3), M) -> params`` and
    ``decode(params, T) -> (..., T, 3)``; ``floats_per_point`` numbers per control point."""

    name: str
    floats_per_point: int
    _encode: Callable
    _decode: Callable

    def encode(self, J, M: int):
        J = _as_traj(J)
        _check_TM(J.shape[-2], M)
        return self._encode(J, int(M))

    def decode(self, params, T: int):
        return self._decode(params, int(T))

    def reconstruct(self, J, M: int):
        """``decode(encode(J, M), T)``: the trajectory as this representation keeps it."""
        J = _as_traj(J)
        return self.decode(self.encode(J, M), J.shape[-2])

    def budget(self, M: int) -> int:
        """Numbers per joint trajectory at ``M`` control points."""
        return self.floats_per_point * int(M)


def _matrix_rep(name: str, matrices: Callable) -> Representation:
    def encode(J, M):
        E, _ = matrices(J.shape[-2], M)
        return _apply(E, J)  # (..., M, 3)

    def decode(params, T):
        _, D = matrices(T, params.shape[-2])
        return _apply(D, params)  # (..., T, 3)

    return Representation(name, 3, encode, decode)


def _bezier_rep(name: str, method: str) -> Representation:
    def encode(J, M):
        return bezier.degrade(bezier.fit(J), M, method=method)  # (..., M, 3, 3)

    def decode(chain, T):
        knots = bezier.anchor_times(T, chain.shape[-3])
        return bezier.evaluate(chain, np.arange(T, dtype=np.float64), knots)[0]

    return Representation(name, 9, encode, decode)


REPRESENTATIONS: dict[str, Representation] = {
    "bezier_tad": _bezier_rep("bezier_tad", "tad"),
    "bezier_uniform": _bezier_rep("bezier_uniform", "uniform"),
    "linear": _matrix_rep("linear", linear_matrices),
    "dct": _matrix_rep("dct", dct_matrices),
    "bspline": _matrix_rep("bspline", bspline_matrices),
}


def get(name: str) -> Representation:
    """The representation called ``name`` (one of :data:`REPRESENTATIONS`)."""
    if name not in REPRESENTATIONS:
        raise ValueError(f"name: was {name!r}, expected one of {sorted(REPRESENTATIONS)}")
    return REPRESENTATIONS[name]
