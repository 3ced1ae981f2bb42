"""Per-beam calibration: the catalog's published intrinsics, the three file formats, a custom
sensor's own calibration file, and what offsets and delays do to firing times."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from simlidar.calibration import CALIBRATIONS_DIR, load_calibration
from simlidar.sensors import get_sensor, load_sensor

DEG = math.pi / 180


def azimuth(d):
    return np.arctan2(d[..., 1], d[..., 0])


def test_hdl64e_carries_a_real_units_calibration():
    s = get_sensor("velodyne-hdl64e")
    el, off = np.degrees(s.elevations), np.degrees(s.azimuth_offsets)
    # REFERENCE.md: +2.02 to -24.71 deg, azimuth corrections up to +-10 deg
    assert el.max() == pytest.approx(2.0208, abs=1e-3) and el.min() == pytest.approx(-24.711, abs=1e-3)
    assert np.abs(off).max() == pytest.approx(10.0, abs=1e-4)
    assert np.all(np.diff(el) > 0)  # the ROS driver's rings: lowest first
    # each beam points at its column's azimuth plus its correction, at its column's time
    p = s.pattern()
    d = p.directions.astype(np.float64).reshape(s.columns, 64, 3)
    col_az = np.pi - 2 * np.pi * np.arange(s.columns) / s.columns
    want = np.angle(np.exp(1j * (col_az[:, None] + np.radians(off)[None, :])))
    np.testing.assert_allclose(np.angle(np.exp(1j * (azimuth(d) - want))), 0.0, atol=2e-6)


def test_an_azimuth_correction_shifts_when_a_direction_is_seen():
    """A laser turned +10 deg ahead sees a given azimuth 10 / 360 of a turn later: 2.8 ms at 10 Hz."""
    s = get_sensor("velodyne-hdl64e")
    p = s.pattern()
    off = np.asarray(s.azimuth_offsets)
    a, b = int(np.argmax(off)), int(np.argmin(np.abs(off)))
    az = azimuth(p.directions.astype(np.float64)).reshape(s.columns, 64)
    t = p.time_offset.reshape(s.columns, 64).astype(np.float64)
    ta = t[np.argmin(np.abs(np.angle(np.exp(1j * az[:, a])))), a]  # when each looks forward
    tb = t[np.argmin(np.abs(np.angle(np.exp(1j * az[:, b])))), b]
    assert ta - tb == pytest.approx((off[a] - off[b]) / (2 * np.pi) / s.frame_rate, abs=1.5 / (s.columns * s.frame_rate))
    assert abs(ta - tb) > 2.5e-3


def test_vlp16_firing_delays_follow_the_manual():
    s = get_sensor("velodyne-vlp16")
    p = s.pattern()
    t = p.time_offset.reshape(s.columns, 16).astype(np.float64)
    col_t = np.arange(s.columns) / (s.columns * s.frame_rate)
    # ring 0 (-15 deg) is laser 0 and fires with the column; ring 8 (+1 deg) is laser 1
    np.testing.assert_allclose(t[:, 0], col_t, atol=1e-7)
    np.testing.assert_allclose(t[:, 8] - col_t, 2.304e-6, atol=1e-7)
    np.testing.assert_allclose(t[:, 7] - col_t, 14 * 2.304e-6, atol=1e-7)  # laser 14: -1 deg
    # and the head has turned on meanwhile: 14 x 2.304 us at 10 Hz is 0.0116 deg, clockwise
    az = azimuth(p.directions.astype(np.float64)).reshape(s.columns, 16)
    turn = np.angle(np.exp(1j * (az[:, 7] - az[:, 0])))
    np.testing.assert_allclose(turn, -2 * np.pi * s.frame_rate * 14 * 2.304e-6, atol=2e-6)


def test_the_three_formats(tmp_path):
    ouster = tmp_path / "os.json"
    ouster.write_text(json.dumps({"beam_intrinsics": {"beam_altitude_angles": [10.0, 0.0, -10.0],
                                                      "beam_azimuth_angles": [3.1, -1.0, 0.5]}}))
    got = load_calibration(ouster)
    np.testing.assert_allclose(got["elevations"], np.radians([10.0, 0.0, -10.0]))
    np.testing.assert_allclose(got["azimuth_offsets"], -np.radians([3.1, -1.0, 0.5]))  # clockwise
    flat = tmp_path / "flat.json"  # older firmware: at the top level
    flat.write_text(json.dumps({"beam_altitude_angles": [1.0, -1.0], "beam_azimuth_angles": [0, 0]}))
    assert len(load_calibration(flat)["elevations"]) == 2
    velo = tmp_path / "velo.yaml"
    velo.write_text("lasers:\n"
                    "  - {laser_id: 0, vert_correction: 0.1, rot_correction: 0.01}\n"
                    "  - {laser_id: 1, vert_correction: -0.2, rot_correction: -0.02, firing_delay: 1.0e-6}\n"
                    "  - {laser_id: 2, vert_correction: 0.0, rot_correction: 0.0}\n")
    got = load_calibration(velo)
    assert got["elevations"] == (-0.2, 0.0, 0.1)  # sorted: the driver's ring order
    assert got["azimuth_offsets"] == (-0.02, 0.0, 0.01) and got["firing_delays"] == (1e-6, 0.0, 0.0)
    own = tmp_path / "own.yaml"
    own.write_text("elevations_deg: [5, 0, -5]\nazimuth_offsets_deg: [1, 0, -1]\nfiring_delays: [0, 1.0e-6, 2.0e-6]\n")
    got = load_calibration(own)
    np.testing.assert_allclose(got["elevations"], np.radians([5, 0, -5]))
    assert got["firing_delays"] == (0.0, 1e-6, 2e-6)
    # the catalog's own file is in the Velodyne format
    assert len(load_calibration(CALIBRATIONS_DIR / "velodyne-hdl64e.yaml")["elevations"]) == 64


def test_a_custom_sensor_takes_its_calibration_file(tmp_path):
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "unit7.json").write_text(json.dumps({
        "beam_altitude_angles": list(np.linspace(15, -15, 16)), "beam_azimuth_angles": [2.0] * 16}))
    (tmp_path / "s.yaml").write_text(
        "name: my-16\nscan: spinning\nframe_rate: 10\nmin_range: 0.5\nmax_range: 80\n"
        "range_sigma: 0.02\ncolumns: 512\ncalibration: cal/unit7.json\n")
    s = load_sensor(tmp_path / "s.yaml")
    assert s.n_rings == 16 and np.degrees(s.elevations[0]) == pytest.approx(15.0)
    np.testing.assert_allclose(s.azimuth_offsets, -2.0 * DEG)
    d = s.pattern().directions.astype(np.float64)
    assert azimuth(d[0]) == pytest.approx(np.pi - 2.0 * DEG, abs=1e-6)


@pytest.mark.parametrize("text,match", [
    ("lasers: [{laser_id: 0, vert_correction: x}]", r"lasers\[0\]"),
    ("lasers: [{laser_id: 3, vert_correction: 0.1}]", "laser_id"),
    ("elevations_deg: [1, 2]\nazimuth_offsets_deg: [1]", "one per beam"),
    ("beams: 3", "expected Ouster metadata"),
])
def test_bad_calibration_files_are_named(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        load_calibration(path)
    assert str(path) in str(err.value)
    with pytest.raises(ValueError, match="does not exist"):
        load_calibration(tmp_path / "missing.json")


def test_calibration_and_explicit_beams_do_not_mix(tmp_path):
    (tmp_path / "c.yaml").write_text("elevations_deg: [1, -1]\n")
    (tmp_path / "s.yaml").write_text(
        "name: x\nscan: spinning\nframe_rate: 10\nmin_range: 0.5\nmax_range: 80\nrange_sigma: 0.02\n"
        "columns: 64\ncalibration: c.yaml\nelevations_deg: [1, -1]\n")
    with pytest.raises(ValueError, match="either 'calibration'"):
        load_sensor(tmp_path / "s.yaml")
    with pytest.raises(ValueError, match="firing_delays"):  # they must stay inside one frame
        dataclasses.replace(get_sensor("velodyne-vlp16"), firing_delays=(0.2,) * 16)


def _ouster_directions(alt_deg, az_deg, columns):
    """Unit directions (columns, beams, 3) in Ouster's sensor frame, as its manual projects a
    pixel: encoder angle 2 pi (1 - m / w), beam at encoder - beam_azimuth in the lidar frame,
    whose x and y the lidar-to-sensor transform (diag(-1, -1, 1)) turns around."""
    enc = 2 * np.pi * (1 - np.arange(columns) / columns)[:, None] - np.radians(az_deg)[None, :]
    phi = np.radians(alt_deg)[None, :] + 0 * enc
    lidar = np.stack([np.cos(enc) * np.cos(phi), np.sin(enc) * np.cos(phi), np.sin(phi)], -1)
    return lidar * np.array([-1.0, -1.0, 1.0])


def test_the_shipped_os1_128_unit_projects_as_ouster_does():
    path = CALIBRATIONS_DIR / "ouster-os1-128.json"
    meta = json.loads(path.read_text())
    alt = meta["beam_intrinsics"]["beam_altitude_angles"]
    az = meta["beam_intrinsics"]["beam_azimuth_angles"]
    assert meta["sensor_info"]["prod_line"] == "OS-1-128" and len(alt) == len(az) == 128
    cal = load_calibration(path)
    s = dataclasses.replace(get_sensor("ouster-os1-128"), **cal)
    assert s.n_rings == 128 and np.all(np.diff(s.elevations) < 0)  # ring 0 at the top
    d = s.pattern().directions.astype(np.float64).reshape(s.columns, 128, 3)
    want = _ouster_directions(np.array(alt), np.array(az), s.columns)
    np.testing.assert_allclose(d, want, atol=2e-6)


def test_an_ouster_file_in_either_sdk_layout(tmp_path):
    """A metadata file written as firmware 2.4+ nests it and as older firmware flattens it
    gives the same beams; a beam count that disagrees with the packet layout is named."""
    alt = list(np.round(np.linspace(16.5, -16.5, 32), 2))
    az = [3.1, 1.0, -1.0, -3.1] * 8
    nested = {"beam_intrinsics": {"beam_altitude_angles": alt, "beam_azimuth_angles": az,
                                  "lidar_origin_to_beam_origin_mm": 15.8},
              "config_params": {"lidar_mode": "1024x10"},
              "lidar_data_format": {"columns_per_frame": 1024, "pixels_per_column": 32,
                                    "column_window": [0, 1023]},
              "sensor_info": {"prod_line": "OS-1-32-U0", "prod_sn": "example"}}
    legacy = {"beam_altitude_angles": alt, "beam_azimuth_angles": az, "lidar_mode": "1024x10",
              "data_format": {"columns_per_frame": 1024, "pixels_per_column": 32},
              "prod_line": "OS-1-32-U0"}
    for name, meta in (("nested.json", nested), ("legacy.json", legacy)):
        (tmp_path / name).write_text(json.dumps(meta, indent=4))
    a, b = load_calibration(tmp_path / "nested.json"), load_calibration(tmp_path / "legacy.json")
    assert a == b
    np.testing.assert_allclose(a["azimuth_offsets"], -np.radians(az))
    nested["lidar_data_format"]["pixels_per_column"] = 64
    (tmp_path / "bad.json").write_text(json.dumps(nested))
    with pytest.raises(ValueError, match="pixels_per_column"):
        load_calibration(tmp_path / "bad.json")


def test_a_sensor_file_names_a_shipped_unit(tmp_path):
    (tmp_path / "s.yaml").write_text(
        "name: my-os1\nscan: spinning\nframe_rate: 10\nmin_range: 0.8\nmax_range: 120\n"
        "range_sigma: 0.015\ncolumns: 1024\ncalibration: ouster-os1-128\n")
    s = load_sensor(tmp_path / "s.yaml")
    assert s.elevations == load_calibration(CALIBRATIONS_DIR / "ouster-os1-128.json")["elevations"]
    (tmp_path / "t.yaml").write_text((tmp_path / "s.yaml").read_text().replace("ouster-os1-128", "no-such-unit"))
    with pytest.raises(ValueError, match="does not exist"):
        load_sensor(tmp_path / "t.yaml")
