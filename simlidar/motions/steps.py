"""Footstep schedules: where each foot is planted when, and how it travels in between.

A foot's track is a list of `Step`s (stances) in time order. During a stance the foot is
fixed in the world: it rolls about the heel after a heel strike (pitch > 0, toes up) and
about the ball at push-off (pitch < 0, heel up), flat in between, so the anchored sole
point never moves. Between stances the foot swings along a minimum-jerk path with a lift.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from simlidar.motions.rig import BALL_PT, HEEL_PT, Rig
from simlidar.motions.solver import Plan, foot_orientation


def smoothstep(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk 0 -> 1 on u in [0, 1] (zero velocity and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


@dataclass(frozen=True)
class Step:
    """One stance of one foot.

    t_on, t_off : seconds the foot lands and lifts.
    ball        : (2,) world xy of the ball of the foot while it is flat, metres.
    yaw         : heading of the foot, radians (same convention as the body's heading).
    pitch_on    : foot pitch at landing (> 0 heel strike, < 0 toe strike), radians.
    pitch_off   : foot pitch at lift-off (< 0 heel up, > 0 toes up), radians.
    roll_on, roll_off : fractions of the stance spent rolling flat / rolling off.
    """

    t_on: float
    t_off: float
    ball: tuple[float, float]
    yaw: float
    pitch_on: float = 0.0
    pitch_off: float = 0.0
    roll_on: float = 0.15
    roll_off: float = 0.35

    def pitch(self, t: np.ndarray) -> np.ndarray:
        u = (t - self.t_on) / max(self.t_off - self.t_on, 1e-9)
        on = self.pitch_on * (1.0 - smoothstep(u / max(self.roll_on, 1e-9)))
        off = self.pitch_off * smoothstep((u - (1.0 - self.roll_off)) / max(self.roll_off, 1e-9))
        return on + off

    def pose(self, rig: Rig, side: int, t: np.ndarray):
        """Anchor kind (N,), anchor world position (N, 3), orientation (N, 3, 3) at times t (N,)."""
        p = self.pitch(t)
        R = foot_orientation(np.full_like(p, self.yaw), p)
        flat = foot_orientation(np.array(self.yaw), np.array(0.0))
        ball = np.array([self.ball[0], self.ball[1], 0.0])
        heel = ball + flat @ (rig.sole[side, HEEL_PT] - rig.sole[side, BALL_PT])
        kind = np.where(p > 0, HEEL_PT, BALL_PT)
        anchor = np.where((p > 0)[:, None], heel, ball)
        return kind, anchor, R


def _ball_of(rig: Rig, side: int, kind, anchor, R):
    """World ball position of a foot pose given by an anchor."""
    rest = rig.sole[side][kind]
    return anchor + np.einsum("nij,nj->ni", R, rig.sole[side, BALL_PT] - rest)


def fill_feet(plan: Plan, rig: Rig, times: np.ndarray, tracks: list[list[Step]], *, clearance: float,
              lift: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
    """Fill plan.foot_* / anchor_kind / toe_bend / stance for both feet from their step lists.

    times : (T,) seconds. tracks : [left steps, right steps], each sorted in time and covering
    the whole of `times` (a step may start before 0 or end after the last frame).
    clearance : peak height of a swing above the straight path, metres.
    lift : optional function of time (N,) -> (N,) metres replacing the swing bump (a jump's
           feet rise with the body).
    """
    for side, steps in enumerate(tracks):
        if not steps or steps[0].t_on > times[0] or steps[-1].t_off < times[-1]:
            raise ValueError(f"tracks: side {side} steps do not cover [{times[0]:.3f}, {times[-1]:.3f}] s")
        for st in steps:
            m = (times >= st.t_on) & (times <= st.t_off)
            if not np.any(m):
                continue
            kind, anchor, R = st.pose(rig, side, times[m])
            plan.anchor_kind[m, side] = kind
            plan.foot_anchor[m, side] = anchor
            plan.foot_rot[m, side] = R
            plan.toe_bend[m, side] = np.minimum(st.pitch(times[m]), 0.0)
            plan.stance[m, side] = True
        for a, b in zip(steps[:-1], steps[1:]):
            m = (times > a.t_off) & (times < b.t_on)
            if not np.any(m):
                continue
            t = times[m]
            ka, aa, Ra = a.pose(rig, side, np.array([a.t_off]))
            kb, ab, Rb = b.pose(rig, side, np.array([b.t_on]))
            start, end = _ball_of(rig, side, ka, aa, Ra)[0], _ball_of(rig, side, kb, ab, Rb)[0]
            u = (t - a.t_off) / (b.t_on - a.t_off)
            s = smoothstep(u)
            ball = start + (end - start) * s[:, None]
            ball[:, 2] += lift(t) if lift is not None else clearance * np.sin(np.pi * u)
            dyaw = np.angle(np.exp(1j * (b.yaw - a.yaw)))
            pitch = a.pitch_off + (b.pitch_on - a.pitch_off) * s
            plan.foot_rot[m, side] = foot_orientation(a.yaw + dyaw * s, pitch)
            plan.foot_anchor[m, side] = ball
            plan.anchor_kind[m, side] = BALL_PT
            plan.toe_bend[m, side] = min(a.pitch_off, 0.0) * (1.0 - smoothstep(u / 0.4))
            plan.stance[m, side] = False
