"""The SMPL kinematic tree: joint names, parents and the canonical frame.

Canonical SMPL frame: y up, the body faces +z, its left is +x, rest pose a T-pose.
"""
from __future__ import annotations

import numpy as np

NUM_JOINTS = 24
NUM_BETAS = 10

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)

# Parent of each joint; -1 for the root.
PARENTS: np.ndarray = np.array(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21],
    dtype=np.int64,
)

JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

# Swapping left and right: the joint each joint becomes in a mirror image.
MIRROR: np.ndarray = np.array(
    [JOINT_INDEX[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")]
     for n in JOINT_NAMES],
    dtype=np.int64,
)
