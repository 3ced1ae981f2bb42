"""Nearest hits of rays against a static scene and any number of dynamic meshes.

:func:`cast` splits the rays over threads, each casting and labelling its own run (embreex
releases the GIL in ``run()``, numpy on large arrays); each dynamic mesh is cast only with the
rays that enter its bounding box, and only up to the nearest hit found so far. Proxies of exact
curved primitives are replaced by the primitives' analytic hits (simlidar.primitives).
"""
from __future__ import annotations

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from simlidar import primitives as _primitives
from simlidar.labels import NO_HIT, NO_PART, Semantic
from simlidar.raycast.mesh import DEFAULT_MATERIAL, EmbreeMesh, Mesh, rows_matmul

# Below this many rays a thread's start-up costs more than its share of the work.
_MIN_RAYS_PER_THREAD = 2048
# cast() splits its rays, labelling and all, into runs of at least this many: each run pays
# a fixed cost (each dynamic mesh's culling, the labels' many steps), and on the street with
# the car and a person, 2 threads against 1 gave 0.78x at 4k rays, 0.95x at 16k, 1.12x at 32k
# and 1.30x at 64k (beside other jobs). Fewer rays split only Embree's part, as before.
_MIN_RAYS_PER_PART = 16384
# Chunks per thread: a few, so a thread that drew the rays of a dense region does not
# leave the others idle.
_CHUNKS_PER_THREAD = 2
# Directions already unit to this (squared-norm) tolerance are not renormalised: float32 unit
# vectors from the sensor catalog pass.
_UNIT_TOLERANCE = 1e-6
# Stand-in for a zero direction component in the slab test (1 / 0 would give 0 * inf).
_TINY = 1e-30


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
# A cast() from one of the pools' threads runs in that thread: waiting on its own pool could
# deadlock it. The generator forks its workers beside these idle threads only.
POOL_THREAD_PREFIX = "simlidar-ray"
# A forked child inherits the pools but not their threads: a cast there that used them would
# queue its work forever, so the child starts with none.
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_POOLS.clear)


def _pool(threads: int) -> ThreadPoolExecutor:
    if threads not in _POOLS:
        _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix=POOL_THREAD_PREFIX)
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


def _near_box(o, d32, lo, hi, best) -> np.ndarray:
    """Indices (K,) of the rays that may enter the world box [lo, hi] before ``best``: every
    ray whose slab entry is below best, and some more (a superset, so a slab test of just
    these gives the same rays as one of all).

    The test is against the box's circumscribed sphere, one float32 projection a ray instead
    of the slab test's six float64 divisions: a person's box takes a few hundred of a sector's
    73k sub-rays. The projection's float32 rounding (under 1e-6 of the distance) is padded
    with 1e-5 of it. o : (3,) or (R, 3) float64; d32 : (R, 3) unit float32
    """
    centre = 0.5 * (np.asarray(lo, np.float64) + np.asarray(hi, np.float64))
    radius = 0.5 * float(np.linalg.norm(np.asarray(hi, np.float64) - np.asarray(lo, np.float64))) + 1e-3
    v = centre - o
    if o.ndim == 1:
        proj = (d32 @ v.astype(np.float32)).astype(np.float64)
        vv = float(v @ v)
    else:
        proj = np.einsum("ij,ij->i", d32, v.astype(np.float32)).astype(np.float64)
        vv = np.einsum("ij,ij->i", v, v)
    slack = 1e-5 * np.sqrt(vv)
    # The sphere's entry lies at or beyond proj - radius; the box's at or beyond the sphere's.
    ok = (vv - proj * proj <= radius * radius + 2.0 * slack * np.sqrt(vv) + slack * slack)
    ok &= proj + slack + radius >= 0.0
    ok &= proj - slack - radius < best
    return np.flatnonzero(ok)


def _check_rays(origins, directions):
    d = np.asarray(directions)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must be (R, 3), got {d.shape}")
    o = np.asarray(origins, dtype=np.float64)
    if o.shape != (3,) and o.shape != d.shape:
        raise ValueError(f"origins must be (3,) or (R, 3) with R = {len(d)}, got {o.shape}")
    if d.dtype == np.float32:
        # Component by component: the float32 sums einsum makes (a test holds them equal), in
        # a third of its time, the squares in one pass. (In float64 einsum rounds otherwise,
        # so it stays.)
        sq = d * d
        n2 = sq[:, 0] + sq[:, 1]
        n2 += sq[:, 2]
    else:
        n2 = np.einsum("ij,ij->i", d, d)
    # Squared norms within the tolerance of 1 are finite and non-zero: for unit rays (every
    # sweep) their extremes answer all three checks. (x - 1 rounds monotonically, so the
    # largest |n2 - 1| is at the largest or the smallest n2; a nan stays a nan.)
    err = max(float(n2.max() - 1.0), float(1.0 - n2.min())) if len(d) else 0.0
    unit = err <= _UNIT_TOLERANCE
    if not (unit or (np.all(n2 > 0) and np.all(np.isfinite(n2)))) or not np.all(np.isfinite(o)):
        raise ValueError("directions must be finite and non-zero, origins finite")
    # A unit direction makes Embree's t a distance in metres.
    if not unit:
        d = d / np.sqrt(n2)[:, None]
    return o, np.ascontiguousarray(d, dtype=np.float32), d


def _cast_arguments(origins, directions, max_range, static, dynamic, threads):
    """``cast``'s and ``nearest``'s arguments checked and prepared: (threads, origins, float32
    unit directions, the caller's directions, targets, their source numbers)."""
    if not max_range > 0:
        raise ValueError(f"max_range must be > 0, got {max_range}")
    threads = int(os.cpu_count() or 1) if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    o, d32, d_in = _check_rays(origins, directions)
    dynamic = list(dynamic or ())
    targets = ([static] if static is not None else []) + [
        t if isinstance(t, EmbreeMesh) else EmbreeMesh(t, deforming=True) for t in dynamic]
    sources = ([0] if static is not None else []) + list(range(1, len(dynamic) + 1))
    return threads, o, d32, d_in, targets, sources


def cast(origins, directions, max_range: float, static: EmbreeMesh | None = None,
         dynamic=(), threads: int | None = None) -> Hits:
    """Nearest hits of rays against a static scene and dynamic meshes.

    Parameters
    ----------
    origins : (3,) or (R, 3) float, metres, world
    directions : (R, 3) float, world; normalised here when not unit already
    max_range : float, metres; hits at or beyond it are misses
    static : EmbreeMesh or None, the world's fixed geometry (cast first, all rays)
    dynamic : sequence of EmbreeMesh or Mesh (a Mesh is built for this call only)
    threads : int or None, threads splitting the rays; default os.cpu_count()

    Returns
    -------
    Hits, one entry per ray; the nearest of all sources wins (the static scene on a tie).
    """
    threads, o, d32, d_in, targets, sources = _cast_arguments(origins, directions, max_range, static,
                                                              dynamic, threads)
    n = len(d32)
    if threading.current_thread().name.startswith(POOL_THREAD_PREFIX):
        threads = 1
    parts = max(1, min(threads, n // _MIN_RAYS_PER_PART))
    if parts == 1:
        return _cast_part(o, d32, d_in, max_range, targets, sources, threads)
    return _cast_split(o, d32, d_in, max_range, targets, sources, threads, parts)


def _each(work, parts: int, threads: int) -> None:
    """work(k) for k in range(parts), over threads; the calling thread takes part 0 (one
    hand-over fewer)."""
    rest = [_pool(threads - 1).submit(work, k) for k in range(1, parts)]
    work(0)
    for f in rest:
        f.result()


def _cast_split(o, d32, d_in, max_range, targets, sources, threads: int, parts: int) -> Hits:
    """cast() of rays split into runs, one a thread: each thread casts its run against every
    source (and finds its rays on a proxy), then labels it into its slice of the output arrays.

    In between, the calling thread alone refines the exact primitives' hits: a few thousand
    rays of a sweep in many small numpy steps, which hold the GIL. Street, static scene and the
    car, 2 threads against 1 (25 alternated rounds, the fastest of each):
    - refined here, between the two: 1.52-1.53x;
    - refined by each thread in its own run: 1.33-1.42x (medians; they held the GIL against
      the other thread's labelling);
    - refined here while the pool labels, then the changed rays labelled again: 1.40-1.43x;
    - the calling thread's run made smaller (36 or 44 %), so that it refines its rays while the
      other thread still casts: 1.45-1.52x.
    Again with the cheaper refinement (2026-12-22, 25 rounds in one process, medians, load
    1.6-2.9): refined here 1.51x; each run refined by its own thread as soon as it is cast,
    all labelling after all runs (the refinement beside the other thread's Embree, not its
    labelling) 1.39x; that with 2 or 3 runs a thread handed out to whichever thread is free
    1.37x and 1.47x; refined here, 2 runs a thread handed out so 1.45x.
    A ray's hit and labels depend on it alone, so the split does not show in the output.
    """
    n = len(d32)
    out = _empty_hits(n)
    best = np.full(n, np.float32(max_range), np.float32)
    src, prim = out["source"], out["triangle"]
    bounds = np.linspace(0, n, parts + 1).astype(int)
    spans = [slice(bounds[k], bounds[k + 1]) for k in range(parts)]
    local = [[t.take(p) if t.per_ray else t for t in targets] for p in spans]
    refined = [(k, _primitive_table(t.mesh)["proxy"]) for k, t in zip(sources, targets) if t.mesh.primitives]
    on_proxy = [None] * parts

    def nearest(j):
        p = spans[j]
        b, s, q = _nearest(o if o.ndim == 1 else o[p], d32[p], best[p], local[j], sources, 1)
        best[p], src[p], prim[p] = b, s, q
        if refined:
            # The rays on a proxy, found here where the pass over all rays splits too.
            mask = np.zeros(len(s), bool)
            for k, proxy in refined:
                mask |= (s == k) & proxy.take(q, mode="clip")
            on_proxy[j] = np.flatnonzero(mask) + p.start

    _each(nearest, parts, threads)
    override = None
    if refined:
        best, src, prim, override = _exact_primitives(o, d32, best, src, prim, targets, sources, max_range,
                                                      1, d_in, first=np.concatenate(on_proxy))

    def gather(j):
        p = spans[j]
        ov = None
        if override is not None:
            inside = (override[0] >= p.start) & (override[0] < p.stop)
            ov = (override[0][inside] - p.start, override[1][inside])
        _gather(o if o.ndim == 1 else o[p], d32[p], best[p], src[p], prim[p], local[j], sources, 1, ov,
                out={key: a[p] for key, a in out.items()})

    _each(gather, parts, threads)
    return Hits(out["range"], out["normal"], out["incidence"], out["instance"], out["semantic"],
                out["part"], out["geom"], out["material"],
                tuple(_material_names(targets) or [DEFAULT_MATERIAL]), out["source"], out["triangle"],
                origins=o, directions=d32)


def _cast_part(o, d32, d_in, max_range, targets, sources, threads: int = 1) -> Hits:
    """cast() of rays in the calling thread, Embree's casts split over threads."""
    best, src, prim, override = _refined_nearest(o, d32, d_in, max_range, targets, sources, threads)
    return _gather(o, d32, best, src, prim, targets, sources, threads, override)


def _refined_nearest(o, d32, d_in, max_range, targets, sources, threads):
    """The nearest hits within max_range, proxies replaced by their exact primitives:
    best, src, prim and the override of _exact_primitives (None without primitives)."""
    best = np.full(len(d32), np.float32(max_range), np.float32)
    best, src, prim = _nearest(o, d32, best, targets, sources, threads)
    if not any(t.mesh.primitives for t in targets):
        return best, src, prim, None
    return _exact_primitives(o, d32, best, src, prim, targets, sources, max_range, threads, d_in)


def _nearest(o, d32, best, targets, sources, threads, ray_ids=None, src=None, prim=None):
    """The nearest triangle hit of each ray over all targets, within best (R,) float32.

    ray_ids : (R,) int or None, which rays of the outer cast these are (a MovingMesh poses
        each ray of the outer cast); src, prim : the hits so far (None: none)
    returns best (R,) float32 metres, src (R,) int16 (-1: none), prim (R,) int32 triangle
    """
    n = len(d32)
    single = o.ndim == 1
    src = np.full(n, -1, np.int16) if src is None else src
    prim = np.full(n, -1, np.int32) if prim is None else prim
    o32 = o.astype(np.float32)
    for k, target in zip(sources, targets):
        if n == 0:
            break
        if target.scene is None:  # no triangles
            continue
        if k == 0 and target.identity:
            # The first source: its answer is the answer so far, no merging needed.
            best, prim = _run(target.scene, o32, d32, best, threads)
            # 0 where hit, -1 where not: Embree's primID is -1 or >= 0, and its sign bit
            # shifted down gives just that, in a quarter of np.where's time.
            src = np.right_shift(prim, 31, out=np.empty(n, np.int16), casting="unsafe")
            continue
        if target.per_ray:
            # Only rays entering the box swept by all its poses are taken into their own
            # pose's frame; then, as below, only those entering the mesh's box there.
            wb = target.world_bounds()
            sel = _near_box(o, d32, wb[0], wb[1], best)
            sel = sel[_slab_enter(o if single else o[sel], d32[sel], wb[0], wb[1]) < best[sel]]
            if len(sel) == 0:
                continue
            lo_o, lo_d = target.to_local(o if single else o[sel], d32[sel],
                                         sel if ray_ids is None else ray_ids[sel])
            keep = np.flatnonzero(_slab_enter(lo_o, lo_d, target.lo, target.hi) < best[sel])
            sel, lo_o, lo_d = sel[keep], lo_o[keep], lo_d[keep]
        elif target.identity:
            # A person, in the world frame: the rays near its box, then those entering it.
            sel = _near_box(o, d32, target.lo, target.hi, best)
            lo_o, lo_d = o if single else o[sel], d32[sel]
            keep = np.flatnonzero(_slab_enter(lo_o, lo_d, target.lo, target.hi) < best[sel])
            sel, lo_o, lo_d = sel[keep], lo_o if single else lo_o[keep], lo_d[keep]
        else:
            # A rigid mesh (the car): only rays entering its box before the nearest hit so far
            # can change. Those near its world box's sphere first (a superset, as for a person:
            # the world box holds the mesh's box), then the slab test in its frame; the local
            # rays are the rows of a transform of all rays (rows_matmul).
            wb = target.world_bounds()
            sel = _near_box(o, d32, wb[0], wb[1], best)
            lo_o, lo_d = target.to_local(o if single else o[sel], d32[sel])
            keep = np.flatnonzero(_slab_enter(lo_o, lo_d, target.lo, target.hi) < best[sel])
            sel, lo_o, lo_d = sel[keep], lo_o if lo_o.ndim == 1 else lo_o[keep], lo_d[keep]
        if len(sel) == 0:
            continue
        tfar, p = _run(target.scene, np.ascontiguousarray(lo_o, np.float32),
                       np.ascontiguousarray(lo_d, np.float32), best[sel], threads)
        won = (p >= 0) & (tfar < best[sel])
        idx = sel[won]
        best[idx], src[idx], prim[idx] = tfar[won], k, p[won]
    return best, src, prim


# Re-casts of rays that entered a primitive's proxy but miss the primitive: each one passes
# a proxy's front or back face, so a handful suffice even behind a row of primitives.
_MAX_PROXY_PASSES = 8


_PRIMITIVE_TABLES: dict[int, tuple] = {}


def _primitive_table(mesh: Mesh) -> dict:
    """The mesh's primitives as arrays (kind index, size, rotation, translation; spheres as
    ellipsoids), and "proxy" (F + 1,) bool, whether each triangle is a primitive's proxy, and
    False last (for triangle -1, no hit, and the clipped indices of other meshes); made
    once."""
    hit = _PRIMITIVE_TABLES.get(id(mesh))
    if hit is not None and hit[0]() is mesh:
        return hit[1]
    p = mesh.primitives
    size = np.array([np.asarray(x.size, float)[:3] for x in p]).reshape(-1, 3)
    kind = np.array([_primitives.KINDS.index(x.kind) for x in p], np.int64)
    # A sphere goes with the ellipsoids, as the ellipsoid of three equal axes: intersect()
    # gives the same bits for both (a test holds them equal), one batch fewer.
    sphere = kind == _primitives.KINDS.index("sphere")
    size[sphere] = size[sphere, :1]
    kind[sphere] = _primitives.KINDS.index("ellipsoid")
    table = {"kind": kind, "size": size,
             "rotation": np.array([x.rotation for x in p], float).reshape(-1, 3, 3),
             "translation": np.array([x.translation for x in p], float).reshape(-1, 3),
             "proxy": np.append(mesh.primitive >= 0, False)}
    _PRIMITIVE_TABLES[id(mesh)] = (weakref.ref(mesh, lambda _r, k=id(mesh): _PRIMITIVE_TABLES.pop(k, None)),
                                   table)
    return table


def _exact_primitives(o, d32, best, src, prim, targets, sources, max_range, threads, d_in=None,
                      first=None, recast_log=None):
    """Replace proxy hits by the exact hits of their primitives (simlidar.primitives).

    A ray that met a proxy but misses its primitive (the thin shell between them) is cast
    again from just beyond the proxy's surface, as often as it takes. d_in : (R, 3) the
    caller's directions (unit), whose float64 precision the analytic hits use where given:
    near a silhouette the hit moves by sqrt(r * offset), so float32 rounding would show.
    first : (K,) int or None, the rays to refine (None: every ray)
    recast_log : list or None, gets the rays cast again, one array per pass
    returns best, src, prim and the override (rays (K,), world normals (K, 3) float32) of
    the normals of the rays that hit a primitive

    A sweep has a few thousand rays on proxies and a few dozen re-cast, so each pass is
    numpy's per-call overhead: the rays of a mesh go into their primitives' frames in one
    step, only the analytic hits go kind by kind (spheres with the ellipsoids). A ray's result
    does not depend on the rays that come with it (element-wise arithmetic, einsum's and
    add.reduce's three-term rows, Embree's one ray at a time: tests hold batches and single
    rays equal), so neither the batches nor the re-casts' order show in the output.
    """
    single = o.ndim == 1
    d_src = d_in if d_in is not None and d_in.dtype == np.float64 else d32
    pending = first  # None: every ray (the first pass)
    began = None  # (K,) metres along each pending ray where its current cast began; None: 0
    over_rays, over_normals = [], []
    for _ in range(_MAX_PROXY_PASSES):
        recast = []
        for k, t in zip(sources, targets):
            m = t.mesh
            if not m.primitives:
                continue
            table = _primitive_table(m)
            if pending is None:
                # The primitive of every ray's triangle in one pass (clipped: a ray won by
                # another source may index past this mesh; its source drops it). Alone, the
                # mesh's own triangles and -1 (the False row) are all there is.
                keep = (table["proxy"].take(prim) if len(targets) == 1
                        else (src == k) & table["proxy"].take(prim, mode="clip"))
                rays, s0 = np.flatnonzero(keep), None
            else:
                keep = (src.take(pending) == k) & table["proxy"].take(prim.take(pending), mode="clip")
                rays, s0 = pending[keep], None if began is None else began[keep]
            if len(rays) == 0:
                continue
            pid = m.primitive.take(prim.take(rays))
            d = d_src[rays].astype(np.float64)
            base = o if single else o[rays]
            rot = table["rotation"][pid]  # (K, 3, 3) primitive -> mesh
            if single and s0 is None and not t.per_ray and not np.signbit(o[o == 0]).any():
                # Every ray starts at the one origin, the same row in the mesh's frame: its
                # origin in each primitive's frame is made once a primitive, not once a ray.
                # (A start of 0 adds 0 * d, which turns a -0 of o into +0 or not by d's sign:
                # only an origin without -0 gives every ray the same row.)
                lo_o, _ = t.to_local(o + 0.0 * d[:1], d[:1], rays[:1])
                lo_d = t.to_local(base, d, rays)[1]
                po = np.einsum("gij,gi->gj", table["rotation"], lo_o - table["translation"]).take(pid, axis=0)
            else:
                # A start of 0 still adds 0 * d: that turns a -0 of o into +0, as it always did.
                lo_o, lo_d = t.to_local(base + (0.0 * d if s0 is None else s0[:, None] * d), d, rays)
                po = np.einsum("gij,gi->gj", rot, lo_o - table["translation"][pid])
            pd = np.einsum("gij,gi->gj", rot, lo_d)
            kinds = table["kind"].take(pid)
            counts = np.bincount(kinds, minlength=len(_primitives.KINDS))
            if np.count_nonzero(counts) == 1:
                order = None
                th, nrm = _primitives.intersect(_primitives.KINDS[kinds[0]], table["size"][pid], po, pd)
            else:
                # The rays by kind, each kind's a slice of this order.
                order = np.argsort(kinds, kind="stable")
                th, nrm = np.empty(len(rays)), np.empty((len(rays), 3))
                ends = np.cumsum(counts)
                for kind_id in np.flatnonzero(counts):
                    grp = order[ends[kind_id] - counts[kind_id]:ends[kind_id]]
                    th[grp], nrm[grp] = _primitives.intersect(_primitives.KINDS[kind_id],
                                                              table["size"][pid[grp]], po[grp], pd[grp])
            total = th if s0 is None else s0 + th  # (0 + th is th: th > 0)
            hit = total < max_range
            r = rays[hit]
            best[r] = total[hit]
            # Every row's normal, then the hits' (a row's einsum does not depend on the others).
            world_n = np.einsum("gij,gj->gi", rot, nrm)[hit]
            over_rays.append(r)
            over_normals.append(world_n if t.identity else t.normals_to_world(world_n, r)
                                if t.per_ray else rows_matmul(world_n, t.rotation.T))
            recast.append(rays[~hit])
        recast = np.concatenate(recast) if recast else np.zeros(0, np.intp)
        if len(recast) == 0:
            break
        if recast_log is not None:
            recast_log.append(recast)
        # Beyond the proxy face just hit: float32 hits are good to ~1e-7 of the range.
        b = best[recast].astype(np.float64)
        s_new = b + 1e-4 + 1e-6 * b
        d = d32[recast]
        o2 = (o if single else o[recast]) + s_new[:, None] * d
        b2 = np.maximum(max_range - s_new, 1e-6).astype(np.float32)
        b2, s2, p2 = _nearest(o2, np.ascontiguousarray(d), b2, targets, sources, threads, ray_ids=recast)
        best[recast] = np.where(s2 >= 0, s_new + b2, max_range)
        src[recast], prim[recast] = s2, p2
        pending, began = recast, s_new
    # (Rays still on a proxy after every pass, never seen, keep that proxy hit.)
    override = None
    if over_rays:
        override = (np.concatenate(over_rays), np.concatenate(over_normals).astype(np.float32))
    return best, src, prim, override


# The labels of "nothing hit": field, dtype, value.
_LABELS = (("instance", np.int32, NO_HIT), ("semantic", np.int16, int(Semantic.UNLABELLED)),
           ("part", np.int16, NO_PART), ("geom", np.int32, -1), ("material", np.int16, -1))


# A float32 normal as one item, for 1-D gathers of whole rows.
_NORMAL_ROW = np.dtype((np.void, 12))


def _label_tables(t: EmbreeMesh, remap: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Per-triangle tables of a mesh built once (the static scene), a no-hit row last: each
    label of _LABELS (F + 1,) in its Hits dtype, the material already taken into the cast's
    names by ``remap``, and "normal" (F + 1, 3) float32 local normals; made once per remap.

    One table a field: a gather writes each Hits array straight from its own table, where a
    packed (F + 1, 5) table cost a second pass to split and narrow its columns. The normals'
    table is viewed as (F + 1,) rows of 12 bytes, "normal_rows": numpy's take of a 1-D array
    beats its take along axis 0 of the (F + 1, 3) one (the same bytes).
    """
    key = ("label tables", remap)
    cache = t._normal_cache
    if key not in cache:
        m = t.mesh
        f = len(m.faces)
        tables = {}
        for name, dtype, none in _LABELS:
            col = np.empty(f + 1, dtype)
            col[:f] = np.array(remap, np.int16)[m.material] if name == "material" else getattr(m, name)
            col[f] = none
            tables[name] = col
        normals = np.empty((f + 1, 3), np.float32)
        normals[:f] = t.normals
        normals[f] = np.nan
        tables["normal"] = normals
        tables["normal_rows"] = normals.view(_NORMAL_ROW)[:, 0]
        cache[key] = tables
    return cache[key]


def _material_names(targets) -> list[str]:
    """The cast's material names: every target's, in order, each once."""
    names: list[str] = []
    for t in targets:
        names += [m for m in t.mesh.material_names if m not in names]
    return names


def _empty_hits(n: int, with_hits: bool = True) -> dict[str, np.ndarray]:
    """Uninitialised Hits arrays for n rays, by field (with_hits False: not source and
    triangle)."""
    out = {name: np.empty(n, dtype) for name, dtype, _ in _LABELS}
    out.update(range=np.empty(n, np.float32), normal=np.empty((n, 3), np.float32),
               incidence=np.empty(n, np.float32))
    if with_hits:
        out.update(source=np.empty(n, np.int16), triangle=np.empty(n, np.int32))
    return out


def _gather(origins, d32, best, src, prim, targets, sources, threads=1, override=None,
            ray_ids=None, out=None) -> Hits:
    """Labels, points, facing normals and incidence of the nearest hits.

    override : None or (rays (K,), normals (K, 3) world) taking the place of those rays'
        triangle normals (exact primitives)
    ray_ids : (R,) int or None, which rays of the outer cast these are (a MovingMesh's poses)
    out : dict or None, the Hits arrays to write (field -> (R,) or (R, 3) array, as
        _empty_hits makes them; a thread's slice of the cast's arrays); None: new ones

    The static scene, which wins most rays of a sweep, labels every ray in one gather a field
    from its tables (the no-hit row where it did not win: 131k rays' labels cost 15 ms of
    scattered writes before). Other sources' labels are written for the rays they won only.
    """
    n = len(best)
    given = out is not None
    out = out if given else _empty_hits(n, with_hits=False)
    names = _material_names(targets)
    normal = out["normal"]
    bulk = next((j for j, (k, t) in enumerate(zip(sources, targets))
                 if k == 0 and t.identity and t.scene is not None), None)
    if bulk is not None:
        t = targets[bulk]
        tables = _label_tables(t, tuple(names.index(x) for x in t.mesh.material_names))
        # intp rows: take() converts other indices to intp, once per table. Alone, the
        # scene's misses have triangle -1, which take() reads as the last row: the no-hit row.
        row = (prim.astype(np.intp) if len(targets) == 1
               else np.where(src == 0, prim, np.intp(len(t.mesh.faces))))
        for name, _, _ in _LABELS:
            tables[name].take(row, out=out[name])
        if normal.flags.c_contiguous:
            tables["normal_rows"].take(row, out=normal.view(_NORMAL_ROW)[:, 0])
        else:
            tables["normal"].take(row, axis=0, out=normal)
    else:
        normal[:] = np.nan
        for name, _, none in _LABELS:
            out[name][:] = none
    for j, (k, t) in enumerate(zip(sources, targets)):
        if j == bulk:
            continue
        rays = np.flatnonzero(src == k)
        if len(rays) == 0:
            continue
        tri = prim[rays]
        m = t.mesh
        nrm = t.normals_of(tri)
        normal[rays] = (nrm if t.identity
                        else t.normals_to_world(nrm, rays if ray_ids is None else ray_ids[rays]) if t.per_ray
                        else rows_matmul(nrm, t.rotation.T.astype(np.float32)))
        for key in ("instance", "semantic", "part", "geom"):
            out[key][rays] = getattr(m, key)[tri]
        remap = np.array([names.index(x) for x in m.material_names], np.int16)
        out["material"][rays] = remap[m.material[tri]]
    if override is not None:
        normal[override[0]] = override[1]
    hit = src >= 0
    rng = out["range"]
    rng[:] = np.inf
    np.copyto(rng, best, where=hit)
    # The dot product component by component: the same float32 sums as einsum's (a test
    # holds them equal), in a third of its time; the products in one pass over whole rows.
    prod = normal * d32
    cos = prod[:, 0] + prod[:, 1]
    cos += prod[:, 2]
    # Face the ray: Embree hits both sides, the label of a surface does not depend on it.
    flip = np.flatnonzero(cos > 0)
    normal[flip] = -normal[flip]
    np.abs(cos, out=cos)
    np.minimum(cos, np.float32(1.0), out=cos)
    np.arccos(cos, out=out["incidence"])
    if given:
        out["source"][:], out["triangle"][:] = src, prim
    else:
        out["source"], out["triangle"] = src, prim
    return Hits(rng, normal, out["incidence"], out["instance"], out["semantic"], out["part"],
                out["geom"], out["material"], tuple(names or [DEFAULT_MATERIAL]), out["source"],
                out["triangle"], origins=origins, directions=d32)


def nearest(origins, directions, max_range: float, static: EmbreeMesh | None = None,
            dynamic=(), threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which source and triangle each ray hits first: ``cast``'s ``source`` and ``triangle``
    (the same arguments, the same answer bit for bit), without its labels, normals and ranges.

    For callers that read only those two (the capture's visible-share probes: 4096 rays, where
    the labels cost a third of the cast). Returns source (R,) int16 (-1 no hit, 0 the static
    scene, k >= 1 the k-th dynamic mesh) and triangle (R,) int32 (-1 no hit).
    """
    threads, o, d32, d_in, targets, sources = _cast_arguments(origins, directions, max_range, static,
                                                              dynamic, threads)
    _, src, prim, _ = _refined_nearest(o, d32, d_in, max_range, targets, sources, threads)
    return src, prim  # cast's Hits carry these two arrays as they are
