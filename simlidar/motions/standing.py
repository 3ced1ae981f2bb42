"""Actions with the feet (mostly) planted: idle, squat, bend and pick up, kick, jump.

Each starts and ends in a relaxed stand, so the mixer can join any two of them. Key
poses are placed on a timeline and eased between with minimum-jerk curves; the legs are
solved onto planted feet by `solver`, so lowering or shifting the pelvis bends the knees
and hips the way it must.
"""
from __future__ import annotations

import numpy as np

from simlidar import rotations as rot
from simlidar.motions.record import Motion
from simlidar.motions import upper
from simlidar.motions.rig import ANKLE, BALL_PT, HIP, LEFT, RIGHT, Rig
from simlidar.motions.solver import Plan, facing, left_of, solve
from simlidar.motions.steps import Step, fill_feet, smoothstep

_DEG = np.pi / 180
GRAVITY = 9.81


def keyframes(t: np.ndarray, key_t, key_v) -> np.ndarray:
    """(T,) values eased (minimum jerk) between keys: key_t (K,) ascending seconds, key_v (K,)."""
    key_t = np.asarray(key_t, np.float64)
    key_v = np.asarray(key_v, np.float64)
    i = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 2)
    span = np.maximum(key_t[i + 1] - key_t[i], 1e-9)
    s = smoothstep((t - key_t[i]) / span)
    out = key_v[i] + (key_v[i + 1] - key_v[i]) * s
    out = np.where(t <= key_t[0], key_v[0], out)
    return np.where(t >= key_t[-1], key_v[-1], out)


def noise(t: np.ndarray, rng: np.random.Generator, freq: tuple[float, float], n: int = 3) -> np.ndarray:
    """(T,) smooth random wiggle in about [-1, 1]: a few sinusoids of random frequency (Hz) and phase."""
    f = rng.uniform(*freq, size=n)
    ph = rng.uniform(0, 2 * np.pi, size=n)
    return np.sum(np.sin(2 * np.pi * f[:, None] * t + ph[:, None]), axis=0) / np.sqrt(n)


def stand(rig: Rig, rng: np.random.Generator, T: int, fps: float, heading: float, start: np.ndarray,
          *, half_width: float | None = None, stagger: float = 0.0):
    """A planted stance: the plan, frame times (T,) and the two feet's steps.

    stagger : metres the left foot stands ahead of the right one (boxing stance).
    """
    times = np.arange(T) / fps
    plan = Plan.empty(T, fps)
    w = rng.uniform(0.09, 0.12) if half_width is None else half_width
    toe_out = rng.uniform(4.0, 10.0) * _DEG
    fwd = float(np.mean(rig.sole[:, BALL_PT, 2]) - rig.rest_joints[0, 2])
    f, l = facing(heading), left_of(heading)
    tracks = []
    for side, sgn in ((LEFT, 1.0), (RIGHT, -1.0)):
        ball = start + sgn * w * l + (fwd + sgn * stagger / 2) * f
        tracks.append([Step(-1.0, times[-1] + 1.0, (float(ball[0]), float(ball[1])), heading + sgn * toe_out)])
    plan.pelvis[:, :2] = start
    plan.pelvis[:, 2] = rig.pelvis_height - 0.012
    plan.heading = np.full(T, heading)
    breath = 1.2 * _DEG * np.sin(2 * np.pi * rng.uniform(0.2, 0.3) * times + rng.uniform(0, 2 * np.pi))
    upper.set_spine(plan.local, flex=breath)
    for sgn in (1, -1):
        upper.set_arm(plan.local, sgn, flex=np.full(T, 3 * _DEG), abduct=np.full(T, 7 * _DEG), elbow=np.full(T, 10 * _DEG))
    return plan, times, tracks


def _finish(rig: Rig, plan: Plan, times, tracks, name: str, **fill) -> Motion:
    fill_feet(plan, rig, times, tracks, clearance=fill.pop("clearance", 0.0), **fill)
    return solve(rig, plan, name)


def idle(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """Standing: breathing, slow weight shifts from foot to foot, looking around."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start)
    shift = 0.03 * amplitude * noise(t, rng, (0.05, 0.2))
    plan.pelvis[:, :2] += shift[:, None] * left_of(heading)
    plan.pelvis[:, 2] -= 0.01 * amplitude * np.abs(noise(t, rng, (0.05, 0.15)))
    plan.pelvis_local = rot.rot_z(1.5 * _DEG * amplitude * noise(t, rng, (0.05, 0.2))) @ plan.pelvis_local
    look = 15 * _DEG * amplitude * noise(t, rng, (0.05, 0.25))
    breath = 1.2 * _DEG * np.sin(2 * np.pi * 0.25 * t)
    upper.set_spine(plan.local, flex=breath, twist=0.2 * look, head_twist=0.8 * look,
                    head_flex=4 * _DEG * noise(t, rng, (0.05, 0.2)))
    for sgn in (1, -1):
        upper.set_arm(plan.local, sgn, flex=(3 + 3 * amplitude * noise(t, rng, (0.05, 0.2))) * _DEG,
                      abduct=np.full(T, 7 * _DEG), elbow=(12 + 6 * noise(t, rng, (0.05, 0.2))) * _DEG)
    return _finish(rig, plan, t, tracks, "idle")


def squat(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """Repeated squats: hips back and down, trunk forward, arms reaching ahead for balance."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start, half_width=rng.uniform(0.12, 0.15))
    dur = t[-1]
    period = rng.uniform(2.2, 3.0)
    n = max(1, int((dur - 0.6) // period))
    key_t, key_v = [0.0], [0.0]
    t0 = 0.5 * (dur - n * period)
    for k in range(n):
        a = t0 + k * period
        key_t += [a, a + 0.4 * period, a + 0.6 * period, a + period]
        key_v += [0.0, 1.0, 1.0, 0.0]
    key_t.append(dur)
    key_v.append(0.0)
    s = keyframes(t, key_t, key_v)
    depth = amplitude * rng.uniform(0.30, 0.40)
    plan.pelvis[:, 2] -= depth * s
    plan.pelvis[:, :2] -= (0.14 * amplitude * s)[:, None] * facing(heading)
    plan.pelvis_local = rot.rot_x(28 * _DEG * amplitude * s)
    upper.set_spine(plan.local, flex=12 * _DEG * amplitude * s, head_flex=-25 * _DEG * amplitude * s)
    for sgn in (1, -1):
        upper.set_arm(plan.local, sgn, flex=(3 + 80 * amplitude * s) * _DEG, abduct=np.full(T, 7 * _DEG),
                      elbow=(10 + 10 * s) * _DEG, across=8 * _DEG * s)
    return _finish(rig, plan, t, tracks, "squat")


def bend_pick_up(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """Bend forward from the hips with soft knees, reach the floor with one hand, stand back up."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start)
    dur = t[-1]
    go = rng.uniform(0.3, 0.6)
    down, hold, up = rng.uniform(1.0, 1.4), rng.uniform(0.4, 0.8), rng.uniform(1.0, 1.4)
    key_t = [0.0, go, go + down, go + down + hold, go + down + hold + up, max(dur, go + down + hold + up + 0.01)]
    s = keyframes(t, key_t, [0, 0, 1, 1, 0, 0]) * amplitude
    plan.pelvis[:, 2] -= 0.10 * s
    plan.pelvis[:, :2] -= (0.12 * s)[:, None] * facing(heading)
    hip_tilt = 50 * _DEG * s
    spine_flex = 40 * _DEG * s
    plan.pelvis_local = rot.rot_x(hip_tilt)
    upper.set_spine(plan.local, flex=spine_flex, head_flex=-20 * _DEG * s)
    hand = 1 if handedness == "left" else -1
    for sgn in (1, -1):
        reach = 1.0 if sgn == hand else 0.6
        # Arms hang with gravity: flexing the shoulder by the trunk's inclination keeps them vertical.
        upper.set_arm(plan.local, sgn, flex=(3 * _DEG + reach * (hip_tilt + spine_flex)), abduct=np.full(T, 7 * _DEG),
                      elbow=(10 + 20 * (1 - reach)) * _DEG * np.ones(T), wrist=20 * _DEG * s * reach)
    return _finish(rig, plan, t, tracks, "bend_pick_up")


def kick(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """A front kick: weight onto the support leg, chamber the knee, snap the shank out, retract, step down."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start)
    dur = t[-1]
    kside = RIGHT if handedness == "right" else LEFT
    ssgn = 1.0 if kside == RIGHT else -1.0      # direction of the support foot (to the body's left: +1)
    t0 = rng.uniform(0.3, 0.5)
    shift_t = [0.0, t0, t0 + 0.5, t0 + 1.75, t0 + 2.25, max(dur, t0 + 2.26)]
    weight = keyframes(t, shift_t, [0, 0, 1, 1, 0, 0])
    plan.pelvis[:, :2] += (ssgn * 0.09 * weight)[:, None] * left_of(heading)
    plan.pelvis_local = rot.rot_z(ssgn * 4 * _DEG * weight)
    k0 = t0 + 0.55
    chamber = keyframes(t, [0, k0, k0 + 0.35, k0 + 0.55, k0 + 0.8, k0 + 1.15, dur + 1], [0, 0, 1, 1, 0.6, 0, 0])
    snap = keyframes(t, [0, k0 + 0.35, k0 + 0.5, k0 + 0.65, k0 + 0.8, dur + 1], [0, 0, 1, 1, 0, 0])
    a = amplitude * rng.uniform(0.85, 1.1)
    hip_flex = a * (55 * chamber + 20 * snap) * _DEG
    knee_flex = a * (95 * chamber - 85 * snap) * _DEG
    plan.hip_extra = np.broadcast_to(np.eye(3), (T, 2, 3, 3)).copy()
    plan.knee_extra = plan.hip_extra.copy()
    plan.hip_extra[:, kside] = rot.rot_x(-hip_flex)
    plan.knee_extra[:, kside] = rot.rot_x(np.maximum(knee_flex, 0.0))
    lean = -8 * _DEG * (chamber + snap) * amplitude
    upper.set_spine(plan.local, flex=lean, head_flex=-lean)
    for sgn in (1, -1):
        same = (sgn == 1) == (kside == LEFT)
        upper.set_arm(plan.local, sgn, flex=(3 + (-15 if same else 35) * chamber) * _DEG,
                      abduct=(7 + 20 * weight) * _DEG, elbow=(10 + 60 * chamber) * _DEG)
    fill_feet(plan, rig, t, tracks, clearance=0.0)
    plan.stance[:, kside] &= ~((t > k0 - 0.05) & (t < k0 + 1.25))
    return solve(rig, plan, "kick")


def jump(rig, rng, *, T, fps, heading, start, amplitude, handedness) -> Motion:
    """A two-footed jump: crouch with arms back, push off onto the toes, fly, land toes first, absorb, stand."""
    plan, t, tracks = stand(rig, rng, T, fps, heading, start)
    dur = t[-1]
    height = amplitude * rng.uniform(0.12, 0.28)            # rise of the body's centre, metres
    dist = amplitude * rng.uniform(0.0, 0.4)                # forward distance, metres
    v0 = np.sqrt(2 * GRAVITY * height)
    t_flight = 2 * v0 / GRAVITY
    crouch = amplitude * 0.2
    push_pitch = -30 * _DEG
    h_stand = plan.pelvis[0, 2]
    # Pelvis height at take-off: leg almost straight on a foot pivoting about the ball.
    L = sum(rig.leg_lengths(LEFT))
    arm = rig.rest_joints[ANKLE[LEFT]] - rig.sole[LEFT, BALL_PT]
    ankle_z = np.cos(push_pitch) * arm[1] + np.sin(push_pitch) * arm[2]
    h_to = ankle_z + 0.985 * L + (rig.rest_joints[0, 1] - rig.rest_joints[HIP[LEFT], 1])
    t1 = rng.uniform(0.3, 0.5)           # start crouching
    t2 = t1 + 0.45                       # bottom of the crouch
    t_to = t2 + 0.28                     # take-off
    t_land = t_to + t_flight
    t4 = t_land + 0.3                    # bottom of the landing
    t5 = t4 + 0.6                        # standing again
    if dur < t5 + 0.1:
        raise ValueError(f"duration: got {dur:.2f} s, expected at least {t5 + 0.1:.2f} s for a jump of {height:.2f} m")

    z = np.full(T, h_stand)
    m = (t >= t1) & (t < t2)
    z[m] = h_stand - crouch * smoothstep((t[m] - t1) / (t2 - t1))
    z_low = h_stand - crouch

    def hermite(u, p0, p1, m0, m1, span):
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
        return h00 * p0 + h10 * span * m0 + h01 * p1 + h11 * span * m1

    m = (t >= t2) & (t < t_to)
    z[m] = hermite((t[m] - t2) / (t_to - t2), z_low, h_to, 0.0, v0, t_to - t2)
    m = (t >= t_to) & (t < t_land)
    tau = t[m] - t_to
    z[m] = h_to + v0 * tau - 0.5 * GRAVITY * tau**2
    m = (t >= t_land) & (t < t4)
    z[m] = hermite((t[m] - t_land) / (t4 - t_land), h_to, h_stand - 0.8 * crouch, -v0, 0.0, t4 - t_land)
    m = (t >= t4) & (t < t5)
    z[m] = (h_stand - 0.8 * crouch) + 0.8 * crouch * smoothstep((t[m] - t4) / (t5 - t4))
    plan.pelvis[:, 2] = z
    fwd = smoothstep((t - t2) / (t4 - t2))
    plan.pelvis[:, :2] += (dist * fwd)[:, None] * facing(heading)
    lean = keyframes(t, [0, t1, t2, t_to, t_land, t4, t5, dur + 1], [0, 0, 35, 10, 10, 30, 0, 0]) * _DEG
    plan.pelvis_local = rot.rot_x(lean * 0.6)
    upper.set_spine(plan.local, flex=0.4 * lean, head_flex=-0.7 * lean)
    arms = keyframes(t, [0, t1, t2, t_to, t_to + 0.2, t_land, t4, t5, dur + 1], [3, 3, -45, 110, 120, 60, 30, 3, 3]) * _DEG
    for sgn in (1, -1):
        upper.set_arm(plan.local, sgn, flex=arms, abduct=np.full(T, 10 * _DEG), elbow=np.full(T, 15 * _DEG))

    left, right = tracks
    for side, steps in ((LEFT, left), (RIGHT, right)):
        first = steps[0]
        span1 = t_to - first.t_on
        land = Step(t_land, dur + 1.0, (first.ball[0] + dist * facing(heading)[0], first.ball[1] + dist * facing(heading)[1]),
                    first.yaw, pitch_on=-25 * _DEG, roll_on=0.15 / (dur + 1.0 - t_land), roll_off=1e-3)
        steps[:] = [Step(first.t_on, t_to, first.ball, first.yaw, pitch_off=push_pitch, roll_on=1e-3,
                         roll_off=(t_to - t2 + 0.05) / span1), land]

    def lift(tt):
        # In the air the feet hang under the body with the legs extended as at take-off.
        return np.maximum(np.interp(tt, t, z) - h_to, 0.0) * (tt < t_land)

    fill_feet(plan, rig, t, tracks, clearance=0.0, lift=lift)
    return solve(rig, plan, "jump")
