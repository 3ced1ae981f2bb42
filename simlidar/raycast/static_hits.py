"""Static-scene hits kept across frames for a sensor that stands still.

Static geometry does not move, so from a still sensor a fixed ray (a spinning sensor casts the
same directions every sweep) meets the same static surface every frame. :class:`StaticHitCache`
casts each ray against the static scene once, keeps what the static scene gave it, and from
then on casts only the dynamic geometry (movers, people) against it, within the static hit's
range. The result equals :func:`simlidar.raycast.cast` with the static scene and the dynamic
meshes, bit for bit:

- a cast meets the static scene first, and the dynamic meshes only within what that left
  (``threshold``: the first hit, on an exact primitive's proxy where it met one); the cache
  keeps exactly that and the dynamic meshes are cast as the full cast does;
- where the static scene keeps the ray, the full cast would refine the same proxy hit the
  same way: the cache keeps the refined hit and its labels;
- a ray that slipped through a proxy's shell was cast again in the full cast against all
  geometry, dynamic included: such rays (a few per sweep) take the full cast every time;
- a row is reused only when its direction equals, bit for bit, the one it was cast with.

Rows are the caller's numbering of its rays (a sweep's rays times their sub-rays); a row is
filled the first time it is cast, so a region of interest fills only its own rays.
"""
from __future__ import annotations

import numpy as np

from simlidar.raycast import casting as rc
from simlidar.raycast.mesh import EmbreeMesh

# The per-row fields a Hits carries, kept for the rays the static scene keeps.
_HIT_FIELDS = ("range", "normal", "incidence", "instance", "semantic", "part", "geom", "material",
               "source", "triangle")


class StaticHitCache:
    """The static scene's hits of up to ``rows`` rays from one origin, reused across casts.

    Parameters
    ----------
    static : EmbreeMesh, the world's fixed geometry (identity pose)
    origin : (3,) float, metres, world: the still sensor's origin
    max_range : float, metres
    rows : int, how many distinct rays the caller numbers (``cast``'s ``rows`` index them)
    """

    def __init__(self, static: EmbreeMesh, origin, max_range: float, rows: int):
        self.static = static
        self.origin = np.asarray(origin, np.float64).copy()
        self.max_range = float(max_range)
        self.known = np.zeros(rows, bool)
        self.directions = np.zeros((rows, 3))
        self.threshold = np.zeros(rows, np.float32)  # what dynamic geometry must come nearer than
        self.first_src = np.zeros(rows, np.int16)  # the static scene's first pass: 0 hit, -1 none
        self.first_prim = np.zeros(rows, np.int32)
        self.plain = np.zeros(rows, bool)  # no re-cast through a proxy's shell was needed
        self.hits: dict[str, np.ndarray] = {}
        self.material_names = tuple(static.mesh.material_names)
        self.reused = 0  # rows served from the cache, over all casts

    def _fill(self, rows, o, d32, d_in, directions, threads: int) -> None:
        """Cast rows (K,) against the static scene alone and keep what it gives."""
        best = np.full(len(d32), np.float32(self.max_range), np.float32)
        best, src, prim = rc._nearest(o, d32, best, [self.static], [0], threads)
        self.threshold[rows], self.first_src[rows], self.first_prim[rows] = best, src, prim
        override, log = None, []
        if self.static.mesh.primitives:
            best, src, prim, override = rc._exact_primitives(o, d32, best.copy(), src.copy(), prim.copy(),
                                                             [self.static], [0], self.max_range, threads,
                                                             d_in, recast_log=log)
        plain = np.ones(len(rows), bool)
        if log:
            plain[np.concatenate(log)] = False
        hits = rc._gather(o, d32, best, src, prim, [self.static], [0], threads, override)
        if not self.hits:
            self.hits = {f: np.zeros((len(self.known),) + getattr(hits, f).shape[1:], getattr(hits, f).dtype)
                         for f in _HIT_FIELDS}
        for f in _HIT_FIELDS:
            self.hits[f][rows] = getattr(hits, f)
        self.plain[rows] = plain
        self.directions[rows] = directions
        self.known[rows] = True

    def cast(self, rows, directions, dynamic=(), threads: int | None = None) -> rc.Hits:
        """``cast(origin, directions, max_range, static, dynamic, threads)``, exactly.

        rows : (R,) int, distinct, the rays' numbers in [0, rows); directions : (R, 3) float
        world, as they would be passed to cast (a row's direction must not change for its
        static hit to be reused: a changed one is cast again)
        """
        rows = np.asarray(rows, np.intp)
        threads = int(threads or 1)
        o, d32, d_in = rc._check_rays(self.origin, directions)
        d_in = np.asarray(d_in)
        directions = np.asarray(directions)
        n = len(rows)
        # A sector's rays are one run of rows: slices copy, where an index would gather.
        run = slice(int(rows[0]), int(rows[0]) + n) if n and np.array_equal(
            rows, np.arange(rows[0], rows[0] + n)) else rows
        # Bit-equal directions row by row: three column tests, where all(axis=1) over (R, 3)
        # took 4x as long (0.44 -> 0.11 ms for 10k rows).
        same = (self.directions[run] if isinstance(run, slice) else self.directions.take(run, axis=0)) == directions
        fresh = ~(self.known[run] & same[:, 0] & same[:, 1] & same[:, 2])
        if fresh.any():
            f = np.flatnonzero(fresh)
            self._fill(rows[f], o, np.ascontiguousarray(d32[f]), d_in[f], directions[f], threads)
        self.reused += int(n - fresh.sum())
        dynamic = [t if isinstance(t, EmbreeMesh) else EmbreeMesh(t, deforming=True) for t in dynamic]
        targets = [self.static] + dynamic
        sources = list(range(len(targets)))
        # A slice is a view and is copied, as it is written to; an index gathers a copy (take:
        # the same rows as [], faster for the (R, 3) normals).
        own = (lambda a: a[run].copy()) if isinstance(run, slice) else (lambda a: a.take(run, axis=0))
        # The dynamic meshes against what the static scene's first pass left, as in cast.
        best = own(self.threshold)
        src, prim = own(self.first_src), own(self.first_prim)
        if dynamic:
            best, src, prim = rc._nearest(o, d32, best, dynamic, sources[1:], threads, src=src, prim=prim)
        out = {f: own(self.hits[f]) for f in _HIT_FIELDS}
        plain = self.plain[run]
        won = np.flatnonzero((src > 0) & plain)
        if len(won):
            override = None
            # Only a ray won by a dynamic mesh with primitives has a proxy hit to refine.
            with_primitives = [k for k, t in zip(sources[1:], dynamic) if t.mesh.primitives]
            if with_primitives and np.isin(src[won], with_primitives).any():
                best, src, prim, override = rc._exact_primitives(o, d32, best, src, prim, targets, sources,
                                                                 self.max_range, threads, d_in, first=won)
            sub = rc._gather(o, np.ascontiguousarray(d32[won]), best[won], src[won], prim[won], targets, sources,
                             threads, _subset_override(override, won), ray_ids=won)
            for f in _HIT_FIELDS:
                out[f][won] = getattr(sub, f)
        again = np.flatnonzero(~plain)
        if len(again):
            moved = [t.take(again) if t.per_ray else t for t in dynamic]
            sub = rc.cast(self.origin, directions[again], self.max_range, self.static, moved, threads)
            for f in _HIT_FIELDS:
                out[f][again] = getattr(sub, f)
        names = list(self.material_names)
        for t in dynamic:
            names += [m for m in t.mesh.material_names if m not in names]
        return rc.Hits(out["range"], out["normal"], out["incidence"], out["instance"], out["semantic"],
                       out["part"], out["geom"], out["material"], tuple(names or [rc.DEFAULT_MATERIAL]),
                       out["source"], out["triangle"], origins=o, directions=d32)


def _subset_override(override, won):
    """An override of rays (global) taken into the subset ``won``'s positions."""
    if override is None:
        return None
    rays, normals = override
    pos = np.searchsorted(won, rays)
    inside = (pos < len(won)) & (won[np.minimum(pos, len(won) - 1)] == rays)
    return pos[inside], normals[inside]
