"""From planned targets (pelvis path, foot poses, upper-body rotations) to an SMPL pose.

A planner fills a `Plan`; `solve` turns it into a `Motion`:

1. the pelvis height is lowered where a weight-bearing foot could not be reached;
2. each leg is solved by exact two-bone inverse kinematics (knee angle from the hip-ankle
   distance, hip swing onto the target direction plus a twist that points the knee where
   the foot points), the ankle takes whatever rotation makes the foot match its planned
   orientation, and the toes bend to stay flat while the heel is up;
3. forward kinematics checks the result: the weight-bearing feet's planned anchor points
   (heel or ball) are compared with where they really are, and the root is moved by the
   residual so the stance feet do not slide and the lowest stance sole point is at z = 0.

Frames: the world is z up; the canonical body (y up, facing +z) is carried into it by
``R_z(heading) @ R_x(pi/2) @ pelvis_local``, the AMASS convention.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from simlidar import rotations as rot
from simlidar.motions.record import Motion
from simlidar.motions.rig import ANKLE, BALL_PT, HIP, KNEE, LEFT, RIGHT, TOE, Rig
from simlidar.skeleton import NUM_JOINTS

# Straightest knee the solver allows, as a fraction of the full leg length: a locked knee
# makes the hip angle ill-conditioned and looks robotic.
_REACH = 0.997
Y_UP_TO_Z_UP = rot.rot_x(np.pi / 2)


def body_to_world(heading: np.ndarray) -> np.ndarray:
    """(T,) yaw radians -> (T, 3, 3) rotation taking the upright canonical body into the world.

    Heading 0 faces world -y (root axis-angle (pi/2, 0, 0)); positive turns counter-clockwise
    seen from above, so the body faces (sin h, -cos h, 0).
    """
    return rot.rot_z(heading) @ Y_UP_TO_Z_UP


def facing(heading: np.ndarray | float) -> np.ndarray:
    """(...) yaw -> (..., 2) world xy unit vector the body faces."""
    h = np.asarray(heading, dtype=np.float64)
    return np.stack([np.sin(h), -np.cos(h)], axis=-1)


def left_of(heading: np.ndarray | float) -> np.ndarray:
    """(...) yaw -> (..., 2) world xy unit vector to the body's left."""
    h = np.asarray(heading, dtype=np.float64)
    return np.stack([np.cos(h), np.sin(h)], axis=-1)


def foot_orientation(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(...) yaw, pitch radians -> (..., 3, 3) world orientation of a foot segment.

    pitch > 0 lifts the toes (heel strike), pitch < 0 lifts the heel (push-off).
    """
    return rot.rot_z(yaw) @ rot.rot_x(np.pi / 2 - np.asarray(pitch, dtype=np.float64))


@dataclass
class Plan:
    """Per-frame targets for `solve`; T frames at `fps`.

    pelvis       : (T, 3) world position of the pelvis joint, metres (z: height above ground).
    heading      : (T,) yaw of the body frame, radians (see `body_to_world`).
    pelvis_local : (T, 3, 3) extra pelvis rotation in canonical axes (tilt, obliquity, sway).
    local        : (T, 24, 3, 3) local rotations of the upper body and anything the legs'
                   solver does not set (hips, knees, ankles and toes are overwritten).
    foot_rot     : (T, 2, 3, 3) world orientation of each foot (left, right).
    foot_anchor  : (T, 2, 3) world position of the foot's anchor sole point.
    anchor_kind  : (T, 2) int, which sole point is anchored (rig.HEEL_PT or rig.BALL_PT).
    toe_bend     : (T, 2) radians, toe joint flexion (negative lifts the toes relative to the foot).
    stance       : (T, 2) bool, the foot bears weight and must not slide.
    hip_extra, knee_extra : (T, 2, 3, 3) or None, rotations applied on top of the solved hip and
                   knee (a kick), the ankle keeping its solved local rotation.
    """

    fps: float
    pelvis: np.ndarray
    heading: np.ndarray
    pelvis_local: np.ndarray
    local: np.ndarray
    foot_rot: np.ndarray
    foot_anchor: np.ndarray
    anchor_kind: np.ndarray
    toe_bend: np.ndarray
    stance: np.ndarray
    hip_extra: np.ndarray | None = None
    knee_extra: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @classmethod
    def empty(cls, T: int, fps: float) -> "Plan":
        eye = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        return cls(fps=fps, pelvis=np.zeros((T, 3)), heading=np.zeros(T), pelvis_local=eye,
                   local=np.broadcast_to(np.eye(3), (T, NUM_JOINTS, 3, 3)).copy(),
                   foot_rot=np.broadcast_to(np.eye(3), (T, 2, 3, 3)).copy(),
                   foot_anchor=np.zeros((T, 2, 3)), anchor_kind=np.full((T, 2), BALL_PT),
                   toe_bend=np.zeros((T, 2)), stance=np.ones((T, 2), bool))


def ankle_targets(rig: Rig, plan: Plan) -> np.ndarray:
    """(T, 2, 3) world ankle positions implied by the planned foot poses."""
    out = np.empty_like(plan.foot_anchor)
    for side in (LEFT, RIGHT):
        anchor_rest = rig.sole[side][plan.anchor_kind[:, side]]             # (T, 3)
        arm = rig.rest_joints[ANKLE[side]] - anchor_rest                     # (T, 3)
        out[:, side] = plan.foot_anchor[:, side] + np.einsum("tij,tj->ti", plan.foot_rot[:, side], arm)
    return out


def _max_leg(rig: Rig, side: int) -> float:
    t = rig.rest_joints[KNEE[side]] - rig.rest_joints[HIP[side]]
    s = rig.rest_joints[ANKLE[side]] - rig.rest_joints[KNEE[side]]
    return _REACH * float(np.linalg.norm(t) + np.linalg.norm(s))


def clamp_pelvis_height(rig: Rig, plan: Plan, root_rot: np.ndarray, ankles: np.ndarray) -> np.ndarray:
    """(T,) pelvis heights lowered smoothly wherever a stance ankle would be out of reach."""
    z = plan.pelvis[:, 2].copy()
    limit = np.full_like(z, np.inf)
    for side in (LEFT, RIGHT):
        off = np.einsum("tij,j->ti", root_rot, rig.rest_joints[HIP[side]] - rig.rest_joints[0])
        horiz = ankles[:, side, :2] - plan.pelvis[:, :2] - off[:, :2]
        reach2 = _max_leg(rig, side) ** 2 - np.sum(horiz**2, axis=1)
        top = ankles[:, side, 2] + np.sqrt(np.maximum(reach2, 0.0)) - off[:, 2]
        limit = np.where(plan.stance[:, side], np.minimum(limit, top), limit)
    deficit = np.maximum(z - limit, 0.0)
    if np.any(deficit > 0):
        # Widen each dip before smoothing it, so the smoothed drop still covers the deficit.
        w = max(3, int(round(0.12 * plan.fps)))
        deficit = gaussian_filter1d(maximum_filter1d(deficit, size=2 * w + 1), sigma=w / 2.0, mode="nearest")
    return z - deficit


def solve_legs(rig: Rig, root_rot: np.ndarray, pelvis: np.ndarray, ankles: np.ndarray,
               foot_rot: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-bone IK of one leg.

    root_rot (T,3,3) world pelvis rotation, pelvis (T,3), ankles (T,3) world targets,
    foot_rot (T,3,3) world foot orientation. Returns local hip, knee, ankle rotations (T,3,3).
    """
    J = rig.rest_joints
    hip_w = pelvis + np.einsum("tij,j->ti", root_rot, J[HIP[side]] - J[0])
    d = np.einsum("tji,tj->ti", root_rot, ankles - hip_w)                   # pelvis frame
    t = J[KNEE[side]] - J[HIP[side]]
    s = J[ANKLE[side]] - J[KNEE[side]]
    # |t + Rx(k) s|^2 = |t|^2 + |s|^2 + 2 (t_x s_x + A cos k + B sin k)
    A = t[1] * s[1] + t[2] * s[2]
    B = t[2] * s[1] - t[1] * s[2]
    D2 = np.minimum(np.sum(d**2, axis=1), _max_leg(rig, side) ** 2)
    C = 0.5 * (D2 - t @ t - s @ s) - t[0] * s[0]
    R = np.hypot(A, B)
    knee_angle = np.arctan2(B, A) + np.arccos(np.clip(C / R, -1.0, 1.0))
    knee_angle = np.clip(knee_angle, 0.0, np.deg2rad(150.0))
    knee = rot.rot_x(knee_angle)
    reach = t + np.einsum("tij,j->ti", knee, s)
    swing = rot.rotation_between(reach, d)
    # Twist about the leg axis so the foot's forward direction (hence the knee) matches the plan.
    axis = d / np.linalg.norm(d, axis=1, keepdims=True)
    want = np.einsum("tji,tj->ti", root_rot, foot_rot[:, :, 2])             # planned toe direction
    have = swing[:, :, 2]
    want_p = want - np.sum(want * axis, 1, keepdims=True) * axis
    have_p = have - np.sum(have * axis, 1, keepdims=True) * axis
    twist = np.arctan2(np.sum(np.cross(have_p, want_p) * axis, 1), np.sum(have_p * want_p, 1))
    hip = rot.axis_angle_to_matrix(axis * twist[:, None]) @ swing
    knee_glob = root_rot @ hip @ knee
    ankle = np.swapaxes(knee_glob, 1, 2) @ foot_rot
    return hip, knee, ankle


def solve(rig: Rig, plan: Plan, name: str) -> Motion:
    """Turn a plan into a Motion (see the module docstring); plan.info gets diagnostics."""
    T = plan.pelvis.shape[0]
    root_rot = body_to_world(plan.heading) @ plan.pelvis_local
    ankles = ankle_targets(rig, plan)
    pelvis = plan.pelvis.copy()
    pelvis[:, 2] = clamp_pelvis_height(rig, plan, root_rot, ankles)
    plan.info["height_drop_max"] = float(np.max(plan.pelvis[:, 2] - pelvis[:, 2]))

    mats = plan.local.copy()
    mats[:, 0] = root_rot
    for side in (LEFT, RIGHT):
        hip, knee, ankle = solve_legs(rig, root_rot, pelvis, ankles[:, side], plan.foot_rot[:, side], side)
        if plan.hip_extra is not None:
            hip = plan.hip_extra[:, side] @ hip
            knee = plan.knee_extra[:, side] @ knee
        mats[:, HIP[side]] = hip
        mats[:, KNEE[side]] = knee
        mats[:, ANKLE[side]] = ankle
        mats[:, TOE[side]] = rot.rot_x(plan.toe_bend[:, side])

    # Check with forward kinematics and move the root by what the stance feet are off.
    pos, glob = rig.forward(mats, pelvis)
    soles = rig.sole_points(pos, glob)                                       # (T, 2, 3, 3)
    anchors = np.take_along_axis(soles, plan.anchor_kind[:, :, None, None], axis=2)[:, :, 0]
    err = anchors - plan.foot_anchor                                         # (T, 2, 3)
    weight = plan.stance.astype(np.float64)
    n = weight.sum(1)
    has = n > 0
    shift = np.zeros((T, 3))
    shift[has, :2] = -(err[has, :, :2] * weight[has, :, None]).sum(1) / n[has, None]
    lowest = np.where(plan.stance[:, :, None], soles[..., 2], np.inf).min(axis=(1, 2))
    shift[has, 2] = -lowest[has]
    if np.any(has) and not np.all(has):
        # Flight: carry the correction across linearly between the stance frames around it.
        k = np.arange(T)
        for c in range(3):
            shift[~has, c] = np.interp(k[~has], k[has], shift[has, c])
    pelvis = pelvis + shift
    plan.info["root_correction_max"] = float(np.abs(shift).max()) if T else 0.0
    trans = pelvis - rig.rest_joints[0]
    pose = rot.matrix_to_axis_angle(mats)
    return Motion(pose=pose, trans=trans, betas=rig.betas, fps=plan.fps, name=name)
