"""Labelled triangle meshes and their Embree scenes.

- :class:`Mesh`: triangles plus one label row per triangle (instance, semantic class, body
  part, geom id, material). Plain data, no Embree.
- :class:`EmbreeMesh`: a Mesh built into its own committed Embree scene, optionally placed by
  a rigid pose (``rotation``, ``translation``: local -> world). Moving the pose is free
  (:meth:`EmbreeMesh.moved`): rays are taken into the mesh's frame instead of rebuilding it,
  which is how rigid bodies (cars, balls) cost nothing per frame. A scene's fixed geometry is
  one EmbreeMesh at the identity pose, built once.
"""
from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass, fields

import numpy as np
from embreex import mesh_construction as _emc
from embreex import rtcore_scene as _ers

from simlidar.labels import Semantic
from simlidar.raycast import embree_direct as _embree_direct

DEFAULT_MATERIAL = "default"


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangles with a label row per triangle.

    Parameters
    ----------
    vertices : (V, 3) float, metres, in the mesh's frame
    faces : (F, 3) int, vertex indices, counter-clockwise seen from outside
    instance : (F,) int32, instance id per triangle (see simlidar.labels)
    semantic : (F,) int16, Semantic class per triangle
    part : (F,) int16, body part per triangle, NO_PART where not a person
    geom : (F,) int32, MuJoCo geom id per triangle, -1 where not a geom
    material : (F,) int16, index into ``material_names``
    material_names : tuple of str
    primitive : (F,) int32, index into ``primitives`` where the triangle belongs to the proxy of
        an exact curved primitive (simlidar.primitives), -1 where the triangles are the surface
    primitives : tuple of simlidar.primitives.Primitive, posed in the mesh's frame
    """

    vertices: np.ndarray
    faces: np.ndarray
    instance: np.ndarray
    semantic: np.ndarray
    part: np.ndarray
    geom: np.ndarray
    material: np.ndarray
    material_names: tuple[str, ...] = (DEFAULT_MATERIAL,)
    primitive: np.ndarray | int = -1
    primitives: tuple = ()

    def __post_init__(self):
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int32)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must be (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"faces index vertices outside [0, {len(v)})")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        for name, dtype in (("instance", np.int32), ("semantic", np.int16), ("part", np.int16),
                            ("geom", np.int32), ("material", np.int16), ("primitive", np.int32)):
            a = np.ascontiguousarray(np.broadcast_to(getattr(self, name), (len(f),)), dtype=dtype)
            object.__setattr__(self, name, a)
        if len(f) and (self.material.min() < 0 or self.material.max() >= len(self.material_names)):
            raise ValueError(f"material indices must be in [0, {len(self.material_names)})")
        object.__setattr__(self, "primitives", tuple(self.primitives))
        if len(f) and (self.primitive.min() < -1 or self.primitive.max() >= len(self.primitives)):
            raise ValueError(f"primitive indices must be -1 or in [0, {len(self.primitives)})")

    @classmethod
    def person(cls, vertices, faces, instance: int, part, material=0,
               material_names=("skin",)) -> "Mesh":
        """A person's mesh: semantic PERSON, no geom.

        Parameters
        ----------
        vertices : (V, 3) float, metres, world frame
        faces : (F, 3) int
        instance : int, the person's instance id (simlidar.labels.person_instance)
        part : (F,) int, body part per triangle
        material : (F,) int or int, index into material_names (e.g. skin / clothing)
        """
        return cls(vertices, faces, instance, int(Semantic.PERSON), part, -1, material,
                   tuple(material_names))

    def with_vertices(self, vertices) -> "Mesh":
        """The same triangles and labels on new vertex positions (a new pose), (V, 3).

        Exact primitives do not follow an arbitrary vertex map: their proxies become plain
        triangles (``moved`` keeps them for a rigid map).
        """
        v = np.asarray(vertices)
        if v.shape != self.vertices.shape:
            raise ValueError(f"vertices must be {self.vertices.shape}, got {v.shape}")
        if self.primitives:
            return Mesh(v, self.faces, self.instance, self.semantic, self.part, self.geom,
                        self.material, self.material_names)
        # The faces and labels were checked and converted when this mesh was made (its
        # primitive column is all -1 without primitives): only the vertices are new. A person
        # is re-posed 40-60 times a sweep, and the checks took 0.3 ms of each.
        out = object.__new__(Mesh)
        for f in fields(Mesh):
            object.__setattr__(out, f.name, getattr(self, f.name))
        object.__setattr__(out, "vertices", np.ascontiguousarray(v, dtype=np.float64))
        return out

    def moved(self, rotation, translation) -> "Mesh":
        """The mesh carried by the rigid map x -> rotation @ x + translation, primitives too."""
        r = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        return Mesh(self.vertices @ r.T + t, self.faces, self.instance, self.semantic, self.part,
                    self.geom, self.material, self.material_names, self.primitive,
                    tuple(p.moved(r, t) for p in self.primitives))

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64, corner positions per triangle."""
        return self.vertices[self.faces]

    @staticmethod
    def concatenate(meshes) -> "Mesh":
        """One Mesh from many; material tables are merged by name."""
        meshes = list(meshes)
        names: list[str] = []
        for m in meshes:
            names += [n for n in m.material_names if n not in names]
        names = names or [DEFAULT_MATERIAL]
        offset, v, f, mat, prim, prims = 0, [], [], [], [], []
        for m in meshes:
            v.append(m.vertices)
            f.append(m.faces + offset)
            offset += len(m.vertices)
            remap = np.array([names.index(n) for n in m.material_names], dtype=np.int16)
            mat.append(remap[m.material])
            prim.append(np.where(m.primitive >= 0, m.primitive + len(prims), -1).astype(np.int32))
            prims += m.primitives
        cat = (lambda key, dt: np.concatenate([getattr(m, key) for m in meshes]).astype(dt)
               if meshes else np.zeros(0, dt))
        return Mesh(np.concatenate(v) if v else np.zeros((0, 3)),
                    np.concatenate(f) if f else np.zeros((0, 3), np.int32),
                    cat("instance", np.int32), cat("semantic", np.int16), cat("part", np.int16),
                    cat("geom", np.int32),
                    np.concatenate(mat) if mat else np.zeros(0, np.int16), tuple(names),
                    np.concatenate(prim) if prim else np.zeros(0, np.int32), tuple(prims))


# embreex copies a numeric index array element by element through Python indexing
# (``indices[i][0]``: a row view, then a numpy scalar, per triangle), which is most of the
# ~20 ms it takes for a 27k-triangle body. Indexing a 1-D object array of tuples returns the
# stored tuple directly and is ~3x cheaper; the tuples depend only on the faces, which a
# body keeps across frames, so they are made once per faces array and cached.
_FACE_TUPLES: dict[int, tuple] = {}
_FACE_TUPLES_LOCK = threading.Lock()


def _face_tuples(faces: np.ndarray) -> np.ndarray:
    key = id(faces)
    with _FACE_TUPLES_LOCK:
        hit = _FACE_TUPLES.get(key)
        if hit is not None and hit[0]() is faces:
            return hit[1]
    obj = np.empty(len(faces), dtype=object)
    obj[:] = [tuple(row) for row in faces.tolist()]
    with _FACE_TUPLES_LOCK:
        _FACE_TUPLES[key] = (weakref.ref(faces, lambda _r, k=key: _FACE_TUPLES.pop(k, None)), obj)
    return obj


def _build_embree(vertices: np.ndarray, faces: np.ndarray, fast: bool = True, deforming: bool = False):
    """A committed scene of one triangle mesh; vertices (V, 3), faces (F, 3).

    deforming : a mesh built for one frame only (a person): Embree is called directly on shared
        buffers with a low-quality BVH (simlidar.embree_direct), 2-3 ms instead of embreex's
        13 ms for a 27k-triangle body; embreex when that is not available.
    """
    if deforming and _embree_direct.available():
        return _embree_direct.DirectScene(vertices, faces)
    scene = _ers.EmbreeScene()
    v32 = np.ascontiguousarray(vertices, dtype=np.float32)
    if fast:
        try:
            _emc.TriangleMesh(scene, v32, _face_tuples(faces))
        except (TypeError, ValueError):  # a binding that types its buffers: the plain way
            scene = _ers.EmbreeScene()
            _emc.TriangleMesh(scene, v32, faces)
    else:
        _emc.TriangleMesh(scene, v32, faces)
    # run() commits (builds the BVH) on its first call; doing it here keeps build cost where
    # it belongs and stops two threads from committing the same scene at once.
    scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), dists=0.0)
    return scene


def column_bounds(points) -> np.ndarray:
    """(2, C): the min and max of each column of points (N, C), as ``min(0)`` and ``max(0)``
    give them (the same numbers). One column at a time: numpy reduces axis 0 of an (N, 3)
    array 3 elements per inner loop, 0.68 ms for a body's 13.7k vertices against 0.04 ms."""
    p = np.asarray(points)
    return np.array([[p[:, c].min() for c in range(p.shape[1])],
                     [p[:, c].max() for c in range(p.shape[1])]], dtype=p.dtype)


def rows_matmul(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``a @ m`` for rows a (K, C) (or one vector (C,)), with each row's result independent of
    the rows that come with it.

    numpy hands a single row to BLAS's gemv, which rounds differently from the gemm that takes
    two rows or more (a last bit, for some rows). cast() splits its rays over threads, and a
    ray's hit must not depend on which rays share its thread, so a single row goes with a copy
    of itself.
    """
    if a.ndim == 2 and len(a) == 1:
        return (np.concatenate([a, a]) @ m)[:1]
    return a @ m


def _unit_normals(vertices, faces) -> np.ndarray:
    """(F, 3) float32 unit normals of triangles (zero-area ones get a zero vector)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(length > 0, length, 1.0)).astype(np.float32)


def _as_pose(rotation, translation):
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    t = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
    if r.shape != (3, 3):
        raise ValueError(f"rotation must be (3, 3), got {r.shape}")
    if t.shape != (3,):
        raise ValueError(f"translation must be (3,), got {t.shape}")
    return r, t


class EmbreeMesh:
    """A Mesh built into its own Embree scene, placed in the world by a rigid pose.

    Parameters
    ----------
    mesh : Mesh, vertices in the local frame
    rotation : (3, 3) float or None, local -> world rotation (identity when None)
    translation : (3,) float or None, metres, local origin in the world (zero when None)
    """

    def __init__(self, mesh: Mesh, rotation=None, translation=None, *, deforming: bool = False, _built=None):
        self.mesh = mesh
        self.rotation, self.translation = _as_pose(rotation, translation)
        self.identity = bool(np.array_equal(self.rotation, np.eye(3))
                             and not self.translation.any())
        if _built is None and len(mesh.faces) == 0:
            # Nothing to hit (a scene of people only has no static geometry): no Embree scene,
            # an empty box, and cast() passes it by.
            _built = (None, {}, np.full(3, np.inf), np.full(3, -np.inf))
        elif _built is None:
            _built = (_build_embree(mesh.vertices, mesh.faces, deforming=deforming),
                      {}, *column_bounds(mesh.vertices))
        self._built = _built
        self.scene, self._normal_cache, self.lo, self.hi = _built
        self._world_box = None

    @property
    def normals(self) -> np.ndarray:
        """(F, 3) float32 unit normals of every triangle, local frame (computed once)."""
        if "all" not in self._normal_cache:
            self._normal_cache["all"] = _unit_normals(self.mesh.vertices, self.mesh.faces)
        return self._normal_cache["all"]

    def normals_of(self, triangles) -> np.ndarray:
        """(K, 3) float32 unit normals of the given triangles, local frame.

        A mesh rebuilt every frame has only a few hit triangles: those are computed, not all.
        """
        if "all" in self._normal_cache or len(triangles) > len(self.mesh.faces) // 2:
            return self.normals[triangles]
        return _unit_normals(self.mesh.vertices, self.mesh.faces[triangles])

    def moved(self, rotation, translation) -> "EmbreeMesh":
        """The same built scene under another rigid pose: no rebuild."""
        return EmbreeMesh(self.mesh, rotation, translation, _built=self._built)

    def world_bounds(self) -> np.ndarray:
        """(2, 3) float64, metres: the world AABB (min, max) of the posed mesh.

        Made once: the pose is fixed (``moved`` makes another mesh), and a cast culls each
        rigid mesh by it (50 us a call, a tenth of a 500-ray cast).
        """
        if self._world_box is None:
            if self.scene is None:  # empty: a box that holds nothing
                self._world_box = np.stack([self.lo, self.hi])
            else:
                corners = np.array(np.meshgrid(*zip(self.lo, self.hi), indexing="ij")).reshape(3, -1).T
                w = corners @ self.rotation.T + self.translation
                self._world_box = np.stack([w.min(0), w.max(0)])
        return self._world_box.copy()

    # One pose for every ray (simlidar.raycast.moving.MovingMesh: a pose per ray).
    per_ray = False

    def to_local(self, origins, directions, rays=None):
        """Rays world -> local frame: origins (3,) or (R, 3), directions (R, 3) stay unit.

        rays : (R,) int, which rays of the cast these are (only a MovingMesh uses them)
        """
        if self.identity:
            return origins, directions
        return (rows_matmul(origins - self.translation, self.rotation),
                rows_matmul(directions, self.rotation.astype(directions.dtype)))

