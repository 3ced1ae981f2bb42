"""One library action (all but ``mix``) planned on a rig; ``simlidar.motions.make`` checks the
arguments and is the function to call."""
from __future__ import annotations

import numpy as np

from simlidar.motions import gait, gestures, standing
from simlidar.motions.record import Motion
from simlidar.motions.rig import Rig

_STANDING = {
    "idle": standing.idle, "jump": standing.jump, "squat": standing.squat,
    "bend_pick_up": standing.bend_pick_up, "kick": standing.kick,
    "wave": gestures.wave, "punch": gestures.punch, "arm_stretch": gestures.arm_stretch,
}
LOCOMOTION: tuple[str, ...] = ("walk", "jog", "run", "walk_curve", "side_step", "walk_backward", "turn_in_place")
ACTIONS: tuple[str, ...] = (
    "idle", "walk", "jog", "run", "turn_in_place", "walk_curve", "side_step", "walk_backward",
    "jump", "squat", "wave", "bend_pick_up", "kick", "punch", "arm_stretch", "mix",
)
# Default durations in seconds, long enough for the whole gesture.
DEFAULT_DURATION = {"jump": 3.0, "kick": 3.2, "squat": 5.0, "bend_pick_up": 4.0, "arm_stretch": 6.0, "mix": 12.0}


def plan(name: str, rig: Rig, rng: np.random.Generator, *, fps: float, duration: float, speed: float | None,
         amplitude: float, handedness: str, heading: float, start: np.ndarray) -> Motion:
    """Action ``name`` (of ACTIONS, not "mix") for ``duration`` seconds, arguments as ``make``
    checked them (floats; start (2,) metres); ``speed`` None draws a typical one."""
    T = int(round(duration * fps)) + 1
    if T < 2:
        raise ValueError(f"duration: got {duration!r} s at {fps:g} fps, expected at least two frames")
    if name in gait.GAITS:
        g = gait.GAITS[name]
        v = float(rng.uniform(*g.default_speeds)) if speed is None else float(speed)
        yaw_rate = 0.0
        if name == "walk_curve":
            radius = rng.uniform(2.5, 6.0)
            yaw_rate = rng.choice([-1.0, 1.0]) * v / radius
        elif name == "turn_in_place":
            yaw_rate = rng.choice([-1.0, 1.0]) * amplitude * np.deg2rad(rng.uniform(45.0, 90.0))
        travel = g.travel
        if name == "side_step" and rng.random() < 0.5:
            travel = -travel                   # to the right instead of the left
        return gait.locomotion(rig, rng, name=name, fps=fps, duration=duration, speed=v, yaw_rate=yaw_rate,
                               heading=heading, start=start, amplitude=amplitude, travel=travel)
    return _STANDING[name](rig, rng, T=T, fps=fps, heading=heading, start=start, amplitude=amplitude,
                           handedness=handedness)
