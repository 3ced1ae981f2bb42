"""The sensor catalog: ray counts, fields of view, timing, Livox coverage, YAML and validation."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from simlidar import sensors
from simlidar.sensors import (SENSOR_NAMES, Sensor, direction_to_deflection, get_sensor,
                              load_sensor, save_sensor, sensor_from_dict, sensor_modes,
                              sensor_to_dict)

REPO = Path(__file__).resolve().parents[2]
SPINNING = [n for n in SENSOR_NAMES if get_sensor(n).scan == "spinning"]
ROSETTE = [n for n in SENSOR_NAMES if get_sensor(n).scan == "rosette"]
ALL_MODES = [(n, m) for n in SENSOR_NAMES for m in sensor_modes(n)]

# Datasheet facts (REFERENCE.md section 5): beams, top and bottom elevation in degrees.
VERTICAL = {
    "ouster-os1-128": (128, 22.5, -22.5),
    "ouster-os1-64": (64, 16.6, -16.6),
    "ouster-os0-128": (128, 45.0, -45.0),
    "velodyne-vlp16": (16, 15.0, -15.0),
    # a real unit's calibration (simlidar/calibrations/velodyne-hdl64e.yaml; the datasheet
    # says +2 to -24.9 deg)
    "velodyne-hdl64e": (64, 2.0208, -24.7110),
}


def azimuth(d: np.ndarray) -> np.ndarray:
    return np.arctan2(d[..., 1], d[..., 0])


def test_catalog_names_and_default():
    assert set(SENSOR_NAMES) == {"ouster-os1-128", "ouster-os1-64", "ouster-os0-128",
                                 "velodyne-vlp16", "velodyne-hdl64e", "livox-avia", "livox-mid70"}
    s = get_sensor()
    assert (s.name, s.mode, s.columns, s.frame_rate) == ("ouster-os1-128", "1024x10", 1024, 10.0)
    assert set(sensor_modes("ouster-os1-128")) == {"1024x10", "2048x10", "512x20", "1024x20",
                                                    "512x10"}


def test_unknown_name_and_mode_list_the_valid_ones():
    with pytest.raises(ValueError) as err:
        get_sensor("ouster-os2")
    assert "ouster-os2" in str(err.value) and all(n in str(err.value) for n in SENSOR_NAMES)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError) as err:
        get_sensor("ouster-os1-128", "4096x5")
    assert "4096x5" in str(err.value) and "2048x10" in str(err.value)


@pytest.mark.parametrize("name,mode", ALL_MODES)
def test_pattern_shapes_dtypes_and_documented_ranges(name, mode):
    s = get_sensor(name, mode)
    p = s.pattern()
    n = s.points_per_frame
    assert p.n_rays == n
    assert p.directions.shape == (n, 3) and p.directions.dtype == np.float32
    assert p.time_offset.shape == (n,) and p.time_offset.dtype == np.float32
    assert p.ring.shape == (n,) and p.ring.dtype == np.int16
    assert p.column.shape == (n,) and p.column.dtype == np.int32
    np.testing.assert_allclose(np.linalg.norm(p.directions, axis=1), 1.0, atol=1e-6)
    assert p.time_offset.min() >= 0.0 and p.time_offset.max() < 1.0 / s.frame_rate
    # columns fire in order; inside one, a beam's own firing delay (Velodyne) comes on top
    delay = np.asarray(s.firing_delays or (0.0,) * s.n_rings)[p.ring] if s.scan == "spinning" else 0.0
    assert np.all(np.diff(p.time_offset - delay) >= -1e-7), "time must not decrease with the column"
    assert sorted(np.unique(p.ring)) == list(range(s.n_rings))
    assert not p.directions.flags.writeable


@pytest.mark.parametrize("name", SPINNING)
def test_spinning_rings_columns_and_vertical_fov(name):
    s = get_sensor(name)
    beams, top, bottom = VERTICAL[name]
    p = s.pattern()
    assert s.n_rings == beams
    assert p.n_rays == beams * s.columns
    # every column holds every ring once, in order
    np.testing.assert_array_equal(p.ring.reshape(s.columns, beams), np.tile(np.arange(beams), (s.columns, 1)))
    np.testing.assert_array_equal(p.column.reshape(s.columns, beams)[:, 0], np.arange(s.columns))
    elev = np.degrees(np.arcsin(np.clip(p.directions[:, 2].astype(np.float64), -1, 1)))
    assert elev.max() == pytest.approx(top, abs=1e-3)
    assert elev.min() == pytest.approx(bottom, abs=1e-3)
    # each maker's driver convention: Ouster's ring 0 is the top beam, Velodyne's (the ROS
    # velodyne driver's ring field) the lowest
    step = np.diff(elev.reshape(s.columns, beams)[0])
    assert np.all(step < 0) if name.startswith("ouster") else np.all(step > 0)


@pytest.mark.parametrize("name,mode", [(n, m) for n, m in ALL_MODES if n in SPINNING])
def test_spinning_azimuth_covers_the_circle_clockwise(name, mode):
    # the head's own geometry, without the per-beam calibration (tests/simlidar/test_calibration.py)
    s = dataclasses.replace(get_sensor(name, mode), azimuth_offsets=(), firing_delays=())
    p = s.pattern()
    az = azimuth(p.directions.astype(np.float64)).reshape(s.columns, s.n_rings)[:, 0]
    step = 2 * np.pi / s.columns
    # column 0 points backward, and azimuth falls by one step per column (clockwise from above)
    assert abs(np.angle(np.exp(1j * (az[0] - np.pi)))) < 1e-5
    dz = np.angle(np.exp(1j * np.diff(az)))
    np.testing.assert_allclose(dz, -step, atol=1e-5)
    # the columns tile the full circle: the largest gap between sorted azimuths is one step
    srt = np.sort(az)
    gaps = np.diff(np.r_[srt, srt[0] + 2 * np.pi])
    assert gaps.max() == pytest.approx(step, rel=1e-3)
    # time grows with the column: column c fires at c / (C f)
    t = p.time_offset.reshape(s.columns, s.n_rings)
    np.testing.assert_array_equal(t, t[:, :1].repeat(s.n_rings, axis=1))
    np.testing.assert_allclose(t[:, 0], np.arange(s.columns) / (s.columns * s.frame_rate), rtol=1e-6)


def test_ouster_worked_example_forward_at_mid_frame():
    s = get_sensor("ouster-os1-128")
    p = s.pattern()
    # column 512 of 1024: half a turn from the back, so forward (+x), at t = 50 ms
    i = 512 * 128 + 64  # just below the horizon: elevations are symmetric, no beam at 0
    d = p.directions[i].astype(np.float64)
    assert abs(azimuth(d)) < 1e-6 and d[0] > 0.99
    assert p.time_offset[i] == pytest.approx(0.05, rel=1e-6)
    # column 256: a quarter turn clockwise from the back is the left side (+y)
    d = p.directions[256 * 128 + 64].astype(np.float64)
    assert azimuth(d) == pytest.approx(np.pi / 2, abs=1e-6)


def test_azimuth_offsets_and_counterclockwise_custom_sensor():
    base = dataclasses.replace(get_sensor("velodyne-vlp16"), firing_delays=())
    offs = tuple(np.linspace(-0.01, 0.01, 16))
    s = dataclasses.replace(base, azimuth_offsets=offs, clockwise=False, azimuth_start=0.0)
    d = s.pattern().directions.astype(np.float64).reshape(s.columns, 16, 3)
    np.testing.assert_allclose(azimuth(d[0]), offs, atol=1e-6)
    assert azimuth(d[1, 0]) - azimuth(d[0, 0]) == pytest.approx(2 * np.pi / s.columns, rel=1e-4)


def test_spinning_patterns_are_cached_and_identical_across_frames():
    s = get_sensor("ouster-os1-64")
    assert s.pattern(0) is s.pattern(7)
    assert get_sensor("ouster-os1-64").pattern(3) is s.pattern(0)
    with pytest.raises(ValueError, match="frame_index"):
        s.pattern(-1)


# ---------------------------------------------------------------------------- Livox


@pytest.mark.parametrize("name,points", [("livox-avia", 24000), ("livox-mid70", 10000)])
def test_livox_points_per_frame_and_channels(name, points):
    s = get_sensor(name)
    p = s.pattern()
    assert p.n_rays == points == s.points_per_second / s.frame_rate
    channels = 6 if name == "livox-avia" else 1
    assert s.n_rings == channels
    np.testing.assert_array_equal(np.bincount(p.ring), np.full(channels, points // channels))
    # a shot fires all channels at once; shots are evenly spaced in time
    np.testing.assert_array_equal(p.column, np.repeat(np.arange(points // channels), channels))
    shot_t = p.time_offset[::channels].astype(np.float64)
    np.testing.assert_allclose(np.diff(shot_t), channels / s.points_per_second, rtol=1e-3)


def inside_fov(s: Sensor, uv: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """(N, 2) deflections -> (N,) bool: inside the union of the channels' ellipses."""
    a, b = sensors.rosette_semi_axes(s)
    out = np.zeros(len(uv), dtype=bool)
    for off in sensors.channel_offsets(s):
        out |= np.hypot(uv[:, 0] / a, (uv[:, 1] - off) / b) <= 1 + tol
    return out


@pytest.mark.parametrize("name", ROSETTE)
def test_livox_field_of_view_bounds(name):
    s = get_sensor(name)
    half_h, half_v = s.fov_horizontal / 2, s.fov_vertical / 2
    d = np.concatenate([s.pattern(k).directions for k in range(3)]).astype(np.float64)
    uv = direction_to_deflection(d)
    tol = 1e-5
    assert np.abs(uv[:, 0]).max() <= half_h + tol and np.abs(uv[:, 1]).max() <= half_v + tol
    assert inside_fov(s, uv, tol=1e-5).all()
    # the true elevation never exceeds the vertical half-angle, nor the cone angle the
    # largest half-angle (the rim of a channel's circle plus its offset)
    el = np.arcsin(np.clip(d[:, 2], -1, 1))
    assert np.abs(el).max() <= half_v + tol
    cone = np.arccos(np.clip(d[:, 0], -1, 1))
    assert cone.max() <= max(half_h, half_v) + tol
    # and the pattern reaches (nearly) the rim and the centre of its field of view
    assert np.abs(uv[:, 0]).max() > 0.97 * half_h and np.abs(uv[:, 1]).max() > 0.97 * half_v
    assert np.linalg.norm(uv, axis=1).min() < 0.02 * half_h
    if name == "livox-mid70":
        assert np.linalg.norm(uv, axis=1).max() <= half_h + tol  # a circular field of view
        assert cone.max() == pytest.approx(np.radians(35.2), abs=1e-3)


def coverage(s: Sensor, n_frames: int, cell_deg: float = 0.3) -> float:
    """Fraction of a grid of cell_deg cells over the FoV with a ray within one cell size."""
    half_h, half_v = s.fov_horizontal / 2, s.fov_vertical / 2
    step = np.radians(cell_deg)
    gu, gv = np.meshgrid(np.arange(-half_h, half_h, step), np.arange(-half_v, half_v, step))
    grid = np.stack([gu.ravel(), gv.ravel()], axis=1)
    grid = grid[inside_fov(s, grid)]
    d = np.concatenate([s.pattern(k).directions for k in range(n_frames)]).astype(np.float64)
    dist, _ = cKDTree(direction_to_deflection(d)).query(grid)
    return float(np.mean(dist < step))


@pytest.mark.parametrize("name", ROSETTE)
def test_livox_coverage_grows_with_frames(name):
    s = get_sensor(name)
    cov = [coverage(s, n) for n in (1, 2, 4, 10)]
    assert all(b > a for a, b in zip(cov, cov[1:])), cov
    assert cov[0] < 0.7 and cov[-1] > 0.9, cov


def test_livox_successive_frames_continue_one_pattern():
    s = get_sensor("livox-mid70")
    a, b = s.pattern(0), s.pattern(1)
    assert not np.allclose(a.directions, b.directions)
    # two 10 Hz frames are the one 5 Hz frame of the same scanner
    slow = dataclasses.replace(s, frame_rate=5.0).pattern(0)
    np.testing.assert_allclose(np.concatenate([a.directions, b.directions]), slow.directions,
                               atol=1e-6)
    np.testing.assert_allclose(np.concatenate([a.time_offset, b.time_offset + 0.1]),
                               slow.time_offset, atol=1e-6)


# ---------------------------------------------------------------------------- YAML


@pytest.mark.parametrize("name", SENSOR_NAMES)
def test_yaml_round_trip(name, tmp_path):
    s = get_sensor(name)
    path = tmp_path / "s.yaml"
    save_sensor(s, path)
    back = load_sensor(path)
    assert back == s
    np.testing.assert_array_equal(back.pattern(2).directions, s.pattern(2).directions)


def test_save_sensor_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "s.yaml"
    path.write_text("old: sensor\n")
    import simlidar.atomic as atomic

    def fail(*a):
        raise OSError("disk gone")
    monkeypatch.setattr(atomic.os, "replace", fail)
    with pytest.raises(OSError):
        save_sensor(get_sensor(SENSOR_NAMES[0]), path)
    assert path.read_text() == "old: sensor\n" and [p.name for p in tmp_path.iterdir()] == ["s.yaml"]


def test_example_custom_sensor_loads():
    s = load_sensor(REPO / "examples" / "custom_sensor.yaml")
    assert s.n_rings == 32 and s.columns == 1024 and s.mode == "1024x10"
    assert s.divergence == pytest.approx(math.radians(0.2))
    el = np.degrees(np.array(s.elevations))
    assert el[0] == pytest.approx(15.0) and el[-1] == pytest.approx(-25.0)
    assert s.pattern().n_rays == 32 * 1024


def test_degree_and_radian_fields_agree():
    base = sensor_to_dict(get_sensor("velodyne-vlp16"))
    deg = dict(base)
    for key in ("elevations", "divergence"):
        value = deg.pop(key)
        deg[key + "_deg"] = ([math.degrees(v) for v in value] if isinstance(value, list)
                             else math.degrees(value))
    a, b = sensor_from_dict(base), sensor_from_dict(deg)
    np.testing.assert_allclose(a.elevations, b.elevations, atol=1e-12)
    assert a.divergence == pytest.approx(b.divergence)


VLP = sensor_to_dict(get_sensor("velodyne-vlp16"))
AVIA = sensor_to_dict(get_sensor("livox-avia"))

BAD_FIELDS = [
    (VLP, "frame_rate", 0.0), (VLP, "frame_rate", -10.0), (VLP, "frame_rate", float("nan")),
    (VLP, "frame_rate", "ten"), (VLP, "min_range", -1.0), (VLP, "max_range", 0.0),
    (VLP, "min_range", 200.0), (VLP, "range_sigma", -0.01), (VLP, "range_sigma_per_m", -1e-3),
    (VLP, "divergence", 1.0), (VLP, "columns", 0), (VLP, "columns", 10.5),
    (VLP, "columns", True), (VLP, "elevations", []), (VLP, "elevations", [0.1, 2.0]),
    (VLP, "azimuth_offsets", [0.0, 0.1]), (VLP, "azimuth_start", float("inf")),
    (VLP, "scan", "wobble"), (VLP, "clockwise", "yes"), (VLP, "name", ""),
    (AVIA, "points_per_second", 240001.0), (AVIA, "points_per_second", -5.0),
    (AVIA, "fov_horizontal", 4.0), (AVIA, "fov_vertical", 0.0), (AVIA, "channels", 0),
    (AVIA, "prism_rates", [100.0, 50.0]), (AVIA, "prism_rates", [100.0]),
    (AVIA, "channel_spacing", 0.3), (AVIA, "channel_spacing", -0.1),
]


@pytest.mark.parametrize("base,field,value", BAD_FIELDS,
                         ids=[f"{b['scan']}-{f}-{v!r}" for b, f, v in BAD_FIELDS])
def test_every_bad_field_is_named(base, field, value, tmp_path):
    import yaml

    data = dict(base)
    data[field] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError) as err:
        load_sensor(path)
    msg = str(err.value)
    assert f"'{field}" in msg and "expected" in msg and str(path) in msg


def test_yaml_structure_errors(tmp_path):
    data = dict(VLP)
    with pytest.raises(ValueError, match="unknown sensor field 'beams'"):
        sensor_from_dict({**data, "beams": 16})
    with pytest.raises(ValueError, match="either 'divergence'"):
        sensor_from_dict({**data, "divergence_deg": 0.2})
    missing = {k: v for k, v in data.items() if k != "max_range"}
    with pytest.raises(ValueError, match="missing sensor field.*max_range"):
        sensor_from_dict(missing)
    with pytest.raises(ValueError, match="elevations_deg.count"):
        sensor_from_dict({**{k: v for k, v in data.items() if k != "elevations"},
                          "elevations_deg": {"top": 10, "bottom": -10, "count": 0}})
    with pytest.raises(ValueError, match=r"elevations_deg\[1\]"):
        sensor_from_dict({**{k: v for k, v in data.items() if k != "elevations"},
                          "elevations_deg": [1.0, "x"]})
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="expected a mapping"):
        load_sensor(path)


def test_default_sensor_is_in_the_catalog():
    assert sensors.DEFAULT_SENSOR == "ouster-os1-128"
    assert get_sensor(sensors.DEFAULT_SENSOR).name == sensors.DEFAULT_SENSOR
