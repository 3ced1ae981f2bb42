"""Sensor effects: range noise, dropout, intensity, beam divergence, motion distortion, clutter.

The package, one concept a module (every name is re-exported here, so ``import
simlidar.effects as fx`` gives them all):

- ``config``: the frozen dataclass of each effect, the presets, the YAML form;
- ``materials``: near-infrared reflectivity of surface materials;
- ``points``: per-return noise, range gate, dropout and intensity (``apply_point_effects``: its
  deterministic ``point_terms`` then the draws, ``draw_point_effects``);
- ``divergence``: sub-rays over a beam's footprint and ``combine_returns`` (with its reference
  twin ``_combine_returns_reference``);
- ``clutter``: spurious points near people.

Motion distortion is configured here (``DistortionConfig``) and carried out by the capture,
which orchestrates the sweep's sectors (``simlidar.capture.sector_of`` / ``sector_times``).

Every effect is a pure, vectorised numpy function configured by a frozen dataclass, draws its
randomness only from a passed ``numpy.random.Generator``, and is the identity when its config
says ``enabled=False``. Units: metres, radians, seconds (DESIGN.md).

How the integrator's capture is meant to chain them, per frame::

    dirs = pattern.directions                                      # (R, 3)
    sub = subray_directions(dirs, sensor.divergence, cfg.divergence.n_sub)  # (R, S, 3)
    hits = cast(sub.reshape(-1, 3), ...)     # per sector (capture.sector_of / sector_times)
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

from simlidar.effects.clutter import (CLUTTER_BALL, CLUTTER_BOX, CLUTTER_CLASS_ID, ClutterPoints,
                                      clutter_points, points_in_ball, points_in_box)
from simlidar.effects.config import (EFFECTS_PRESETS, NOISE_MODELS, RETURN_MODES, SUBRAY_PATTERNS,
                                     ClutterConfig, DistortionConfig, DivergenceConfig, DropoutConfig,
                                     EffectsConfig, IntensityConfig, NoiseConfig, effects_from_dict,
                                     effects_preset, effects_to_dict, load_effects)
# (_combine_returns_reference: the slow twin tests and benchmarks/effects_bench.py compare with)
from simlidar.effects.divergence import (CombinedReturns, _combine_returns_reference, combine_returns,  # noqa: F401
                                         subray_directions, take_subray)
from simlidar.effects.materials import (MATERIALS, UNKNOWN_MATERIAL, material_reflectivity,
                                        reflectivity_table)
from simlidar.effects.points import (PointEffects, PointTerms, add_range_noise, apply_point_effects,
                                     compute_intensity, detection_probability, draw_point_effects,
                                     keep_probability, point_terms, range_gate, ring_bias)

__all__ = [
    "CLUTTER_BALL", "CLUTTER_BOX", "CLUTTER_CLASS_ID", "ClutterPoints", "clutter_points", "points_in_ball",
    "points_in_box",
    "EFFECTS_PRESETS", "NOISE_MODELS", "RETURN_MODES", "SUBRAY_PATTERNS", "ClutterConfig", "DistortionConfig",
    "DivergenceConfig", "DropoutConfig", "EffectsConfig", "IntensityConfig", "NoiseConfig", "effects_from_dict",
    "effects_preset", "effects_to_dict", "load_effects",
    "CombinedReturns", "combine_returns", "subray_directions", "take_subray",
    "MATERIALS", "UNKNOWN_MATERIAL", "material_reflectivity", "reflectivity_table",
    "PointEffects", "PointTerms", "add_range_noise", "apply_point_effects", "compute_intensity",
    "detection_probability", "draw_point_effects", "keep_probability", "point_terms", "range_gate", "ring_bias",
]

# Sector timing moved to the capture, which runs the sectors; the old names still resolve
# (lazily: the capture imports this package).
_MOVED = {"sector_of": "simlidar.capture", "sector_times": "simlidar.capture"}


def __getattr__(name: str):
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
