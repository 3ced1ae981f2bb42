"""The kinematic model the procedural motions are planned on.

A `Rig` is the SMPL joint tree with the rest joints of one body shape and three sole
points per foot (heel, ball, toe tip) read off that body's mesh, so planted feet and
pelvis height agree with the mesh the simulator will pose. Forward kinematics follow
smplx exactly: local rotations in rest-aligned axes, each joint turning its subtree about
itself.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simlidar.skeleton import JOINT_INDEX, NUM_BETAS, NUM_JOINTS, PARENTS

LEFT, RIGHT = 0, 1
HIP = (JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"])
KNEE = (JOINT_INDEX["left_knee"], JOINT_INDEX["right_knee"])
ANKLE = (JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"])
TOE = (JOINT_INDEX["left_foot"], JOINT_INDEX["right_foot"])
HEEL_PT, BALL_PT, TIP_PT = 0, 1, 2

# Sole vertices: those within this height of the lowest foot vertex at rest.
_SOLE_BAND = 0.015


@dataclass(frozen=True, eq=False)
class Rig:
    """Rest skeleton and foot sole points of one body shape, canonical frame (y up, facing +z).

    rest_joints : (24, 3) metres.
    sole        : (2, 3, 3) metres, [foot (left, right), point (heel, ball, toe tip), xyz];
                  heel and ball ride on the ankle joint, the toe tip on the foot (toe) joint.
                  All three lie on the sole plane y = sole[..., 1] at rest.
    betas       : (10,) the shape they were taken from.
    """

    rest_joints: np.ndarray
    sole: np.ndarray
    betas: np.ndarray

    @classmethod
    def from_body(cls, body=None, betas=None) -> "Rig":
        """Read the rig off a `simlidar.body.Body` (default: `load_body()`) for these betas."""
        if body is None:
            from simlidar.body import load_body
            body = load_body()
        betas = np.zeros(NUM_BETAS) if betas is None else np.asarray(betas, np.float64).reshape(-1)
        joints = np.asarray(body.rest_joints(betas), np.float64)
        verts = np.asarray(body.rest_vertices(betas), np.float64)
        labels = np.asarray(body.part_labels)
        sole = np.zeros((2, 3, 3))
        for side in (LEFT, RIGHT):
            foot = verts[np.isin(labels, (ANKLE[side], TOE[side]))]
            y0 = foot[:, 1].min()
            band = foot[foot[:, 1] < y0 + _SOLE_BAND]
            back = band[band[:, 2] < band[:, 2].min() + 0.02]
            front = band[band[:, 2] > band[:, 2].max() - 0.02]
            sole[side, HEEL_PT] = (back[:, 0].mean(), y0, back[:, 2].min() + 0.01)
            sole[side, BALL_PT] = (joints[TOE[side], 0], y0, joints[TOE[side], 2])
            sole[side, TIP_PT] = (front[:, 0].mean(), y0, front[:, 2].max() - 0.01)
        return cls(rest_joints=joints, sole=sole, betas=betas)

    # ------------------------------------------------------------------ geometry
    @property
    def offsets(self) -> np.ndarray:
        """(24, 3) each joint's rest offset from its parent (the root's is its position)."""
        off = self.rest_joints.copy()
        off[1:] -= self.rest_joints[PARENTS[1:]]
        return off

    @property
    def pelvis_height(self) -> float:
        """Metres from the sole plane up to the pelvis joint at rest."""
        return float(self.rest_joints[0, 1] - self.sole[:, :, 1].min())

    def leg_lengths(self, side: int) -> tuple[float, float]:
        """(thigh, shank) metres: hip-knee and knee-ankle distances."""
        j = self.rest_joints
        return (float(np.linalg.norm(j[KNEE[side]] - j[HIP[side]])),
                float(np.linalg.norm(j[ANKLE[side]] - j[KNEE[side]])))

    # ------------------------------------------------------------------ kinematics
    def forward(self, rotmats: np.ndarray, pelvis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics.

        rotmats : (T, 24, 3, 3) local rotations (joint 0: the global orientation).
        pelvis  : (T, 3) world position of the pelvis joint, or None for the origin.
        Returns positions (T, 24, 3) and global rotations (T, 24, 3, 3).
        """
        T = rotmats.shape[0]
        off = self.offsets
        glob = np.empty_like(rotmats)
        pos = np.empty((T, NUM_JOINTS, 3))
        glob[:, 0] = rotmats[:, 0]
        pos[:, 0] = 0.0 if pelvis is None else pelvis
        for j in range(1, NUM_JOINTS):
            p = PARENTS[j]
            glob[:, j] = glob[:, p] @ rotmats[:, j]
            pos[:, j] = pos[:, p] + glob[:, p] @ off[j]
        return pos, glob

    def sole_points(self, pos: np.ndarray, glob: np.ndarray) -> np.ndarray:
        """(T, 2, 3, 3) world heel, ball and toe-tip points of both feet from `forward`'s output."""
        out = np.empty((pos.shape[0], 2, 3, 3))
        for side in (LEFT, RIGHT):
            for k, joint in ((HEEL_PT, ANKLE[side]), (BALL_PT, ANKLE[side]), (TIP_PT, TOE[side])):
                local = self.sole[side, k] - self.rest_joints[joint]
                out[:, side, k] = pos[:, joint] + glob[:, joint] @ local
        return out
