"""The return's signal against the datasheets: detection at both datasheet ranges, precision at
the OS1's three SNR points, intensity from the same signal, the footprint's broadening."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from simlidar import effects as fx
from simlidar import return_signal as rs
from simlidar.effects import DropoutConfig, EffectsConfig, NoiseConfig, apply_point_effects
from simlidar.sensors import SENSOR_NAMES, get_sensor, sensor_from_dict, sensor_to_dict

OS1 = get_sensor("ouster-os1-128")


def only(**sections) -> EffectsConfig:
    return dataclasses.replace(EffectsConfig(), **sections)


def drop_rate(sensor, r, rho, n=200_000, inc=0.0, seed=0, cfg=None):
    cfg = cfg or only(dropout=DropoutConfig())
    out = apply_point_effects(np.full(n, r), np.full(n, inc), np.full(n, rho), np.zeros(n, int),
                              cfg, np.random.default_rng(seed), sensor=sensor)
    return 1.0 - out.keep.mean()


@pytest.mark.parametrize("name", SENSOR_NAMES)
def test_detection_is_the_datasheets_at_both_points(name):
    s = get_sensor(name)
    r80, r10 = rs.datasheet_ranges(s)
    p = fx.keep_probability(np.array([r80, r10]), np.zeros(2), np.array([0.8, 0.1]),
                            DropoutConfig(), s)
    np.testing.assert_allclose(p, s.datasheet_detection, rtol=1e-12)
    # and whatever the softness: it only sets how fast p falls around them
    p = fx.keep_probability(np.array([r80, r10]), np.zeros(2), np.array([0.8, 0.1]),
                            DropoutConfig(softness=1.3), s)
    np.testing.assert_allclose(p, s.datasheet_detection, rtol=1e-12)


def test_os1_dark_targets_are_lost_at_the_datasheet_range_not_three_times_beyond():
    # The figures (old model): asphalt (10 %) lost 2.2 % at 40 m, 16 % at 80 m, 60 % at
    # 110 m. The datasheet: 40 m at 90 % detection.
    n = 200_000
    at40, at80, at110 = (drop_rate(OS1, r, 0.1, n) for r in (40.0, 80.0, 110.0))
    assert at40 == pytest.approx(0.10, abs=4 * math.sqrt(0.09 / n))
    assert at80 > 0.8 and at110 > 0.95
    # a white target at 120 m: also 90 %
    assert drop_rate(OS1, 119.99, 0.8, n) == pytest.approx(0.10, abs=4 * math.sqrt(0.09 / n))


def test_range_exponent_worked_examples():
    assert rs.range_exponent(OS1) == pytest.approx(math.log(8) / math.log(3))  # 120 m / 40 m
    assert rs.range_exponent(get_sensor("velodyne-hdl64e")) == pytest.approx(
        math.log(8) / math.log(2.4))
    # a sensor without datasheet ranges: the radar equation, 10 % detected at max_range
    custom = dataclasses.replace(get_sensor("velodyne-vlp16"), range_at_80=0.0, range_at_10=0.0)
    assert rs.range_exponent(custom) == pytest.approx(2.0)
    assert rs.datasheet_ranges(custom)[1] == custom.max_range


def snr_range(sensor, snr, rho=0.1):
    """The range at which a face-on target of reflectivity rho has this SNR."""
    c = rs.range_exponent(sensor)
    snr0 = rs.precision_table(sensor)[0][0]
    return rs.datasheet_ranges(sensor)[1] * (snr0 / snr * rho / 0.1) ** (1.0 / c)


@pytest.mark.parametrize("snr,sigma", [(12.0, 0.10), (100.0, 0.03), (250.0, 0.015), (2000.0, 0.015)])
def test_os1_noise_at_the_datasheets_snr_points(snr, sigma):
    """Sample std through apply_point_effects, face on, no footprint broadening."""
    n = 100_000
    r = snr_range(OS1, snr, rho=0.5)
    np.testing.assert_allclose(rs.snr_from_log_signal(
        rs.log_signal(np.array([r]), np.zeros(1), np.array([0.5]), rs.range_exponent(OS1)), OS1),
        snr, rtol=1e-9)
    out = apply_point_effects(np.full(n, r), np.zeros(n), np.full(n, 0.5), np.zeros(n, int),
                              only(noise=NoiseConfig()), np.random.default_rng(5), sensor=OS1)
    assert np.std(out.ranges - r) == pytest.approx(sigma, rel=0.02)


def test_noise_grows_as_the_signal_falls():
    r = np.array([10.0, 20.0, 40.0, 80.0, 110.0])
    sig = rs.range_sigma(r, np.zeros(5), np.full(5, 0.1), OS1)
    assert np.all(np.diff(sig) > 0)
    # the example: asphalt at 110 m is no longer under 3 cm
    assert sig[-1] > 0.2
    rho = np.array([0.05, 0.1, 0.3, 0.8])
    assert np.all(np.diff(rs.range_sigma(np.full(4, 30.0), np.zeros(4), rho, OS1)) < 0)
    inc = np.radians([0.0, 30.0, 60.0, 80.0])
    assert np.all(np.diff(rs.range_sigma(np.full(4, 30.0), inc, np.full(4, 0.3), OS1)) > 0)
    cov = np.array([1.0, 0.6, 0.2])
    assert np.all(np.diff(rs.range_sigma(np.full(3, 30.0), np.zeros(3), np.full(3, 0.3), OS1,
                                         coverage=cov)) > 0)
    # bright and near: the floor
    assert rs.range_sigma(np.array([5.0]), np.zeros(1), np.array([0.8]), OS1)[0] == pytest.approx(0.015)


def test_precision_table_interpolates_in_log_log_and_is_bounded():
    snr = np.array([12.0, math.sqrt(12 * 100), 100.0, 250.0, 1e6, 6.0, 0.0])
    got = rs.precision_at_snr(snr, OS1)
    slope = math.log(0.03 / 0.10) / math.log(100 / 12)
    want = [0.10, math.sqrt(0.10 * 0.03), 0.03, 0.015, 0.015, 0.10 * 0.5 ** slope,
            0.10 * (1 / 12) ** slope]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_sensors_without_a_precision_table_take_their_sigma_at_high_snr():
    vlp = get_sensor("velodyne-vlp16")
    s, sig = rs.precision_table(vlp)
    assert sig[-1] == vlp.range_sigma and np.all(np.diff(sig) < 0)
    np.testing.assert_allclose(sig / sig[-1], [0.10 / 0.015, 2.0, 1.0])


def test_footprint_broadening_worked_example():
    # OS1-128: 0.18 deg beam; at 20 m and 80 deg incidence the footprint spreads
    # 20 * 0.00314 * tan(80 deg) = 0.356 m in depth against a 0.5 m pulse
    theta = math.radians(0.18)
    got = rs.footprint_broadening(np.array([20.0, 20.0]), np.radians([0.0, 80.0]), OS1, 0.5)
    spread = 20.0 * theta * math.tan(math.radians(80.0)) / 0.5
    np.testing.assert_allclose(got, [1.0, math.sqrt(1 + spread ** 2)], rtol=1e-12)


def test_intensity_is_the_signal_normalised():
    """Intensity ratios between returns are their signal ratios (same exponent c)."""
    for name in ("ouster-os1-128", "velodyne-hdl64e", "livox-avia"):
        s = get_sensor(name)
        c = rs.range_exponent(s)
        r = np.array([6.0, 12.0, 30.0])
        inc = np.array([0.0, 0.4, 1.0])
        rho = np.array([0.3, 0.5, 0.8])
        cov = np.array([1.0, 0.8, 0.5])
        out = apply_point_effects(r, inc, rho, np.zeros(3, int),
                                  only(intensity=fx.IntensityConfig()), np.random.default_rng(0),
                                  sensor=s, coverage=cov)
        log_s = rs.log_signal(r, inc, rho, c, cov)
        np.testing.assert_allclose(np.log(out.intensity.astype(np.float64)) - log_s,
                                   c * math.log(5.0), rtol=1e-6)


def test_realistic_preset_has_no_base_dropout_and_signal_noise():
    real = fx.effects_preset("realistic")
    assert real.dropout.base_rate == 0.0 and real.noise.model == "signal"
    # heavy keeps its base rate as an augmentation, and a weaker sensor
    heavy = fx.effects_preset("heavy")
    assert heavy.dropout.base_rate > 0 and heavy.dropout.range_scale < 1


def test_sensor_yaml_carries_the_datasheet_points(tmp_path):
    import yaml
    from simlidar.sensors import load_sensor

    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(sensor_to_dict(OS1)))
    assert load_sensor(path) == OS1
    data = sensor_to_dict(get_sensor("velodyne-vlp16"))
    for key, value, expect in (("precision", [[100, 0.03], [12, 0.1]], "precision"),
                               ("precision", [[12, -0.1]], "precision"),
                               ("range_at_80", 20.0, "range_at_80"),
                               ("datasheet_detection", 1.0, "datasheet_detection")):
        with pytest.raises(ValueError, match=expect):
            sensor_from_dict({**data, key: value})
