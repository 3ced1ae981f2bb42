"""`mix`: a random sequence of library actions joined by smooth transitions.

Each next action starts where the previous one ended (pelvis position and heading) and
is eased in over 0.3-0.5 s: every joint rotation slerps from the previous action's last
pose to the new action's, the pelvis height blends linearly. Feet may slide a little
during a transition; inside each action they obey that action's guarantees.
"""
from __future__ import annotations

import numpy as np

from simlidar import rotations as rot
from simlidar.motions.actions import DEFAULT_DURATION, LOCOMOTION, plan
from simlidar.motions.record import Motion
from simlidar.motions.rig import Rig
from simlidar.motions.steps import smoothstep

# Weighted so people mostly walk and stand, as in a street scene.
_CHOICES = {"idle": 2.0, "walk": 3.0, "jog": 1.0, "run": 0.7, "turn_in_place": 1.0, "walk_curve": 1.5,
            "side_step": 0.7, "walk_backward": 0.6, "jump": 0.5, "squat": 0.5, "wave": 0.8,
            "bend_pick_up": 0.6, "kick": 0.4, "punch": 0.5, "arm_stretch": 0.5}


def heading_of(pose0: np.ndarray) -> float:
    """Yaw (our heading convention) of a root axis-angle (3,): where the body's +z points in the xy plane."""
    f = rot.axis_angle_to_matrix(pose0) @ np.array([0.0, 0.0, 1.0])
    return float(np.arctan2(f[0], -f[1]))


def mix(rig: Rig, rng: np.random.Generator, *, fps: float, duration: float, amplitude: float, handedness: str,
        heading: float, start: np.ndarray) -> Motion:
    """A random sequence of actions lasting `duration` seconds (parameters as in `motions.make`, checked there)."""
    names = list(_CHOICES)
    p = np.array([_CHOICES[n] for n in names])
    p /= p.sum()
    T_total = int(round(duration * fps)) + 1
    pose, trans = None, None
    parts: list[str] = []
    while pose is None or len(pose) < T_total:
        name = str(rng.choice(names, p=p))
        if parts and name == parts[-1]:
            continue
        seg_dur = rng.uniform(2.5, 4.0) if name in LOCOMOTION or name == "idle" else DEFAULT_DURATION.get(name, 4.0)
        if pose is None:
            seg = plan(name, rig, rng, fps=fps, duration=float(seg_dur), speed=None, amplitude=amplitude,
                       handedness=handedness, heading=heading, start=start)
            pose, trans = seg.pose.copy(), seg.trans.copy()
        else:
            pelvis_end = trans[-1] + rig.rest_joints[0]     # smplx: pelvis = J0 + trans
            seg = plan(name, rig, rng, fps=fps, duration=float(seg_dur), speed=None, amplitude=amplitude,
                       handedness=handedness, heading=heading_of(pose[-1, 0]), start=pelvis_end[:2])
            nb = max(2, int(round(rng.uniform(0.3, 0.5) * fps)))
            w = smoothstep(np.arange(1, nb + 1) / nb)
            new_pose, new_trans = seg.pose[1:].copy(), seg.trans[1:].copy()
            nb = min(nb, len(new_pose))
            q_prev = rot.axis_angle_to_quat(pose[-1])
            q_new = rot.axis_angle_to_quat(new_pose[:nb])
            new_pose[:nb] = rot.quat_to_axis_angle(rot.slerp(q_prev[None], q_new, w[:nb, None]))
            new_trans[:nb] = (1 - w[:nb, None]) * trans[-1] + w[:nb, None] * new_trans[:nb]
            pose = np.concatenate([pose, new_pose])
            trans = np.concatenate([trans, new_trans])
        parts.append(name)
    return Motion(pose=pose[:T_total], trans=trans[:T_total], betas=rig.betas, fps=fps, name="mix:" + "+".join(parts))

