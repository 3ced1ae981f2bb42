"""Configuration of the sensor effects: one frozen dataclass per effect, the presets, YAML.

Each section validates itself on construction (a ValueError naming the field, its value and
what was expected); :func:`effects_from_dict` and :func:`load_effects` read the nested form
that :func:`effects_to_dict` writes.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np


def check_number(owner: str, name: str, value: Any, lo: float | None = None, hi: float | None = None,
                 *, lo_open: bool = False, none_ok: bool = False, integer: bool = False) -> None:
    """ValueError ``owner.name = value: expected ...`` unless value is a finite number (an
    integer with ``integer``) within [lo, hi] (lo excluded with ``lo_open``; None with ``none_ok``)."""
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


def check_bool(owner: str, name: str, value: Any) -> None:
    """ValueError unless value is a bool (1 and 0 are not: a YAML typo should not pass)."""
    if not isinstance(value, bool):
        raise ValueError(f"{owner}.{name} = {value!r}: expected true or false")


def check_choice(owner: str, name: str, value: Any, choices: Sequence[str]) -> None:
    """ValueError listing the choices unless value is one of them."""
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
        check_bool(o, "enabled", self.enabled)
        check_choice(o, "model", self.model, NOISE_MODELS)
        check_number(o, "sigma", self.sigma, 0.0, 10.0, none_ok=True)
        check_number(o, "sigma_per_m", self.sigma_per_m, 0.0, 1.0, none_ok=True)
        check_number(o, "scale", self.scale, 0.0, 1000.0)
        check_number(o, "bias_sigma", self.bias_sigma, 0.0, 10.0)
        check_number(o, "bias_seed", self.bias_seed, 0, integer=True)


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
        check_bool(o, "enabled", self.enabled)
        check_bool(o, "detection", self.detection)
        check_number(o, "base_rate", self.base_rate, 0.0, 1.0)
        check_number(o, "range_scale", self.range_scale, 0.0, 100.0, lo_open=True)
        check_number(o, "softness", self.softness, 0.0, 100.0, lo_open=True)
        for name in ("incidence_exponent", "reflectivity_exponent"):
            check_number(o, name, getattr(self, name), 0.0, 10.0)


@dataclass(frozen=True)
class IntensityConfig:
    """Intensity ``clip(rho cos(inc) coverage (reference_range / r)^c, 0, 1)``; off gives zeros.

    The return's signal normalised (simlidar.return_signal), c the sensor's range exponent.
    reference_range : metres at which a white target face on reads 1 (nearer ones saturate)
    """

    enabled: bool = True
    reference_range: float = 5.0

    def __post_init__(self) -> None:
        check_bool("IntensityConfig", "enabled", self.enabled)
        check_number("IntensityConfig", "reference_range", self.reference_range, 0.0, 1e4, lo_open=True)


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
        check_bool(o, "enabled", self.enabled)
        check_number(o, "n_sub", self.n_sub, 1, 256, integer=True)
        check_choice(o, "pattern", self.pattern, SUBRAY_PATTERNS)
        check_number(o, "divergence", self.divergence, 0.0, 0.1, none_ok=True)
        check_choice(o, "mode", self.mode, RETURN_MODES)
        check_bool(o, "mixed_pixel", self.mixed_pixel)
        check_number(o, "range_resolution", self.range_resolution, 0.0, 100.0)
        check_number(o, "edge_threshold", self.edge_threshold, 0.0, 100.0)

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
    per_ray_movers : each ray sees the movers (cars, rigid bodies) at their pose at its
        firing time (interpolated between the sectors' poses); False: at its sector's pose

    Off means one sector and no slices: the whole frame sees one frozen scene.
    """

    enabled: bool = True
    # Odd, so that one sector is centred on mid-sweep, where a spinning sensor looks straight
    # ahead and the subject usually stands: no sector seam cuts it there.
    n_sectors: int = 9
    person_tolerance: float = 0.003
    per_ray_sensor_pose: bool = True
    per_ray_movers: bool = True

    def __post_init__(self) -> None:
        check_bool("DistortionConfig", "enabled", self.enabled)
        check_number("DistortionConfig", "n_sectors", self.n_sectors, 1, 1 << 16, integer=True)
        check_number("DistortionConfig", "person_tolerance", self.person_tolerance, 0.0, 10.0)
        check_bool("DistortionConfig", "per_ray_sensor_pose", self.per_ray_sensor_pose)
        check_bool("DistortionConfig", "per_ray_movers", self.per_ray_movers)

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
        check_bool(o, "enabled", self.enabled)
        for name in ("ball_probability", "box_probability"):
            check_number(o, name, getattr(self, name), 0.0, 1.0)
        for name in ("ball_radius", "ball_offset", "box_margin"):
            check_number(o, name, getattr(self, name), 0.0, 100.0)
        for name in ("ball_max_points", "box_max_points"):
            check_number(o, name, getattr(self, name), 1, 1 << 20, integer=True)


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

