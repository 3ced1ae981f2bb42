"""Metrics against cases worked out by hand (REFERENCE.md section 2)."""
import numpy as np
import pytest
import torch

from bmlicap import metrics
from simlidar.rotations import rot_z


def _skeleton(rng, T=None):
    shape = (24, 3) if T is None else (T, 24, 3)
    return rng.normal(size=shape)


def test_mpjpe_of_a_known_offset_per_joint(rng):
    gt = _skeleton(rng, 4)
    pred = gt.copy()
    pred[:, 5] += [0.03, 0.04, 0.0]  # one joint off by 5 cm; the root untouched
    # 50 mm on one joint of 24, every frame
    np.testing.assert_allclose(metrics.mpjpe(pred, gt), np.full(4, 50.0 / 24))


def test_mpjpe_ignores_a_global_shift_but_not_without_root_alignment(rng):
    gt = _skeleton(rng, 3)
    pred = gt + [1.0, -2.0, 0.5]
    np.testing.assert_allclose(metrics.mpjpe(pred, gt), 0.0, atol=1e-9)
    np.testing.assert_allclose(metrics.mpjpe(pred, gt, root=None), np.sqrt(1 + 4 + 0.25) * 1000)


def test_pa_mpjpe_is_zero_under_a_similarity_transform(rng):
    gt = _skeleton(rng, 5)
    R = rot_z(0.7) @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    pred = 1.7 * gt @ R.T + [0.2, -0.1, 3.0]
    np.testing.assert_allclose(metrics.pa_mpjpe(pred, gt), 0.0, atol=1e-6)
    assert metrics.mpjpe(pred, gt).min() > 10  # the plain metric does see it


def test_pa_mpjpe_does_not_reflect(rng):
    gt = _skeleton(rng)
    mirrored = gt * [-1, 1, 1]  # a reflection is not a rotation: must not be aligned away
    assert metrics.pa_mpjpe(mirrored, gt) > 1.0


def test_pa_mpjpe_never_exceeds_mpjpe(rng):
    gt = _skeleton(rng, 6)
    pred = gt + 0.05 * rng.normal(size=gt.shape)
    assert np.all(metrics.pa_mpjpe(pred, gt) <= metrics.mpjpe(pred, gt) + 1e-9)


def test_accel_error_of_a_known_quadratic():
    T = 6
    t = np.arange(T, dtype=float)
    gt = np.zeros((T, 24, 3))
    pred = np.zeros((T, 24, 3))
    # every joint but the root follows x = 0.002 t^2: second difference 0.004 m = 4 mm per frame^2
    pred[:, 1:, 0] = 0.002 * t[:, None] ** 2
    err = metrics.accel_error(pred, gt)
    assert err.shape == (T - 2,)
    np.testing.assert_allclose(err, 4.0 * 23 / 24)


def test_accel_error_is_zero_for_a_constant_velocity_offset_and_masks_invalid_frames():
    T = 7
    t = np.arange(T, dtype=float)[:, None, None]
    gt = np.random.default_rng(0).normal(size=(T, 24, 3))
    pred = gt + 0.01 * t  # linear in time: no acceleration difference
    np.testing.assert_allclose(metrics.accel_error(pred, gt), 0.0, atol=1e-9)
    valid = np.ones(T, bool)
    valid[3] = False
    err = metrics.accel_error(pred, gt, valid=valid)
    assert np.isnan(err[[1, 2, 3]]).all() and np.isfinite(err[[0, 4]]).all()


def test_pve_aligned_by_joint_root(rng):
    gv = rng.normal(size=(2, 50, 3))
    gj = rng.normal(size=(2, 24, 3))
    pv, pj = gv + 0.5, gj + 0.5  # the same rigid shift of mesh and joints: no error
    np.testing.assert_allclose(metrics.pve(pv, gv, pj, gj), 0.0, atol=1e-9)
    pv2 = gv.copy()
    pv2[:, :, 2] += 0.01
    np.testing.assert_allclose(metrics.pve(pv2, gv, gj, gj), 10.0)


def test_pck_thresholds_in_torso_lengths():
    gt = np.zeros((24, 3))
    pred = np.zeros((24, 3))
    pred[1:13, 0] = 0.2 * metrics.TORSO_LENGTH   # inside 0.3
    pred[13:, 0] = 0.4 * metrics.TORSO_LENGTH    # inside 0.5 only
    assert metrics.pck(pred, gt, 0.3) == pytest.approx(13 / 24)
    assert metrics.pck(pred, gt, 0.5) == pytest.approx(1.0)


def test_evaluate_table_units_and_torch_input(rng):
    gt = _skeleton(rng, 8)[None]
    pred = gt.copy()
    pred[..., 2, :] += [0.0, 0.0, 0.024]
    out = metrics.evaluate(torch.from_numpy(pred), gt, fps=10.0)
    assert out["mpjpe"] == pytest.approx(1.0)
    assert out["accel"] == pytest.approx(0.0, abs=1e-9)
    assert set(out) <= set(metrics.UNITS)


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="pred has shape"):
        metrics.mpjpe(np.zeros((3, 24, 3)), np.zeros((3, 23, 3)))
    with pytest.raises(ValueError, match="at least 3"):
        metrics.accel_error(np.zeros((2, 24, 3)), np.zeros((2, 24, 3)))
    with pytest.raises(ValueError, match="threshold"):
        metrics.pck(np.zeros((24, 3)), np.zeros((24, 3)), 0.0)
