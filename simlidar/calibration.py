"""Per-beam calibration of spinning sensors: elevations, azimuth offsets and firing delays.

:func:`load_calibration` reads three formats and returns Sensor fields (radians, seconds):

- an Ouster metadata file (JSON, what the sensor's HTTP API and ouster-sdk save): its
  ``beam_altitude_angles`` and ``beam_azimuth_angles`` in degrees (top level, or under
  ``beam_intrinsics``), beams in the file's order (channel 0 at the top). Ouster measures a
  beam's azimuth angle clockwise (its points use ``theta_encoder - beam_azimuth``), our
  azimuth counterclockwise: the offset is ``-beam_azimuth_angles``. Both layouts the Ouster
  SDK reads are accepted: firmware 2.4 and later nest the beams under ``beam_intrinsics``
  beside ``lidar_data_format``, ``config_params`` and ``sensor_info``; older firmware puts
  them, ``data_format`` and ``lidar_mode`` at the top level. Where the file gives
  ``pixels_per_column``, the beam count must match it. The catalog ships one OS1-128 unit's
  file, ``simlidar/calibrations/ouster-os1-128.json`` (see the README's sensor table).
- a Velodyne calibration of the kind the ROS velodyne driver ships (YAML ``lasers:`` with
  ``laser_id``, ``vert_correction`` and ``rot_correction`` in radians). The driver turns a
  laser's azimuth by ``head_azimuth - rot_correction`` in Velodyne's clockwise azimuth, our
  offset is ``+rot_correction``. Rings follow the driver's ``ring`` field: sorted by
  elevation from the lowest beam up. Optional per-laser ``firing_delay`` (seconds).
- simlidar's own YAML: ``elevations_deg`` (or ``elevations`` in radians) and optionally
  ``azimuth_offsets_deg`` / ``azimuth_offsets`` and ``firing_delays`` (seconds), one per
  ring, ring 0 first.

A sensor YAML (simlidar.sensors.load_sensor) may name one with ``calibration: FILE``
(relative to the sensor file); the catalog's HDL-64E carries the unit in
``simlidar/calibrations/velodyne-hdl64e.yaml``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

CALIBRATIONS_DIR = Path(__file__).resolve().parent / "calibrations"
_DEG = math.pi / 180.0


def catalog_calibration(name: str) -> Path | None:
    """The file of a calibration simlidar ships (``ouster-os1-128``, ``velodyne-hdl64e``), by
    its name without suffix; None when there is none of that name."""
    if not isinstance(name, str) or "/" in name or "\\" in name:
        return None
    for suffix in (".json", ".yaml"):
        path = CALIBRATIONS_DIR / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def load_calibration(path: str | Path) -> dict[str, tuple[float, ...]]:
    """Sensor fields ``elevations``, ``azimuth_offsets``, ``firing_delays`` from a calibration
    file (see the module); ValueError naming the file and what was wrong."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"calibration file {str(path)!r} does not exist")
    text = path.read_text()
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err.msg}, line {err.lineno})") from None
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ValueError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping (Ouster metadata, Velodyne lasers or "
                         "simlidar elevations)")
    if "lasers" in data:
        return _velodyne(data, path)
    intrinsics = data.get("beam_intrinsics", data)
    if isinstance(intrinsics, dict) and "beam_altitude_angles" in intrinsics:
        return _ouster(intrinsics, path, data)
    return _own(data, path)


def _numbers(values: Any, what: str, path: Path) -> list[float]:
    if not isinstance(values, (list, tuple)) or not values:
        raise ValueError(f"{path}: '{what}' = {values!r}: expected a non-empty list of numbers")
    out = []
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{path}: '{what}[{i}]' = {v!r}: expected a finite number")
        out.append(float(v))
    return out


def _ouster(data: dict, path: Path, whole: dict) -> dict[str, tuple[float, ...]]:
    alt = _numbers(data["beam_altitude_angles"], "beam_altitude_angles", path)
    az = _numbers(data.get("beam_azimuth_angles", [0.0] * len(alt)), "beam_azimuth_angles", path)
    if len(az) != len(alt):
        raise ValueError(f"{path}: {len(az)} beam_azimuth_angles for {len(alt)} "
                         "beam_altitude_angles: expected one per beam")
    # The packet layout says how many beams a column carries (nested or legacy key).
    fmt = whole.get("lidar_data_format", whole.get("data_format"))
    if isinstance(fmt, dict) and "pixels_per_column" in fmt and fmt["pixels_per_column"] != len(alt):
        raise ValueError(f"{path}: {len(alt)} beam_altitude_angles for pixels_per_column = "
                         f"{fmt['pixels_per_column']!r}: expected one per pixel of a column")
    return {"elevations": tuple(a * _DEG for a in alt),
            "azimuth_offsets": tuple(-a * _DEG for a in az),
            "firing_delays": ()}


def _velodyne(data: dict, path: Path) -> dict[str, tuple[float, ...]]:
    lasers = data["lasers"]
    if not isinstance(lasers, list) or not lasers:
        raise ValueError(f"{path}: 'lasers' = {lasers!r}: expected a list of lasers")
    rows = []
    for i, laser in enumerate(lasers):
        if not isinstance(laser, dict) or "vert_correction" not in laser:
            raise ValueError(f"{path}: lasers[{i}]: expected a mapping with vert_correction "
                             "and rot_correction (radians)")
        vals = _numbers([laser.get("laser_id", i), laser["vert_correction"],
                         laser.get("rot_correction", 0.0), laser.get("firing_delay", 0.0)],
                        f"lasers[{i}]", path)
        rows.append(vals)
    ids = [int(r[0]) for r in rows]
    if sorted(ids) != list(range(len(rows))):
        raise ValueError(f"{path}: laser_id values {sorted(ids)}: expected 0..{len(rows) - 1} once each")
    # The driver's ring: rank by elevation, lowest first (ties by laser id).
    rows.sort(key=lambda r: (r[1], r[0]))
    return {"elevations": tuple(r[1] for r in rows),
            "azimuth_offsets": tuple(r[2] for r in rows),
            "firing_delays": tuple(r[3] for r in rows) if any(r[3] for r in rows) else ()}


def _own(data: dict, path: Path) -> dict[str, tuple[float, ...]]:
    known = {"elevations", "elevations_deg", "azimuth_offsets", "azimuth_offsets_deg",
             "firing_delays"}
    unknown = sorted(set(data) - known - {"source"})
    if unknown or not ({"elevations", "elevations_deg"} & set(data)):
        raise ValueError(f"{path}: expected Ouster metadata (beam_altitude_angles), a Velodyne "
                         f"calibration (lasers) or {', '.join(sorted(known))}"
                         + (f"; unknown keys: {', '.join(map(str, unknown))}" if unknown else ""))
    out: dict[str, tuple[float, ...]] = {}
    for name in ("elevations", "azimuth_offsets"):
        if name in data and name + "_deg" in data:
            raise ValueError(f"{path}: give either '{name}' (radians) or '{name}_deg', not both")
        if name in data:
            out[name] = tuple(_numbers(data[name], name, path))
        elif name + "_deg" in data:
            out[name] = tuple(v * _DEG for v in _numbers(data[name + "_deg"], name + "_deg", path))
    out.setdefault("azimuth_offsets", ())
    out["firing_delays"] = (tuple(_numbers(data["firing_delays"], "firing_delays", path))
                            if "firing_delays" in data else ())
    n = len(out["elevations"])
    for name in ("azimuth_offsets", "firing_delays"):
        if out[name] and len(out[name]) != n:
            raise ValueError(f"{path}: {len(out[name])} {name} for {n} elevations: expected "
                             "one per beam")
    return out
