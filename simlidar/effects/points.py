"""Per-return effects: range noise, the range gate, dropout and intensity, and their chain.

Noise, detection and intensity all follow from one signal per return (simlidar.return_signal);
:func:`apply_point_effects` applies them to a frame's beams in that order.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from simlidar import return_signal as rs
from simlidar.effects.config import DropoutConfig, EffectsConfig, IntensityConfig

if TYPE_CHECKING:
    from simlidar.sensors import Sensor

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


class PointTerms(NamedTuple):
    """What the effects make of a frame's returns before any random draw, (N,) each.

    Every term is one return's own arithmetic (no reduction across returns), so the terms of
    a subset of returns are those rows of the terms of all: a still sensor keeps them for its
    beams that repeat every sweep (simlidar.capture) and only the draws are made anew.

    gate : bool, the true range inside the sensor's limits
    std : float64 metres, the noise sigma (scale included, 0 off hits); None: noise off
    offset : float64 metres, the ring's bias; None: noise off
    p_keep : float64, the keep probability (meaningful where ``gate``); None: dropout off
    intensity : float32 in [0, 1], from the true range
    """

    gate: np.ndarray
    std: "np.ndarray | None"
    offset: "np.ndarray | None"
    p_keep: "np.ndarray | None"
    intensity: np.ndarray


def point_terms(ranges: np.ndarray, incidence: np.ndarray, reflectivity: np.ndarray,
                ring: np.ndarray, config: EffectsConfig, *, sensor: "Sensor",
                coverage: np.ndarray | None = None, bias: np.ndarray | None = None) -> PointTerms:
    """The deterministic part of :func:`apply_point_effects` (same arguments, no rng)."""
    r_true = np.asarray(ranges)
    n = r_true.shape[0]
    for name, arr in (("incidence", incidence), ("reflectivity", reflectivity), ("ring", ring)):
        if np.shape(arr) != (n,):
            raise ValueError(f"{name} has shape {np.shape(arr)}: expected ({n},) like ranges")
    ring = np.asarray(ring)
    exponent = rs.range_exponent(sensor)
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(r_true) & (r_true > 0)
    d = config.dropout
    shared = d.enabled and d.detection and d.reflectivity_exponent == 1.0 and d.incidence_exponent == 1.0
    # One signal per return (Lambertian), shared by noise and detection (when either needs it).
    log_s = (rs.log_signal(np.where(hit, r_true, 1.0), incidence, reflectivity, exponent, coverage)
             if shared or (config.noise.enabled and config.noise.model == "signal") else None)

    nc = config.noise
    std = offset = None
    if nc.enabled:
        if bias is None:
            bias = ring_bias(sensor.n_rings, nc.bias_sigma, nc.bias_seed)
        offset = np.asarray(bias, dtype=np.float64)[ring]
        if nc.model == "linear":
            sigma = sensor.range_sigma if nc.sigma is None else nc.sigma
            per_m = sensor.range_sigma_per_m if nc.sigma_per_m is None else nc.sigma_per_m
            r = np.asarray(r_true, dtype=np.float64)
            std = nc.scale * sigma + nc.scale * per_m * np.where(np.isfinite(r), r, 0.0)
        else:
            std = rs.range_sigma(np.where(hit, r_true, 1.0), incidence, reflectivity, sensor,
                                 coverage, pulse_range=max(config.divergence.range_resolution, 1e-3),
                                 log_s=log_s)
            std = nc.scale * np.where(hit, std, 0.0)

    gate = range_gate(r_true, sensor.min_range, sensor.max_range)
    p_keep = None
    if d.enabled:
        # Gated-out entries (misses too) get a harmless range; they stay dropped anyway. Where
        # the measured range is gated out too the draw cannot keep them, so gating on the true
        # range alone gives the same p wherever it matters.
        p_keep = keep_probability(np.where(gate, r_true, 1.0), incidence, reflectivity, d, sensor,
                                  coverage, log_s=np.where(gate, log_s, 0.0) if shared else None)
    intensity = compute_intensity(r_true, incidence, reflectivity, config.intensity, coverage,
                                  range_exponent=exponent)
    return PointTerms(gate, std, offset, p_keep, intensity)


def draw_point_effects(ranges: np.ndarray, terms: PointTerms, config: EffectsConfig,
                       rng: np.random.Generator, *, sensor: "Sensor") -> PointEffects:
    """The random part of :func:`apply_point_effects`: the noise and dropout draws on ``terms``.

    ranges : (N,) true metres, those the terms were made of; returns PointEffects
    """
    r_true = np.asarray(ranges)
    n = r_true.shape[0]
    noise_rng, drop_rng = rng.spawn(2)
    if config.noise.enabled:
        dtype = r_true.dtype if np.issubdtype(r_true.dtype, np.floating) else np.float64
        # add_range_noise's arithmetic, in its order: r + z * std, then the bias.
        r_meas = (add_range_noise(r_true, None, noise_rng, std=terms.std) + terms.offset).astype(dtype)
    else:
        r_meas = r_true
    keep = terms.gate & range_gate(r_meas, sensor.min_range, sensor.max_range)
    if terms.p_keep is not None:
        keep = keep & (drop_rng.random(n) < terms.p_keep)
    return PointEffects(r_meas, keep, terms.intensity)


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
    (``rng.spawn``), so switching one off does not change the other's draws. It is
    :func:`point_terms` (no randomness) then :func:`draw_point_effects` (the draws).
    """
    terms = point_terms(ranges, incidence, reflectivity, ring, config, sensor=sensor, coverage=coverage,
                        bias=bias)
    return draw_point_effects(ranges, terms, config, rng, sensor=sensor)
