"""Sensor effects: identity when off, seeding, statistics, worked examples, a slow twin."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simlidar import effects as fx
from simlidar.effects import (ClutterConfig, DivergenceConfig, DropoutConfig, EffectsConfig,
                              IntensityConfig, NoiseConfig, apply_point_effects, clutter_points,
                              combine_returns, compute_intensity, detection_probability,
                              effects_from_dict, effects_preset, effects_to_dict, keep_probability,
                              subray_directions)
from simlidar.labels import Semantic
from simlidar.sensors import channel_offsets, get_sensor

SENSOR = get_sensor("ouster-os1-128")


def hits(n: int, seed: int = 0, far: float = 60.0):
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(1.0, far, n).astype(np.float32)
    incidence = rng.uniform(0.0, 1.3, n)
    reflectivity = rng.uniform(0.05, 0.9, n)
    ring = rng.integers(0, SENSOR.n_rings, n)
    return ranges, incidence, reflectivity, ring


def only(**sections) -> EffectsConfig:
    """The clean preset with some sections replaced."""
    return dataclasses.replace(effects_preset("clean"), **sections)


# ---------------------------------------------------------------------------- off = identity


def test_clean_preset_is_the_identity():
    r, inc, rho, ring = hits(5000)
    r[:10] = np.inf  # misses
    r[10:20] = 130.0  # beyond max range
    out = apply_point_effects(r, inc, rho, ring, effects_preset("clean"),
                              np.random.default_rng(1), sensor=SENSOR)
    assert out.ranges.dtype == np.float32 and out.ranges.shape == r.shape
    np.testing.assert_array_equal(out.ranges, r)
    np.testing.assert_array_equal(out.keep, np.isfinite(r) & (r <= 120.0))
    assert out.intensity.dtype == np.float32 and not out.intensity.any()


@pytest.mark.parametrize("section", ["noise", "dropout", "intensity"])
def test_each_point_effect_off_changes_nothing(section):
    """Turning one effect off gives exactly what that effect's absence gives."""
    r, inc, rho, ring = hits(4000)
    cfg = effects_preset("heavy")
    off = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section),
                                                                   enabled=False)})
    a = apply_point_effects(r, inc, rho, ring, off, np.random.default_rng(3), sensor=SENSOR)
    b = apply_point_effects(r, inc, rho, ring, cfg, np.random.default_rng(3), sensor=SENSOR)
    if section == "noise":
        np.testing.assert_array_equal(a.ranges, r)
        assert not np.array_equal(b.ranges, r)
    else:
        np.testing.assert_array_equal(a.ranges, b.ranges)  # independent streams
    if section == "dropout":
        gate = fx.range_gate(r, SENSOR.min_range, SENSOR.max_range) & fx.range_gate(
            a.ranges, SENSOR.min_range, SENSOR.max_range)
        np.testing.assert_array_equal(a.keep, gate)
    if section == "intensity":
        assert not a.intensity.any() and b.intensity.any()
        np.testing.assert_array_equal(a.keep, b.keep)


def test_divergence_distortion_clutter_off():
    d = SENSOR.pattern().directions[:1000]
    np.testing.assert_array_equal(subray_directions(d, SENSOR.divergence, 1)[:, 0], d)
    np.testing.assert_allclose(subray_directions(d, 0.0, 7, "jitter", np.random.default_rng(0)),
                               np.repeat(d[:, None], 7, axis=1), atol=1e-7)
    assert DivergenceConfig(enabled=False, n_sub=9).sub_rays == 1
    assert fx.DistortionConfig(enabled=False, n_sectors=16).sectors == 1
    boxes = np.array([[[0, 0, 0], [1, 1, 2]]], dtype=float)
    out = clutter_points(boxes, ClutterConfig(enabled=False, ball_probability=1.0),
                         np.random.default_rng(0))
    assert out.points.shape == (0, 3) and out.label.shape == (0,)
    # one-ray beams come back unchanged
    r = np.array([[5.0], [np.inf], [7.5]])
    c = combine_returns(r, np.array([[0.3], [0.0], [0.1]]))
    np.testing.assert_array_equal(c.range, r[:, 0])
    np.testing.assert_array_equal(c.subray, [0, -1, 0])


# ---------------------------------------------------------------------------- seeding


def test_seeded_runs_repeat_and_differ_across_seeds():
    r, inc, rho, ring = hits(3000)
    cfg = effects_preset("heavy")
    run = lambda seed: apply_point_effects(r, inc, rho, ring, cfg, np.random.default_rng(seed),  # noqa: E731
                                           sensor=SENSOR)
    a, b, c = run(11), run(11), run(12)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.ranges, c.ranges) and not np.array_equal(a.keep, c.keep)
    boxes = np.array([[[0, 0, 0], [1, 1, 2]], [[3, 0, 0], [4, 1, 2]]], dtype=float)
    p1 = clutter_points(boxes, cfg.clutter, np.random.default_rng(5)).points
    p2 = clutter_points(boxes, cfg.clutter, np.random.default_rng(5)).points
    p3 = clutter_points(boxes, cfg.clutter, np.random.default_rng(6)).points
    np.testing.assert_array_equal(p1, p2)
    assert p1.shape != p3.shape or not np.array_equal(p1, p3)
    d = SENSOR.pattern().directions[:100]
    j = lambda seed: subray_directions(d, 0.01, 5, "jitter", np.random.default_rng(seed))  # noqa: E731
    np.testing.assert_array_equal(j(1), j(1))
    assert not np.array_equal(j(1), j(2))


# ---------------------------------------------------------------------------- noise


def test_noise_sample_std_matches_sigma():
    n = 100_000
    rng = np.random.default_rng(0)
    r = np.full(n, 20.0)
    out = fx.add_range_noise(r, np.zeros(n, int), rng, sigma=0.02)
    assert np.std(out - r) == pytest.approx(0.02, rel=0.03)
    assert abs(np.mean(out - r)) < 4 * 0.02 / np.sqrt(n)
    # sigma growing with range: 1 cm + 0.5 mm/m, at 10 m and at 100 m
    for rr in (10.0, 100.0):
        out = fx.add_range_noise(np.full(n, rr), np.zeros(n, int), rng, sigma=0.01,
                                 sigma_per_m=5e-4)
        assert np.std(out - rr) == pytest.approx(0.01 + 5e-4 * rr, rel=0.03)


def test_linear_noise_uses_datasheet_sigma_through_apply():
    n = 100_000
    r = np.full(n, 60.0, dtype=np.float32)
    out = apply_point_effects(r, np.zeros(n), np.full(n, 0.5), np.zeros(n, int),
                              only(noise=NoiseConfig(model="linear")), np.random.default_rng(2),
                              sensor=SENSOR)
    expected = SENSOR.range_sigma + SENSOR.range_sigma_per_m * 60.0  # 2.25 cm
    assert np.std(out.ranges.astype(np.float64) - 60.0) == pytest.approx(expected, rel=0.03)


def test_ring_bias_is_constant_across_frames():
    n = 20_000
    ring = np.arange(n) % SENSOR.n_rings
    r = np.full(n, 30.0)
    cfg = only(noise=NoiseConfig(model="linear", sigma=0.0, sigma_per_m=0.0, bias_sigma=0.01,
                                 bias_seed=7))
    frames = [apply_point_effects(r, np.zeros(n), np.full(n, 0.5), ring, cfg,
                                  np.random.default_rng(seed), sensor=SENSOR).ranges - r
              for seed in (1, 2)]
    np.testing.assert_array_equal(frames[0], frames[1])
    bias = fx.ring_bias(SENSOR.n_rings, 0.01, 7)
    np.testing.assert_allclose(frames[0], bias[ring], atol=1e-12)
    assert 0.005 < np.std(bias) < 0.015 and len(np.unique(bias)) == SENSOR.n_rings
    assert not np.allclose(bias, fx.ring_bias(SENSOR.n_rings, 0.01, 8))
    # with noise on too, the per-ring mean error converges to the bias
    cfg = only(noise=NoiseConfig(model="linear", sigma=0.02, sigma_per_m=0.0, bias_sigma=0.01,
                                 bias_seed=7))
    err = apply_point_effects(np.full(n * 10, 30.0), np.zeros(n * 10), np.full(n * 10, 0.5),
                              np.arange(n * 10) % 128, cfg, np.random.default_rng(3),
                              sensor=SENSOR).ranges - 30.0
    per_ring = np.bincount(np.arange(n * 10) % 128, weights=err) / (n * 10 / 128)
    np.testing.assert_allclose(per_ring, bias, atol=5 * 0.02 / np.sqrt(n * 10 / 128))


# ---------------------------------------------------------------------------- dropout


def test_dropout_base_rate_in_expectation():
    n = 200_000
    r = np.full(n, 10.0, dtype=np.float32)
    cfg = only(dropout=DropoutConfig(base_rate=0.1, detection=False))
    out = apply_point_effects(r, np.full(n, 0.3), np.full(n, 0.5), np.zeros(n, int), cfg,
                              np.random.default_rng(0), sensor=SENSOR)
    rate = 1.0 - out.keep.mean()
    assert abs(rate - 0.1) < 4 * np.sqrt(0.1 * 0.9 / n)


def test_detection_is_one_half_at_the_reference_and_falls_off():
    kw = dict(reference_range=50.0, reference_reflectivity=0.1, softness=0.35)
    assert detection_probability(np.array([50.0]), np.array([0.0]), np.array([0.1]),
                                 **kw)[0] == pytest.approx(0.5)
    # doubling reflectivity is worth sqrt(2) in range when energy goes as rho / r^2
    assert detection_probability(np.array([50.0 * np.sqrt(2)]), np.array([0.0]),
                                 np.array([0.2]), **kw)[0] == pytest.approx(0.5)
    r = np.linspace(1, 120, 200)
    p_r = detection_probability(r, np.zeros_like(r), np.full_like(r, 0.3), **kw)
    assert np.all(np.diff(p_r) < 0)
    inc = np.linspace(0, np.pi / 2, 200)
    p_i = detection_probability(np.full_like(inc, 60.0), inc, np.full_like(inc, 0.3), **kw)
    assert np.all(np.diff(p_i) < 0) and p_i[-1] == 0.0
    rho = np.linspace(0, 1, 200)
    p_rho = detection_probability(np.full_like(rho, 60.0), np.zeros_like(rho), rho, **kw)
    assert np.all(np.diff(p_rho) > 0) and p_rho[0] == 0.0


def test_dropout_rate_grows_with_range_and_incidence():
    n = 50_000
    cfg = only(dropout=DropoutConfig(base_rate=0.05, range_scale=0.25))
    rng = np.random.default_rng(4)

    def rate(r, inc):
        out = apply_point_effects(np.full(n, r, dtype=np.float32), np.full(n, inc),
                                  np.full(n, 0.3), np.zeros(n, int), cfg, rng, sensor=SENSOR)
        return 1.0 - out.keep.mean()

    near, mid, far = rate(5.0, 0.0), rate(40.0, 0.0), rate(80.0, 0.0)
    assert abs(near - 0.05) < 0.01 and near < mid < far
    assert rate(40.0, 0.0) < rate(40.0, 1.0) < rate(40.0, 1.4)
    # the expectation is the configured keep probability
    p = keep_probability(np.array([40.0]), np.array([1.0]), np.array([0.3]), cfg.dropout, SENSOR)
    assert rate(40.0, 1.0) == pytest.approx(1 - p[0], abs=4 * np.sqrt(0.25 / n))


def test_nothing_outside_the_range_limits_is_returned():
    r = np.array([0.1, 0.79, 0.8, 50.0, 120.0, 120.5, 500.0, np.inf, np.nan], dtype=np.float32)
    n = len(r)
    for cfg in (effects_preset("clean"), only(dropout=DropoutConfig(base_rate=0.0,
                                                                    detection=False))):
        out = apply_point_effects(r, np.zeros(n), np.full(n, 0.9), np.zeros(n, int), cfg,
                                  np.random.default_rng(0), sensor=SENSOR)
        np.testing.assert_array_equal(out.keep, [0, 0, 1, 1, 1, 0, 0, 0, 0])
    # with heavy noise the returned ranges still lie inside the limits
    rr = np.random.default_rng(1).uniform(0.0, 130.0, 100_000).astype(np.float32)
    out = apply_point_effects(rr, np.zeros(rr.size), np.full(rr.size, 0.9),
                              np.zeros(rr.size, int), effects_preset("heavy"),
                              np.random.default_rng(2), sensor=SENSOR)
    kept = out.ranges[out.keep]
    assert kept.min() >= SENSOR.min_range and kept.max() <= SENSOR.max_range
    assert np.all((rr[out.keep] >= SENSOR.min_range) & (rr[out.keep] <= SENSOR.max_range))


# ---------------------------------------------------------------------------- intensity


def test_intensity_falls_with_range_squared_and_cos_incidence_exactly():
    cfg = IntensityConfig(reference_range=5.0)
    r = np.array([5.0, 10.0, 20.0, 40.0])
    i = compute_intensity(r, np.zeros(4), np.full(4, 0.8), cfg).astype(np.float64)
    np.testing.assert_allclose(i * r ** 2, 0.8 * 25.0, rtol=1e-6)
    inc = np.array([0.0, 0.5, 1.0, 1.5])
    i = compute_intensity(np.full(4, 10.0), inc, np.full(4, 0.8), cfg).astype(np.float64)
    np.testing.assert_allclose(i, 0.8 * np.cos(inc) * 0.25, rtol=1e-6)
    # a white target face on at the reference range reads 1; nearer ones saturate; misses read 0
    i = compute_intensity(np.array([5.0, 1.0, np.inf, 0.0]), np.zeros(4), np.ones(4), cfg)
    np.testing.assert_array_equal(i, [1.0, 1.0, 0.0, 0.0])
    # a beam half on the surface returns half
    i = compute_intensity(np.full(2, 10.0), np.zeros(2), np.full(2, 0.4), cfg,
                          coverage=np.array([1.0, 0.5]))
    assert i[1] == pytest.approx(i[0] / 2)


def test_materials():
    for name in ("skin", "clothing", "denim", "asphalt", "concrete", "glass", "metal",
                 "car_paint", "vegetation"):
        assert 0.0 < fx.material_reflectivity(name) <= 1.0
    assert fx.material_reflectivity("glass") < fx.material_reflectivity("concrete")
    np.testing.assert_allclose(fx.reflectivity_table(["skin", "asphalt"]), [0.5, 0.1])
    # One rule for names the table does not know (a scene's own material): concrete's
    table = fx.reflectivity_table(["skin", "unobtainium", "default"])
    assert table.dtype == np.float32
    np.testing.assert_array_equal(table[1:], np.float32(fx.material_reflectivity(fx.UNKNOWN_MATERIAL)))
    assert fx.UNKNOWN_MATERIAL == "concrete"
    with pytest.raises(ValueError) as err:
        fx.material_reflectivity("unobtainium")
    assert "unobtainium" in str(err.value) and "skin" in str(err.value)


# ---------------------------------------------------------------------------- divergence


def angle_between(a, b):
    """Angle between unit vectors, accurate near zero (arccos of a float32 dot is not)."""
    a, b = np.broadcast_arrays(a, b)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


@pytest.mark.parametrize("pattern", ["ring", "jitter"])
def test_subrays_lie_in_the_beam_cone(pattern):
    d = np.concatenate([SENSOR.pattern().directions[::97], [[0, 0, 1], [0, 0, -1], [1, 0, 0]]])
    d = d.astype(np.float32)
    div = 0.01
    sub = subray_directions(d, div, 7, pattern, np.random.default_rng(0))
    assert sub.shape == (len(d), 7, 3) and sub.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(sub, axis=-1), 1.0, atol=1e-6)
    ang = angle_between(sub.astype(np.float64), d[:, None, :].astype(np.float64))
    assert ang.max() <= div / 2 + 1e-6
    if pattern == "ring":
        np.testing.assert_allclose(ang[:, 0], 0.0, atol=1e-6)
        np.testing.assert_allclose(ang[:, 1:], div / 2, atol=1e-6)
        # the ring's sub-rays are evenly spaced around the axis: their mean is the axis
        mean = sub[:, 1:].astype(np.float64).mean(axis=1)
        np.testing.assert_allclose(mean / np.linalg.norm(mean, axis=1, keepdims=True), d,
                                   atol=1e-6)
    with pytest.raises(ValueError, match="pattern"):
        subray_directions(d, div, 3, "spiral")


@pytest.mark.parametrize("name", ["livox-avia", "velodyne-vlp16"])
@pytest.mark.parametrize("pattern", ["ring", "jitter"])
def test_elliptical_footprint_is_oriented_per_beam(name, pattern):
    """Each sub-ray's offset, split along the beam's horizontal axis u (perpendicular to the
    beam and to z) and its vertical axis v, lies in the datasheet's ellipse; the ring's own
    sub-rays lie on it."""
    sensor = get_sensor(name)
    h, v = sensor.divergence_axes
    assert (h, v) == ((0.03 * np.pi / 180, 0.28 * np.pi / 180) if name == "livox-avia"
                      else (3.0e-3, 1.5e-3))
    d = sensor.pattern().directions[::501].astype(np.float64)
    sub = subray_directions(d, sensor.divergence_axes, 9, pattern,
                            np.random.default_rng(1)).astype(np.float64)
    u = np.cross(d, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)
    off_u = np.arctan2(np.einsum("rsk,rk->rs", sub, u), np.einsum("rsk,rk->rs", sub, d))
    off_v = np.arctan2(np.einsum("rsk,rk->rs", sub, w), np.einsum("rsk,rk->rs", sub, d))
    rho = np.hypot(off_u / (h / 2), off_v / (v / 2))
    assert rho.max() <= 1.0 + 1e-3
    if pattern == "ring":
        np.testing.assert_allclose(rho[:, 1:], 1.0, atol=2e-3)
        # the long axis reaches its half-angle, the short one its own
        assert np.abs(off_u).max() == pytest.approx(h / 2, rel=1e-3)
        assert np.abs(off_v).max() == pytest.approx(v / 2, rel=1e-3)
    else:
        # uniform over the ellipse: a quarter of the draws inside the half-size ellipse
        assert np.mean(rho < 0.5) == pytest.approx(0.25, abs=0.05)


def test_circular_divergence_is_a_number_or_two_equal_axes():
    d = SENSOR.pattern().directions[::301]
    np.testing.assert_allclose(subray_directions(d, 0.004, 5), subray_directions(d, (0.004, 0.004), 5),
                               atol=1e-7)
    with pytest.raises(ValueError, match="divergence"):
        subray_directions(d, (0.001, 0.002, 0.003), 5)


def test_avia_channels_span_its_repetitive_band():
    avia = get_sensor("livox-avia")
    offsets = channel_offsets(avia)
    assert len(offsets) == 6
    assert np.degrees(offsets.max() - offsets.min()) == pytest.approx(4.5)


def test_jitter_needs_an_rng():
    with pytest.raises(ValueError, match="rng"):
        subray_directions(np.array([[1.0, 0, 0]]), 0.01, 3, "jitter")


def slow_combine(ranges, intensities, mode, mixed_pixel, resolution, edge, weights=None):
    """The obvious per-beam loop: group sorted sub-returns into echoes, then pick one."""
    n_beams, n_sub = ranges.shape
    w = np.full(n_sub, 1.0 / n_sub) if weights is None else weights / weights.sum()
    out = []
    for b in range(n_beams):
        subs = [(ranges[b, s], s) for s in range(n_sub)
                if np.isfinite(ranges[b, s]) and ranges[b, s] > 0]
        subs.sort()
        echoes = []
        for rr, s in subs:
            if echoes and rr - echoes[-1][-1][0] <= resolution:
                echoes[-1].append((rr, s))
            else:
                echoes.append([(rr, s)])
        if not echoes:
            out.append((np.inf, 0.0, 0.0, -1, False, 0))
            continue
        summary = []
        for e in echoes:
            energy = sum(w[s] * intensities[b, s] for _, s in e)
            cover = sum(w[s] for _, s in e)
            wt = [(w[s] * intensities[b, s] if energy > 0 else w[s]) for _, s in e]
            best = max(range(len(e)), key=lambda k: (wt[k], -k))
            rng_ = (sum(x * rr for x, (rr, _) in zip(wt, e)) / sum(wt) if mixed_pixel
                    else e[best][0])
            spread = e[-1][0] - e[0][0]
            summary.append((rng_, energy, cover, e[best][1], mixed_pixel and spread > edge))
        if mode == "first":
            k = 0
        elif mode == "last":
            k = len(summary) - 1
        else:
            any_energy = any(s[1] > 0 for s in summary)
            k = max(range(len(summary)),
                    key=lambda i: ((summary[i][1] if any_energy else summary[i][2]), -i))
        out.append(summary[k] + (len(echoes),))
    return out


@pytest.mark.parametrize("mode", ["first", "strongest", "last"])
@pytest.mark.parametrize("mixed_pixel", [True, False])
def test_combine_returns_matches_the_slow_loop(mode, mixed_pixel):
    rng = np.random.default_rng(0)
    n_beams, n_sub = 400, 6
    # a few depth layers so echoes both merge and separate; some misses; some zero intensity
    ranges = rng.choice([10.0, 10.2, 10.45, 13.0, 30.0], (n_beams, n_sub))
    ranges += rng.normal(0, 0.01, ranges.shape)
    ranges[rng.random(ranges.shape) < 0.25] = np.inf
    inten = rng.random((n_beams, n_sub))
    inten[rng.random(n_beams) < 0.1] = 0.0
    weights = rng.uniform(0.5, 1.5, n_sub)
    ids = rng.integers(0, 100, (n_beams, n_sub))
    got = combine_returns(ranges, inten, ids, mode=mode, mixed_pixel=mixed_pixel,
                          range_resolution=0.3, edge_threshold=0.05, weights=weights)
    want = slow_combine(ranges, inten, mode, mixed_pixel, 0.3, 0.05, weights)
    np.testing.assert_allclose(got.range, [x[0] for x in want], rtol=1e-12)
    np.testing.assert_allclose(got.intensity, [x[1] for x in want], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.coverage, [x[2] for x in want], rtol=1e-12)
    np.testing.assert_array_equal(got.subray, [x[3] for x in want])
    np.testing.assert_array_equal(got.mixed, [x[4] for x in want])
    np.testing.assert_array_equal(got.n_echoes, [x[5] for x in want])
    sub = got.subray
    np.testing.assert_array_equal(got.ids[0], np.where(sub >= 0, ids[np.arange(n_beams), sub], -1))


def test_combine_returns_hand_made_cases():
    inf = np.inf
    # beam 0: a person at 10 m on two sub-rays, a wall at 14 m on two (an edge, two echoes)
    # beam 1: a flat wall on all four sub-rays
    # beam 2: person and wall 0.2 m apart, closer than the 0.5 m resolution: a mixed pixel
    # beam 3: nothing
    r = np.array([[10.0, 10.0, 14.0, 14.0],
                  [20.0, 20.0, 20.0, 20.0],
                  [10.0, 10.0, 10.0, 10.2],
                  [inf, inf, inf, inf]])
    i = np.array([[0.2, 0.2, 0.5, 0.5],
                  [0.3, 0.3, 0.3, 0.3],
                  [0.1, 0.1, 0.1, 0.3],
                  [0.0, 0.0, 0.0, 0.0]])
    first = combine_returns(r, i, mode="first")
    last = combine_returns(r, i, mode="last")
    strong = combine_returns(r, i, mode="strongest")
    np.testing.assert_array_equal(first.n_echoes, [2, 1, 1, 0])
    assert first.range[0] == 10.0 and last.range[0] == 14.0 and strong.range[0] == 14.0
    assert first.subray[0] in (0, 1) and last.subray[0] in (2, 3)
    assert first.coverage[0] == 0.5 and first.intensity[0] == pytest.approx(0.1)
    # flat wall: one echo at its range, not mixed, full intensity
    for c in (first, last, strong):
        assert c.range[1] == 20.0 and not c.mixed[1] and c.intensity[1] == pytest.approx(0.3)
    # mixed pixel: energy-weighted range between the depths, and only there
    want = (3 * 0.1 * 10.0 + 0.3 * 10.2) / (3 * 0.1 + 0.3)
    assert strong.range[2] == pytest.approx(want) and 10.0 < strong.range[2] < 10.2
    np.testing.assert_array_equal(strong.mixed, [False, False, True, False])
    # without mixing it picks the strongest sub-ray's surface
    plain = combine_returns(r, i, mode="strongest", mixed_pixel=False)
    assert plain.range[2] == 10.2 and plain.subray[2] == 3 and not plain.mixed.any()
    # nothing hit
    assert np.isinf(strong.range[3]) and strong.subray[3] == -1 and strong.intensity[3] == 0
    # strongest goes to the nearer echo on a tie
    tie = combine_returns(np.array([[5.0, 9.0]]), np.array([[0.4, 0.4]]), mode="strongest")
    assert tie.range[0] == 5.0


def test_combine_returns_carries_ids_and_fills_misses():
    r = np.array([[3.0, np.inf], [np.inf, np.inf]])
    i = np.array([[0.5, 0.0], [0.0, 0.0]])
    geom = np.array([[7, 8], [9, 9]], dtype=np.int32)
    normal = np.zeros((2, 2, 3))
    normal[0, 0] = [0, 0, 1]
    flag = np.ones((2, 2), dtype=bool)
    c = combine_returns(r, i, geom, normal, flag)
    np.testing.assert_array_equal(c.ids[0], [7, -1])
    assert c.ids[0].dtype == np.int32
    np.testing.assert_array_equal(c.ids[1][0], [0, 0, 1])
    assert np.isnan(c.ids[1][1]).all()
    np.testing.assert_array_equal(c.ids[2], [True, False])
    with pytest.raises(ValueError, match="ids\\[0\\]"):
        combine_returns(r, i, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="mode"):
        combine_returns(r, i, mode="median")


# ---------------------------------------------------------------------------- clutter


def test_points_in_ball_and_box_lie_inside():
    rng = np.random.default_rng(0)
    c = np.array([1.0, -2.0, 0.5])
    p = fx.points_in_ball(c, 0.3, 5000, rng)
    d = np.linalg.norm(p - c, axis=1)
    assert d.max() <= 0.3 + 1e-12
    # uniform in volume: half the points lie within radius 0.3 / 2^(1/3)
    assert np.mean(d < 0.3 / 2 ** (1 / 3)) == pytest.approx(0.5, abs=0.03)
    lo, hi = np.array([0, 0, 0.0]), np.array([1, 2, 3.0])
    q = fx.points_in_box(lo, hi, 5000, rng)
    assert np.all(q >= lo) and np.all(q <= hi)


def test_clutter_points_lie_near_their_box_and_carry_the_label():
    boxes = np.array([[[0, 0, 0], [0.6, 0.5, 1.8]], [[5, 5, 0], [5.5, 5.6, 1.7]]], dtype=float)
    cfg = ClutterConfig(ball_probability=1.0, ball_radius=0.3, ball_max_points=150,
                        ball_offset=0.2, box_probability=1.0, box_max_points=40, box_margin=0.25)
    out = clutter_points(boxes, cfg, np.random.default_rng(3), label=42)
    n = len(out.points)
    assert out.points.dtype == np.float32 and out.points.shape == (n, 3)
    assert out.label.shape == (n,) and np.all(out.label == 42)
    assert set(out.kind) == {fx.CLUTTER_BALL, fx.CLUTTER_BOX}
    assert set(out.box_index) == {0, 1}
    for b in range(2):
        ball = out.points[(out.box_index == b) & (out.kind == fx.CLUTTER_BALL)].astype(float)
        box = out.points[(out.box_index == b) & (out.kind == fx.CLUTTER_BOX)].astype(float)
        assert 1 <= len(ball) <= 150 and 1 <= len(box) <= 40
        # a ball is within its diameter and within the box grown by offset + radius
        span = np.linalg.norm(ball[:, None] - ball[None], axis=-1).max()
        assert span <= 0.6 + 1e-6
        assert np.all(ball >= boxes[b, 0] - 0.5 - 1e-6) and np.all(ball <= boxes[b, 1] + 0.5 + 1e-6)
        assert np.all(box >= boxes[b, 0] - 0.25 - 1e-6) and np.all(box <= boxes[b, 1] + 0.25 + 1e-6)
    default = clutter_points(boxes, cfg, np.random.default_rng(3))
    assert np.all(default.label == Semantic.CLUTTER)  # labels' constant, not effects' own copy
    with pytest.raises(ValueError, match="min corner"):
        clutter_points(boxes[:, ::-1], cfg, np.random.default_rng(0))


def test_clutter_probability():
    boxes = np.zeros((2000, 2, 3))
    boxes[:, 1] = 1.0
    cfg = ClutterConfig(ball_probability=0.3, ball_max_points=1, box_probability=0.0)
    out = clutter_points(boxes, cfg, np.random.default_rng(0))
    assert len(np.unique(out.box_index)) / 2000 == pytest.approx(0.3, abs=0.04)


# ---------------------------------------------------------------------------- configs


def test_presets_order_and_errors():
    clean, real, heavy = (effects_preset(n) for n in fx.EFFECTS_PRESETS)
    assert not any(getattr(clean, s).enabled for s in ("noise", "dropout", "intensity",
                                                        "divergence", "distortion", "clutter"))
    assert all(getattr(real, s).enabled for s in ("noise", "dropout", "intensity",
                                                  "divergence", "distortion"))
    assert heavy.noise.scale > real.noise.scale and heavy.noise.bias_sigma > real.noise.bias_sigma
    assert heavy.dropout.base_rate > real.dropout.base_rate
    assert heavy.divergence.n_sub > real.divergence.n_sub > 1
    assert heavy.clutter.ball_probability > real.clutter.ball_probability
    with pytest.raises(ValueError) as err:
        effects_preset("extreme")
    assert "clean, realistic, heavy" in str(err.value)


@pytest.mark.parametrize("name", fx.EFFECTS_PRESETS)
def test_effects_yaml_round_trip(name, tmp_path):
    import yaml

    cfg = effects_preset(name)
    path = tmp_path / "fx.yaml"
    path.write_text(yaml.safe_dump(effects_to_dict(cfg)))
    assert fx.load_effects(path) == cfg
    assert effects_from_dict({"preset": name}) == cfg
    tweaked = effects_from_dict({"preset": name, "noise": {"scale": 2.0}})
    assert tweaked.noise.scale == 2.0 and tweaked.dropout == cfg.dropout


BAD_CONFIGS = [
    ("noise", "scale", -1.0), ("noise", "sigma", float("nan")), ("noise", "bias_seed", 1.5),
    ("noise", "enabled", "yes"), ("dropout", "base_rate", 1.5), ("dropout", "softness", 0.0),
    ("dropout", "range_scale", 0.0), ("intensity", "reference_range", -5.0),
    ("noise", "model", "gaussian"),
    ("divergence", "n_sub", 0), ("divergence", "pattern", "spiral"),
    ("divergence", "mode", "median"), ("distortion", "n_sectors", 0),
    ("clutter", "ball_probability", 2.0), ("clutter", "ball_max_points", 0),
]


@pytest.mark.parametrize("section,field,value", BAD_CONFIGS)
def test_bad_config_values_are_named(section, field, value):
    with pytest.raises(ValueError) as err:
        effects_from_dict({section: {field: value}})
    assert field in str(err.value) and repr(value) in str(err.value)


def test_config_structure_errors():
    with pytest.raises(ValueError, match="unknown effects section 'nosie'"):
        effects_from_dict({"nosie": {}})
    with pytest.raises(ValueError, match="unknown field.*sigmaa"):
        effects_from_dict({"noise": {"sigmaa": 0.1}})
    with pytest.raises(ValueError, match="expected a NoiseConfig"):
        EffectsConfig(noise=DropoutConfig())


def test_apply_point_effects_checks_shapes():
    r, inc, rho, ring = hits(10)
    with pytest.raises(ValueError, match="incidence"):
        apply_point_effects(r, inc[:5], rho, ring, effects_preset("clean"),
                            np.random.default_rng(0), sensor=SENSOR)


def _random_subreturns(seed, n_beams, n_sub, weights_kind):
    """Sub-returns on a few depth layers (exact ties; echoes that merge and separate; edges),
    misses of every kind (inf, -inf, nan, 0, < 0), all-miss beams, zero and negative
    intensities, and ids of several dtypes and shapes."""
    rng = np.random.default_rng(seed)
    ranges = rng.choice([3.0, 3.1, 3.25, 3.6, 7.0, 7.05, 20.0], (n_beams, n_sub))
    noisy = rng.random(n_beams) < 0.5  # the other half keeps exact ties
    ranges[noisy] += rng.normal(0, 0.02, (noisy.sum(), n_sub))
    miss = rng.random((n_beams, n_sub)) < 0.2
    ranges[miss] = rng.choice([np.inf, -np.inf, np.nan, 0.0, -1.0], miss.sum())
    ranges[rng.random(n_beams) < 0.1] = np.inf
    inten = rng.choice([0.0, 0.25, 0.5, rng.random()], (n_beams, n_sub))  # tied energies
    inten[rng.random(n_beams) < 0.2] = 0.0  # intensity off: footprints rank
    inten[rng.random((n_beams, n_sub)) < 0.05] = -0.3  # clipped to 0
    weights = {"equal": None, "random": rng.uniform(0.5, 1.5, n_sub),
               "zeros": np.r_[1.0, rng.choice([0.0, 1.0, 2.0], n_sub - 1)]}[weights_kind]
    ids = (rng.integers(0, 9, (n_beams, n_sub)).astype(np.int16),
           rng.random((n_beams, n_sub, 3)).astype(np.float32),
           rng.random((n_beams, n_sub)) < 0.5)
    return ranges, inten, weights, ids


@pytest.mark.parametrize("n_sub", [1, 2, 3, 5, 7, 8, 16])
@pytest.mark.parametrize("weights_kind", ["equal", "random", "zeros"])
def test_combine_returns_matches_the_reference_twin(n_sub, weights_kind):
    """The vectorised combine_returns against the earlier loop over echoes, kept as
    _combine_returns_reference: the same numbers bit for bit for S < 8. From S = 8 numpy's
    sums in the reference switch to pairwise adds: last-bit differences in the floats, and
    where two echoes tie exactly (in exact arithmetic), "strongest" may pick either (the new
    one adds nearest first, as the slow loop does)."""
    for seed in range(3):
        ranges, inten, weights, ids = _random_subreturns(seed, 300, n_sub, weights_kind)
        for mode, mixed_pixel, resolution in [(m, p, res) for m in fx.RETURN_MODES
                                              for p in (True, False) for res in (0.3, 0.12)]:
            kw = dict(mode=mode, mixed_pixel=mixed_pixel, range_resolution=resolution,
                      edge_threshold=0.05, weights=weights)
            got = combine_returns(ranges, inten, *ids, **kw)
            want = fx._combine_returns_reference(ranges, inten, *ids, **kw)
            for g, w in zip(got[:6], want[:6]):
                assert g.shape == w.shape == (300,) and g.dtype == w.dtype
            assert len(got.ids) == len(want.ids) == 3
            np.testing.assert_array_equal(got.n_echoes, want.n_echoes)
            if n_sub < 8:
                for name in got._fields[:5]:
                    np.testing.assert_array_equal(getattr(got, name), getattr(want, name), name)
                for g, w in zip(got.ids, want.ids):
                    assert g.dtype == w.dtype and g.shape == w.shape
                    np.testing.assert_array_equal(g, w)
                continue
            flip = got.subray != want.subray  # a tie broken the other way
            assert mode == "strongest" or not flip.any()
            assert flip.mean() < 0.02
            lit = want.intensity > 0
            np.testing.assert_allclose(np.where(lit, got.intensity, got.coverage)[flip],
                                       np.where(lit, want.intensity, want.coverage)[flip],
                                       rtol=1e-12)
            same = ~flip
            np.testing.assert_array_equal(got.mixed[same], want.mixed[same])
            for name in ("range", "intensity", "coverage"):
                np.testing.assert_allclose(getattr(got, name)[same], getattr(want, name)[same],
                                           rtol=1e-13, err_msg=name)
            for g, w in zip(got.ids, want.ids):
                assert g.dtype == w.dtype and g.shape == w.shape
                np.testing.assert_array_equal(g[same], w[same])
    # no beams, and intensities outside the contract (nan, inf: the reference's result)
    for n_beams in (0, 40):
        ranges, inten, weights, ids = _random_subreturns(7, n_beams, n_sub, weights_kind)
        if n_beams:
            inten[::7, 0] = np.nan
            inten[3::11, -1] = np.inf
        for mode in fx.RETURN_MODES:
            with np.errstate(invalid="ignore"):
                got = combine_returns(ranges, inten, *ids, mode=mode, weights=weights)
                want = fx._combine_returns_reference(ranges, inten, *ids, mode=mode,
                                                     weights=weights)
            for g, w in zip(got[:6], want[:6]):
                assert g.shape == w.shape == (n_beams,) and g.dtype == w.dtype
                np.testing.assert_array_equal(g, w)


def _point_effects_twin(r_true, inc, rho, ring, config, rng, sensor, coverage=None):
    """apply_point_effects as one pass (its form before the split into terms and draws): the
    dropout's p made only where the true and the measured range both pass the gate."""
    from simlidar import return_signal as rs
    noise_rng, drop_rng = rng.spawn(2)
    hit = np.isfinite(r_true) & (r_true > 0)
    c = rs.range_exponent(sensor)
    log_s = rs.log_signal(np.where(hit, r_true, 1.0), inc, rho, c, coverage)
    nc, d = config.noise, config.dropout
    bias = fx.ring_bias(sensor.n_rings, nc.bias_sigma, nc.bias_seed)
    if nc.model == "linear":
        r_meas = fx.add_range_noise(r_true, ring, noise_rng, sigma=nc.scale * sensor.range_sigma,
                                    sigma_per_m=nc.scale * sensor.range_sigma_per_m, bias=bias)
    else:
        std = rs.range_sigma(np.where(hit, r_true, 1.0), inc, rho, sensor, coverage,
                             pulse_range=config.divergence.range_resolution, log_s=log_s)
        r_meas = fx.add_range_noise(r_true, ring, noise_rng, std=nc.scale * np.where(hit, std, 0.0), bias=bias)
    r_meas = r_meas.astype(r_true.dtype)
    keep = (fx.range_gate(r_true, sensor.min_range, sensor.max_range)
            & fx.range_gate(r_meas, sensor.min_range, sensor.max_range))
    p = keep_probability(np.where(keep, r_true, 1.0), inc, rho, d, sensor, coverage,
                         log_s=np.where(keep, log_s, 0.0))
    keep = keep & (drop_rng.random(len(r_true)) < p)
    return r_meas, keep, compute_intensity(r_true, inc, rho, config.intensity, coverage, range_exponent=c)


@pytest.mark.parametrize("config", [effects_preset("realistic"), effects_preset("heavy"),
                                    dataclasses.replace(effects_preset("realistic"),
                                                        noise=NoiseConfig(model="linear", scale=2.0))],
                         ids=["realistic", "heavy", "linear"])
def test_point_terms_of_a_subset_are_rows_of_all_and_the_draws_match_one_pass(config):
    """What a still sensor's kept beams rely on: the terms of some returns are those rows of
    the terms of all, bit for bit; and terms then draws equal the one-pass twin, bit for bit,
    near the range limits (where the measured range decides the gate) included."""
    r, inc, rho, ring = hits(6000, seed=4, far=SENSOR.max_range + 5)
    r = r.astype(np.float64)
    r[:20] = np.inf
    r[20:40] = SENSOR.max_range + np.linspace(-0.05, 0.05, 20)
    r[40:60] = SENSOR.min_range + np.linspace(-0.02, 0.02, 20)
    cover = np.random.default_rng(5).uniform(0.2, 1.0, len(r))
    full = fx.point_terms(r, inc, rho, ring, config, sensor=SENSOR, coverage=cover)
    rows = np.sort(np.random.default_rng(6).choice(len(r), 700, replace=False))
    part = fx.point_terms(r[rows], inc[rows], rho[rows], ring[rows], config, sensor=SENSOR, coverage=cover[rows])
    for name, a, b in zip(full._fields, full, part):
        assert np.array_equal(a[rows], b, equal_nan=True), name
    got = fx.draw_point_effects(r, full, config, np.random.default_rng(7), sensor=SENSOR)
    want = _point_effects_twin(r, inc, rho, ring, config, np.random.default_rng(7), SENSOR, cover)
    assert np.array_equal(got.ranges, want[0], equal_nan=True)
    assert np.array_equal(got.keep, want[1]) and np.array_equal(got.intensity, want[2])
    assert 0 < got.keep.sum() < len(r)
