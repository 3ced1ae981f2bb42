"""Upper-body actions on a planted stance: wave, punch (boxing), arm stretch.

Like `standing`, each starts and ends in a relaxed stand; `handedness` picks the arm that
waves or leads.
"""
from __future__ import annotations

import numpy as np

from simlidar import rotations as rot
from simlidar.motions.record import Motion
from simlidar.motions import upper
from simlidar.motions.solver import left_of
from simlidar.motions.standing import _finish, keyframes, stand

_DEG = np.pi / 180


def _envelope(t: np.ndarray, rise: float, fall: float, t0: float = 0.2) -> np.ndarray:
    """(T,) 0 -> 1 over `rise` seconds after t0, back to 0 over the last `fall` seconds (minus 0.2 s)."""
    end = t[-1] - 0.2
    t1 = min(t0 + rise, 0.5 * (t0 + end))
    t2 = max(end - fall, t1)
    return keyframes(t, [0.0, t0, t1, t2, end, end + 1.0], [0, 0, 1, 1, 0, 0])


def wave(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """Raise the hand beside the head and wave the forearm from side to side."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start)
    env = _envelope(t, rng.uniform(0.5, 0.8), rng.uniform(0.5, 0.8))
    sgn = 1 if handedness == "left" else -1
    freq = rng.uniform(1.8, 2.8)
    swing = amplitude * rng.uniform(20, 30) * _DEG * np.sin(2 * np.pi * freq * t) * env
    upper.set_arm(plan.local, sgn, flex=env * 15 * _DEG, abduct=(7 + 88 * env) * _DEG, twist=-85 * _DEG * env,
                  elbow=(10 + 85 * env) * _DEG + swing, wrist=0.3 * swing)
    upper.set_spine(plan.local, flex=np.zeros(T), lateral=-sgn * 3 * _DEG * env, head_twist=sgn * 10 * _DEG * env)
    plan.pelvis[:, :2] += (-sgn * 0.015 * env)[:, None] * left_of(heading)
    return _finish(rig, plan, t, tracks, "wave")


def punch(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """Boxing: a staggered guard with a light bounce, throwing jabs and crosses at random times."""
    lead = 1 if handedness == "right" else -1          # orthodox: left foot and left hand lead
    plan, t, tracks = stand(rig, rng, T, fps, heading, start, half_width=0.13, stagger=lead * 0.25)
    guard = _envelope(t, 0.5, 0.5)
    dur = t[-1]
    ext = {1: np.zeros(T), -1: np.zeros(T)}
    tt = 0.9
    k = 0
    while tt < dur - 1.2:
        arm = lead if (k % 2 == 0 or rng.random() < 0.3) else -lead
        length = rng.uniform(0.28, 0.4)
        ext[arm] = np.maximum(ext[arm], keyframes(t, [0, tt, tt + 0.45 * length, tt + 0.55 * length, tt + length, dur + 1],
                                                  [0, 0, 1, 1, 0, 0]))
        tt += length + rng.uniform(0.15, 0.6)
        k += 1
    bounce = 0.015 * amplitude * np.sin(2 * np.pi * rng.uniform(1.6, 2.2) * t) * guard
    plan.pelvis[:, 2] -= 0.04 * guard + bounce
    twist = (ext[-lead] - 0.6 * ext[lead]) * lead * 18 * _DEG * amplitude
    plan.pelvis_local = rot.rot_y(0.4 * twist) @ rot.rot_y(lead * 20 * _DEG * guard)
    upper.set_spine(plan.local, flex=6 * _DEG * guard, twist=0.6 * twist - lead * 20 * _DEG * guard,
                    head_flex=-6 * _DEG * guard)
    for sgn in (1, -1):
        e = ext[sgn] * amplitude
        upper.set_arm(plan.local, sgn, flex=(3 + 37 * guard + 45 * e) * _DEG, abduct=(7 + 15 * guard - 10 * e) * _DEG,
                      elbow=(10 + 115 * guard - 115 * e) * _DEG, across=(10 * guard + 12 * e) * _DEG)
    return _finish(rig, plan, t, tracks, "punch")


def arm_stretch(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """Reach both arms overhead, lean to each side, then pull one arm across the chest."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start)
    dur = t[-1]
    a = amplitude
    first = 1 if handedness == "left" else -1
    keys = np.linspace(0.2, dur - 0.2, 8)
    up = keyframes(t, [0, *keys[[0, 1, 4, 5]], dur + 1], [0, 0, 1, 1, 0, 0])
    side = keyframes(t, [0, *keys[[1, 2, 3, 4]], dur + 1], [0, 0, first, -first, 0, 0])
    cross = keyframes(t, [0, *keys[[5, 6, 7]], dur + 1], [0, 0, 1, 0, 0])
    upper.set_spine(plan.local, flex=-4 * _DEG * up * a, lateral=14 * _DEG * a * side, head_flex=-8 * _DEG * up)
    for sgn in (1, -1):
        crossing = cross if sgn == first else np.zeros(T)
        helping = cross if sgn != first else np.zeros(T)
        upper.set_arm(plan.local, sgn, flex=(3 + 165 * a * up + 85 * crossing + 60 * helping) * _DEG,
                      abduct=(7 + 10 * up) * _DEG, elbow=(10 + 5 * crossing + 100 * helping) * _DEG,
                      across=(50 * crossing + 40 * helping) * _DEG)
    plan.pelvis[:, :2] -= (0.015 * a * side)[:, None] * left_of(heading)
    return _finish(rig, plan, t, tracks, "arm_stretch")
