"""Upper-body joint rotations in anatomical terms (SMPL local axes).

SMPL's local frames at rest are the canonical axes (y up, facing +z, left +x), so:
- trunk flexion (bending forward) is +x, lateral bend to the left is -z, twist to the left is +y;
- a left arm hangs down from the T-pose by turning -90 deg about z (the right arm +90 deg),
  shoulder flexion (arm forward) is -x once it hangs, and the left elbow flexes about -y
  (the right about +y);
- hip flexion is -x, knee flexion +x, ankle dorsiflexion -x.
Every function takes angle arrays (T,) in radians and returns (T, 3, 3) rotations;
`side` is +1 for the left limb and -1 for the right one (mirror images).
"""
from __future__ import annotations

import numpy as np

from simlidar import rotations as rot
from simlidar.skeleton import JOINT_INDEX

SPINE = (JOINT_INDEX["spine1"], JOINT_INDEX["spine2"], JOINT_INDEX["spine3"])
_SPINE_SHARE = (0.3, 0.35, 0.35)
NECK, HEAD = JOINT_INDEX["neck"], JOINT_INDEX["head"]
SHOULDER = {1: JOINT_INDEX["left_shoulder"], -1: JOINT_INDEX["right_shoulder"]}
ELBOW = {1: JOINT_INDEX["left_elbow"], -1: JOINT_INDEX["right_elbow"]}
WRIST = {1: JOINT_INDEX["left_wrist"], -1: JOINT_INDEX["right_wrist"]}
COLLAR = {1: JOINT_INDEX["left_collar"], -1: JOINT_INDEX["right_collar"]}


def trunk(flex, lateral=0.0, twist=0.0) -> np.ndarray:
    """Rotation of the whole trunk (flex forward, bend left, twist left), radians."""
    flex, lateral, twist = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (flex, lateral, twist)))
    return rot.rot_y(twist) @ rot.rot_z(-lateral) @ rot.rot_x(flex)


def set_spine(local: np.ndarray, flex, lateral=0.0, twist=0.0, head_flex=0.0, head_twist=0.0) -> None:
    """Share a trunk rotation over spine1..3 and set the neck/head (all (T,) radians) in `local` (T,24,3,3)."""
    for j, w in zip(SPINE, _SPINE_SHARE):
        local[:, j] = trunk(w * np.asarray(flex), w * np.asarray(lateral), w * np.asarray(twist))
    local[:, NECK] = trunk(0.5 * np.asarray(head_flex), 0.0, 0.5 * np.asarray(head_twist))
    local[:, HEAD] = trunk(0.5 * np.asarray(head_flex), 0.0, 0.5 * np.asarray(head_twist))


def set_arm(local: np.ndarray, side: int, flex, abduct, *, twist=0.0, elbow=0.0, across=0.0, wrist=0.0) -> None:
    """Set one arm's shoulder, elbow and wrist in `local` (T,24,3,3).

    flex   : shoulder flexion, raising the hanging arm forward (pi/2: pointing ahead).
    abduct : raising the hanging arm sideways (pi/2: the T-pose).
    twist  : rotation about the upper arm (negative turns the elbow's bending plane upward
             when the arm is raised sideways).
    elbow  : elbow flexion, 0 straight, > 0 bent (forearm forward of the upper arm).
    across : horizontal adduction, the raised arm swinging toward the body's midline.
    wrist  : wrist flexion.
    """
    flex, abduct, twist, elbow, across, wrist = np.broadcast_arrays(
        *(np.asarray(a, np.float64) for a in (flex, abduct, twist, elbow, across, wrist)))
    hang = rot.rot_z(-side * (np.pi / 2 - abduct))
    local[:, SHOULDER[side]] = rot.rot_y(-side * across) @ rot.rot_x(-flex) @ hang @ rot.rot_x(twist)
    local[:, ELBOW[side]] = rot.rot_y(-side * elbow)
    local[:, WRIST[side]] = rot.rot_z(-side * wrist)
