"""Rigid meshes that move while a sweep is cast: every ray sees the mesh at its own pose.

A spinning sensor takes a tenth of a second for a sweep; a car at 10 m/s moves a metre
meanwhile. Posing it once per sector leaves each return up to v T / (2 n) off (5.6 cm at
10 m/s with 9 sectors) and tears the car at every sector seam. A :class:`MovingMesh` keeps one
built Embree scene and a table of poses, one per firing time, and each ray of the cast it
is given to is taken into its own pose's frame (``slot``): exact for a rigid body.
"""
from __future__ import annotations

import numpy as np

from simlidar.raycast.mesh import EmbreeMesh


class MovingMesh(EmbreeMesh):
    """A rigid mesh that moves while a sweep is cast: each ray sees it at its own pose.

    A car crossing a spinning sensor's view is where it was when each ray fired, not where it
    was at one instant of the sweep. The built Embree scene is shared, as with ``moved``.

    Parameters
    ----------
    built : EmbreeMesh, the mesh and its Embree scene (its own pose is not used)
    rotations : (T, 3, 3) float, local -> world rotation of each pose
    translations : (T, 3) float, metres, local origin in the world of each pose
    slot : (R,) int, the pose of each ray of the cast this mesh is given to, in its ray order
    checked : slot is known to index the poses (an inverse of np.unique of the poses' times):
        its range is not checked again (a sector's 70k sub-rays)
    """

    per_ray = True

    def __init__(self, built: EmbreeMesh, rotations, translations, slot, checked: bool = False):
        super().__init__(built.mesh, _built=built._built)
        self.rotations = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
        self.translations = np.asarray(translations, np.float64).reshape(-1, 3)
        self.slot = np.asarray(slot, np.intp)
        if len(self.rotations) != len(self.translations) or len(self.rotations) == 0:
            raise ValueError(f"rotations {self.rotations.shape} and translations "
                             f"{self.translations.shape}: expected T >= 1 poses of each")
        if not checked and self.slot.size and (self.slot.min() < 0 or self.slot.max() >= len(self.rotations)):
            raise ValueError(f"slot must index the {len(self.rotations)} poses")
        self.identity = False
        self.rotation, self.translation = self.rotations[0], self.translations[0]
        if self.scene is None:
            self._bounds = np.stack([self.lo, self.hi])
        else:
            # The box of the mesh's own box at every pose: it holds the mesh at each.
            corners = np.array(np.meshgrid(*zip(self.lo, self.hi), indexing="ij")).reshape(3, -1).T
            w = np.einsum("tij,cj->tci", self.rotations, corners) + self.translations[:, None]
            # Each pose's box, kept for at_poses: a min of mins is the min, bit for bit.
            self._pose_boxes = np.stack([w.min(1), w.max(1)], axis=1)  # (T, 2, 3)
            self._bounds = np.stack([self._pose_boxes[:, 0].min(0), self._pose_boxes[:, 1].max(0)])

    def world_bounds(self) -> np.ndarray:
        """(2, 3) float64, metres: a world AABB holding the mesh at every pose."""
        return self._bounds.copy()

    def moved(self, rotation, translation) -> "EmbreeMesh":
        return EmbreeMesh(self.mesh, rotation, translation, _built=self._built)

    def take(self, rays) -> "MovingMesh":
        """The same mesh and poses for a subset of the cast's rays (K,) int."""
        out = MovingMesh.__new__(MovingMesh)
        out.__dict__.update(self.__dict__)
        out.slot = self.slot[rays]
        return out

    def at_poses(self, poses, slot) -> "MovingMesh":
        """``MovingMesh(built, rotations[poses], translations[poses], slot)`` without its
        work: poses (K,) int, rows of this mesh's table; slot (R,) int, each ray's index into
        poses. The box is of those poses' boxes, kept from this mesh's (bit for bit: a min of
        mins is the min).

        A sweep's movers are posed once at all its firing times and each sector takes its
        rows here, where a MovingMesh made per sector transformed its box corners again."""
        poses = np.asarray(poses, np.intp)
        if len(poses) == 0:
            raise ValueError("at_poses needs at least one pose")
        out = MovingMesh.__new__(MovingMesh)
        out.__dict__.update(self.__dict__)
        out.rotations, out.translations = self.rotations[poses], self.translations[poses]
        out.slot = np.asarray(slot, np.intp)
        out.rotation, out.translation = out.rotations[0], out.translations[0]
        if self.scene is not None:
            out._pose_boxes = self._pose_boxes[poses]
            out._bounds = np.stack([out._pose_boxes[:, 0].min(0), out._pose_boxes[:, 1].max(0)])
        return out

    def to_local(self, origins, directions, rays=None):
        """Rays world -> local frame, each by its own pose; rays (R,) int index ``slot``
        (None: all rays of the cast, in order)."""
        s = self.slot if rays is None else self.slot[rays]
        r, t = self.rotations[s], self.translations[s]
        o = np.asarray(origins, np.float64)
        lo_o = np.einsum("kji,kj->ki", r, o - t)
        lo_d = np.einsum("kji,kj->ki", r, np.asarray(directions, np.float64)).astype(directions.dtype)
        return lo_o, lo_d

    def normals_to_world(self, normals, rays) -> np.ndarray:
        """(K, 3) normals of the rays ``rays`` (K,), local -> world by each ray's pose, float64."""
        return np.einsum("kij,kj->ki", self.rotations[self.slot[rays]], np.asarray(normals, np.float64))
