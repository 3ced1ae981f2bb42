"""Augmentations: the rotation keeps the SMPL labels consistent; the point corruptions keep P,
the mask's meaning, and the labels."""
import numpy as np
import pytest

from bmlicap import augment as aug
from bmlicap import data


@pytest.fixture
def window(body, rng):
    T, n = 6, 40
    pose = (0.3 * rng.normal(size=(T, 24, 3))).astype(np.float32)
    betas = np.tile(rng.normal(size=10).astype(np.float32), (T, 1))
    trans = (rng.normal(size=(T, 3)) + [6.0, -1.0, 0.2]).astype(np.float32)
    verts, _ = body.forward(pose, betas, trans)
    points = [verts[t, rng.choice(len(verts[t]), n, replace=False)] for t in range(T)]
    points[4] = points[4][:10]  # a sparse frame: padding in it
    seq = data.with_joints(data.Sequence("s", "test", 10.0, pose, betas, trans, points), body)
    return next(data.make_windows(seq, data.WindowConfig(frames=T, points=32), np.random.default_rng(0)))


def test_rotation_keeps_smpl_labels_consistent(window, body):
    w = aug.rotate_vertical(window, 1.1)
    c = np.cos(1.1), np.sin(1.1)
    R = np.array([[c[0], -c[1], 0], [c[1], c[0], 0], [0, 0, 1]])
    np.testing.assert_allclose(w.points, window.points @ R.T, atol=1e-5)
    np.testing.assert_allclose(w.joints, window.joints @ R.T, atol=1e-5)
    _, j = body.forward(w.pose, w.betas, w.trans)  # the rotated labels pose the rotated body
    np.testing.assert_allclose(j, w.joints, atol=1e-4)
    np.testing.assert_array_equal(w.pose[:, 1:], window.pose[:, 1:])
    assert np.all(w.points[:, :, 2] == pytest.approx(window.points[:, :, 2], abs=1e-6))  # z is vertical


def test_input_window_is_never_changed(window, rng):
    before = window.copy()
    for f in (lambda w: aug.rotate_vertical(w, 0.5), lambda w: aug.scale(w, 1.1),
              lambda w: aug.jitter(w, rng), lambda w: aug.point_dropout(w, rng, 0.4, min_keep=5),
              lambda w: aug.frame_drop(w, rng, 0.5)):
        f(window)
        for k in ("points", "mask", "pose", "trans", "joints"):
            np.testing.assert_array_equal(getattr(window, k), getattr(before, k))


def _scaled_body(w, body, factor):
    """Vertices (T, V, 3) of SMPL(pose, betas) scaled by ``factor`` about its root, root at ``w.joints[:, 0]``."""
    r = (w.joints[:, 0] - w.trans)[:, None]  # rest pelvis offset, the same before and after scaling
    verts, joints = body.forward(w.pose, w.betas, np.zeros_like(w.trans))
    return w.joints[:, :1] + factor * (verts - joints[:, :1]), r


def _off_body(w, verts):
    """(M,) metres: each measured point's distance to the nearest vertex."""
    d = [np.sqrt(((w.points[t][w.mask[t]][:, None] - verts[t][None]) ** 2).sum(-1)).min(1) for t in range(len(verts))]
    return np.concatenate(d)


def test_scale_keeps_the_points_on_the_scaled_body(window, body):
    assert _off_body(window, _scaled_body(window, body, 1.0)[0]).max() < 1e-4  # the points are vertices
    w = aug.scale(window, 1.1)
    np.testing.assert_allclose(w.points, 1.1 * window.points, rtol=1e-6)
    np.testing.assert_allclose(w.joints, 1.1 * window.joints, rtol=1e-6)
    verts, r = _scaled_body(w, body, 1.1)
    assert _off_body(w, verts).max() < 1e-4
    np.testing.assert_allclose(w.joints[:, :1] - w.trans[:, None], r, atol=1e-5)  # trans follows the root
    np.testing.assert_array_equal(w.pose, window.pose)
    # the joints are those of the scaled body: root plus factor times the unscaled offsets
    _, j = body.forward(w.pose, w.betas, np.zeros_like(w.trans))
    np.testing.assert_allclose(w.joints, w.joints[:, :1] + 1.1 * (j - j[:, :1]), atol=1e-4)
    # scaling the points alone (the old augmentation) leaves them centimetres off the labelled body
    pts_only = window.copy()
    pts_only.points = w.points
    assert np.median(_off_body(pts_only, _scaled_body(window, body, 1.0)[0])) > 0.02


def test_scale_is_off_by_default():
    assert aug.AugmentConfig().scale is None


def test_jitter_touches_points_only(window, rng):
    j = aug.jitter(window, rng, sigma=0.01, clip=0.02)
    d = j.points - window.points
    assert 0 < np.abs(d).max() <= 0.02 + 1e-6
    np.testing.assert_array_equal(j.trans, window.trans)


def test_point_dropout_keeps_p_and_marks_the_dropped(window, rng):
    w = aug.point_dropout(window, rng, 0.5, min_keep=5)
    assert w.points.shape == window.points.shape
    for t in range(w.points.shape[0]):
        n0, n1 = window.mask[t].sum(), w.mask[t].sum()
        assert n1 == n0 - min(round(0.5 * n0), max(0, n0 - 5))
        kept = w.points[t][w.mask[t]]
        # every slot holds one of the kept measured points
        assert all(any(np.array_equal(p, q) for q in kept) for p in w.points[t])


def test_frame_drop_makes_placeholders(window, rng):
    w = aug.frame_drop(window, rng, 1.0)
    assert not w.mask.any() and np.all(w.points == 0)
    assert np.array_equal(aug.frame_drop(window, rng, 0.0).mask, window.mask)


def test_augment_chain_is_reproducible_and_bad_values_raise(window):
    a = aug.Augment(aug.AugmentConfig(frame_drop=0.3))
    w1, w2 = a(window, np.random.default_rng(5)), a(window, np.random.default_rng(5))
    np.testing.assert_array_equal(w1.points, w2.points)
    np.testing.assert_array_equal(w1.pose, w2.pose)
    with pytest.raises(ValueError, match="ratio"):
        aug.point_dropout(window, np.random.default_rng(0), 1.0)
    with pytest.raises(ValueError, match="factor"):
        aug.scale(window, 0.0)
