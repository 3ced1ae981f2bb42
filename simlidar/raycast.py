"""Embree ray casting through embreex: labelled triangle meshes, static and dynamic scenes.

The pieces:

- :class:`Mesh`: triangles plus one label row per triangle (instance, semantic class, body
  part, geom id, material). Plain data, no Embree.
- :class:`EmbreeMesh`: a Mesh built into its own committed Embree scene, optionally placed by
  a rigid pose (``rotation``, ``translation``: local -> world). Moving the pose is free
  (:meth:`EmbreeMesh.moved`): rays are taken into the mesh's frame instead of rebuilding it,
  which is how rigid bodies (cars, balls) cost nothing per frame. :class:`StaticScene` is an
  EmbreeMesh built once for the world.
- :func:`cast`: nearest hits of rays against a static scene and any number of dynamic meshes
  (EmbreeMesh or Mesh, the latter built on the fly). Rays are split over threads (embreex
  releases the GIL in ``run()``); each dynamic mesh is cast only with the rays that enter its
  bounding box, and only up to the nearest hit found so far.
- :class:`RoiSelector` / :func:`cast_roi`: region-of-interest casting for a sensor at one
  origin: only the rays whose azimuth/elevation fall in the angular box of target boxes
  (people's AABBs) plus a margin.

Ranges are in metres along unit directions. Embree works in float32, so ranges agree with
float64 ray casting to about 1e-7 relative (see tests/simlidar/test_raycast.py, checked
against MuJoCo's ``mj_multiRay``).
"""
from __future__ import annotations

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from embreex import mesh_construction as _emc
from embreex import rtcore_scene as _ers

from simlidar import embree_direct as _embree_direct
from simlidar import primitives as _primitives
from simlidar.labels import NO_HIT, NO_PART, Semantic

# Below this many rays a thread's start-up costs more than its share of the work.
_MIN_RAYS_PER_THREAD = 2048
# Chunks per thread: a few, so a thread that drew the rays of a dense region does not
# leave the others idle.
_CHUNKS_PER_THREAD = 2
# Embree's tfar for "no limit"; float32 max would overflow in its internal arithmetic.
# Directions already unit to this (squared-norm) tolerance are not renormalised: float32 unit
# vectors from the sensor catalog pass.
_UNIT_TOLERANCE = 1e-6
# Stand-in for a zero direction component in the slab test (1 / 0 would give 0 * inf).
_TINY = 1e-30
# Angular slack of the culling selection: float rounding of the box's angles, not a margin.
_CULL_MARGIN = 1e-6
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
        return Mesh(v, self.faces, self.instance, self.semantic, self.part, self.geom,
                    self.material, self.material_names)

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
                      {}, mesh.vertices.min(axis=0), mesh.vertices.max(axis=0))
        self._built = _built
        self.scene, self._normal_cache, self.lo, self.hi = _built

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
        """(2, 3) float64, metres: the world AABB (min, max) of the posed mesh."""
        if self.scene is None:  # empty: a box that holds nothing
            return np.stack([self.lo, self.hi])
        corners = np.array(np.meshgrid(*zip(self.lo, self.hi), indexing="ij")).reshape(3, -1).T
        w = corners @ self.rotation.T + self.translation
        return np.stack([w.min(0), w.max(0)])

    def to_local(self, origins, directions):
        """Rays world -> local frame: origins (3,) or (R, 3), directions (R, 3) stay unit."""
        if self.identity:
            return origins, directions
        return ((origins - self.translation) @ self.rotation,
                (directions @ self.rotation.astype(directions.dtype)))


class StaticScene(EmbreeMesh):
    """The world's fixed geometry, built once per sequence (identity pose)."""

    def __init__(self, mesh: Mesh):
        super().__init__(mesh)


@dataclass
class Hits:
    """Nearest hits of R rays.

    Attributes
    ----------
    range : (R,) float32, metres along the unit direction; inf where nothing was hit
    point : (R, 3) float64, metres, world; nan where nothing was hit (computed on first use
        from ``origins`` and ``directions``: a capture never asks, and for 655k sub-rays a
        frame it cost tens of milliseconds)
    normal : (R, 3) float32, unit, world, facing the ray (dot(normal, direction) <= 0); nan
        where nothing was hit
    incidence : (R,) float32, radians in [0, pi/2]: angle between the ray and the normal; nan
        where nothing was hit
    instance : (R,) int32, instance id (simlidar.labels), NO_HIT where nothing was hit
    semantic : (R,) int16, Semantic class, UNLABELLED where nothing was hit
    part : (R,) int16, body part, NO_PART where not a person
    geom : (R,) int32, MuJoCo geom id, -1 where not a geom
    material : (R,) int16, index into ``material_names``, -1 where nothing was hit
    material_names : tuple of str
    source : (R,) int16, -1 no hit, 0 the static scene, k >= 1 the k-th dynamic mesh
    triangle : (R,) int32, triangle index inside its source mesh, -1 where nothing was hit
    """

    range: np.ndarray
    normal: np.ndarray
    incidence: np.ndarray
    instance: np.ndarray
    semantic: np.ndarray
    part: np.ndarray
    geom: np.ndarray
    material: np.ndarray
    material_names: tuple[str, ...]
    source: np.ndarray
    triangle: np.ndarray
    origins: np.ndarray | None = field(default=None, repr=False)  # (3,) or (R, 3) metres
    directions: np.ndarray | None = field(default=None, repr=False)  # (R, 3) unit
    _point: np.ndarray | None = field(default=None, repr=False)

    @property
    def point(self) -> np.ndarray:
        """(R, 3) float64 metres, world; nan where nothing was hit."""
        if self._point is None:
            self._point = self.origins + np.where(self.hit, self.range, np.float32(np.nan))[:, None].astype(
                np.float64) * self.directions
        return self._point

    @property
    def hit(self) -> np.ndarray:
        """(R,) bool, True where something was hit within range."""
        return self.source >= 0

    def __len__(self) -> int:
        return len(self.range)

    def take(self, index) -> "Hits":
        """The hits of a subset of rays (index: (K,) int or (R,) bool)."""
        keys = ("range", "normal", "incidence", "instance", "semantic", "part",
                "geom", "material", "source", "triangle")
        return Hits(**{k: getattr(self, k)[index] for k in keys},
                    material_names=self.material_names, _point=self.point[index])


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(threads: int) -> ThreadPoolExecutor:
    if threads not in _POOLS:
        _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="simlidar-ray")
    return _POOLS[threads]


def _run(scene, origins32, directions32, tfar32, threads: int):
    """embreex run() over chunks in threads; returns (tfar (R,) float32, prim (R,) int32).

    origins32 may be (3,) (one origin for all rays) or (R, 3); tfar32 (R,) is overwritten.
    """
    n = len(directions32)
    if origins32.ndim == 1:
        origins32 = np.broadcast_to(origins32, directions32.shape)
    chunks = max(1, min(threads * _CHUNKS_PER_THREAD, n // _MIN_RAYS_PER_THREAD))
    if threads <= 1 or chunks <= 1:
        out = scene.run(origins32, directions32, dists=tfar32, output=1)
        return out["tfar"], out["primID"]
    bounds = np.linspace(0, n, chunks + 1).astype(int)
    prim = np.empty(n, np.int32)

    def work(k):
        a, b = bounds[k], bounds[k + 1]
        out = scene.run(origins32[a:b], directions32[a:b], dists=tfar32[a:b], output=1)
        tfar32[a:b] = out["tfar"]
        prim[a:b] = out["primID"]

    list(_pool(threads).map(work, range(chunks)))
    return tfar32, prim


def _slab_enter(origins, directions, lo, hi):
    """Entry distance (R,) of rays into the box [lo, hi] (inf where they miss it).

    origins : (3,) or (R, 3); directions : (R, 3) unit
    """
    o = np.broadcast_to(origins, directions.shape)
    tmin = np.zeros(len(directions), np.float64)
    tmax = np.full(len(directions), np.inf)
    for k in range(3):
        dk = directions[:, k].astype(np.float64)
        # A zero component would give 0 * inf; a tiny one keeps the slab test's answer.
        dk = np.where(dk == 0.0, _TINY, dk)
        t0 = (lo[k] - o[:, k]) / dk
        t1 = (hi[k] - o[:, k]) / dk
        np.maximum(tmin, np.minimum(t0, t1), out=tmin)
        np.minimum(tmax, np.maximum(t0, t1), out=tmax)
    return np.where(tmax >= tmin, tmin, np.inf)


def _check_rays(origins, directions):
    d = np.asarray(directions)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must be (R, 3), got {d.shape}")
    o = np.asarray(origins, dtype=np.float64)
    if o.shape != (3,) and o.shape != d.shape:
        raise ValueError(f"origins must be (3,) or (R, 3) with R = {len(d)}, got {o.shape}")
    n2 = np.einsum("ij,ij->i", d, d)
    if not (np.all(n2 > 0) and np.all(np.isfinite(n2)) and np.all(np.isfinite(o))):
        raise ValueError("directions must be finite and non-zero, origins finite")
    # A unit direction makes Embree's t a distance in metres.
    if len(d) and np.abs(n2 - 1.0).max() > _UNIT_TOLERANCE:
        d = d / np.sqrt(n2)[:, None]
    return o, np.ascontiguousarray(d, dtype=np.float32), d


def cast(origins, directions, max_range: float, static: StaticScene | None = None,
         dynamic=(), threads: int | None = None, roi: "RoiSelector | None" = None,
         roi_rotation=None) -> Hits:
    """Nearest hits of rays against a static scene and dynamic meshes.

    Parameters
    ----------
    origins : (3,) or (R, 3) float, metres, world
    directions : (R, 3) float, world; normalised here when not unit already
    max_range : float, metres; hits at or beyond it are misses
    static : StaticScene or None
    dynamic : sequence of EmbreeMesh or Mesh (a Mesh is built for this call only)
    threads : int or None, threads splitting the rays; default os.cpu_count()
    roi : RoiSelector or None, made from these directions expressed in the frame that
        ``roi_rotation`` maps to the world (identity: the world directions themselves); with
        one origin it picks the rays that can reach each dynamic mesh without touching the
        others (otherwise a box test over all rays, ~1 ms per mesh per 100k rays)
    roi_rotation : (3, 3) float or None, the selector's frame -> world (the sensor rotation)

    Returns
    -------
    Hits, one entry per ray; the nearest of all sources wins (the static scene on a tie).
    """
    if not max_range > 0:
        raise ValueError(f"max_range must be > 0, got {max_range}")
    threads = int(os.cpu_count() or 1) if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    o, d32, d_in = _check_rays(origins, directions)
    if roi is not None and (roi.count != len(d32) or o.ndim != 1):
        raise ValueError(f"roi must be made from these {len(d32)} directions and used with one "
                         f"origin (3,); got a selector of {roi.count} rays, origins {o.shape}")
    dynamic = list(dynamic or ())
    targets = ([static] if static is not None else []) + [
        t if isinstance(t, EmbreeMesh) else EmbreeMesh(t, deforming=True) for t in dynamic]
    sources = ([0] if static is not None else []) + list(range(1, len(dynamic) + 1))
    best = np.full(len(d32), np.float32(max_range), np.float32)
    best, src, prim = _nearest(o, d32, best, targets, sources, threads, roi, roi_rotation)
    override = None
    if any(t.mesh.primitives for t in targets):
        best, src, prim, override = _exact_primitives(o, d32, best, src, prim, targets, sources,
                                                      max_range, threads, d_in)
    return _gather(o, d32, best, src, prim, targets, sources, threads, override)


def _nearest(o, d32, best, targets, sources, threads, roi=None, roi_rotation=None):
    """The nearest triangle hit of each ray over all targets, within best (R,) float32.

    returns best (R,) float32 metres, src (R,) int16 (-1: none), prim (R,) int32 triangle
    """
    n = len(d32)
    single = o.ndim == 1
    src = np.full(n, -1, np.int16)
    prim = np.full(n, -1, np.int32)
    o32 = o.astype(np.float32)
    for k, target in zip(sources, targets):
        if n == 0:
            break
        if target.scene is None:  # no triangles
            continue
        if k == 0 and target.identity:
            # The first source: its answer is the answer so far, no merging needed.
            best, prim = _run(target.scene, o32, d32, best, threads)
            src = np.where(prim >= 0, np.int16(0), np.int16(-1))
            continue
        if roi is not None:
            cand = roi.select(o, target.world_bounds(), _CULL_MARGIN, rotation=roi_rotation)
        else:
            cand = None
        # Only rays entering the mesh's box before the nearest hit so far can change.
        lo_o, lo_d = target.to_local(o if single else (o if cand is None else o[cand]),
                                     d32 if cand is None else d32[cand])
        enter = _slab_enter(lo_o, lo_d, target.lo, target.hi)
        keep = np.flatnonzero(enter < (best if cand is None else best[cand]))
        if len(keep) == 0:
            continue
        sel = keep if cand is None else cand[keep]
        lo_o = lo_o if lo_o.ndim == 1 else lo_o[keep]
        tfar, p = _run(target.scene, np.ascontiguousarray(lo_o, np.float32),
                       np.ascontiguousarray(lo_d[keep], np.float32), best[sel], threads)
        won = (p >= 0) & (tfar < best[sel])
        idx = sel[won]
        best[idx], src[idx], prim[idx] = tfar[won], k, p[won]
    return best, src, prim


# Re-casts of rays that entered a primitive's proxy but miss the primitive: each one passes
# a proxy's front or back face, so a handful suffice even behind a row of primitives.
_MAX_PROXY_PASSES = 8


_PRIMITIVE_TABLES: dict[int, tuple] = {}


def _primitive_table(mesh: Mesh) -> dict:
    """The mesh's primitives as arrays (kind index, size, rotation, translation), made once."""
    hit = _PRIMITIVE_TABLES.get(id(mesh))
    if hit is not None and hit[0]() is mesh:
        return hit[1]
    p = mesh.primitives
    table = {"kind": np.array([_primitives.KINDS.index(x.kind) for x in p], np.int64),
             "size": np.array([np.asarray(x.size, float)[:3] for x in p]).reshape(-1, 3),
             "rotation": np.array([x.rotation for x in p], float).reshape(-1, 3, 3),
             "translation": np.array([x.translation for x in p], float).reshape(-1, 3)}
    _PRIMITIVE_TABLES[id(mesh)] = (weakref.ref(mesh, lambda _r, k=id(mesh): _PRIMITIVE_TABLES.pop(k, None)),
                                   table)
    return table


def _exact_primitives(o, d32, best, src, prim, targets, sources, max_range, threads, d_in=None):
    """Replace proxy hits by the exact hits of their primitives (simlidar.primitives).

    A ray that met a proxy but misses its primitive (the thin shell between them) is cast
    again from just beyond the proxy's surface, as often as it takes. d_in : (R, 3) the
    caller's directions (unit), whose float64 precision the analytic hits use where given:
    near a silhouette the hit moves by sqrt(r * offset), so float32 rounding would show.
    returns best, src, prim and the override (rays (K,), world normals (K, 3) float32) of
    the normals of the rays that hit a primitive
    """
    single = o.ndim == 1
    start = {}  # ray -> metres along it where its current cast began (re-cast rays only)
    pending = None  # None: every ray (the first pass)
    over_rays, over_normals = [], []
    for _ in range(_MAX_PROXY_PASSES):
        recast = []
        for k, t in zip(sources, targets):
            m = t.mesh
            if not m.primitives:
                continue
            rays = np.flatnonzero(src == k) if pending is None else pending[src[pending] == k]
            pid = m.primitive.take(prim.take(rays))
            on_proxy = pid >= 0
            rays, pid = rays[on_proxy], pid[on_proxy]
            if len(rays) == 0:
                continue
            s0 = (np.array([start.get(int(r), 0.0) for r in rays]) if start
                  else np.zeros(len(rays)))
            d = (d_in if d_in is not None and d_in.dtype == np.float64 else d32)[rays].astype(np.float64)
            lo_o, lo_d = t.to_local((o if single else o[rays]) + s0[:, None] * d, d)
            # One batch per kind: every ray taken into its own primitive's frame at once.
            table = _primitive_table(m)
            kinds = table["kind"].take(pid)
            for kind_id in np.unique(kinds):
                grp = np.flatnonzero(kinds == kind_id)
                q = pid[grp]
                rot_q = table["rotation"][q]  # (G, 3, 3) primitive -> mesh
                po = np.einsum("gij,gi->gj", rot_q, lo_o[grp] - table["translation"][q])
                pd = np.einsum("gij,gi->gj", rot_q, lo_d[grp])
                th, nrm = _primitives.intersect(_primitives.KINDS[kind_id], table["size"][q], po, pd)
                total = s0[grp] + th
                hit = total < max_range
                r = rays[grp]
                best[r[hit]] = total[hit]
                world_n = np.einsum("gij,gj->gi", rot_q[hit], nrm[hit])
                over_rays.append(r[hit])
                over_normals.append(world_n if t.identity else world_n @ t.rotation.T)
                recast.append(r[~hit])
        recast = np.concatenate(recast) if recast else np.zeros(0, np.intp)
        if len(recast) == 0:
            break
        # Beyond the proxy face just hit: float32 hits are good to ~1e-7 of the range.
        b = best[recast].astype(np.float64)
        s_new = b + 1e-4 + 1e-6 * b
        start.update(zip(recast.tolist(), s_new.tolist()))
        d = d32[recast]
        o2 = (o if single else o[recast]) + s_new[:, None] * d
        b2 = np.maximum(max_range - s_new, 1e-6).astype(np.float32)
        b2, s2, p2 = _nearest(o2, np.ascontiguousarray(d), b2, targets, sources, threads)
        best[recast] = np.where(s2 >= 0, s_new + b2, max_range)
        src[recast], prim[recast] = s2, p2
        pending = recast
    # (Rays still on a proxy after every pass, never seen, keep that proxy hit.)
    override = None
    if over_rays:
        override = (np.concatenate(over_rays), np.concatenate(over_normals).astype(np.float32))
    return best, src, prim, override


def _gather(origins, d32, best, src, prim, targets, sources, threads=1, override=None) -> Hits:
    """Labels, points, facing normals and incidence of the nearest hits.

    override : None or (rays (K,), normals (K, 3) world) taking the place of those rays'
        triangle normals (exact primitives)

    Each source's labels are taken for the rays it won only: no table of every triangle of
    every source (the static scene alone has tens of thousands) is assembled per call.
    """
    n = len(best)
    names: list[str] = []
    for t in targets:
        names += [m for m in t.mesh.material_names if m not in names]
    normal = np.full((n, 3), np.nan, np.float32)
    labels = {"instance": np.full(n, NO_HIT, np.int32), "semantic": np.full(n, int(Semantic.UNLABELLED), np.int16),
              "part": np.full(n, NO_PART, np.int16), "geom": np.full(n, -1, np.int32),
              "material": np.full(n, -1, np.int16)}
    for k, t in zip(sources, targets):
        rays = np.flatnonzero(src == k)
        if len(rays) == 0:
            continue
        tri = prim[rays]
        m = t.mesh
        nrm = t.normals_of(tri)
        normal[rays] = nrm if t.identity else nrm @ t.rotation.T.astype(np.float32)
        for key in ("instance", "semantic", "part", "geom"):
            labels[key][rays] = getattr(m, key)[tri]
        remap = np.array([names.index(x) for x in m.material_names], np.int16)
        labels["material"][rays] = remap[m.material[tri]]
    if override is not None:
        normal[override[0]] = override[1]
    hit = src >= 0
    rng = np.where(hit, best, np.float32(np.inf)).astype(np.float32)
    cos = np.einsum("ij,ij->i", normal, d32)
    # Face the ray: Embree hits both sides, the label of a surface does not depend on it.
    np.negative(normal, out=normal, where=(cos > 0)[:, None])
    incidence = np.arccos(np.minimum(np.abs(cos), np.float32(1.0))).astype(np.float32)
    return Hits(rng, normal, incidence, labels["instance"], labels["semantic"], labels["part"],
                labels["geom"], labels["material"], tuple(names or [DEFAULT_MATERIAL]), src, prim,
                origins=origins, directions=d32)


def _azimuth_elevation(directions):
    d = np.asarray(directions, dtype=np.float64)
    return (np.arctan2(d[:, 1], d[:, 0]),
            np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def angular_box(origin, box, margin: float = 0.0):
    """The azimuth/elevation interval that holds every direction from origin into box.

    Parameters
    ----------
    origin : (3,) float, metres, world
    box : (2, 3) float, metres, world AABB (min corner, max corner)
    margin : float, radians, added on every side

    Returns
    -------
    (az_centre, az_half, el_lo, el_hi) : floats, radians; az_half >= pi means every azimuth
    (the origin is above or below the box, or inside it).
    """
    o = np.asarray(origin, dtype=np.float64)
    lo, hi = np.asarray(box, dtype=np.float64) - o
    # Horizontal distances from the origin to the box's footprint: nearest and farthest.
    near = np.hypot(np.clip(0.0, lo[0], hi[0]), np.clip(0.0, lo[1], hi[1]))
    far = np.hypot(max(abs(lo[0]), abs(hi[0])), max(abs(lo[1]), abs(hi[1])))
    el_hi = np.arctan2(hi[2], near if hi[2] > 0 else far)
    el_lo = np.arctan2(lo[2], near if lo[2] < 0 else far)
    if near == 0.0:
        return 0.0, np.pi, el_lo - margin, el_hi + margin
    # The footprint is a rectangle off the origin: its azimuths span those of its corners.
    cx = np.array([lo[0], hi[0], lo[0], hi[0]])
    cy = np.array([lo[1], lo[1], hi[1], hi[1]])
    centre = np.arctan2(0.5 * (lo[1] + hi[1]), 0.5 * (lo[0] + hi[0]))
    rel = _wrap(np.arctan2(cy, cx) - centre)
    az_lo, az_hi = rel.min(), rel.max()
    mid = centre + 0.5 * (az_lo + az_hi)
    return float(_wrap(mid)), float(0.5 * (az_hi - az_lo) + margin), float(el_lo - margin), \
        float(el_hi + margin)


class RoiSelector:
    """Picks the rays of a fixed direction set that point into target boxes.

    The directions' azimuths are sorted once, so a selection is two binary searches and an
    elevation test on the few rays in the azimuth interval.

    Parameters
    ----------
    directions : (R, 3) float, world (the sensor's rotation applied), any length
    """

    def __init__(self, directions):
        d = np.asarray(directions, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"directions must be (R, 3), got {d.shape}")
        az, el = _azimuth_elevation(d)
        self.order = np.argsort(az, kind="stable")
        self.az_sorted = az[self.order]
        self.el = el
        self.count = len(d)

    def select(self, origin, boxes, margin: float = np.radians(1.0), rotation=None) -> np.ndarray:
        """Indices (K,) int64, ascending, of the rays pointing into any box (plus margin).

        Parameters
        ----------
        origin : (3,) float, metres, world: the sensor's origin for these rays
        boxes : (B, 2, 3) or (2, 3) float, metres, world AABBs (min, max)
        margin : float, radians
        rotation : (3, 3) float or None, the selector directions' frame -> world (a sensor
            rotation); the boxes are then taken into that frame (the box around their
            rotated corners, which holds them)
        """
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, 3)
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        origin = np.asarray(origin, dtype=np.float64)
        if rotation is not None:
            r = np.asarray(rotation, dtype=np.float64)
            corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(-1, 3)
            local = (boxes[:, corners, [0, 1, 2]] - origin) @ r  # (B, 8, 3) in the sensor frame
            boxes = np.stack([local.min(1), local.max(1)], axis=1)
            origin = np.zeros(3)
        picked = []
        for box in boxes:
            c, half, el_lo, el_hi = angular_box(origin, box, margin)
            if half >= np.pi:
                cand = self.order
            else:
                a, b = c - half, c + half
                spans = [(a, b)]
                if a < -np.pi:
                    spans = [(-np.pi, b), (a + 2 * np.pi, np.pi)]
                elif b > np.pi:
                    spans = [(a, np.pi), (-np.pi, b - 2 * np.pi)]
                cand = np.concatenate([
                    self.order[np.searchsorted(self.az_sorted, s, "left"):
                               np.searchsorted(self.az_sorted, e, "right")] for s, e in spans])
            el = self.el[cand]
            picked.append(cand[(el >= el_lo) & (el <= el_hi)])
        if not picked:
            return np.zeros(0, np.int64)
        return np.unique(np.concatenate(picked)).astype(np.int64)


def cast_roi(origin, directions, boxes, max_range: float, static=None, dynamic=(),
             margin: float = np.radians(1.0), threads: int | None = None,
             selector: RoiSelector | None = None, rotation=None):
    """Cast only the rays pointing into the target boxes.

    Parameters
    ----------
    origin : (3,) float, metres, world: one origin for all rays
    directions : (R, 3) float, world
    boxes : (B, 2, 3) float, world AABBs of the targets (people)
    max_range, static, dynamic, threads : as in :func:`cast`
    margin : float, radians around each box's angular extent
    selector : RoiSelector or None, reuse one made from these directions (faster), or from
        them in the frame ``rotation`` maps to the world (the sensor frame)
    rotation : (3, 3) float or None, the selector's frame -> world

    Returns
    -------
    index : (K,) int64, the selected rays
    hits : Hits of those K rays, equal to ``cast(...)`` of all rays taken at ``index``
    """
    o = np.asarray(origin, dtype=np.float64)
    if o.shape != (3,):
        raise ValueError(f"origin must be (3,) for region-of-interest casting, got {o.shape}")
    sel = selector if selector is not None else RoiSelector(directions)
    if sel.count != len(directions):
        raise ValueError(f"selector was made for {sel.count} rays, directions has {len(directions)}")
    index = sel.select(o, boxes, margin, rotation=rotation)
    d = np.asarray(directions, dtype=np.float64)[index]
    return index, cast(o, d.reshape(-1, 3), max_range, static, dynamic, threads)
