"""Sensor effects: range noise, dropout, intensity, beam divergence, motion distortion, clutter.

Every effect is a pure, vectorised numpy function configured by a frozen dataclass, draws its
randomness only from a passed ``numpy.random.Generator``, and is the identity when its config
says ``enabled=False``. Units: metres, radians, seconds (DESIGN.md).

How the integrator's capture is meant to chain them, per frame::

    dirs = pattern.directions                                      # (R, 3)
    sub = subray_directions(dirs, sensor.divergence, cfg.divergence.n_sub)  # (R, S, 3)
    hits = cast(sub.reshape(-1, 3), sector times from sector_of / sector_times)
    I_sub = compute_intensity(r_sub, inc_sub, rho_sub, cfg.intensity)      # (R, S)
    beam = combine_returns(r_sub, I_sub, inc_sub, rho_sub, ids_sub, mode=..., ...)
    out = apply_point_effects(beam.range, beam.ids[0], beam.ids[1], pattern.ring,
                              cfg, rng, sensor=sensor, coverage=beam.coverage)
    points = dirs[out.keep] * out.ranges[out.keep, None]
    extra = clutter_points(person_boxes, cfg.clutter, rng)                 # merged, labelled

Models (all documented where they are defined):

- one signal per return, ``S = rho cos(inc) coverage / r^c`` with c fitted to the sensor's two
  datasheet ranges (simlidar.return_signal), drives noise, detection and intensity:
- noise: ``r + bias[ring] + N(0, sigma)``, sigma from the return's SNR (proportional to S)
  through the sensor's precision table, broadened by an oblique footprint; the per-ring bias
  is drawn once from ``bias_seed`` so it is fixed across a sequence's frames. The "linear"
  model instead gives ``sigma(r) = scale * (sigma + sigma_per_m * r)``.
- dropout: a product model, ``p_keep = (1 - base_rate) * p_detect`` where ``p_detect`` is a
  logistic in ln S that equals the datasheet's detection probability (0.9) at both its
  points: an 80 % target at range_at_80 and a 10 % one at range_at_10. Independently of
  dropout, nothing nearer than ``min_range`` or beyond ``max_range`` (true or measured
  range) is ever kept.
- intensity: ``clip(rho * cos(inc) * coverage * (r_ref / r)^c, 0, 1)``, S normalised, in
  [0, 1]: 1 is a white Lambertian target fully in the beam at ``r_ref`` (5 m) face on.
- divergence: sub-rays over the beam's elliptical footprint (each sensor's two axes, the
  long one across or along the scan as its datasheet says); returns closer together than the range resolution
  blend into one echo (a mixed pixel at the energy-weighted mean range, or, with
  ``mixed_pixel=False``, the range of the echo's strongest sub-ray); echoes farther apart stay
  separate and ``mode`` picks the first, strongest or last.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping, NamedTuple, Sequence

import numpy as np

from simlidar import return_signal as rs
from simlidar.labels import Semantic

if TYPE_CHECKING:
    from simlidar.sensors import Sensor

# --------------------------------------------------------------------------------------------
# Materials

# Diffuse reflectivity near the 865-905 nm wavelengths of Ouster, Velodyne and Livox lasers.
# Approximate figures from the remote-sensing literature (unverified): skin and vegetation are
# bright in the near infrared; glass sends most light through or away (specular), so it
# returns little; car paint depends on its colour.
MATERIALS: Mapping[str, float] = MappingProxyType({
    "skin": 0.50,
    "skin_light": 0.60,
    "skin_dark": 0.40,
    "clothing": 0.40,
    "clothing_white": 0.80,
    "clothing_dark": 0.12,
    "denim": 0.30,
    "asphalt": 0.10,
    "concrete": 0.30,
    "brick": 0.35,
    "plaster": 0.60,
    "wood": 0.45,
    "glass": 0.05,
    "metal": 0.50,
    "car_paint": 0.30,
    "car_paint_white": 0.70,
    "car_paint_black": 0.05,
    "vegetation": 0.50,
    "grass": 0.45,
    "soil": 0.25,
    "rubber": 0.05,
})


def material_reflectivity(name: str) -> float:
    """The reflectivity in [0, 1] of material ``name``; ValueError listing the known names."""
    if name not in MATERIALS:
        raise ValueError(f"unknown material {name!r}; known materials: {', '.join(MATERIALS)}")
    return MATERIALS[name]


def reflectivity_table(names: Sequence[str]) -> np.ndarray:
    """(M,) material names -> (M,) float32 reflectivities, e.g. one per geom id."""
    return np.array([material_reflectivity(n) for n in names], dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Configuration


def _check(owner: str, name: str, value: Any, lo: float | None = None, hi: float | None = None,
           *, lo_open: bool = False, none_ok: bool = False, integer: bool = False) -> None:
    if value is None and none_ok:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        ok = False
    else:
        ok = math.isfinite(float(value)) and (not integer or float(value) == int(value))
        if ok and lo is not None:
            ok = value > lo if lo_open else value >= lo
        if ok and hi is not None:
            ok = value <= hi
    if not ok:
        kind = "an integer" if integer else "a finite number"
        bounds = []
        if lo is not None:
            bounds.append(f"{'>' if lo_open else '>='} {lo:g}")
        if hi is not None:
            bounds.append(f"<= {hi:g}")
        extra = (" " + " and ".join(bounds)) if bounds else ""
        raise ValueError(f"{owner}.{name} = {value!r}: expected {kind}{extra}"
                         + (" or null" if none_ok else ""))


def _check_bool(owner: str, name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{owner}.{name} = {value!r}: expected true or false")


def _check_choice(owner: str, name: str, value: Any, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ValueError(f"{owner}.{name} = {value!r}: expected one of {', '.join(choices)}")


NOISE_MODELS = ("signal", "linear")


@dataclass(frozen=True)
class NoiseConfig:
    """Gaussian range noise plus a fixed bias per ring.

    model : "signal": each return's sigma from its signal-to-noise ratio (reflectivity, range,
        incidence, footprint), calibrated to the sensor's precision table
        (simlidar.return_signal); "linear": ``sigma + sigma_per_m * r`` whatever the signal
    sigma, sigma_per_m : metres and metres per metre ("linear" only); None takes the sensor's
        range_sigma and range_sigma_per_m
    scale : multiplies the sigma (1 = datasheet)
    bias_sigma : metres, standard deviation of the per-ring bias (0 = no bias)
    bias_seed : seed of the per-ring bias; the same seed gives the same bias in every frame
    """

    enabled: bool = True
    model: str = "signal"
    sigma: float | None = None
    sigma_per_m: float | None = None
    scale: float = 1.0
    bias_sigma: float = 0.0
    bias_seed: int = 0

    def __post_init__(self) -> None:
        o = "NoiseConfig"
        _check_bool(o, "enabled", self.enabled)
        _check_choice(o, "model", self.model, NOISE_MODELS)
        _check(o, "sigma", self.sigma, 0.0, 10.0, none_ok=True)
        _check(o, "sigma_per_m", self.sigma_per_m, 0.0, 1.0, none_ok=True)
        _check(o, "scale", self.scale, 0.0, 1000.0)
        _check(o, "bias_sigma", self.bias_sigma, 0.0, 10.0)
        _check(o, "bias_seed", self.bias_seed, 0, integer=True)


@dataclass(frozen=True)
class DropoutConfig:
    """Random loss of returns: ``p_keep = (1 - base_rate) * p_detect``.

    base_rate : probability that any return is lost, whatever its signal (0 by default: no
        datasheet gives one; the heavy preset uses it as an augmentation)
    detection : if False, p_detect = 1 (only the base rate)
    range_scale : multiplies the sensor's datasheet ranges (1 = the datasheet; < 1 a weaker
        sensor or worse weather)
    softness : width of the logistic in natural-log units of signal (smaller = sharper); the
        detection probability at the datasheet points is the sensor's whatever the softness
    incidence_exponent, reflectivity_exponent : the exponents b, a of the signal
        ``rho^a cos(inc)^b coverage / r^c`` (0 removes that dependence); c is the sensor's,
        fitted to its two datasheet ranges (simlidar.return_signal)
    """

    enabled: bool = True
    base_rate: float = 0.0
    detection: bool = True
    range_scale: float = 1.0
    softness: float = 0.35
    incidence_exponent: float = 1.0
    reflectivity_exponent: float = 1.0

    def __post_init__(self) -> None:
        o = "DropoutConfig"
        _check_bool(o, "enabled", self.enabled)
        _check_bool(o, "detection", self.detection)
        _check(o, "base_rate", self.base_rate, 0.0, 1.0)
        _check(o, "range_scale", self.range_scale, 0.0, 100.0, lo_open=True)
        _check(o, "softness", self.softness, 0.0, 100.0, lo_open=True)
        for name in ("incidence_exponent", "reflectivity_exponent"):
            _check(o, name, getattr(self, name), 0.0, 10.0)


@dataclass(frozen=True)
class IntensityConfig:
    """Intensity ``clip(rho cos(inc) coverage (reference_range / r)^c, 0, 1)``; off gives zeros.

    The return's signal normalised (simlidar.return_signal), c the sensor's range exponent.
    reference_range : metres at which a white target face on reads 1 (nearer ones saturate)
    """

    enabled: bool = True
    reference_range: float = 5.0

    def __post_init__(self) -> None:
        _check_bool("IntensityConfig", "enabled", self.enabled)
        _check("IntensityConfig", "reference_range", self.reference_range, 0.0, 1e4, lo_open=True)


SUBRAY_PATTERNS = ("ring", "jitter")
RETURN_MODES = ("first", "strongest", "last")


@dataclass(frozen=True)
class DivergenceConfig:
    """Beam divergence by sub-rays; off (or n_sub = 1) casts the central ray only.

    n_sub : sub-rays per beam
    pattern : "ring" (centre plus a ring at the cone's half-angle) or "jitter" (random in it)
    divergence : radians, full angle of a circular beam; None takes the sensor's (elliptical
        where the sensor gives two axes)
    mode : which echo a beam reports: "first", "strongest" or "last"
    mixed_pixel : blend returns closer than range_resolution into one (True) or keep the
        strongest sub-ray's range (False)
    range_resolution : metres, returns closer than this are one echo (about c * pulse / 2;
        0.5 m, a 3.3 ns pulse: unverified)
    edge_threshold : metres, depth spread inside an echo above which it is flagged mixed
    """

    enabled: bool = True
    n_sub: int = 5
    pattern: str = "ring"
    divergence: float | None = None
    mode: str = "strongest"
    mixed_pixel: bool = True
    range_resolution: float = 0.5
    edge_threshold: float = 0.02

    def __post_init__(self) -> None:
        o = "DivergenceConfig"
        _check_bool(o, "enabled", self.enabled)
        _check(o, "n_sub", self.n_sub, 1, 256, integer=True)
        _check_choice(o, "pattern", self.pattern, SUBRAY_PATTERNS)
        _check(o, "divergence", self.divergence, 0.0, 0.1, none_ok=True)
        _check_choice(o, "mode", self.mode, RETURN_MODES)
        _check_bool(o, "mixed_pixel", self.mixed_pixel)
        _check(o, "range_resolution", self.range_resolution, 0.0, 100.0)
        _check(o, "edge_threshold", self.edge_threshold, 0.0, 100.0)

    @property
    def sub_rays(self) -> int:
        """Sub-rays actually cast per beam (1 when off)."""
        return self.n_sub if self.enabled else 1


@dataclass(frozen=True)
class DistortionConfig:
    """Motion distortion: the sweep is cut into n_sectors, each posed at its own time (the
    scene, movers and the sensor), and the rays that may reach people into time slices on
    one grid from the sweep's start, the people posed at each slice's mid time.

    person_tolerance : metres; a slice lasts ``2 * person_tolerance / v`` (v the fastest
        joint of the sector's people over the sweep, at least one column, at most the
        sector), so a person is where it was within person_tolerance of a return's firing
        time: 1 ms slices for a body part at 6 m/s and 3 mm; one per sector for people who
        stand still. 0 poses people at their sector's time (the old sectors, with seams).

    per_ray_sensor_pose : a moving sensor casts each ray from its pose at the ray's firing
        time (interpolated between the sectors' poses); False: from the sector's pose
        (movers stay at their sector's pose either way)

    Off means one sector and no slices: the whole frame sees one frozen scene.
    """

    enabled: bool = True
    # Odd, so that one sector is centred on mid-sweep, where a spinning sensor looks straight
    # ahead and the subject usually stands: no sector seam cuts it there.
    n_sectors: int = 9
    person_tolerance: float = 0.003
    per_ray_sensor_pose: bool = True

    def __post_init__(self) -> None:
        _check_bool("DistortionConfig", "enabled", self.enabled)
        _check("DistortionConfig", "n_sectors", self.n_sectors, 1, 1 << 16, integer=True)
        _check("DistortionConfig", "person_tolerance", self.person_tolerance, 0.0, 10.0)
        _check_bool("DistortionConfig", "per_ray_sensor_pose", self.per_ray_sensor_pose)

    @property
    def sectors(self) -> int:
        """Sectors actually used (1 when off)."""
        return self.n_sectors if self.enabled else 1


@dataclass(frozen=True)
class ClutterConfig:
    """Spurious points near people (NoiseMotion's noise objects, DAPT's noise balls).

    ball_probability : chance per person box of one noise ball
    ball_radius : metres
    ball_max_points : a ball has U{1..ball_max_points} points, uniform in its volume
    ball_offset : metres; the ball's centre is uniform in the box grown by this much
    box_probability : chance per person box of uniform points in the box grown by box_margin
    box_max_points : U{1..box_max_points} points
    box_margin : metres
    """

    enabled: bool = True
    ball_probability: float = 0.5
    ball_radius: float = 0.3
    ball_max_points: int = 150
    ball_offset: float = 0.3
    box_probability: float = 0.0
    box_max_points: int = 50
    box_margin: float = 0.3

    def __post_init__(self) -> None:
        o = "ClutterConfig"
        _check_bool(o, "enabled", self.enabled)
        for name in ("ball_probability", "box_probability"):
            _check(o, name, getattr(self, name), 0.0, 1.0)
        for name in ("ball_radius", "ball_offset", "box_margin"):
            _check(o, name, getattr(self, name), 0.0, 100.0)
        for name in ("ball_max_points", "box_max_points"):
            _check(o, name, getattr(self, name), 1, 1 << 20, integer=True)


@dataclass(frozen=True)
class EffectsConfig:
    """All sensor effects; the defaults are the "clean" preset (everything off)."""

    noise: NoiseConfig = field(default_factory=lambda: NoiseConfig(enabled=False))
    dropout: DropoutConfig = field(default_factory=lambda: DropoutConfig(enabled=False))
    intensity: IntensityConfig = field(default_factory=lambda: IntensityConfig(enabled=False))
    divergence: DivergenceConfig = field(default_factory=lambda: DivergenceConfig(enabled=False))
    distortion: DistortionConfig = field(default_factory=lambda: DistortionConfig(enabled=False))
    clutter: ClutterConfig = field(default_factory=lambda: ClutterConfig(enabled=False))

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if not isinstance(getattr(self, f.name), _SECTIONS[f.name]):
                raise ValueError(f"EffectsConfig.{f.name} = {getattr(self, f.name)!r}: expected "
                                 f"a {_SECTIONS[f.name].__name__}")


_SECTIONS = {"noise": NoiseConfig, "dropout": DropoutConfig, "intensity": IntensityConfig,
             "divergence": DivergenceConfig, "distortion": DistortionConfig,
             "clutter": ClutterConfig}

EFFECTS_PRESETS = ("clean", "realistic", "heavy")


def effects_preset(name: str) -> EffectsConfig:
    """A named set of effects.

    clean : everything off (the ideal sensor, one sector, one ray a beam)
    realistic : noise from each return's signal with a 5 mm per-ring bias, detection
        calibrated on the datasheet's two ranges (no base dropout), intensity on, 5 sub-rays,
        9 sectors (odd: one centred straight ahead), an occasional noise ball (p = 0.05)
    heavy : 3x noise, 2 cm bias, 15 % base dropout and ranges at 30 % of the datasheet's,
        9 jittered sub-rays, 17 sectors, DAPT's noise balls (p = 0.5, up to 150 points,
        0.3 m) and random points in the box (p = 0.5)
    """
    if name == "clean":
        return EffectsConfig()
    if name == "realistic":
        return EffectsConfig(
            noise=NoiseConfig(bias_sigma=0.005),
            dropout=DropoutConfig(),
            intensity=IntensityConfig(),
            divergence=DivergenceConfig(enabled=True, n_sub=5),
            distortion=DistortionConfig(n_sectors=9),
            clutter=ClutterConfig(ball_probability=0.05, ball_max_points=30),
        )
    if name == "heavy":
        return EffectsConfig(
            noise=NoiseConfig(scale=3.0, bias_sigma=0.02),
            dropout=DropoutConfig(base_rate=0.15, range_scale=0.3, softness=0.6),
            intensity=IntensityConfig(),
            divergence=DivergenceConfig(enabled=True, n_sub=9, pattern="jitter"),
            distortion=DistortionConfig(n_sectors=17),
            clutter=ClutterConfig(ball_probability=0.5, ball_max_points=150,
                                  box_probability=0.5, box_max_points=50),
        )
    raise ValueError(f"unknown effects preset {name!r}; valid presets: {', '.join(EFFECTS_PRESETS)}")


def effects_to_dict(config: EffectsConfig) -> dict[str, dict[str, Any]]:
    """Plain nested dict for YAML; :func:`effects_from_dict` inverts it."""
    return {name: dataclasses.asdict(getattr(config, name)) for name in _SECTIONS}


def effects_from_dict(data: Mapping[str, Any], source: str = "effects") -> EffectsConfig:
    """An EffectsConfig from nested mappings; missing sections and fields take the defaults of
    their dataclass. ``preset: name`` starts from a preset instead of "clean"."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: expected a mapping of effect sections")
    data = dict(data)
    base = effects_preset(data.pop("preset", "clean"))
    sections = {}
    for name, value in data.items():
        if name not in _SECTIONS:
            raise ValueError(f"{source}: unknown effects section {name!r}; valid sections: "
                             f"preset, {', '.join(_SECTIONS)}")
        if not isinstance(value, Mapping):
            raise ValueError(f"{source}.{name} = {value!r}: expected a mapping of fields")
        cls = _SECTIONS[name]
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(value) - valid)
        if unknown:
            raise ValueError(f"{source}.{name}: unknown field(s) {', '.join(unknown)}; valid "
                             f"fields: {', '.join(sorted(valid))}")
        sections[name] = dataclasses.replace(getattr(base, name), **value)
    return dataclasses.replace(base, **sections)


def load_effects(path: str | Path) -> EffectsConfig:
    """An EffectsConfig from a YAML file (see :func:`effects_from_dict`)."""
    import yaml

    with Path(path).open() as fh:
        data = yaml.safe_load(fh)
    return effects_from_dict(data or {}, source=str(path))


# --------------------------------------------------------------------------------------------
# Range noise


def ring_bias(n_rings: int, bias_sigma: float, seed: int) -> np.ndarray:
    """(n_rings,) float64 metres: the fixed range bias of each ring, N(0, bias_sigma).

    Deterministic in ``seed``, so every frame of a sequence (same seed) sees the same bias.
    """
    if bias_sigma == 0.0:
        return np.zeros(n_rings)
    return np.random.default_rng(seed).normal(0.0, bias_sigma, size=n_rings)


def add_range_noise(ranges: np.ndarray, ring: np.ndarray, rng: np.random.Generator, *,
                    sigma: float = 0.0, sigma_per_m: float = 0.0,
                    bias: np.ndarray | None = None, std: np.ndarray | None = None) -> np.ndarray:
    """Measured ranges: ``r + bias[ring] + N(0, sigma + sigma_per_m * r)``.

    ranges : (N,) metres (non-finite entries, misses, stay as they are)
    ring : (N,) int, indexes ``bias``
    bias : (B,) metres or None
    std : (N,) metres, each return's own sigma, in place of sigma and sigma_per_m
    returns : (N,) float64 metres
    """
    r = np.asarray(ranges, dtype=np.float64)
    if std is None:
        std = sigma + sigma_per_m * np.where(np.isfinite(r), r, 0.0)
    out = r + rng.standard_normal(r.shape) * std
    if bias is not None:
        out = out + np.asarray(bias, dtype=np.float64)[np.asarray(ring)]
    return out


# --------------------------------------------------------------------------------------------
# Dropout


def range_gate(ranges: np.ndarray, min_range: float, max_range: float) -> np.ndarray:
    """(N,) metres -> (N,) bool: finite and within [min_range, max_range]."""
    r = np.asarray(ranges)
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r >= min_range) & (r <= max_range)


def detection_probability(ranges: np.ndarray, incidence: np.ndarray, reflectivity: np.ndarray, *,
                          reference_range: float, reference_reflectivity: float = 0.1,
                          softness: float = 0.35, range_exponent: float = 2.0,
                          incidence_exponent: float = 1.0,
                          reflectivity_exponent: float = 1.0,
                          energy_scale: np.ndarray | float = 1.0) -> np.ndarray:
    """Probability that a return is detected, a logistic in the log of its energy.

    ``p = sigmoid((log E - log E_ref) / softness)`` with ``E = k rho^a cos(inc)^b / r^c``
    (k = energy_scale, e.g. the beam's coverage, default 1) and
    ``E_ref`` that of ``reference_reflectivity`` face on at ``reference_range``, so p = 1/2
    there and p falls with range, incidence and darkness. A surface seen edge-on or black
    (E = 0) is never detected.

    ranges : (N,) metres; incidence : (N,) radians from the surface normal, [0, pi/2];
    reflectivity : (N,) in [0, 1]; returns (N,) float64 in [0, 1]
    """
    r = np.maximum(np.asarray(ranges, dtype=np.float64), 1e-6)
    cos_i = np.clip(np.cos(np.asarray(incidence, dtype=np.float64)), 0.0, 1.0)
    rho = np.clip(np.asarray(reflectivity, dtype=np.float64), 0.0, None)
    tiny = 1e-300
    with np.errstate(divide="ignore"):
        log_e = (reflectivity_exponent * np.log(np.maximum(rho, tiny))
                 + incidence_exponent * np.log(np.maximum(cos_i, tiny))
                 - range_exponent * np.log(r)
                 + np.log(np.maximum(np.asarray(energy_scale, dtype=np.float64), tiny)))
    log_ref = (reflectivity_exponent * math.log(reference_reflectivity)
               - range_exponent * math.log(reference_range))
    z = (log_e - log_ref) / softness
    p = 0.5 * (1.0 + np.tanh(0.5 * z))  # a sigmoid that does not overflow
    dark = (((rho <= 0) & (reflectivity_exponent > 0)) | ((cos_i <= 0) & (incidence_exponent > 0))
            | (np.asarray(energy_scale) <= 0))
    return np.where(dark, 0.0, p)


def keep_probability(ranges: np.ndarray, incidence: np.ndarray, reflectivity: np.ndarray,
                     config: DropoutConfig, sensor: "Sensor",
                     coverage: np.ndarray | None = None, *, log_s=None) -> np.ndarray:
    """(N,) -> (N,) float64: ``(1 - base_rate) * p_detect`` (1 everywhere when off).

    p_detect is calibrated on the sensor's two datasheet ranges (simlidar.return_signal):
    ``sensor.datasheet_detection`` for an 80 % target at range_at_80 and a 10 % one at
    range_at_10 (both times ``config.range_scale``), face on and wholly in the beam.
    coverage : (N,) beam energy share of each return, scaling its signal, or None (= 1)
    log_s : (N,) the returns' ln S with the config's exponents, when already computed
    """
    shape = np.shape(ranges)
    if not config.enabled:
        return np.ones(shape)
    p = np.full(shape, 1.0 - config.base_rate)
    if config.detection:
        log_s = log_s if log_s is not None else rs.log_signal(ranges, incidence, reflectivity, rs.range_exponent(sensor), coverage,
                              reflectivity_exponent=config.reflectivity_exponent,
                              incidence_exponent=config.incidence_exponent)
        p = p * rs.detection_from_log_signal(log_s, sensor, config.softness, config.range_scale)
    return p


# --------------------------------------------------------------------------------------------
# Intensity


def compute_intensity(ranges: np.ndarray, incidence: np.ndarray, reflectivity: np.ndarray,
                      config: IntensityConfig, coverage: np.ndarray | None = None, *,
                      range_exponent: float = 2.0) -> np.ndarray:
    """Intensity in [0, 1]: ``clip(rho cos(inc) coverage (reference_range / r)^c, 0, 1)``.

    ranges : (...) metres (non-finite -> 0); incidence : (...) radians; reflectivity : (...)
    coverage : (...) fraction of the beam's energy on the surface (from combine_returns), or None
    range_exponent : c, the sensor's (``return_signal.range_exponent``); 2 is the radar equation
    returns : (...) float32; zeros when the config is off
    """
    # float32 throughout, the output's precision: a non-integer power of 655k sub-rays a frame
    # costs 12x less than in float64.
    f32 = np.float32
    r = np.asarray(ranges, dtype=f32)
    if not config.enabled:
        return np.zeros(r.shape, dtype=f32)
    cos_i = np.clip(np.cos(np.asarray(incidence, dtype=f32)), f32(0.0), f32(1.0))
    value = np.asarray(reflectivity, dtype=f32) * cos_i
    if coverage is not None:
        value = value * np.asarray(coverage, dtype=f32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = f32(config.reference_range) / r
        value = value * (ratio * ratio if range_exponent == 2.0 else ratio ** f32(range_exponent))
    value = np.where(np.isfinite(r) & (r > 0), value, f32(0.0))
    return np.clip(value, f32(0.0), f32(1.0)).astype(f32, copy=False)


# --------------------------------------------------------------------------------------------
# Everything a hit goes through


class PointEffects(NamedTuple):
    """ranges : (N,) measured metres; keep : (N,) bool; intensity : (N,) float32 in [0, 1]."""

    ranges: np.ndarray
    keep: np.ndarray
    intensity: np.ndarray


def apply_point_effects(ranges: np.ndarray, incidence: np.ndarray, reflectivity: np.ndarray,
                        ring: np.ndarray, config: EffectsConfig, rng: np.random.Generator, *,
                        sensor: "Sensor", coverage: np.ndarray | None = None,
                        bias: np.ndarray | None = None) -> PointEffects:
    """Noise, range gate, dropout and intensity on a frame's hits (one per beam).

    ranges : (N,) true metres (inf or nan for a miss); incidence : (N,) radians;
    reflectivity : (N,) in [0, 1]; ring : (N,) int in [0, sensor.n_rings)
    coverage : (N,) beam energy share of the return (combine_returns' ``coverage``) or None
    bias : (B,) per-ring bias in metres overriding the one drawn from ``noise.bias_seed``
    returns : PointEffects; ``ranges`` keeps the input's float dtype (the input itself when
        noise is off), ``keep`` is the range gate (true and measured range inside the sensor's
        limits) and the dropout draw, ``intensity`` comes from the true range.

    Noise, detection and intensity all follow from one signal per return
    (simlidar.return_signal). Noise and dropout draw from independent children of ``rng``
    (``rng.spawn``), so switching one off does not change the other's draws.
    """
    r_true = np.asarray(ranges)
    n = r_true.shape[0]
    for name, arr in (("incidence", incidence), ("reflectivity", reflectivity), ("ring", ring)):
        if np.shape(arr) != (n,):
            raise ValueError(f"{name} has shape {np.shape(arr)}: expected ({n},) like ranges")
    ring = np.asarray(ring)
    noise_rng, drop_rng = rng.spawn(2)
    exponent = rs.range_exponent(sensor)
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(r_true) & (r_true > 0)
    d = config.dropout
    shared = d.enabled and d.detection and d.reflectivity_exponent == 1.0 and d.incidence_exponent == 1.0
    # One signal per return (Lambertian), shared by noise and detection (when either needs it).
    log_s = (rs.log_signal(np.where(hit, r_true, 1.0), incidence, reflectivity, exponent, coverage)
             if shared or (config.noise.enabled and config.noise.model == "signal") else None)

    nc = config.noise
    if nc.enabled:
        if bias is None:
            bias = ring_bias(sensor.n_rings, nc.bias_sigma, nc.bias_seed)
        dtype = r_true.dtype if np.issubdtype(r_true.dtype, np.floating) else np.float64
        if nc.model == "linear":
            sigma = sensor.range_sigma if nc.sigma is None else nc.sigma
            per_m = sensor.range_sigma_per_m if nc.sigma_per_m is None else nc.sigma_per_m
            r_meas = add_range_noise(r_true, ring, noise_rng, sigma=nc.scale * sigma,
                                     sigma_per_m=nc.scale * per_m, bias=bias)
        else:
            std = rs.range_sigma(np.where(hit, r_true, 1.0), incidence, reflectivity, sensor,
                                 coverage, pulse_range=max(config.divergence.range_resolution, 1e-3),
                                 log_s=log_s)
            r_meas = add_range_noise(r_true, ring, noise_rng, std=nc.scale * np.where(hit, std, 0.0),
                                     bias=bias)
        r_meas = r_meas.astype(dtype)
    else:
        r_meas = r_true

    keep = (range_gate(r_true, sensor.min_range, sensor.max_range)
            & range_gate(r_meas, sensor.min_range, sensor.max_range))
    if config.dropout.enabled:
        # Gated-out entries (misses too) get a harmless range; they stay dropped anyway.
        p = keep_probability(np.where(keep, r_true, 1.0), incidence, reflectivity, d, sensor,
                             coverage, log_s=np.where(keep, log_s, 0.0) if shared else None)
        keep = keep & (drop_rng.random(n) < p)
    intensity = compute_intensity(r_true, incidence, reflectivity, config.intensity, coverage,
                                  range_exponent=exponent)
    return PointEffects(r_meas, keep, intensity)


# --------------------------------------------------------------------------------------------
# Beam divergence


def subray_directions(directions: np.ndarray, divergence, n_sub: int,
                      pattern: str = "ring", rng: np.random.Generator | None = None) -> np.ndarray:
    """Sub-rays spread over each beam's footprint, an ellipse oriented per beam.

    directions : (R, 3) unit vectors
    divergence : radians, the full beam angle: a number (a circular beam) or (horizontal,
        vertical), the full angles along the beam's horizontal axis u (d x z: the azimuth
        direction) and its vertical axis v (d x u: toward elevation); sub-rays lie within
        the half-angles. Near the vertical (|d_z| >= 0.9) u is d x x instead.
    n_sub : sub-rays per beam, S
    pattern : "ring": sub-ray 0 on the axis, the other S - 1 evenly around the ellipse at the
        half-angles; "jitter": all S uniform over the ellipse (needs ``rng``)
    returns : (R, S, 3) float32 unit vectors; with S = 1 and "ring", the input directions
    """
    _check_choice("subray_directions", "pattern", pattern, SUBRAY_PATTERNS)
    _check("subray_directions", "n_sub", n_sub, 1, integer=True)
    axes = (divergence, divergence) if np.ndim(divergence) == 0 else tuple(divergence)
    if len(axes) != 2:
        raise ValueError(f"subray_directions.divergence = {divergence!r}: expected a number or "
                         "(horizontal, vertical)")
    for a in axes:
        _check("subray_directions", "divergence", a, 0.0, 0.5)
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions has shape {d.shape}: expected (R, 3)")
    n_rays = d.shape[0]
    half_u, half_v = 0.5 * float(axes[0]), 0.5 * float(axes[1])
    if (half_u == 0.0 and half_v == 0.0) or (pattern == "ring" and n_sub == 1):
        # Off: the central ray itself, bit for bit.
        return np.repeat(np.asarray(directions, dtype=np.float32)[:, None, :], n_sub, axis=1)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)  # float32 inputs are unit to ~1e-7 only
    # An orthonormal frame (d, u, v) per beam: u = d x z, or d x x where d is near vertical.
    near_z = np.abs(d[:, 2]) >= 0.9
    u = np.where(near_z[:, None], np.stack([np.zeros(n_rays), d[:, 2], -d[:, 1]], axis=1),
                 np.stack([d[:, 1], -d[:, 0], np.zeros(n_rays)], axis=1))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(d, u)
    basis = np.stack([d, u, v], axis=1)  # (R, 3 axes, 3 xyz)
    if pattern == "ring":
        k = np.zeros(n_sub)
        k[1:] = 1.0
        phi = 2.0 * np.pi * np.arange(n_sub) / max(n_sub - 1, 1)
        a_u, a_v = half_u * k * np.cos(phi), half_v * k * np.sin(phi)  # (S,) angles
        coef = _angles_to_coef(a_u, a_v)  # (S, 3 axes)
        out = np.matmul(coef, basis)  # (S, 3) @ (R, 3, 3) -> (R, S, 3)
    else:
        if rng is None:
            raise ValueError("subray_directions: pattern 'jitter' needs rng, a numpy Generator")
        # sqrt: uniform over the ellipse's area, not crowded at its centre
        rad = np.sqrt(rng.random((n_rays, n_sub)))
        phi = 2.0 * np.pi * rng.random((n_rays, n_sub))
        coef = _angles_to_coef(half_u * rad * np.cos(phi), half_v * rad * np.sin(phi))
        out = np.matmul(coef, basis)  # (R, S, 3) @ (R, 3, 3) -> (R, S, 3)
    return out.astype(np.float32)  # (R, S, 3)


def _angles_to_coef(a_u: np.ndarray, a_v: np.ndarray) -> np.ndarray:
    """Angular offsets (...) along u and v -> (..., 3) unit coefficients on (d, u, v).

    The offset's angle from the axis is |(a_u, a_v)| and its direction (a_u, a_v) / |.|,
    so a circle of radius alpha is the cone of half-angle alpha exactly.
    """
    alpha = np.hypot(a_u, a_v)
    k = np.sinc(alpha / np.pi)  # sin(alpha) / alpha, finite at 0
    return np.stack([np.cos(alpha), k * a_u, k * a_v], axis=-1)


class CombinedReturns(NamedTuple):
    """One return per beam (R beams).

    range : (R,) float64 metres, inf where no sub-ray hit
    intensity : (R,) float64, the echo's energy: sum of weight * intensity over its sub-rays
    coverage : (R,) float64, the echo's share of the beam (sum of its sub-rays' weights)
    subray : (R,) int64, the echo's strongest sub-ray (its ids are the beam's), -1 if none
    mixed : (R,) bool, the echo blends depths spread over more than edge_threshold
    n_echoes : (R,) int64, separable echoes in the beam
    ids : tuple of (R, ...) arrays, each input id array at ``subray`` (-1 / nan / False if none)
    """

    range: np.ndarray
    intensity: np.ndarray
    coverage: np.ndarray
    subray: np.ndarray
    mixed: np.ndarray
    n_echoes: np.ndarray
    ids: tuple


def take_subray(values: np.ndarray, subray: np.ndarray) -> np.ndarray:
    """values : (R, S, ...) at subray : (R,) -> (R, ...); where subray < 0, -1 for integers,
    nan for floats, False for booleans."""
    values = np.asarray(values)
    idx = np.clip(subray, 0, None)
    out = values[np.arange(values.shape[0]), idx]
    missing = np.asarray(subray) < 0
    if missing.any():
        fill = (False if values.dtype == bool else
                np.nan if np.issubdtype(values.dtype, np.floating) else -1)
        out = out.copy()
        out[missing] = fill
    return out


def combine_returns(ranges: np.ndarray, intensities: np.ndarray, *ids: np.ndarray,
                    mode: str = "strongest", mixed_pixel: bool = True,
                    range_resolution: float = 0.5, edge_threshold: float = 0.02,
                    weights: np.ndarray | None = None) -> CombinedReturns:
    """One return per beam from its sub-rays, as a pulsed receiver would report it.

    The beam's sub-returns, sorted by range, split into echoes wherever consecutive ranges
    differ by more than ``range_resolution``. An echo's energy is the sum of its sub-rays'
    ``weight * intensity`` (if all are zero, the weights alone rank it). Its range is the
    energy-weighted mean range when ``mixed_pixel`` (the mixed pixel of a silhouette edge:
    between the depths, weighted by their energy shares), otherwise the range of its
    strongest sub-ray. ``mode`` picks the beam's echo: "first" (nearest), "last" (farthest),
    "strongest" (most energy; ties go to the nearer). A flat surface's sub-rays stay one echo
    and barely move; only an edge (depth spread > edge_threshold) is flagged ``mixed``.

    ranges : (R, S) metres, non-finite or <= 0 where a sub-ray missed
    intensities : (R, S) >= 0 (from compute_intensity)
    ids : any (R, S, ...) arrays to carry (geom, instance, part, normal, incidence...)
    weights : (S,) energy share of each sub-ray (normalised here); None = equal
    returns : CombinedReturns
    """
    r, inten, w = _combine_inputs(ranges, intensities, ids, weights, mode)
    n_beams, n_sub = r.shape
    e_raw = np.clip(inten, 0.0, None)
    if not (np.isfinite(e_raw.sum()) and np.isfinite(w).all()):
        # Outside the contract (intensities >= 0, finite): the reference's nan propagation.
        return _combine_returns_reference(ranges, intensities, *ids, mode=mode,
                                          mixed_pixel=mixed_pixel,
                                          range_resolution=range_resolution,
                                          edge_threshold=edge_threshold, weights=weights)
    if n_sub == 1:
        return _combine_single(r[:, 0], e_raw[:, 0], ids, float(w[0]), mixed_pixel,
                               edge_threshold)
    # Whole-array work in (S, R) layout, so that reductions over a beam's few sub-rays are
    # adds of whole rows, and a fixed number of numpy calls whatever R and S: no loop over
    # sub-rays or echoes, no per-beam reduction call (argmax or cumsum along a short axis
    # costs one per beam). Every floating-point sum adds an echo's members one after another,
    # nearest first, as _combine_returns_reference's numpy sums do for S < 8: the same
    # numbers, not merely close ones (from S = 8 numpy adds the reference's pairwise, which
    # moves last bits; the slow loop in the tests adds in this order too).
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r > 0)
    r_inf = np.where(valid, r, np.inf)
    order = np.argsort(r_inf, axis=1, kind="stable")  # (R, S): nearest first, misses last
    cols = np.arange(n_beams)
    src = (order + (cols * n_sub)[:, None]).ravel()  # flat (R, S) index, sorted
    # (S, R) sorted ranges, inf for the misses (last)
    r_s = np.ascontiguousarray(r_inf.ravel().take(src).reshape(n_beams, n_sub).T)
    valid_s = r_s < np.inf
    uniform = bool(np.all(w == w[0]))  # equal weights (the default): no gather
    w_s = w[0] if uniform else w.take(order.T)
    e_s = np.ascontiguousarray(e_raw.ravel().take(src).reshape(n_beams, n_sub).T) * w_s
    start = np.empty((n_sub, n_beams), dtype=bool)  # an echo starts here
    start[0] = True
    with np.errstate(invalid="ignore"):
        np.greater(r_s[1:] - r_s[:-1], range_resolution, out=start[1:])
    # Echo label of each sorted sub-return, 0 = nearest: the cumulative sum of the starts as
    # a small lower-triangular product. The misses (after the last valid sub-return, where
    # inf - finite > resolution) run as one extra label, n_echoes, which is < S.
    small = np.int8 if n_sub < 127 else np.intp
    label = np.einsum("ij,jr->ir", np.tri(n_sub, dtype=small), start.astype(small, copy=False)
                      if small is not np.int8 else start.view(np.int8))
    label -= 1
    n_echoes = np.count_nonzero(start & valid_s, axis=0)
    has = n_echoes > 0
    rev = np.arange(n_sub, 0, -1, dtype=small)[:, None]  # S - slot

    def first(hit):  # (S, R) bool -> (R,) the first True slot, S where none
        return n_sub - np.multiply(hit, rev, dtype=small).max(axis=0, initial=0).astype(np.intp)

    if mode == "first":
        pick = 0
    elif mode == "last":
        pick = n_echoes - 1
    else:
        # Energy of every echo, one bincount over (echo, beam) ids: it adds each echo's
        # members nearest first, like the reference's masked sums.
        flat = np.multiply(label, n_beams, dtype=np.intp)
        flat += cols
        flat = flat.ravel()
        is_echo = np.arange(n_sub)[:, None] < n_echoes  # (S, R) echo slots
        key = np.bincount(flat, e_s.ravel(), n_sub * n_beams).reshape(n_sub, n_beams)
        key *= is_echo  # drops the misses' run (all finite: exact)
        lit = key.sum(axis=0) > 0
        if not lit[n_echoes > 1].all():
            # With no intensities at all, the widest footprint; only matters with 2+ echoes.
            w_all = np.broadcast_to(w_s, (n_sub, n_beams)).ravel()
            cover = np.bincount(flat, w_all, n_sub * n_beams).reshape(n_sub, n_beams)
            key = np.where(lit, key, cover * is_echo)
        # Most energy, ties to the nearer echo (keys are >= 0, non-echo slots 0).
        pick = first((key == key.max(axis=0, initial=0.0)) & is_echo)

    # Everything else only for the picked echo of each beam.
    m = (label == pick) & valid_s  # (S, R) its sub-returns
    e_m = e_s * m
    energy = e_m.sum(axis=0)  # 0 where the beam has no echo
    if uniform:  # k equal weights, added one after another as the reference does
        cover = np.zeros(n_sub + 1)
        np.cumsum(np.full(n_sub, w[0]), out=cover[1:])
        cover = cover.take(np.count_nonzero(m, axis=0))
    else:
        w_m = w_s * m
        cover = w_m.sum(axis=0)
    # Where an echo's intensities are all zero (intensity off), its footprint weighs.
    lit = energy > 0
    if np.array_equal(lit, has):  # every echo lit (beams without one have m all False)
        wt = e_m  # >= 0, 0 off the echo
    else:
        wt = np.where(lit, e_m, w_m if not uniform else w_s * m)
    # Its strongest sub-return; the first maximum, the nearest sub-ray, on ties. Flat
    # indices are taken with mode="clip": out of range (slot S) only where the beam has none.
    dom = first((wt == wt.max(axis=0, initial=0.0)) & m)
    if mixed_pixel:
        tot = np.where(lit, energy, cover)
        r_fin = np.minimum(r_s, np.finfo(np.float64).max)  # finite: 0 * r_fin = 0 at misses
        value = (wt * r_fin).sum(axis=0) / np.where(tot > 0, tot, 1.0)
        near = r_s.ravel().take(first(m) * n_beams + cols, mode="clip")
        far = r_s.ravel().take(((n_sub - 1) - first(m[::-1])) * n_beams + cols, mode="clip")
        with np.errstate(invalid="ignore"):
            out_mixed = has & (far - near > edge_threshold)
    else:
        value = r_s.ravel().take(dom * n_beams + cols, mode="clip")
        out_mixed = np.zeros(n_beams, dtype=bool)
    out_sub = np.where(has, order.ravel().take(cols * n_sub + dom, mode="clip"), -1)
    return CombinedReturns(np.where(has, value, np.inf), energy, cover, out_sub, out_mixed,
                           n_echoes.astype(np.int64), _take_subrays(ids, out_sub, has))


def _combine_single(r: np.ndarray, inten: np.ndarray, ids: tuple, w: float, mixed_pixel: bool,
                    edge_threshold: float) -> CombinedReturns:
    """combine_returns for one sub-ray per beam (S = 1): each hit is its own echo."""
    with np.errstate(invalid="ignore"):
        has = np.isfinite(r) & (r > 0)
    energy = np.clip(inten, 0.0, None) * w
    if mixed_pixel:  # the same arithmetic as the mean of a one-member echo, to the bit
        wt = np.where(energy > 0, energy, w)
        with np.errstate(invalid="ignore", over="ignore"):
            value = (wt * np.where(has, r, 0.0)) / np.where(wt > 0, wt, 1.0)
    else:
        value = r
    n_echoes = has.astype(np.int64)
    sub = n_echoes - 1  # 0 where hit, -1 where not
    return CombinedReturns(np.where(has, value, np.inf), np.where(has, energy, 0.0),
                           np.where(has, w, 0.0), sub, has & mixed_pixel & (0.0 > edge_threshold),
                           n_echoes, _take_subrays(ids, sub, has))


def _take_subrays(ids: tuple, subray: np.ndarray, has: np.ndarray) -> tuple:
    """take_subray for each id array, with one flat index shared by all of them."""
    if not ids:
        return ()
    n_beams, n_sub = np.shape(ids[0])[:2]
    flat = np.arange(n_beams) * n_sub + np.maximum(subray, 0)
    missing = np.flatnonzero(~has)
    out = []
    for a in ids:
        a = np.asarray(a)
        got = a.reshape((n_beams * n_sub,) + a.shape[2:]).take(flat, axis=0)
        if len(missing):
            kind = a.dtype.kind
            got[missing] = False if kind == "b" else np.nan if kind == "f" else -1
        out.append(got)
    return tuple(out)


def _combine_inputs(ranges, intensities, ids, weights, mode):
    """Checked inputs of combine_returns: ranges and intensities (R, S) float64, weights (S,)
    normalised; ValueError naming the argument otherwise."""
    _check_choice("combine_returns", "mode", mode, RETURN_MODES)
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"ranges has shape {r.shape}: expected (R, S)")
    n_beams, n_sub = r.shape
    inten = np.asarray(intensities, dtype=np.float64)
    if inten.shape != r.shape:
        raise ValueError(f"intensities has shape {inten.shape}: expected {r.shape} like ranges")
    for i, a in enumerate(ids):
        if np.shape(a)[:2] != r.shape:
            raise ValueError(f"ids[{i}] has shape {np.shape(a)}: expected ({n_beams}, {n_sub}, ...)")
    w = np.full(n_sub, 1.0 / n_sub) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (n_sub,) or not np.all(w >= 0) or w.sum() <= 0:
        raise ValueError(f"weights = {weights!r}: expected ({n_sub},) non-negative, not all zero")
    return r, inten, w / w.sum()


def _combine_returns_reference(ranges: np.ndarray, intensities: np.ndarray, *ids: np.ndarray,
                               mode: str = "strongest", mixed_pixel: bool = True,
                               range_resolution: float = 0.5, edge_threshold: float = 0.02,
                               weights: np.ndarray | None = None) -> CombinedReturns:
    """The earlier implementation of ``combine_returns``, a loop over echoes, kept as the
    reference twin that tests and benchmarks/effects_bench.py compare the fast one with."""
    r, inten, w = _combine_inputs(ranges, intensities, ids, weights, mode)
    n_beams, n_sub = r.shape

    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r > 0)
    order = np.argsort(np.where(valid, r, np.inf), axis=1, kind="stable")  # (R, S)
    # Work in (S, R) layout: reductions over the few sub-rays become whole-row adds.
    order_t = np.ascontiguousarray(order.T)  # (S, R)
    r_s = np.take_along_axis(np.where(valid, r, np.inf), order, axis=1).T  # nearest first
    valid_s = np.take_along_axis(valid, order, axis=1).T  # valid ones first in each beam
    w_s = w[order_t]
    e_s = np.take_along_axis(np.clip(inten, 0.0, None), order, axis=1).T * w_s
    with np.errstate(invalid="ignore"):
        gap = np.diff(r_s, axis=0) > range_resolution
    # Echo label of each sorted sub-return, 0 = nearest echo; S marks a miss.
    label = np.cumsum(np.concatenate([np.ones((1, n_beams), bool), gap], axis=0), axis=0) - 1
    label = np.where(valid_s, label, n_sub)
    n_echoes = np.max(np.where(valid_s, label, -1), axis=0) + 1  # labels run 0..n-1
    r_fin = np.where(valid_s, r_s, 0.0)

    # Per echo k (at most S of them): energy, coverage, range, depth spread, strongest sub-ray.
    energy = np.zeros((n_sub, n_beams))
    cover = np.zeros((n_sub, n_beams))
    e_range = np.full((n_sub, n_beams), np.inf)
    spread = np.zeros((n_sub, n_beams))
    dom = np.zeros((n_sub, n_beams), dtype=np.int64)  # sorted position of the strongest
    cols = np.arange(n_beams)
    for k in range(int(n_echoes.max(initial=0))):
        # Most beams hold one echo: later echoes only visit the beams that have them.
        c = slice(None) if k == 0 else np.flatnonzero(n_echoes > k)
        m = label[:, c] == k  # (S, C)
        e_k, w_k, r_k = e_s[:, c] * m, w_s[:, c] * m, r_fin[:, c]
        energy[k, c] = e_k.sum(axis=0)
        cover[k, c] = w_k.sum(axis=0)
        # Where an echo's intensities are all zero (intensity off), its footprint weighs.
        wt = np.where(energy[k, c] > 0, e_k, w_k)
        # argmax takes the first maximum, the nearest sub-ray, on ties.
        dom[k, c] = np.argmax(np.where(m, wt, -1.0), axis=0)
        if mixed_pixel:
            tot = wt.sum(axis=0)
            value = (wt * r_k).sum(axis=0) / np.where(tot > 0, tot, 1.0)
        else:
            value = np.take_along_axis(r_k, dom[k, c][None], axis=0)[0]
        any_k = k < n_echoes[c]
        e_range[k, c] = np.where(any_k, value, np.inf)
        near = np.min(np.where(m, r_k, np.inf), axis=0)
        far = np.max(np.where(m, r_k, -np.inf), axis=0)
        spread[k, c] = np.where(any_k, far - near, 0.0)

    has = n_echoes > 0
    if mode == "first":
        pick = np.zeros(n_beams, dtype=np.int64)
    elif mode == "last":
        pick = np.maximum(n_echoes - 1, 0)
    else:
        # Most energy; with no intensities at all, the widest footprint. Ties: the nearer.
        key = np.where(energy.sum(axis=0) > 0, energy, cover)
        pick = np.argmax(np.where(np.arange(n_sub)[:, None] < n_echoes, key, -1.0), axis=0)
    out_r = np.where(has, e_range[pick, cols], np.inf)
    out_i = np.where(has, energy[pick, cols], 0.0)
    out_c = np.where(has, cover[pick, cols], 0.0)
    out_sub = np.where(has, order_t[dom[pick, cols], cols], -1)
    out_mixed = has & mixed_pixel & (spread[pick, cols] > edge_threshold)
    return CombinedReturns(out_r, out_i, out_c, out_sub.astype(np.int64), out_mixed,
                           n_echoes.astype(np.int64),
                           tuple(take_subray(a, out_sub) for a in ids))


# --------------------------------------------------------------------------------------------
# Motion distortion


_BOUNDARY_SLACK = 1e-5  # of a sector's width: float32 rounding of time offsets is ~1e-7


def sector_of(time_offset: np.ndarray, frame_period: float, n_sectors: int) -> np.ndarray:
    """(R,) seconds in [0, frame_period) -> (R,) int64 sector in [0, n_sectors).

    Sector s holds the rays fired in [s, s + 1) * frame_period / n_sectors (a ray within
    1e-5 of a sector's width below a boundary counts as fired on it: float32 rounding).
    """
    _check("sector_of", "frame_period", frame_period, 0.0, lo_open=True)
    _check("sector_of", "n_sectors", n_sectors, 1, integer=True)
    t = np.asarray(time_offset, dtype=np.float64)
    # Float32 offsets of rays fired exactly on a boundary may round just below it.
    s = np.floor(t * (n_sectors / frame_period) + _BOUNDARY_SLACK).astype(np.int64)
    return np.clip(s, 0, n_sectors - 1)


def sector_times(frame_start_time: float, frame_period: float, n_sectors: int) -> np.ndarray:
    """(S,) float64 seconds: the time at which each sector's scene is evaluated, its mid time.

    With n_sectors = 1 every ray sees the scene at frame_start_time + frame_period / 2.
    """
    _check("sector_times", "frame_period", frame_period, 0.0, lo_open=True)
    _check("sector_times", "n_sectors", n_sectors, 1, integer=True)
    return frame_start_time + (np.arange(n_sectors) + 0.5) * (frame_period / n_sectors)


# --------------------------------------------------------------------------------------------
# Clutter

# Semantic class of clutter points: simlidar.labels owns the numbering (there 6 is PERSON, so a
# hand-copied 6 labelled clutter as people); the capture may pass its own id.
CLUTTER_CLASS_ID = int(Semantic.CLUTTER)
CLUTTER_BALL, CLUTTER_BOX = 0, 1


class ClutterPoints(NamedTuple):
    """points : (N, 3) float32 metres, in the frame of the boxes; label : (N,) int16, the
    clutter class; box_index : (N,) int32, the person box it belongs to; kind : (N,) int8,
    CLUTTER_BALL or CLUTTER_BOX."""

    points: np.ndarray
    label: np.ndarray
    box_index: np.ndarray
    kind: np.ndarray


def points_in_ball(center: np.ndarray, radius: float, n: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(3,) metres -> (n, 3) float64 points uniform in the ball's volume."""
    g = rng.standard_normal((n, 3))
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    rad = radius * np.cbrt(rng.random((n, 1)))  # cube root: uniform in volume
    return np.asarray(center, dtype=np.float64) + rad * g


def points_in_box(lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(3,), (3,) corners in metres -> (n, 3) float64 points uniform in the box."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return lo + (hi - lo) * rng.random((n, 3))


def clutter_points(boxes: np.ndarray, config: ClutterConfig, rng: np.random.Generator, *,
                   label: int = CLUTTER_CLASS_ID) -> ClutterPoints:
    """Spurious points near people.

    boxes : (P, 2, 3) metres, each person's axis-aligned box as (min corner, max corner)
    For each box: with probability ball_probability a noise ball of ball_radius whose centre is
    uniform in the box grown by ball_offset, holding U{1..ball_max_points} points; with
    probability box_probability U{1..box_max_points} points uniform in the box grown by
    box_margin. Off: no points.
    returns : ClutterPoints (balls first, then boxes, each in box order)
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, 3) if np.size(boxes) else np.zeros((0, 2, 3))
    if np.ndim(boxes) not in (2, 3) and np.size(boxes):
        raise ValueError(f"boxes has shape {np.shape(boxes)}: expected (P, 2, 3)")
    if np.any(b[:, 0] > b[:, 1]):
        raise ValueError("boxes: expected each min corner <= its max corner")
    pieces: list[tuple[np.ndarray, int, int]] = []
    if config.enabled and b.shape[0]:
        n_boxes = b.shape[0]
        has_ball = rng.random(n_boxes) < config.ball_probability
        has_box = rng.random(n_boxes) < config.box_probability
        for i in np.flatnonzero(has_ball):
            c = points_in_box(b[i, 0] - config.ball_offset, b[i, 1] + config.ball_offset, 1, rng)[0]
            n = int(rng.integers(1, config.ball_max_points + 1))
            pieces.append((points_in_ball(c, config.ball_radius, n, rng), int(i), CLUTTER_BALL))
        for i in np.flatnonzero(has_box):
            n = int(rng.integers(1, config.box_max_points + 1))
            pts = points_in_box(b[i, 0] - config.box_margin, b[i, 1] + config.box_margin, n, rng)
            pieces.append((pts, int(i), CLUTTER_BOX))
    if not pieces:
        return ClutterPoints(np.zeros((0, 3), np.float32), np.zeros(0, np.int16),
                             np.zeros(0, np.int32), np.zeros(0, np.int8))
    pts = np.concatenate([p for p, _, _ in pieces]).astype(np.float32)
    counts = [len(p) for p, _, _ in pieces]
    return ClutterPoints(
        pts,
        np.full(pts.shape[0], label, dtype=np.int16),
        np.repeat([i for _, i, _ in pieces], counts).astype(np.int32),
        np.repeat([k for _, _, k in pieces], counts).astype(np.int8),
    )
