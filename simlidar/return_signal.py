"""The return's signal: one number per return from which detection, range precision and
intensity all follow, calibrated on each sensor's datasheet.

The signal of a return (relative units) is

    S = rho^a * cos(inc)^b * coverage / r^c

rho the target's reflectivity, inc the angle of incidence, coverage the share of the beam's
footprint on the surface (from the sub-rays; 1 without them), r the range. a = b = 1 is a
Lambertian target. The range exponent c is fitted per sensor to its two datasheet points,
range_at_80 for an 80 % target and range_at_10 for a 10 % one, both detected with probability
``datasheet_detection`` (0.9: Ouster quotes its ranges at > 90 % detection):

    0.8 / range_at_80^c = 0.1 / range_at_10^c   ->   c = ln 8 / ln(range_at_80 / range_at_10)

The radar equation gives c = 2 for an extended target; the datasheets differ a little (OS1:
120 m / 40 m, c = 1.89; HDL-64E: 120 m / 50 m, c = 2.37; Livox in sunlight: c = 2-4), which
an effective exponent absorbs exactly at both points.

Detection is a logistic in ln S whose value at both datasheet points is datasheet_detection:
``p = sigmoid((ln S - ln S_50) / softness)``.

The signal-to-noise ratio is proportional to S (the background-limited regime of a sensor
quoted at 100 klx of sunlight), scaled so that a return at the datasheet's detection point
(a 10 % target at range_at_10) has the lowest SNR of the sensor's precision table (OS1: 12):
that table stops there, and we read it as the weakest return the datasheet specifies.
Range precision (1 sigma) is the precision table interpolated in log SNR - log sigma: flat
above its highest SNR, extended along its lowest segment's slope below its lowest.

A beam whose footprint lands obliquely spreads its echo in depth by about
``r * theta * tan(inc)`` (theta the beam's full angle), which broadens the pulse and the
timing jitter with it: sigma is multiplied by ``sqrt(1 + (r theta tan(inc) / w)^2)``, w the
pulse's own length in range (about c * pulse / 2; effects.DivergenceConfig.range_resolution).

Intensity is the same signal normalised: ``rho cos(inc) coverage (r_ref / r)^c`` (so it reads
1 for a white target face on at r_ref), clipped to [0, 1].
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from simlidar.sensors import Sensor

BRIGHT, DARK = 0.8, 0.1  # the datasheets' two reflectivities
# Precision when a datasheet gives only a high-SNR sigma (range_sigma): Ouster's curve's shape,
# sigma relative to its high-SNR value at the same SNRs (*unverified* for other makers).
_SHAPE = ((12.0, 0.10 / 0.015), (100.0, 0.03 / 0.015), (250.0, 1.0))
# Incidence beyond which tan(inc) is held: a surface seen edge-on returns nothing anyway.
_MAX_INCIDENCE = math.radians(89.0)


def datasheet_ranges(sensor: "Sensor") -> tuple[float, float]:
    """(range_at_80, range_at_10) metres; derived from max_range where the sensor gives none."""
    if sensor.range_at_80 > 0:
        return float(sensor.range_at_80), float(sensor.range_at_10)
    return float(sensor.max_range) * math.sqrt(BRIGHT / DARK), float(sensor.max_range)


def range_exponent(sensor: "Sensor") -> float:
    """The exponent c of range in the signal, fitted to the sensor's two datasheet points."""
    r80, r10 = datasheet_ranges(sensor)
    return math.log(BRIGHT / DARK) / math.log(r80 / r10)


def precision_table(sensor: "Sensor") -> tuple[np.ndarray, np.ndarray]:
    """(K,) SNRs rising and (K,) 1-sigma metres: the sensor's precision points."""
    pts = sensor.precision or tuple((snr, k * sensor.range_sigma) for snr, k in _SHAPE)
    return np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float)


def log_signal(ranges, incidence, reflectivity, exponent: float, coverage=None, *,
               reflectivity_exponent: float = 1.0, incidence_exponent: float = 1.0) -> np.ndarray:
    """(N,) metres, radians, [0, 1], optional (N,) coverage -> (N,) float64 ln S (-inf: none)."""
    r = np.maximum(np.asarray(ranges, dtype=np.float64), 1e-6)
    cos_i = np.clip(np.cos(np.asarray(incidence, dtype=np.float64)), 0.0, 1.0)
    rho = np.clip(np.asarray(reflectivity, dtype=np.float64), 0.0, None)
    with np.errstate(divide="ignore"):
        out = reflectivity_exponent * np.log(rho) if reflectivity_exponent else np.zeros_like(r)
        if incidence_exponent:
            out = out + incidence_exponent * np.log(cos_i)
        if coverage is not None:
            out = out + np.log(np.clip(np.asarray(coverage, dtype=np.float64), 0.0, None))
    return out - exponent * np.log(r)


def log_signal_at_datasheet(sensor: "Sensor", range_scale: float = 1.0) -> float:
    """ln S of a 10 % target face on at range_at_10 (times range_scale)."""
    _, r10 = datasheet_ranges(sensor)
    return math.log(DARK) - range_exponent(sensor) * math.log(range_scale * r10)


def detection_from_log_signal(log_s, sensor: "Sensor", softness: float,
                              range_scale: float = 1.0) -> np.ndarray:
    """(N,) ln S -> (N,) float64 detection probability, datasheet_detection at both points."""
    p0 = sensor.datasheet_detection
    log_half = log_signal_at_datasheet(sensor, range_scale) - softness * math.log(p0 / (1 - p0))
    z = (np.asarray(log_s, dtype=np.float64) - log_half) / softness
    with np.errstate(invalid="ignore"):
        p = 0.5 * (1.0 + np.tanh(0.5 * z))  # a sigmoid that does not overflow
    return np.where(np.isneginf(log_s), 0.0, p)


def snr_from_log_signal(log_s, sensor: "Sensor") -> np.ndarray:
    """(N,) ln S -> (N,) float64 SNR: the precision table's lowest SNR at the datasheet point."""
    snr0 = precision_table(sensor)[0][0]
    with np.errstate(over="ignore"):
        return snr0 * np.exp(np.asarray(log_s, dtype=np.float64) - log_signal_at_datasheet(sensor))


def precision_at_snr(snr, sensor: "Sensor") -> np.ndarray:
    """(N,) SNR -> (N,) float64 metres, 1 sigma: the precision table in log-log.

    Held at its value for SNR 1 below that: a return under the noise floor is not detected,
    and an unbounded sigma would only throw it out of the range gate when dropout is off.
    """
    s, sig = precision_table(sensor)
    x = np.log(np.maximum(np.asarray(snr, dtype=np.float64), 1.0))
    ls, lsig = np.log(s), np.log(sig)
    out = np.interp(x, ls, lsig)  # flat beyond both ends...
    if len(s) > 1:  # ...but below the lowest SNR, along the lowest segment
        slope = (lsig[1] - lsig[0]) / (ls[1] - ls[0])
        out = np.where(x < ls[0], lsig[0] + slope * (x - ls[0]), out)
    return np.exp(out)


def footprint_broadening(ranges, incidence, sensor: "Sensor", pulse_range: float) -> np.ndarray:
    """(N,) factor >= 1 on sigma from the echo's spread in depth over an oblique footprint.

    theta is the beam's quadratic-mean full angle (the footprint's orientation against the
    slope is not carried per return); pulse_range in metres, > 0.
    """
    h, v = sensor.divergence_axes
    theta = math.sqrt(0.5 * (h * h + v * v))
    inc = np.clip(np.nan_to_num(np.asarray(incidence, dtype=np.float64)), 0.0, _MAX_INCIDENCE)
    r = np.where(np.isfinite(ranges), np.asarray(ranges, dtype=np.float64), 0.0)
    spread = r * theta * np.tan(inc) / pulse_range
    return np.sqrt(1.0 + spread * spread)


def range_sigma(ranges, incidence, reflectivity, sensor: "Sensor", coverage=None, *,
                pulse_range: float = 0.5, log_s=None) -> np.ndarray:
    """(N,) 1-sigma range noise in metres of each return, from its signal (see the module).

    log_s : (N,) the returns' ln S when already computed (Lambertian exponents), else None
    """
    if log_s is None:
        log_s = log_signal(ranges, incidence, reflectivity, range_exponent(sensor), coverage)
    sigma = precision_at_snr(snr_from_log_signal(log_s, sensor), sensor)
    return sigma * footprint_broadening(ranges, incidence, sensor, pulse_range)
