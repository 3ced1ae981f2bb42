"""The sensor catalog and its ray patterns.

A :class:`Sensor` is a frozen record of datasheet numbers; :meth:`Sensor.pattern` turns it into
the rays of one frame (a :class:`RayPattern`): unit directions in the sensor frame, the firing
time of each ray inside the frame period, and its ring (beam / channel) and column.

Frames and conventions (DESIGN.md): metres, seconds, radians; the sensor frame is x forward,
y left, z up. Azimuth is ``atan2(y, x)`` (0 forward, +pi/2 left), elevation ``asin(z)``.

Spinning sensors (Ouster, Velodyne)
    Rays are stored column-major: ray ``r = column * n_rings + ring``. The head spins
    **clockwise seen from above** (azimuth decreases with time), as Ouster and Velodyne heads do,
    and column 0 points backward (azimuth +pi, the Ouster convention), so a frame's seam lies
    behind the sensor and the forward direction is swept at mid-frame. All beams of a column
    fire at the column's time, ``column / (columns * frame_rate)``: Ouster fires a column at
    once, and Velodyne's ~2 us laser-to-laser spacing inside a firing block is ignored. Ouster's
    per-beam azimuth offsets (beam_azimuth_angles, a few degrees) are zero in the catalog; a
    custom sensor may set them with ``azimuth_offsets``. Rings follow each maker's driver:
    Ouster's ring 0 is the top beam (the highest elevation, as in Ouster's metadata and
    driver), Velodyne's ring 0 is the lowest (the ROS velodyne driver's ``ring`` field).

Risley-prism sensors (Livox Avia, Mid-70)
    Two counter-rotating prisms each deflect the beam by a fixed angle; the deflection is the sum
    of two rotating vectors, ``a (exp(2 pi i f1 t) + exp(2 pi i f2 t))`` with ``f1 > 0 > f2`` and
    ``|f1 / f2|`` not a simple ratio, which traces a rosette whose petals precess, so successive
    frames fill in new directions and the integrated coverage fills the field of view. The two
    arms are equal, so the pattern passes through the centre and reaches the edge. The
    deflection ``(u, v)`` (u toward +y, v toward +z, radians) maps to a direction at angle
    ``|(u, v)|`` from the x axis (a prism pair tilts the beam by that angle). Points are shot at
    ``points_per_second / channels`` shots a second; a shot fires every channel at once, each
    offset from the rosette point by a fixed step ``channel_spacing`` along v (the Avia's 6
    emitters side by side). The rosette fills the ellipse of semi-axes ``fov_horizontal / 2``
    and ``fov_vertical / 2 - (channels - 1) * channel_spacing / 2``, so the channels together
    span exactly ``fov_horizontal x fov_vertical`` in (u, v). The Mid-70 is one channel on a
    70.4 deg circle. The Avia's 6 channels are spread over 4.5 deg vertically, the band its
    repetitive mode covers (70.4 x 4.5 deg: there the prisms sweep a line and the channels
    stack), and the rosette fills the rest of its 70.4 x 77.2 deg field of view (*unverified*:
    the emitter layout is not published).
    ``column`` is the shot index inside the frame. Time continues across frames
    (``t = frame_index / frame_rate + time_offset``), so the pattern never repeats from frame to
    frame and is not cached.

The catalog's numbers come from REFERENCE.md section 5 and the files it names; those it does
not give (minimum ranges, the OS0's divergence, the Livox prism rates and ranges, the Avia's
channel layout, the VLP-16's 10 % range) are sensible defaults, marked *unverified* where they
are set. The README's sensor table lists every figure's source.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

_DEG = math.pi / 180.0
SCAN_TYPES = ("spinning", "rosette")


@dataclass(frozen=True, eq=False)
class RayPattern:
    """The rays of one frame.

    directions : (R, 3) float32, unit vectors in the sensor frame
    time_offset : (R,) float32, seconds after the frame start, in [0, 1 / frame_rate)
    ring : (R,) int16, beam (spinning, 0 = top) or channel (Livox)
    column : (R,) int32, azimuth column (spinning) or shot index in the frame (Livox)

    The arrays are read-only: patterns are cached and shared.
    """

    directions: np.ndarray
    time_offset: np.ndarray
    ring: np.ndarray
    column: np.ndarray

    @property
    def n_rays(self) -> int:
        return int(self.directions.shape[0])


@dataclass(frozen=True)
class Sensor:
    """A LiDAR sensor: datasheet numbers and the geometry of its scan.

    Common fields
        name, mode : catalog name and operating mode (free text for custom sensors)
        scan : "spinning" or "rosette"
        frame_rate : Hz, frames (sweeps) per second
        min_range, max_range : metres; nothing outside [min_range, max_range] is returned
        range_sigma : metres, 1-sigma range noise at zero range
        range_sigma_per_m : metres per metre, growth of the sigma with range
            (sigma(r) = range_sigma + range_sigma_per_m * r)
        divergence : radians, full angle of the beam along its horizontal axis (the azimuth
            direction); sub-rays spread over its half-angle
        divergence_vertical : radians, full angle along the beam's vertical axis (elevation);
            0 means the same as ``divergence`` (a circular beam)
        range_at_80, range_at_10 : metres, the datasheet's range for an 80 % and a 10 %
            Lambertian target face on, detected with probability ``datasheet_detection``; 0
            derives them: range_at_10 = max_range, range_at_80 from the radar equation
            (sqrt(8) x range_at_10). The detection model is calibrated on both points
            (simlidar.return_signal).
        datasheet_detection : the detection probability the datasheet's ranges are quoted at
        precision : ((snr, sigma), ...) the datasheet's range precision, 1 sigma in metres, at
            signal-to-noise ratios; empty derives it from ``range_sigma`` (the high-SNR value)
            with the shape of Ouster's published curve (simlidar.return_signal)

    Spinning fields
        elevations : radians, one per ring, ring 0 first (the catalog follows each maker's
            driver: Ouster top down, Velodyne bottom up)
        columns : azimuth columns per revolution
        azimuth_offsets : radians, per-ring azimuth offsets (empty = all zero)
        firing_delays : seconds, per-ring delay after its column's time (empty = all zero):
            the beam fires that much later, the head turned that much further
        azimuth_start : radians, azimuth of column 0 (pi = backward)
        clockwise : True if the azimuth decreases with time (seen from above)

    Rosette fields
        points_per_second : points a second, all channels together
        fov_horizontal, fov_vertical : radians, full angles of the elliptical field of view
        prism_rates : (2,) rev/s of the two rotating deflection vectors, opposite signs
        channels : emitters fired at each shot
        channel_spacing : radians, step along the vertical between adjacent channels
    """

    name: str
    mode: str
    scan: str
    frame_rate: float
    min_range: float
    max_range: float
    range_sigma: float
    range_sigma_per_m: float = 0.0
    divergence: float = 0.0
    divergence_vertical: float = 0.0
    range_at_80: float = 0.0
    range_at_10: float = 0.0
    datasheet_detection: float = 0.9
    precision: tuple[tuple[float, float], ...] = ()
    elevations: tuple[float, ...] = ()
    columns: int = 0
    azimuth_offsets: tuple[float, ...] = ()
    firing_delays: tuple[float, ...] = ()
    azimuth_start: float = math.pi
    clockwise: bool = True
    points_per_second: float = 0.0
    fov_horizontal: float = 0.0
    fov_vertical: float = 0.0
    prism_rates: tuple[float, ...] = ()
    channels: int = 1
    channel_spacing: float = 0.0

    def __post_init__(self) -> None:
        # YAML gives lists; tuples keep the record hashable (it keys the pattern cache).
        for name in ("elevations", "azimuth_offsets", "firing_delays", "prism_rates"):
            value = getattr(self, name)
            if not isinstance(value, tuple):
                object.__setattr__(self, name, tuple(value))
        if not isinstance(self.precision, tuple) or not all(isinstance(p, tuple)
                                                             for p in self.precision):
            try:
                object.__setattr__(self, "precision", tuple(tuple(p) for p in self.precision))
            except TypeError:
                raise _bad("precision", self.precision, "a list of [snr, sigma] pairs") from None
        _validate(self)

    @property
    def frame_period(self) -> float:
        """Seconds per frame."""
        return 1.0 / self.frame_rate

    @property
    def divergence_axes(self) -> tuple[float, float]:
        """(horizontal, vertical) full beam angles in radians."""
        return self.divergence, self.divergence_vertical or self.divergence

    @property
    def n_rings(self) -> int:
        """Beams (spinning) or channels (rosette)."""
        return len(self.elevations) if self.scan == "spinning" else self.channels

    @property
    def points_per_frame(self) -> int:
        """Rays in one frame, R."""
        if self.scan == "spinning":
            return self.columns * len(self.elevations)
        return int(round(self.points_per_second / self.frame_rate))

    def pattern(self, frame_index: int = 0) -> RayPattern:
        """The rays of frame ``frame_index`` (see the module docstring for the layout)."""
        if isinstance(frame_index, bool) or not isinstance(frame_index, (int, np.integer)):
            raise ValueError(f"frame_index = {frame_index!r}: expected an integer")
        if frame_index < 0:
            raise ValueError(f"frame_index = {frame_index}: expected >= 0")
        if self.scan == "spinning":
            return _cached_pattern(self, 0)
        return _rosette_pattern(self, int(frame_index))


# --------------------------------------------------------------------------------------------
# Validation


def _bad(field_name: str, value: Any, expected: str) -> ValueError:
    return ValueError(f"sensor field '{field_name}' = {value!r}: expected {expected}")


def _number(s: Sensor, name: str, *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, hi_open: bool = False) -> float:
    value = getattr(s, name)
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    ok = ok and math.isfinite(float(value))
    if ok and lo is not None:
        ok = float(value) > lo if lo_open else float(value) >= lo
    if ok and hi is not None:
        ok = float(value) < hi if hi_open else float(value) <= hi
    if not ok:
        bounds = []
        if lo is not None:
            bounds.append(f"{'>' if lo_open else '>='} {lo:g}")
        if hi is not None:
            bounds.append(f"{'<' if hi_open else '<='} {hi:g}")
        raise _bad(name, value, "a finite number" + (" " + " and ".join(bounds) if bounds else ""))
    return float(value)


def _integer(s: Sensor, name: str, lo: int, hi: int) -> int:
    value = getattr(s, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise _bad(name, value, f"an integer in [{lo}, {hi}]")
    return int(value)


def _angles(s: Sensor, name: str, limit: float) -> tuple[float, ...]:
    values = getattr(s, name)
    for i, v in enumerate(values):
        good = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        if not good or not math.isfinite(float(v)) or abs(float(v)) > limit:
            raise ValueError(f"sensor field '{name}[{i}]' = {v!r}: expected a finite angle in "
                             f"radians within +-{limit:.6g}")
    return values


def _validate(s: Sensor) -> None:
    for name in ("name", "mode"):
        if not isinstance(getattr(s, name), str) or (name == "name" and not s.name):
            raise _bad(name, getattr(s, name), "a non-empty string" if name == "name" else "a string")
    if s.scan not in SCAN_TYPES:
        raise _bad("scan", s.scan, f"one of {', '.join(SCAN_TYPES)}")
    _number(s, "frame_rate", lo=0.0, hi=1000.0, lo_open=True)
    _number(s, "min_range", lo=0.0)
    max_range = _number(s, "max_range", lo=0.0, lo_open=True)
    if not s.min_range < max_range:
        raise _bad("min_range", s.min_range, f"less than max_range = {max_range:g}")
    _number(s, "range_sigma", lo=0.0, hi=10.0)
    _number(s, "range_sigma_per_m", lo=0.0, hi=1.0)
    _number(s, "divergence", lo=0.0, hi=0.1)
    _number(s, "divergence_vertical", lo=0.0, hi=0.1)
    r80 = _number(s, "range_at_80", lo=0.0, hi=1e5)
    r10 = _number(s, "range_at_10", lo=0.0, hi=1e5)
    if (r80 > 0) != (r10 > 0) or (r80 > 0 and not r80 > r10):
        raise _bad("range_at_80", s.range_at_80, f"greater than range_at_10 = {r10:g}, or both "
                   "0 (derived from max_range)")
    _number(s, "datasheet_detection", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    pts = s.precision
    ok = all(len(p) == 2 and all(_is_real(x) and math.isfinite(x) and x > 0 for x in p)
             for p in pts)
    if not ok or any(b[0] <= a[0] or b[1] > a[1] for a, b in zip(pts, pts[1:])):
        raise _bad("precision", [list(p) for p in pts], "[snr, sigma] pairs, positive, with "
                   "snr rising and sigma not rising")
    if not isinstance(s.clockwise, bool):
        raise _bad("clockwise", s.clockwise, "true or false")
    if s.scan == "spinning":
        if not 1 <= len(s.elevations) <= np.iinfo(np.int16).max:
            raise _bad("elevations", s.elevations, "a non-empty list of beam elevations (radians)")
        _angles(s, "elevations", math.pi / 2)
        _integer(s, "columns", 1, 1 << 20)
        if s.azimuth_offsets and len(s.azimuth_offsets) != len(s.elevations):
            raise _bad("azimuth_offsets", s.azimuth_offsets,
                       f"empty or one per beam ({len(s.elevations)} values)")
        _angles(s, "azimuth_offsets", math.pi)
        if s.firing_delays and len(s.firing_delays) != len(s.elevations):
            raise _bad("firing_delays", s.firing_delays,
                       f"empty or one per beam ({len(s.elevations)} values)")
        period = 1.0 / s.frame_rate if s.frame_rate > 0 else 0.0
        for i, v in enumerate(s.firing_delays):
            if not _is_real(v) or not abs(float(v)) < period:
                raise ValueError(f"sensor field 'firing_delays[{i}]' = {v!r}: expected seconds "
                                 f"within +-{period:g} (one frame)")
        _number(s, "azimuth_start", lo=-2 * math.pi, hi=2 * math.pi)
    else:
        _number(s, "points_per_second", lo=0.0, hi=1e8, lo_open=True)
        _number(s, "fov_horizontal", lo=0.0, hi=math.pi, lo_open=True, hi_open=True)
        _number(s, "fov_vertical", lo=0.0, hi=math.pi, lo_open=True, hi_open=True)
        channels = _integer(s, "channels", 1, 64)
        if len(s.prism_rates) != 2:
            raise _bad("prism_rates", s.prism_rates, "two rates in rev/s")
        rates_ok = all(isinstance(f, (int, float, np.integer, np.floating))
                       and not isinstance(f, bool) and math.isfinite(float(f))
                       and abs(float(f)) <= 1e5 for f in s.prism_rates)
        if not rates_ok or not (s.prism_rates[0] > 0 > s.prism_rates[1]
                                or s.prism_rates[1] > 0 > s.prism_rates[0]):
            raise _bad("prism_rates", s.prism_rates, "two non-zero rates of opposite sign "
                       "(counter-rotating prisms)")
        spacing = _number(s, "channel_spacing", lo=0.0)
        if spacing * (channels - 1) >= s.fov_vertical:
            raise _bad("channel_spacing", s.channel_spacing,
                       f"a spread of the {channels} channels, (channels - 1) * spacing, less "
                       f"than fov_vertical = {s.fov_vertical:g}")
        ppf = s.points_per_second / s.frame_rate
        if abs(ppf - round(ppf)) > 1e-6 * ppf or round(ppf) < channels or round(ppf) % channels:
            raise _bad("points_per_second", s.points_per_second,
                       f"a whole multiple of channels ({channels}) points per frame at "
                       f"frame_rate {s.frame_rate:g} Hz (got {ppf:g})")


# --------------------------------------------------------------------------------------------
# Patterns


def _freeze(pattern: RayPattern) -> RayPattern:
    for a in (pattern.directions, pattern.time_offset, pattern.ring, pattern.column):
        a.setflags(write=False)
    return pattern


@functools.lru_cache(maxsize=32)
def _cached_pattern(sensor: Sensor, frame_key: int) -> RayPattern:
    # A spinning sensor's frames are identical (period 1), so frame_key is always 0.
    return _spinning_pattern(sensor)


def _spinning_pattern(s: Sensor) -> RayPattern:
    n_rings, n_cols = len(s.elevations), s.columns
    elev = np.asarray(s.elevations, dtype=np.float64)
    offsets = np.asarray(s.azimuth_offsets or (0.0,) * n_rings, dtype=np.float64)
    delays = np.asarray(s.firing_delays or (0.0,) * n_rings, dtype=np.float64)
    step = (-2.0 if s.clockwise else 2.0) * math.pi / n_cols
    col = np.arange(n_cols, dtype=np.float64)
    # A beam's delay is time the head keeps turning: columns of n_cols * frame_rate a second.
    fired = col[:, None] + delays[None, :] * (n_cols * s.frame_rate)  # (C, B) in columns
    az = s.azimuth_start + step * fired + offsets[None, :]  # (C, B) radians
    az = np.angle(np.exp(1j * az))  # wrap to (-pi, pi]
    el = np.broadcast_to(elev[None, :], az.shape)
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    # Wrapped into the frame (a late beam of the last column fires in the next frame's time,
    # which the sweep's own period stands for); float32 rounding of n_cols / n_cols would touch
    # the frame period, so stay below it.
    t = np.mod(fired / (n_cols * s.frame_rate), s.frame_period)
    t = np.minimum(t.astype(np.float32), np.nextafter(np.float32(s.frame_period), np.float32(0)))
    return _freeze(RayPattern(
        directions=dirs.reshape(-1, 3).astype(np.float32),  # (C*B, 3), column-major
        time_offset=t.reshape(-1),
        ring=np.tile(np.arange(n_rings, dtype=np.int16), n_cols),
        column=np.repeat(np.arange(n_cols, dtype=np.int32), n_rings),
    ))


def rosette_deflection(sensor: Sensor, t: np.ndarray) -> np.ndarray:
    """The normalised deflection of the rosette at absolute times t.

    t : (N,) float64 seconds since the sensor started (frame_index / frame_rate + offset)
    returns : (N, 2) float64, a point of the unit disc, (u toward +y, v toward +z)
    """
    f1, f2 = sensor.prism_rates
    phase = 2.0 * math.pi * np.asarray(t, dtype=np.float64)
    # Two equal arms of length 1/2: the sum sweeps the whole unit disc, centre to rim.
    u = 0.5 * (np.cos(f1 * phase) + np.cos(f2 * phase))
    v = 0.5 * (np.sin(f1 * phase) + np.sin(f2 * phase))
    return np.stack([u, v], axis=-1)


def deflection_to_direction(uv: np.ndarray) -> np.ndarray:
    """(N, 2) angular deflection (radians; u toward +y, v toward +z) -> (N, 3) unit directions.

    The direction makes the angle |uv| with +x and lies in the half-plane of uv about x.
    """
    uv = np.asarray(uv, dtype=np.float64)
    theta = np.linalg.norm(uv, axis=-1)
    # sin(theta) / theta, finite at the centre
    k = np.sinc(theta / math.pi)
    return np.stack([np.cos(theta), k * uv[..., 0], k * uv[..., 1]], axis=-1)


def direction_to_deflection(directions: np.ndarray) -> np.ndarray:
    """Inverse of :func:`deflection_to_direction`: (N, 3) unit vectors -> (N, 2) radians."""
    d = np.asarray(directions, dtype=np.float64)
    lateral = np.linalg.norm(d[..., 1:], axis=-1)
    theta = np.arctan2(lateral, d[..., 0])
    scale = np.where(lateral > 0, theta / np.maximum(lateral, 1e-300), 1.0)
    return d[..., 1:] * scale[..., None]


def channel_offsets(sensor: Sensor) -> np.ndarray:
    """(K,) radians: each channel's offset along v from the rosette point, centred on 0."""
    return (np.arange(sensor.channels) - (sensor.channels - 1) / 2) * sensor.channel_spacing


def rosette_semi_axes(sensor: Sensor) -> tuple[float, float]:
    """(u, v) semi-axes in radians of the ellipse one channel's rosette fills."""
    return (sensor.fov_horizontal / 2,
            sensor.fov_vertical / 2 - (sensor.channels - 1) * sensor.channel_spacing / 2)


def _rosette_pattern(s: Sensor, frame_index: int) -> RayPattern:
    n_points = s.points_per_frame
    n_shots = n_points // s.channels
    shot_rate = s.points_per_second / s.channels
    shot = np.arange(n_shots, dtype=np.int64)
    # Integer shot counts keep frame k's times exact however long the sequence runs.
    t_abs = (frame_index * n_shots + shot) / shot_rate  # (S,) seconds
    axes = np.array(rosette_semi_axes(s))
    uv = np.repeat(rosette_deflection(s, t_abs) * axes, s.channels, axis=0)  # (S*K, 2) shot-major
    uv[:, 1] += np.tile(channel_offsets(s), n_shots)
    t = np.repeat((shot / shot_rate).astype(np.float32), s.channels)
    return _freeze(RayPattern(
        directions=deflection_to_direction(uv).astype(np.float32),
        time_offset=t,
        ring=np.tile(np.arange(s.channels, dtype=np.int16), n_shots),
        column=np.repeat(shot.astype(np.int32), s.channels),
    ))


# --------------------------------------------------------------------------------------------
# The catalog


def _uniform(top_deg: float, bottom_deg: float, n: int) -> tuple[float, ...]:
    return tuple(float(x) for x in np.linspace(top_deg, bottom_deg, n) * _DEG)


@functools.lru_cache(maxsize=None)
def _hdl64e_calibration() -> dict[str, tuple[float, ...]]:
    # A real unit's per-laser elevations (+2.02 to -24.71 deg) and azimuth corrections (up to
    # +-10 deg), in the ROS driver's ring order (simlidar/calibrations/velodyne-hdl64e.yaml).
    from simlidar.calibration import CALIBRATIONS_DIR, load_calibration
    return load_calibration(CALIBRATIONS_DIR / "velodyne-hdl64e.yaml")


def _vlp16_firing_delays() -> tuple[float, ...]:
    # VLP-16 manual: the 16 lasers fire 2.304 us apart in laser_id order within a 55.296 us
    # sequence (one column at 10 Hz); laser_id 2k points at -15 + 2k deg, 2k + 1 at 1 + 2k.
    # Rings here run by elevation (ring r at -15 + 2r deg), laser_id = 2r or 2(r - 8) + 1.
    return tuple((2 * r if r < 8 else 2 * (r - 8) + 1) * 2.304e-6 for r in range(16))


_OUSTER_MODES = {"512x10": (512, 10.0), "1024x10": (1024, 10.0), "2048x10": (2048, 10.0),
                 "512x20": (512, 20.0), "1024x20": (1024, 20.0)}
# OS1 Gen1 datasheet (REFERENCE.md section 5): range precision at three signal-to-noise ratios.
_OUSTER_PRECISION = ((12.0, 0.10), (100.0, 0.03), (250.0, 0.015))


def _velodyne_order(elevations: tuple[float, ...]) -> tuple[float, ...]:
    # The ROS velodyne driver numbers rings by elevation from the lowest beam up.
    return tuple(sorted(elevations))


# name -> (modes {mode: (columns, Hz) or Hz}, default mode, fixed fields). Every figure's source
# is in the README's sensor table.
_CATALOG: dict[str, tuple[dict[str, Any], str, dict[str, Any]]] = {
    "ouster-os1-128": (_OUSTER_MODES, "1024x10", dict(
        scan="spinning", min_range=0.8, max_range=120.0,
        # range_sigma(_per_m) serve the "linear" noise model only; "signal" uses precision
        range_sigma=0.015, range_sigma_per_m=0.015 / 120.0, divergence=0.18 * _DEG,
        range_at_80=120.0, range_at_10=40.0, precision=_OUSTER_PRECISION,
        elevations=_uniform(22.5, -22.5, 128))),
    "ouster-os1-64": (_OUSTER_MODES, "1024x10", dict(
        scan="spinning", min_range=0.8, max_range=120.0,
        range_sigma=0.015, range_sigma_per_m=0.015 / 120.0, divergence=0.13 * _DEG,
        range_at_80=120.0, range_at_10=40.0, precision=_OUSTER_PRECISION,
        elevations=_uniform(16.6, -16.6, 64))),
    "ouster-os0-128": (_OUSTER_MODES, "1024x10", dict(
        # min range 0.3 m, divergence and precision as the OS1, 10 % range at the OS1's ratio
        # of 3 below the 80 % one: unverified
        scan="spinning", min_range=0.3, max_range=50.0,
        range_sigma=0.015, range_sigma_per_m=0.015 / 50.0, divergence=0.18 * _DEG,
        range_at_80=50.0, range_at_10=50.0 / 3.0, precision=_OUSTER_PRECISION,
        elevations=_uniform(45.0, -45.0, 128))),
    "velodyne-vlp16": ({"3600x5": (3600, 5.0), "1800x10": (1800, 10.0),
                        "1200x15": (1200, 15.0), "900x20": (900, 20.0)}, "1800x10", dict(
        # 300k pts/s: 16 x 1800 x 10 Hz; beam 3.0 x 1.5 mrad; min range 0.5 m, 100 m taken as
        # the 80 % range and the 10 % one from the radar equation: unverified
        scan="spinning", min_range=0.5, max_range=100.0, range_sigma=0.03,
        divergence=3.0e-3, divergence_vertical=1.5e-3,
        range_at_80=100.0, range_at_10=100.0 / math.sqrt(8.0), firing_delays=_vlp16_firing_delays(),
        elevations=_velodyne_order(_uniform(15.0, -15.0, 16)))),
    "velodyne-hdl64e": ({"4000x5": (4000, 5.0), "2000x10": (2000, 10.0),
                         "1333x15": (1333, 15.0)}, "2000x10", dict(
        # ~1.3M pts/s at all rates (0.09 deg columns at 5 Hz); min range 0.9 m: unverified;
        # 50 m at 10 %: unconfirmed (REFERENCE)
        scan="spinning", min_range=0.9, max_range=120.0, range_sigma=0.02, divergence=3.4e-3,
        range_at_80=120.0, range_at_10=50.0,
        elevations=_hdl64e_calibration()["elevations"],
        azimuth_offsets=_hdl64e_calibration()["azimuth_offsets"])),
    "livox-avia": ({"10hz": 10.0, "20hz": 20.0}, "10hz", dict(
        # Beam 0.03 deg across x 0.28 deg up (REFERENCE); min range 1 m, prism rates, the
        # 190 m / 320 m ranges at 10 % / 80 % (Livox's figures at 100 klx) and the 6 channels
        # spread over the 4.5 deg of the repetitive mode's band: unverified
        scan="rosette", min_range=1.0, max_range=190.0, range_sigma=0.02,
        divergence=0.03 * _DEG, divergence_vertical=0.28 * _DEG,
        range_at_80=320.0, range_at_10=190.0, points_per_second=240000.0,
        fov_horizontal=70.4 * _DEG, fov_vertical=77.2 * _DEG,
        prism_rates=(121.6, -75.153), channels=6, channel_spacing=4.5 / 5 * _DEG)),
    "livox-mid70": ({"10hz": 10.0, "20hz": 20.0}, "10hz", dict(
        # min range 0.05 m, prism rates, the 90 m / 260 m ranges at 10 % / 80 %: unverified
        scan="rosette", min_range=0.05, max_range=90.0, range_sigma=0.02,
        divergence=0.03 * _DEG, divergence_vertical=0.28 * _DEG,
        range_at_80=260.0, range_at_10=90.0, points_per_second=100000.0,
        fov_horizontal=70.4 * _DEG, fov_vertical=70.4 * _DEG,
        prism_rates=(121.6, -75.153), channels=1)),
}

SENSOR_NAMES: tuple[str, ...] = tuple(_CATALOG)
DEFAULT_SENSOR = "ouster-os1-128"


def sensor_modes(name: str) -> tuple[str, ...]:
    """The modes of catalog sensor ``name``, the default first."""
    modes, default, _ = _catalog_entry(name)
    return (default,) + tuple(m for m in modes if m != default)


def _catalog_entry(name: str):
    if name not in _CATALOG:
        raise ValueError(f"unknown sensor {name!r}; valid names: {', '.join(SENSOR_NAMES)}")
    return _CATALOG[name]


def get_sensor(name: str = DEFAULT_SENSOR, mode: str | None = None) -> Sensor:
    """The catalog sensor ``name`` in ``mode`` (None: its default mode).

    Raises ValueError listing the valid names or modes.
    """
    modes, default, fixed = _catalog_entry(name)
    mode = default if mode is None else mode
    if mode not in modes:
        raise ValueError(f"unknown mode {mode!r} for sensor {name!r}; valid modes: "
                         f"{', '.join(sensor_modes(name))}")
    spec = modes[mode]
    if fixed["scan"] == "spinning":
        columns, rate = spec
        return Sensor(name=name, mode=mode, frame_rate=rate, columns=columns, **fixed)
    return Sensor(name=name, mode=mode, frame_rate=spec, **fixed)


# --------------------------------------------------------------------------------------------
# YAML

_FIELDS = {f.name: f for f in dataclasses.fields(Sensor)}
# Fields that a YAML file may give in degrees with a "_deg" suffix.
_ANGLE_FIELDS = ("divergence", "divergence_vertical", "elevations", "azimuth_offsets", "azimuth_start",
                 "fov_horizontal", "fov_vertical", "channel_spacing")


def sensor_to_dict(sensor: Sensor) -> dict[str, Any]:
    """Plain types (radians, lists) for YAML; :func:`sensor_from_dict` inverts it exactly."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(Sensor):
        v = getattr(sensor, f.name)
        if f.name == "precision":
            out[f.name] = [[float(x) for x in p] for p in v]
        else:
            out[f.name] = [float(x) for x in v] if isinstance(v, tuple) else v
    return out


def sensor_from_dict(data: Mapping[str, Any], source: str = "sensor",
                     base_dir: str | Path | None = None) -> Sensor:
    """A Sensor from a mapping with the Sensor's field names.

    ``calibration: FILE`` (relative to base_dir) takes ``elevations``, ``azimuth_offsets``
    and ``firing_delays`` from an Ouster metadata file, a Velodyne calibration or simlidar's
    own calibration YAML (simlidar.calibration); those fields may then not be given too.
    A name of a file in ``simlidar/calibrations`` without its suffix (``ouster-os1-128``)
    takes the unit simlidar ships, where no such file lies beside the sensor file.

    Angle fields may be given in degrees instead, with a ``_deg`` suffix
    (``elevations_deg``, ``divergence_deg``, ...). ``elevations_deg`` may also be
    ``{top: deg, bottom: deg, count: n}`` for uniformly spaced beams (ring 0 = top).
    Unknown keys, missing required fields and bad numbers raise ValueError naming the field.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: expected a mapping of sensor fields, got {type(data).__name__}")
    kwargs: dict[str, Any] = {}
    data = dict(data)
    if "calibration" in data:
        from simlidar.calibration import load_calibration
        cal_file = data.pop("calibration")
        if not isinstance(cal_file, str) or not cal_file:
            raise ValueError(f"{source}: sensor field 'calibration' = {cal_file!r}: expected a file path")
        clash = sorted(k for k in data if k in ("elevations", "elevations_deg", "azimuth_offsets",
                                                 "azimuth_offsets_deg", "firing_delays"))
        if clash:
            raise ValueError(f"{source}: give either 'calibration' or {', '.join(map(repr, clash))}, "
                             "not both")
        from simlidar.calibration import catalog_calibration
        cal_path = Path(cal_file)
        if base_dir is not None and not cal_path.is_absolute():
            cal_path = Path(base_dir) / cal_path
        if not cal_path.is_file() and catalog_calibration(cal_file) is not None:
            cal_path = catalog_calibration(cal_file)  # a unit simlidar ships, by name
        kwargs.update(load_calibration(cal_path))
    for key, value in data.items():
        base = key[:-4] if isinstance(key, str) and key.endswith("_deg") else key
        if base in _ANGLE_FIELDS and key != base:
            if base in data:
                raise ValueError(f"{source}: give either '{base}' (radians) or '{key}' "
                                 f"(degrees), not both")
            value = _degrees(key, value, source)
        elif key not in _FIELDS:
            valid = sorted(set(_FIELDS) | {f + "_deg" for f in _ANGLE_FIELDS} | {"calibration"})
            raise ValueError(f"{source}: unknown sensor field {key!r}; valid fields: "
                             f"{', '.join(valid)}")
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[base] = value
    required = [f.name for f in dataclasses.fields(Sensor)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    kwargs.setdefault("mode", "custom")
    missing = [n for n in required if n not in kwargs]
    if missing:
        raise ValueError(f"{source}: missing sensor field(s): {', '.join(missing)}")
    try:
        return Sensor(**kwargs)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None


def _degrees(key: str, value: Any, source: str) -> Any:
    if key == "elevations_deg" and isinstance(value, Mapping):
        if set(value) != {"top", "bottom", "count"}:
            raise ValueError(f"{source}: sensor field 'elevations_deg' = {dict(value)!r}: expected "
                             "a list of degrees or {top, bottom, count}")
        count = value["count"]
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ValueError(f"{source}: sensor field 'elevations_deg.count' = {count!r}: "
                             "expected an integer >= 1")
        for k in ("top", "bottom"):
            if not _is_real(value[k]):
                raise ValueError(f"{source}: sensor field 'elevations_deg.{k}' = {value[k]!r}: "
                                 "expected a number of degrees")
        return _uniform(float(value["top"]), float(value["bottom"]), count)
    if isinstance(value, (list, tuple)):
        out = []
        for i, v in enumerate(value):
            if not _is_real(v):
                raise ValueError(f"{source}: sensor field '{key}[{i}]' = {v!r}: expected a "
                                 "number of degrees")
            out.append(float(v) * _DEG)
        return tuple(out)
    if not _is_real(value):
        raise ValueError(f"{source}: sensor field '{key}' = {value!r}: expected a number of degrees")
    return float(value) * _DEG


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def load_sensor(path: str | Path) -> Sensor:
    """A custom sensor from a YAML file of Sensor fields (see :func:`sensor_from_dict`)."""
    import yaml

    path = Path(path)
    try:
        with path.open() as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise ValueError(f"{path}: not valid YAML{where} ({problem}), expected a mapping of Sensor fields"
                         ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the sensor file ({getattr(exc, 'strerror', None) or exc})") from None
    return sensor_from_dict(data if data is not None else {}, source=str(path), base_dir=path.parent)


def save_sensor(sensor: Sensor, path: str | Path) -> None:
    """Write a sensor as YAML (radians) that :func:`load_sensor` reads back equal."""
    import yaml

    from simlidar.atomic import atomic_path

    text = yaml.safe_dump(sensor_to_dict(sensor), sort_keys=False)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
