"""The alternative representations against scipy / numpy twins, and their shared interface."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.fft
import torch
from scipy.interpolate import BSpline, make_lsq_spline

from bmlicap import bezier
from bmlicap import representations as rep


def trajectories(rng, shape, T):
    t = np.arange(T)[:, None]
    amp = rng.uniform(0.05, 0.3, size=shape + (1, 3))
    freq = rng.uniform(0.02, 0.2, size=shape + (1, 3))
    return amp * np.sin(2 * np.pi * freq * t + rng.uniform(0, 6, size=shape + (1, 3))) \
        + rng.normal(0, 0.01, size=shape + (T, 3))


def test_linear_is_np_interp():
    rng = np.random.default_rng(0)
    J = trajectories(rng, (2,), 20)
    out = rep.get("linear").reconstruct(J, 6)
    knots = bezier.anchor_times(20, 6)
    for b in range(2):
        for c in range(3):
            np.testing.assert_allclose(out[b, :, c], np.interp(np.arange(20), knots, J[b, knots, c]),
                                       atol=1e-12)


@pytest.mark.parametrize("T,M", [(16, 4), (32, 32), (21, 7)])
def test_dct_is_scipy_orthonormal_dct(T, M):
    rng = np.random.default_rng(T)
    J = trajectories(rng, (3,), T)
    r = rep.get("dct")
    coef = r.encode(J, M)
    ref = scipy.fft.dct(J, type=2, norm="ortho", axis=-2)
    np.testing.assert_allclose(coef, ref[..., :M, :], atol=1e-12)
    padded = np.zeros_like(ref)
    padded[..., :M, :] = ref[..., :M, :]
    np.testing.assert_allclose(r.decode(coef, T), scipy.fft.idct(padded, type=2, norm="ortho", axis=-2),
                               atol=1e-12)


@pytest.mark.parametrize("T,M", [(16, 4), (32, 8), (32, 13), (10, 3), (10, 2)])
def test_bspline_matches_scipy(T, M):
    p = min(3, M - 1)
    interior = np.linspace(0, T - 1, M - p + 1)[1:-1]
    knots = np.r_[np.zeros(p + 1), interior, np.full(p + 1, T - 1.0)]
    x = np.arange(T, dtype=float)
    np.testing.assert_allclose(rep.bspline_basis(T, M),
                               BSpline.design_matrix(x, knots, p).toarray(), atol=1e-12)
    rng = np.random.default_rng(M)
    J = trajectories(rng, (), T)
    out = rep.get("bspline").reconstruct(J, M)
    ref = make_lsq_spline(x, J, knots, k=p)(x)
    np.testing.assert_allclose(out, ref, atol=1e-9)


@pytest.mark.parametrize("name", sorted(rep.REPRESENTATIONS))
def test_interface_shapes_exactness_and_torch(name):
    r = rep.get(name)
    rng = np.random.default_rng(1)
    J = trajectories(rng, (2, 5), 16)
    params = r.encode(J, 4)
    assert params.shape[:2] == (2, 5) and params.size == 2 * 5 * r.budget(4)
    out = r.decode(params, 16)
    assert out.shape == J.shape
    # With every frame a control point, every representation is exact.
    np.testing.assert_allclose(r.reconstruct(J, 16), J, atol=1e-9)
    # Fewer control points lose something, but not everything.
    err = np.sqrt(((out - J) ** 2).mean())
    assert 0 < err < np.sqrt((J ** 2).mean())
    out_t = r.reconstruct(torch.tensor(J), 4)
    assert isinstance(out_t, torch.Tensor)
    np.testing.assert_allclose(out_t.numpy(), out, atol=1e-9)


def test_budgets():
    assert rep.get("bezier_tad").budget(8) == 72
    assert rep.get("dct").budget(8) == 24


@pytest.mark.parametrize("call,match", [
    (lambda: rep.get("wavelet"), "name: was 'wavelet'"),
    (lambda: rep.get("dct").encode(np.zeros((8, 3)), 9), "M: was 9"),
    (lambda: rep.get("linear").encode(np.zeros((8, 3)), 1), "M: was 1"),
    (lambda: rep.get("bspline").encode(np.full((8, 3), np.nan), 4), "J: contains NaN"),
    (lambda: rep.get("bspline").encode(np.zeros((8, 2)), 4), r"J: shape was \(8, 2\)"),
])
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
