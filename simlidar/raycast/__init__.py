"""Embree ray casting: labelled triangle meshes, static and dynamic scenes, regions of interest.

The package, one concept a module (the names are re-exported here, so ``simlidar.raycast.X``
keeps working):

- ``mesh``: :class:`Mesh` (triangles plus one label row per triangle: instance, semantic
  class, body part, geom id, material; plain data) and :class:`EmbreeMesh` (a Mesh built into
  its own Embree scene, placed by a rigid pose that moves for free). A scene's fixed geometry
  is one EmbreeMesh at the identity pose, built once per sequence.
- ``casting``: :func:`cast`, the nearest hits (:class:`Hits`) of rays against a static scene
  and any number of dynamic meshes (EmbreeMesh or Mesh, the latter built on the fly), split
  over threads, each dynamic mesh cast only with the rays that enter its box.
- ``moving``: :class:`MovingMesh`, a rigid mesh posed per ray (a car seen by each ray where
  it was when the ray fired).
- ``static_hits``: :class:`StaticHitCache`, a still sensor's static-scene hits cast once and
  reused across sweeps, with the same result as a full cast.
- ``roi``: :func:`angular_box` and :class:`RoiSelector`, the rays of a sensor's fixed direction
  set that point into target boxes (people's AABBs) plus a margin; the capture casts those;
  :func:`cones_near_boxes`, the beams whose divergence cone may meet a box.
- ``embree_direct``: Embree 4 driven through ctypes for meshes rebuilt every frame (people),
  a low-quality BVH built in 2-3 ms.

Ranges are in metres along unit directions. Embree works in float32, so ranges agree with
float64 ray casting to about 1e-7 relative (see tests/simlidar/test_raycast.py, checked
against MuJoCo's ``mj_multiRay``).
"""
from __future__ import annotations

from simlidar.raycast.casting import Hits, cast
# (_build_embree: tests and benchmarks/raycast_bench.py time and compare its two routes)
from simlidar.raycast.mesh import DEFAULT_MATERIAL, EmbreeMesh, Mesh, _build_embree  # noqa: F401
from simlidar.raycast.moving import MovingMesh
from simlidar.raycast.roi import RoiSelector, angular_box, cones_near_boxes
from simlidar.raycast.static_hits import StaticHitCache

__all__ = ["DEFAULT_MATERIAL", "EmbreeMesh", "Hits", "Mesh", "MovingMesh", "RoiSelector", "StaticHitCache",
           "angular_box", "cast", "cones_near_boxes"]
