"""bmlicap.bezier against independent twins: scipy's natural spline, scipy's NNLS per segment,
literal de Casteljau subdivision; plus the edge cases of trajectory-aware degradation."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.interpolate import CubicSpline
from scipy.optimize import nnls

from bmlicap import bezier as bz


def smooth_trajectories(rng, shape, T):
    """Random smooth 3-D trajectories (..., T, 3): a few sinusoids plus a drift, metres."""
    t = np.arange(T)[:, None]
    out = np.zeros(shape + (T, 3))
    for _ in range(3):
        amp = rng.uniform(0.02, 0.3, size=shape + (1, 3))
        freq = rng.uniform(0.02, 0.25, size=shape + (1, 3))
        phase = rng.uniform(0, 2 * np.pi, size=shape + (1, 3))
        out += amp * np.sin(2 * np.pi * freq * t + phase)
    return out + rng.normal(0, 0.01, size=shape + (1, 3)) * t


def bernstein(u):
    v = 1 - u
    return np.stack([v ** 3, 3 * v * v * u, 3 * v * u * u, u ** 3], -1)


# ----------------------------------------------------------------------------- fit

@pytest.mark.parametrize("T", [2, 3, 5, 16, 33])
def test_fit_is_scipy_natural_spline(T):
    rng = np.random.default_rng(T)
    J = rng.normal(size=(4, 2, T, 3)).cumsum(-2)
    chain = bz.fit(J)
    assert chain.shape == (4, 2, T, 3, 3)
    cs = CubicSpline(np.arange(T), J, axis=-2, bc_type="natural")
    t = np.concatenate([rng.uniform(0, T - 1, 50), np.arange(T)])
    pos, vel, acc = bz.evaluate(chain, t)
    assert pos.shape == vel.shape == acc.shape == (4, 2, len(t), 3)
    np.testing.assert_allclose(pos, cs(t), atol=1e-9, rtol=0)
    np.testing.assert_allclose(vel, cs(t, 1), atol=1e-9, rtol=0)
    np.testing.assert_allclose(acc, cs(t, 2), atol=1e-9, rtol=0)


def test_fit_structure_mirrored_handles_c2_and_natural_ends():
    rng = np.random.default_rng(1)
    J = smooth_trajectories(rng, (3,), 20)
    chain = bz.fit(J)
    np.testing.assert_array_equal(chain[..., 0, :], J)
    np.testing.assert_allclose(chain[..., 2, :] - chain[..., 0, :],
                               chain[..., 0, :] - chain[..., 1, :], atol=1e-14)
    knots = np.arange(20.0)
    _, v_l, a_l = bz._evaluate(chain, knots, knots, side="left")
    _, v_r, a_r = bz._evaluate(chain, knots, knots, side="right")
    np.testing.assert_allclose(v_l, v_r, atol=1e-12)
    np.testing.assert_allclose(a_l[..., 1:-1, :], a_r[..., 1:-1, :], atol=1e-12)
    np.testing.assert_allclose(a_r[..., 0, :], 0, atol=1e-12)
    np.testing.assert_allclose(a_l[..., -1, :], 0, atol=1e-12)


def test_fit_linear_motion_is_exact():
    v = np.array([0.1, -0.2, 0.05])
    J = np.arange(7)[:, None] * v + 1.0
    chain = bz.fit(J)
    np.testing.assert_allclose(3 * (chain[:, 2] - chain[:, 0]), np.tile(v, (7, 1)), atol=1e-14)


def test_fit_torch_matches_numpy_float32_and_is_differentiable():
    rng = np.random.default_rng(2)
    J = smooth_trajectories(rng, (2, 3), 12)
    ref = bz.fit(J)
    out = bz.fit(torch.tensor(J, dtype=torch.float32))
    assert out.dtype == torch.float32 and out.shape == ref.shape
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)
    assert bz.fit(J.astype(np.float32)).dtype == np.float32
    Jt = torch.tensor(J[0, 0, :6], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(bz.fit, (Jt,))


# ----------------------------------------------------------------------------- layout

def test_anchor_times_examples():
    np.testing.assert_array_equal(bz.anchor_times(16, 4), [0, 5, 10, 15])
    np.testing.assert_array_equal(bz.anchor_times(16, 16), np.arange(16))
    np.testing.assert_array_equal(bz.anchor_times(32, 2), [0, 31])
    for T in range(2, 40):
        for M in range(2, T + 1):
            k = bz.anchor_times(T, M)
            assert k[0] == 0 and k[-1] == T - 1 and np.all(np.diff(k) >= 1)


# ----------------------------------------------------------------------------- degrade

def tad_twin(chain, M, subsamples=1):
    """Slow reference of TAD: per joint and segment, scipy NNLS on the explicit design matrix.

    Returns (lengths_fwd (..., M-1), lengths_back (..., M-1), unconstrained_negative count).
    """
    T = chain.shape[-3]
    knots = bz.anchor_times(T, M)
    flat = chain.reshape(-1, T, 3, 3)
    fwd = np.zeros((len(flat), M - 1))
    back = np.zeros((len(flat), M - 1))
    negative = 0
    for n, ch in enumerate(flat):
        cs = CubicSpline(np.arange(T), ch[:, 0], bc_type="natural")
        for i in range(M - 1):
            t0, t1 = knots[i], knots[i + 1]
            P0, P3 = ch[t0, 0], ch[t1, 0]
            d0 = cs(t0, 1) / np.linalg.norm(cs(t0, 1))
            d1 = cs(t1, 1) / np.linalg.norm(cs(t1, 1))
            k = np.arange(1, (t1 - t0) * subsamples)
            tm = t0 + k / subsamples
            u = (tm - t0) / (t1 - t0)
            b = bernstein(u)
            Y = cs(tm)
            r = Y - (b[:, :1] + b[:, 1:2]) * P0 - (b[:, 2:3] + b[:, 3:]) * P3
            A = np.stack([(b[:, 1:2] * d0).ravel(), (-b[:, 2:3] * d1).ravel()], 1)
            x, _ = nnls(A, r.ravel())
            free = np.linalg.lstsq(A, r.ravel(), rcond=None)[0]
            negative += int((free < 0).any())
            fwd[n, i], back[n, i] = x
    return fwd.reshape(chain.shape[:-3] + (M - 1,)), back.reshape(chain.shape[:-3] + (M - 1,)), negative


def lengths_of(deg):
    """Handle lengths (forward of each segment start, backward of each segment end)."""
    fwd = np.linalg.norm(deg[..., :-1, 2, :] - deg[..., :-1, 0, :], axis=-1)
    back = np.linalg.norm(deg[..., 1:, 0, :] - deg[..., 1:, 1, :], axis=-1)
    return fwd, back


@pytest.mark.parametrize("T,M,sub", [(16, 4, 1), (32, 8, 1), (32, 16, 1), (20, 5, 3)])
def test_tad_matches_nnls_twin(T, M, sub):
    rng = np.random.default_rng(T + M + sub)
    # Smooth motion plus jitter, so that some unconstrained lengths come out negative.
    J = smooth_trajectories(rng, (12,), T) + rng.normal(0, 0.02, size=(12, T, 3))
    chain = bz.fit(J)
    deg = bz.degrade(chain, M, subsamples=sub)
    fwd_ref, back_ref, negative = tad_twin(chain, M, sub)
    assert negative > 0, "the data should exercise the non-negativity guard"
    fwd, back = lengths_of(deg)
    np.testing.assert_allclose(fwd, fwd_ref, atol=1e-9)
    np.testing.assert_allclose(back, back_ref, atol=1e-9)


def test_degrade_anchors_tangents_and_shapes():
    rng = np.random.default_rng(3)
    J = smooth_trajectories(rng, (2, 5), 32)
    chain = bz.fit(J)
    knots = bz.anchor_times(32, 8)
    for method in ("tad", "uniform"):
        deg = bz.degrade(chain, 8, method=method)
        assert deg.shape == (2, 5, 8, 3, 3)
        np.testing.assert_array_equal(deg[..., 0, :], J[..., knots, :])
        # Both handles lie on the finest tangent, on their own sides of the anchor.
        d = chain[..., knots, 2, :] - chain[..., knots, 0, :]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        for h, sign in ((deg[..., 2, :] - deg[..., 0, :], 1), (deg[..., 0, :] - deg[..., 1, :], 1)):
            along = (h * d).sum(-1)
            assert np.all(sign * along >= -1e-12)
            np.testing.assert_allclose(h, along[..., None] * d, atol=1e-12)


def test_uniform_is_hermite_with_true_velocities():
    rng = np.random.default_rng(4)
    J = smooth_trajectories(rng, (3,), 16)
    chain = bz.fit(J)
    knots = bz.anchor_times(16, 4)
    deg = bz.degrade(chain, 4, method="uniform")
    _, vel, _ = bz.evaluate(deg, knots.astype(float), knots)
    _, vel_ref, _ = bz.evaluate(chain, knots.astype(float))
    np.testing.assert_allclose(vel, vel_ref, atol=1e-12)


def test_tad_never_worse_than_uniform_on_its_samples():
    rng = np.random.default_rng(5)
    J = smooth_trajectories(rng, (20,), 32) + rng.normal(0, 0.01, size=(20, 32, 3))
    chain = bz.fit(J)
    for M in (2, 4, 8, 16):
        knots = bz.anchor_times(32, M)
        err = {m: ((bz.evaluate(bz.degrade(chain, M, method=m), np.arange(32.0), knots)[0] - J) ** 2)
               .sum((-1, -2)) for m in ("tad", "uniform")}
        assert np.all(err["tad"] <= err["uniform"] + 1e-12)


def test_one_frame_segments_reproduce_the_finest_chain():
    rng = np.random.default_rng(6)
    chain = bz.fit(smooth_trajectories(rng, (4,), 10))
    for sub in (1, 4):
        np.testing.assert_allclose(bz.degrade(chain, 10, subsamples=sub), chain, atol=1e-12)
    # M = T - 1 leaves one two-frame segment; every other segment is the finest one.
    deg = bz.degrade(chain, 9)
    knots = bz.anchor_times(10, 9)
    t = np.linspace(0, 9, 200)
    same = np.isin(np.floor(t), knots[:-1][np.diff(knots) == 1])
    p_deg = bz.evaluate(deg, t, knots)[0]
    p_ref = bz.evaluate(chain, t)[0]
    np.testing.assert_allclose(p_deg[:, same], p_ref[:, same], atol=1e-12)


def test_still_joint_gives_finite_collapsed_handles():
    J = np.zeros((2, 16, 3))
    J[0] += [0.3, -0.1, 1.0]  # standing still throughout
    t = np.arange(16.0)
    J[1, :, 0] = np.cos(2 * np.pi * t / 15.0)  # turning points, not still
    J[1, :8, 1] = 0.5  # still for a while, then moving
    J[1, 8:, 1] = 0.5 + 0.01 * (t[8:] - 7) ** 2
    for method in ("tad", "uniform"):
        for sub in (1, 3):
            deg = bz.degrade(bz.fit(J), 4, method=method, subsamples=sub)
            assert np.all(np.isfinite(deg))
            np.testing.assert_allclose(deg[0], np.broadcast_to(J[0, :4, None, :], (4, 3, 3)), atol=0)
    # Torch: a still joint must not poison the gradient.
    Jt = torch.tensor(J, requires_grad=True)
    bz.degrade(bz.fit(Jt), 4).sum().backward()
    assert torch.isfinite(Jt.grad).all()


def test_singular_system_keeps_straight_uniform_motion_exact():
    # T=5, M=3: two-frame segments with one sample each and parallel tangents: singular.
    v = np.array([0.2, 0.1, -0.3])
    J = np.arange(5)[:, None] * v
    deg = bz.degrade(bz.fit(J), 3)
    knots = bz.anchor_times(5, 3)
    t = np.linspace(0, 4, 41)
    pos, vel, _ = bz.evaluate(deg, t, knots)
    np.testing.assert_allclose(pos, t[:, None] * v, atol=1e-12)
    np.testing.assert_allclose(vel, np.tile(v, (len(t), 1)), atol=1e-12)


def test_handle_lengths_edge_cases_directly():
    f = lambda *a: bz._handle_lengths(*(np.array(x, dtype=float) for x in a), np.zeros(1))
    # Regular and feasible: the plain 2x2 solve.
    a, b = f(2.0, 3.0, 0.5, 1.0, 2.0, 9.0, 9.0)
    np.testing.assert_allclose(np.array([[2, .5], [.5, 3]]) @ [a, b], [1, 2])
    # Negative unconstrained solution: the constrained optimum puts that length at zero.
    a, b = f(1.0, 1.0, 0.0, -1.0, 2.0, 9.0, 9.0)
    assert (a, b) == (0.0, 2.0)
    # No information at all: the fallback lengths.
    a, b = f(0.0, 0.0, 0.0, 0.0, 0.0, 0.25, 0.5)
    assert (a, b) == (0.25, 0.5)


def test_degrade_torch_matches_numpy_and_gradcheck():
    rng = np.random.default_rng(7)
    J = smooth_trajectories(rng, (6,), 16) + rng.normal(0, 0.02, size=(6, 16, 3))
    for method, sub in (("tad", 1), ("tad", 2), ("uniform", 1)):
        ref = bz.degrade(bz.fit(J), 4, method=method, subsamples=sub)
        out = bz.degrade(bz.fit(torch.tensor(J)), 4, method=method, subsamples=sub)
        np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)
    Jt = torch.tensor(smooth_trajectories(rng, (), 9), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: bz.degrade(bz.fit(x), 3), (Jt,))


# ----------------------------------------------------------------------------- pack

def test_pack_levels_and_decode():
    rng = np.random.default_rng(8)
    J = smooth_trajectories(rng, (3, 24), 32).swapaxes(-3, -2)  # (B, T, K, 3)
    levels = bz.pack(J, (8, 16, 32))
    assert [lvl.shape for lvl in levels] == [(3, 8, 24, 9), (3, 16, 24, 9), (3, 32, 24, 9)]
    chain = bz.fit(J.swapaxes(-3, -2))
    np.testing.assert_allclose(levels[-1], chain.swapaxes(-4, -3).reshape(3, 32, 24, 9), atol=0)
    np.testing.assert_allclose(levels[0], bz.degrade(chain, 8).swapaxes(-4, -3).reshape(3, 8, 24, 9))
    np.testing.assert_allclose(bz.decode(levels[-1], 32), J, atol=1e-12)
    coarse = bz.decode(levels[0], 32)
    assert coarse.shape == J.shape
    np.testing.assert_allclose(coarse[:, bz.anchor_times(32, 8)], J[:, bz.anchor_times(32, 8)], atol=1e-12)
    lt = bz.pack(torch.tensor(J), (8, 16, 32))
    for a, b in zip(lt, levels):
        np.testing.assert_allclose(a.numpy(), b, atol=1e-12)


# ----------------------------------------------------------------------------- resample

def de_casteljau_split(P, u):
    """Literal de Casteljau: the two halves of the cubic P (4, 3) split at u."""
    P01, P12, P23 = (1 - u) * P[0] + u * P[1], (1 - u) * P[1] + u * P[2], (1 - u) * P[2] + u * P[3]
    P012, P123 = (1 - u) * P01 + u * P12, (1 - u) * P12 + u * P23
    P0123 = (1 - u) * P012 + u * P123
    return np.stack([P[0], P01, P012, P0123]), np.stack([P0123, P123, P23, P[3]])


def test_resample_is_de_casteljau():
    rng = np.random.default_rng(9)
    chain = rng.normal(size=(2, 3, 3))  # one segment over [0, 1]
    u = 0.3
    out = bz.resample(chain, [0.0, u, 1.0])
    left, right = de_casteljau_split(np.stack([chain[0, 0], chain[0, 2], chain[1, 1], chain[1, 0]]), u)
    np.testing.assert_allclose(out[0, 0], left[0], atol=1e-12)
    np.testing.assert_allclose(out[0, 2], left[1], atol=1e-12)
    np.testing.assert_allclose(out[1, 1], left[2], atol=1e-12)
    np.testing.assert_allclose(out[1, 0], left[3], atol=1e-12)
    np.testing.assert_allclose(out[1, 2], right[1], atol=1e-12)
    np.testing.assert_allclose(out[2, 1], right[2], atol=1e-12)


def test_resample_traces_the_same_curve():
    rng = np.random.default_rng(10)
    J = smooth_trajectories(rng, (5,), 32) + rng.normal(0, 0.01, size=(5, 32, 3))
    chain = bz.fit(J)
    t = np.linspace(0, 31, 1000)
    for M in (4, 8, 16):
        knots = bz.anchor_times(32, M)
        deg = bz.degrade(chain, M)
        ref = bz.evaluate(deg, t, knots)[0]
        for times in (np.arange(32.0), np.union1d(knots, [2.5, 7.25, 30.0])):
            out = bz.resample(deg, times, knots)
            assert out.shape == (5, len(times), 3, 3)
            assert np.abs(bz.evaluate(out, t, times)[0] - ref).max() < 1e-6
        # Times that straddle old knots: exact at the new anchors, close in between.
        fine = bz.anchor_times(32, 2 * M).astype(float)
        out = bz.resample(deg, fine, knots)
        np.testing.assert_allclose(out[..., 0, :], bz.evaluate(deg, fine, knots)[0], atol=1e-12)
    tt = torch.tensor(chain)
    np.testing.assert_allclose(bz.resample(tt, [0.0, 3.5, 31.0]).numpy(),
                               bz.resample(chain, [0.0, 3.5, 31.0]), atol=1e-12)


# ----------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("call,match", [
    (lambda: bz.fit(np.zeros((1, 3))), "J: had T=1"),
    (lambda: bz.fit(np.zeros((5, 2))), r"J: shape was \(5, 2\)"),
    (lambda: bz.fit(np.array([[0, 0, 0], [np.nan, 0, 0]])), "J: contains NaN"),
    (lambda: bz.fit(np.array([[0, 0, 0], [np.inf, 0, 0]])), "J: contains NaN or infinite"),
    (lambda: bz.fit(torch.full((4, 3), float("nan"))), "J: contains NaN"),
    (lambda: bz.evaluate(bz.fit(np.zeros((4, 3))), [0.0, 3.5]), r"t: ranged over \[0, 3.5\]"),
    (lambda: bz.evaluate(bz.fit(np.zeros((4, 3))), [-0.1]), "t: ranged over"),
    (lambda: bz.evaluate(bz.fit(np.zeros((4, 3))), [np.nan]), "t: contains NaN"),
    (lambda: bz.resample(bz.fit(np.zeros((4, 3))), [0.0, 5.0]), "times: ranged over"),
    (lambda: bz.resample(bz.fit(np.zeros((4, 3))), [2.0, 1.0]), "times: were"),
    (lambda: bz.degrade(bz.fit(np.zeros((4, 3))), 5), "M: was 5"),
    (lambda: bz.degrade(bz.fit(np.zeros((4, 3))), 1), "M: was 1"),
    (lambda: bz.degrade(bz.fit(np.zeros((4, 3))), 2, method="x"), "method: was 'x'"),
    (lambda: bz.pack(np.zeros((16, 24, 3)), (8, 4, 16)), "schedule: was .* strictly increasing"),
    (lambda: bz.pack(np.zeros((16, 24, 3)), (4, 8)), "expected it to end at T=16"),
    (lambda: bz.pack(np.zeros((16, 24, 3)), (1, 16)), "schedule"),
    (lambda: bz.pack(np.zeros((16, 3)), (4, 16)), r"J: shape was \(16, 3\)"),
])
def test_bad_input_raises_one_clear_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
