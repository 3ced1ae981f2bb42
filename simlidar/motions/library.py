"""``make``: one procedural motion, its arguments checked (the doc of ``simlidar.motions``)."""
from __future__ import annotations

import numpy as np

from simlidar.motions import gait
from simlidar.motions.actions import ACTIONS, DEFAULT_DURATION, LOCOMOTION, plan
from simlidar.motions.mix import mix
from simlidar.motions.record import Motion
from simlidar.motions.rig import Rig
from simlidar.skeleton import NUM_BETAS


def _check(name: str, rng, fps, duration, speed, amplitude, handedness, betas, heading, start):
    if name not in ACTIONS:
        raise ValueError(f"name: got {name!r}, expected one of {', '.join(ACTIONS)}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: got {type(rng).__name__}, expected a numpy.random.Generator")
    for label, value in (("fps", fps), ("amplitude", amplitude), ("heading", heading)):
        if not np.isfinite(float(value)):
            raise ValueError(f"{label}: got {value!r}, expected a finite number")
    if fps <= 0:
        raise ValueError(f"fps: got {fps!r}, expected > 0")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: got {duration!r}, expected seconds > 0 or None")
    if not 0.0 < amplitude <= 1.5:
        raise ValueError(f"amplitude: got {amplitude!r}, expected in (0, 1.5]")
    if handedness not in ("right", "left"):
        raise ValueError(f"handedness: got {handedness!r}, expected 'right' or 'left'")
    if speed is not None:
        if name not in gait.GAITS or name == "turn_in_place":
            raise ValueError(f"speed: got {speed!r} for {name!r}, expected None (speed applies to "
                             f"{', '.join(n for n in LOCOMOTION if n != 'turn_in_place')})")
        lo, hi = gait.GAITS[name].speeds
        if not (np.isfinite(speed) and lo <= speed <= hi):
            raise ValueError(f"speed: got {speed!r} m/s for {name!r}, expected {lo:g} to {hi:g} m/s")
    b = np.zeros(NUM_BETAS) if betas is None else np.asarray(betas, np.float64).reshape(-1)
    if b.shape != (NUM_BETAS,) or not np.all(np.isfinite(b)):
        raise ValueError(f"betas: got shape {np.shape(betas)}, expected ({NUM_BETAS},) finite values or None")
    s = np.asarray(start, np.float64).reshape(-1)
    if s.shape != (2,) or not np.all(np.isfinite(s)):
        raise ValueError(f"start: got {start!r}, expected (x, y) metres")
    return b, s


def make(name: str, rng: np.random.Generator, *, fps: float = 30.0, duration: float | None = None,
         speed: float | None = None, amplitude: float = 1.0, handedness: str = "right",
         betas: np.ndarray | None = None, heading: float = 0.0, start=(0.0, 0.0), rig: Rig | None = None) -> Motion:
    """One procedural motion.

    name       : one of ACTIONS.
    rng        : numpy.random.Generator, the only source of randomness.
    fps        : frames per second.
    duration   : seconds (default 4 s, longer for the gestures that need it: DEFAULT_DURATION).
    speed      : m/s, locomotion only; None draws a typical speed for the action.
    amplitude  : scales how large the movement is (arm swing, squat depth, jump height), (0, 1.5].
    handedness : 'right' or 'left', the arm that waves or leads and the kicking leg.
    betas      : (10,) body shape the motion is planned for (default zeros).
    heading    : initial yaw, radians; 0 faces world -y (root axis-angle (pi/2, 0, 0)).
    start      : (x, y) world position of the pelvis at t = 0, metres.
    rig        : the skeleton to plan on (default: read off the default body for these betas).
    Returns a Motion in the z-up world with the ground at z = 0.
    """
    b, s = _check(name, rng, fps, duration, speed, amplitude, handedness, betas, heading, start)
    fps, amplitude, heading = float(fps), float(amplitude), float(heading)
    duration = float(duration) if duration is not None else DEFAULT_DURATION.get(name, 4.0)
    if rig is None:
        rig = Rig.from_body(betas=b)
    if name == "mix":
        return mix(rig, rng, fps=fps, duration=duration, amplitude=amplitude, handedness=handedness,
                   heading=heading, start=s)
    return plan(name, rig, rng, fps=fps, duration=duration, speed=speed, amplitude=amplitude,
                handedness=handedness, heading=heading, start=s)
