"""The procedural motion library: the default motion source.

    >>> from simlidar import motions
    >>> m = motions.make("walk", np.random.default_rng(0), speed=1.4, duration=4.0)

Every action is planned on the default body's skeleton (`simlidar.body.load_body()`, with
the given betas), so its feet meet the ground of that mesh: feet planted at z = 0 while
they bear weight, stance feet fixed in the world, the root carried by the legs at the
requested speed. All randomness comes from the passed generator: the same seed gives the
same motion.

Actions: locomotion (walk, jog, run, walk_curve, side_step, walk_backward, turn_in_place;
`speed` in m/s), whole body (idle, jump, squat, bend_pick_up, kick), upper body (wave,
punch, arm_stretch) and `mix`, a random sequence of the others with smooth transitions.
"""
from __future__ import annotations

import numpy as np

from simlidar.motion import Motion
from simlidar.motions import gait, gestures, standing
from simlidar.motions.rig import Rig
from simlidar.skeleton import NUM_BETAS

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
        from simlidar.motions.mix import mix
        return mix(rig, rng, fps=fps, duration=duration, amplitude=amplitude, handedness=handedness,
                   heading=heading, start=s)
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
                               heading=heading, start=s, amplitude=amplitude, travel=travel)
    return _STANDING[name](rig, rng, T=T, fps=fps, heading=heading, start=s, amplitude=amplitude,
                           handedness=handedness)
