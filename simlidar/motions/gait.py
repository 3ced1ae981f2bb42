"""Locomotion: walk, jog, run, walk on a curve, side-step, walk backwards, turn in place.

One planner for all of them. The root path (pelvis position and heading over time) is
laid out first from the requested speed and turning rate; footsteps are placed where the
hips will be at the middle of each stance, so during a stance the foot stays put while the
pelvis passes over it at exactly the requested speed. Cadence and stance fraction grow
with speed (walking about 100-125 steps/min, running 160-195); the legs are then solved
by inverse kinematics onto those footsteps (see `solver`) and the root corrected by
forward kinematics so the stance foot does not slide.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simlidar import rotations as rot
from simlidar.motions.record import Motion
from simlidar.motions import upper
from simlidar.motions.rig import BALL_PT, LEFT, RIGHT, Rig
from simlidar.motions.solver import Plan, facing, left_of, solve
from simlidar.motions.steps import Step, fill_feet

_DEG = np.pi / 180


@dataclass(frozen=True)
class Gait:
    """How one locomotion action moves; angles in radians, lengths in metres."""

    speeds: tuple[float, float]          # accepted speed range, m/s
    default_speeds: tuple[float, float]  # drawn uniformly when no speed is given
    travel: float                        # direction of travel from the facing direction (0 ahead, pi back)
    running: bool = False
    half_width: float = 0.06             # lateral distance of each ball from the path
    pitch_on: float = 14 * _DEG
    pitch_off: float = -22 * _DEG
    arm_gain: float = 1.0
    bounce_gain: float = 1.0


GAITS: dict[str, Gait] = {
    "walk": Gait((0.5, 2.1), (1.0, 1.6), 0.0),
    "walk_curve": Gait((0.5, 2.1), (0.9, 1.5), 0.0),
    "jog": Gait((1.8, 3.5), (2.0, 3.0), 0.0, running=True, half_width=0.05, pitch_on=4 * _DEG, pitch_off=-30 * _DEG),
    "run": Gait((2.5, 6.5), (3.0, 5.5), 0.0, running=True, half_width=0.045, pitch_on=-4 * _DEG, pitch_off=-35 * _DEG),
    "walk_backward": Gait((0.3, 1.3), (0.6, 1.0), np.pi, half_width=0.07, pitch_on=-8 * _DEG, pitch_off=10 * _DEG,
                          arm_gain=0.5, bounce_gain=0.5),
    "side_step": Gait((0.15, 0.55), (0.25, 0.45), np.pi / 2, half_width=0.19, pitch_on=0.0, pitch_off=-8 * _DEG,
                      arm_gain=0.0, bounce_gain=0.4),
    "turn_in_place": Gait((0.0, 0.0), (0.0, 0.0), 0.0, half_width=0.1, pitch_on=0.0, pitch_off=-6 * _DEG,
                          arm_gain=0.0, bounce_gain=0.2),
}


def cadence(speed: float, running: bool) -> float:
    """Steps per second at a speed (m/s): fitted to the usual 100-125 walking, 160-195 running steps/min."""
    return (140.0 + 9.0 * speed) / 60.0 if running else (75.0 + 28.0 * speed) / 60.0


def duty(speed: float, running: bool, cycle: float, max_excursion: float) -> float:
    """Fraction of a stride a foot is on the ground: walking over 0.5 (double support), running under."""
    if not running:
        return float(np.clip(0.64 - 0.04 * speed, 0.55, 0.64))
    beta = float(np.clip(0.42 - 0.045 * (speed - 2.5), 0.24, 0.42))
    # The foot cannot travel further under the hip than the leg allows.
    return min(beta, max_excursion / max(speed * cycle, 1e-9))


def root_path(t: np.ndarray, speed: float, travel: float, yaw_rate: float, heading: float,
              start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis xy (N, 2) and heading (N,) at times t (N,), moving at `speed` along `travel`."""
    h = heading + yaw_rate * t
    theta0 = heading - np.pi / 2 + travel          # world angle of the travel direction
    if abs(yaw_rate) < 1e-9:
        xy = start + speed * t[:, None] * np.array([np.cos(theta0), np.sin(theta0)])
    else:
        th = theta0 + yaw_rate * t
        xy = start + (speed / yaw_rate) * np.stack([np.sin(th) - np.sin(theta0), np.cos(theta0) - np.cos(th)], -1)
    return xy, h


def locomotion(rig: Rig, rng: np.random.Generator, *, name: str, fps: float, duration: float, speed: float,
               yaw_rate: float, heading: float, start: np.ndarray, amplitude: float,
               travel: float | None = None) -> Motion:
    """Plan and solve one locomotion action (its parameters already validated)."""
    g = GAITS[name]
    travel = g.travel if travel is None else travel
    T = int(round(duration * fps)) + 1
    times = np.arange(T) / fps
    v = speed
    if name == "turn_in_place":
        steps_per_s, beta = 1.7, 0.7
    elif name == "side_step":
        # A quick shuffle: slow alternate steps sideways would bring the feet together.
        steps_per_s, beta = 2.0, 0.62
    else:
        steps_per_s = cadence(v, g.running)
        thigh, shank = rig.leg_lengths(LEFT)
        beta = duty(v, g.running, 2.0 / steps_per_s, 0.8 * (thigh + shank))
    cycle = 2.0 / steps_per_s
    phase0 = rng.uniform(0.0, 1.0)
    # Per-person variety: small random tweaks of style, all from the rng.
    arm_amp = amplitude * g.arm_gain * rng.uniform(0.85, 1.15)
    bounce = amplitude * g.bounce_gain * rng.uniform(0.8, 1.2)
    toe_out = rng.uniform(2.0, 8.0) * _DEG

    J = rig.rest_joints
    forward_ball = float(np.mean(rig.sole[:, BALL_PT, 2]) - J[0, 2])
    tracks: list[list[Step]] = [[], []]
    for side, sgn in ((LEFT, 1.0), (RIGHT, -1.0)):
        first = int(np.floor(-1.0 + phase0)) - 1
        k = first
        while True:
            t_on = (k - phase0 + 0.5 * side) * cycle
            if t_on > duration + cycle:
                break
            t_off = t_on + beta * cycle
            t_mid = 0.5 * (t_on + t_off)
            xy, h = root_path(np.array([t_mid]), v, travel, yaw_rate, heading, start)
            ball = xy[0] + sgn * g.half_width * left_of(h[0]) + forward_ball * facing(h[0])
            roll_on = 0.3 if g.running else 0.15
            tracks[side].append(Step(t_on, t_off, (float(ball[0]), float(ball[1])), float(h[0] + sgn * toe_out),
                                     pitch_on=g.pitch_on * amplitude ** 0.5, pitch_off=g.pitch_off,
                                     roll_on=roll_on, roll_off=0.45 if g.running else 0.4))
            k += 1
        while tracks[side] and tracks[side][0].t_off < times[0] - cycle:
            tracks[side].pop(0)

    plan = Plan.empty(T, fps)
    xy, h = root_path(times, v, travel, yaw_rate, heading, start)
    phi = (times / cycle + phase0) % 1.0                       # left foot's phase, 0 at its landing
    stride_wave = np.cos(2 * np.pi * (phi - beta / 2))        # +1 at left mid-stance, -1 at right
    step_wave = np.cos(4 * np.pi * (phi - beta / 2))          # +1 at each mid-stance
    if g.running:
        height = rig.pelvis_height - 0.04 - 0.008 * v - 0.025 * bounce * step_wave
        sway = 0.008 * bounce
        clearance = 0.08 + 0.04 * v
    else:
        height = rig.pelvis_height - 0.012 - 0.012 * v + (0.012 + 0.01 * v) * bounce * step_wave
        sway = 0.02 * bounce if travel == 0.0 else 0.0
        clearance = 0.035 + 0.015 * v
    plan.pelvis[:, :2] = xy + sway * stride_wave[:, None] * left_of(h)
    plan.pelvis[:, 2] = height
    plan.heading = h

    lean = (2.0 + 2.5 * v) * _DEG if travel == 0.0 else 2.0 * _DEG
    lean = lean * (1.5 if g.running else 1.0)
    pelvis_yaw = -(3.0 + 2.0 * v) * _DEG * arm_amp * np.cos(2 * np.pi * phi)
    obliquity = 3.0 * _DEG * bounce * stride_wave
    plan.pelvis_local = rot.rot_y(pelvis_yaw) @ rot.rot_z(obliquity) @ rot.rot_x(np.full(T, 0.6 * lean))

    swing = np.cos(2 * np.pi * phi)                            # +1 when the left leg is forward
    twist = -pelvis_yaw + (2.0 + 2.0 * v) * _DEG * arm_amp * swing
    upper.set_spine(plan.local, flex=np.full(T, 0.4 * lean), twist=twist, head_flex=-0.8 * lean * np.ones(T),
                    head_twist=-(twist + pelvis_yaw))
    if g.running:
        arm = (25.0 + 5.0 * v) * _DEG * arm_amp
        base, elbow, elbow_amp = 10 * _DEG, 85 * _DEG, 15 * _DEG
    else:
        arm = (8.0 + 12.0 * v) * _DEG * arm_amp
        base, elbow, elbow_amp = 4 * _DEG, (12.0 + 12.0 * v) * _DEG, 8 * _DEG * arm_amp
    for sgn, wave in ((1, -swing), (-1, swing)):               # each arm swings with the opposite leg
        upper.set_arm(plan.local, sgn, flex=base + arm * wave, abduct=np.full(T, 9 * _DEG),
                      elbow=elbow + elbow_amp * np.maximum(wave, 0.0))

    fill_feet(plan, rig, times, tracks, clearance=clearance)
    plan.info.update(cadence_steps_per_min=60.0 * steps_per_s, duty=beta, cycle_s=cycle)
    motion = solve(rig, plan, name)
    _last_info.clear()
    _last_info.update(plan.info)
    return motion


# Diagnostics of the last planned motion (cadence, duty factor, IK corrections), for reports.
_last_info: dict = {}
