"""``TrackingConfig``: every option of ``simlidar/HumanTracking-v0``, checked once when it is made.

The fields are the env's keyword arguments (the table in ``HumanTrackingEnv``'s docstring), with
the same defaults; ``render_mode`` is Gymnasium's and stays on the env. A bad value is a
ValueError of one line, ``NAME is VALUE, expected WHAT``. The scene, sensor and SMPL file are
checked by their loaders when the env opens them. Units: metres, seconds, m/s, rad/s.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from simlidar.crop import SAMPLING
from simlidar.motions import ACTIONS
from simlidar.scenario import EFFECTS_PRESETS

DEFAULT_MOTIONS = ("walk", "jog", "walk_curve")


def _bad(name, value, expected):
    return ValueError(f"{name} is {value!r}, expected {expected}")


@dataclass(frozen=True)
class TrackingConfig:
    """The env's options; ``motions`` is kept as a tuple and ``start_distance`` as two floats."""

    scene: str = "street"
    sensor: str = "livox-avia"
    effects: str = "clean"
    distortion_sectors: int | None = None
    points: int = 256
    sampling: str = "random"
    motions: tuple[str, ...] = DEFAULT_MOTIONS
    occluders: float = 0.0
    max_steps: int = 200
    lost_steps: int = 10
    v_max: float = 3.0
    w_max: float = 2.0
    effort_weight: float = 0.05
    visibility_threshold: float = 0.1
    min_part_returns: int = 1
    mount_height: float = 1.2
    start_distance: tuple[float, float] = (3.0, 6.0)
    base_radius: float = 0.3
    max_step_height: float = 0.2
    smpl: str | None = None
    threads: int = 1
    torch_threads: int | None = 1

    @classmethod
    def from_options(cls, options: dict) -> "TrackingConfig":
        """The config of keyword options; an unknown name is one ValueError naming the known ones."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(options) - set(names))
        if unknown:
            raise ValueError(f"{unknown[0]} is not an option of the env, expected some of {', '.join(names)}")
        return cls(**options)

    def __post_init__(self):
        if self.effects not in EFFECTS_PRESETS:
            raise _bad("effects", self.effects, f"one of {', '.join(map(repr, EFFECTS_PRESETS))}")
        if self.sampling not in SAMPLING:
            raise _bad("sampling", self.sampling, f"one of {SAMPLING}")
        motions = (self.motions,) if isinstance(self.motions, str) else tuple(self.motions)
        if not motions or any(m not in ACTIONS for m in motions):
            raise _bad("motions", motions, f"names from {', '.join(ACTIONS)}")
        object.__setattr__(self, "motions", motions)
        for name in ("points", "max_steps", "lost_steps", "threads"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise _bad(name, value, "an integer >= 1")
        if int(self.min_part_returns) != self.min_part_returns or self.min_part_returns < 0:
            raise _bad("min_part_returns", self.min_part_returns, "an integer >= 0")
        for name in ("distortion_sectors", "torch_threads"):
            value = getattr(self, name)
            if value is not None and (int(value) != value or value < 1):
                raise _bad(name, value, "None or an integer >= 1")
        for name in ("v_max", "w_max", "mount_height"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise _bad(name, value, "a finite number > 0")
        for name in ("effort_weight", "base_radius", "max_step_height"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise _bad(name, value, "a finite number >= 0")
        if not 0.0 <= self.visibility_threshold < 1.0:
            raise _bad("visibility_threshold", self.visibility_threshold, "in [0, 1)")
        if not 0.0 <= self.occluders <= 1.0:
            raise _bad("occluders", self.occluders, "a share in [0, 1]")
        start_distance = tuple(float(d) for d in self.start_distance)
        if len(start_distance) != 2 or not 0 < start_distance[0] <= start_distance[1]:
            raise _bad("start_distance", start_distance, "(min, max) metres with 0 < min <= max")
        object.__setattr__(self, "start_distance", start_distance)
