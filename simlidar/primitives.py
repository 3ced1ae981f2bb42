"""MuJoCo's curved primitives, exact: circumscribed proxy meshes plus analytic ray hits.

Embree sees each sphere, capsule, cylinder and ellipsoid as a closed triangle mesh built
*around* the true surface (every face's plane lies outside it), so any ray that meets the true
surface enters the proxy first and no ray slips past a silhouette. :func:`intersect` then gives
the ray's exact hit on the true surface in float64, the way MuJoCo's ``mj_ray`` computes it;
a ray that met the proxy but misses the true surface (the thin shell between them) is cast
again from beyond the proxy's surface (simlidar.raycast does both).

Frames: a primitive is posed in its mesh's frame by ``rotation`` (primitive -> mesh) and
``translation`` (metres). Sizes follow MJCF: sphere (r), capsule (r, half-length of the
cylinder part), cylinder (r, half-height), ellipsoid (three semi-axes); the axis is local z.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

KINDS = ("sphere", "capsule", "cylinder", "ellipsoid")
# Proxies stand this far (metres) outside the true surface on top of being circumscribed, so
# float32 rounding of their vertices (1e-7 relative) never lets a grazing ray through.
PROXY_MARGIN = 1e-4


@dataclass(frozen=True, eq=False)
class Primitive:
    """kind : one of KINDS; size : (3,) metres (MJCF's); rotation : (3, 3) primitive -> mesh
    frame; translation : (3,) metres, its centre in the mesh frame."""

    kind: str
    size: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray

    def moved(self, rotation, translation) -> "Primitive":
        """The primitive carried by x -> rotation @ x + translation."""
        r = np.asarray(rotation, dtype=np.float64)
        return Primitive(self.kind, self.size, r @ self.rotation,
                         r @ self.translation + np.asarray(translation, dtype=np.float64))


def _support(kind: str, size, normals: np.ndarray) -> np.ndarray:
    """(F,) max over the true solid of n . x, for (F, 3) unit normals, primitive frame."""
    if kind == "sphere":
        return np.full(len(normals), size[0])
    if kind == "ellipsoid":
        return np.linalg.norm(normals * np.asarray(size[:3]), axis=1)
    if kind == "capsule":
        return size[0] + size[1] * np.abs(normals[:, 2])
    return size[0] * np.hypot(normals[:, 0], normals[:, 1]) + size[1] * np.abs(normals[:, 2])


def proxy_mesh(kind: str, size, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed triangle mesh around the primitive, every face plane outside it.

    returns vertices (V, 3) float64 metres and faces (F, 3) int32, primitive frame,
    counter-clockwise seen from outside. Faces stand at most about r (1 / cos(pi / segments)
    - 1) + PROXY_MARGIN outside the surface: rays still get the exact hit from intersect().
    """
    size = np.asarray(size, dtype=np.float64)
    if kind == "sphere":
        m = trimesh.creation.uv_sphere(radius=size[0], count=[segments // 2 + 1, segments])
    elif kind == "ellipsoid":
        m = trimesh.creation.uv_sphere(radius=1.0, count=[segments // 2 + 1, segments])
        m.vertices = m.vertices * size
    elif kind == "capsule":
        m = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[segments, segments])
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=segments)
    else:
        raise ValueError(f"primitive kind {kind!r}: expected one of {', '.join(KINDS)}")
    v = np.asarray(m.vertices, np.float64)
    f = np.asarray(m.faces, np.int32)
    # Each vertex's foot on the primitive's core (centre, axis or segment), from which it is
    # pushed outward until every face plane clears the solid's support in its direction.
    if kind in ("sphere", "ellipsoid"):
        foot = np.zeros_like(v)
    elif kind == "capsule":
        foot = np.stack([0 * v[:, 0], 0 * v[:, 0], np.clip(v[:, 2], -size[1], size[1])], axis=1)
    else:
        foot = np.stack([0 * v[:, 0], 0 * v[:, 0], v[:, 2]], axis=1)
    scale = 1.0
    for _ in range(60):
        w = foot + scale * (v - foot)
        tri = w[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(n, axis=1)
        good = length > 1e-12 * max(size.max(), 1e-9) ** 2
        n = n[good] / length[good, None]
        offset = np.einsum("ij,ij->i", n, tri[good, 0])
        ratio = float(np.max(_support(kind, size, n) / offset))
        if ratio <= 1.0 + 1e-9:
            # Circumscribed; then grown about the centre by the margin: every face's support
            # is at least the smallest one below, so each moves out by PROXY_MARGIN or more.
            smallest = {"sphere": size[0], "ellipsoid": size[:3].min(), "capsule": size[0],
                        "cylinder": min(size[0], size[1])}[kind]
            return w * (1.0 + 1e-9 + PROXY_MARGIN / smallest), f
        # Squared: faces joining a cap to the side move less than the scale (their corners
        # have different feet), so an overshoot converges in a few passes, not dozens.
        scale *= ratio * ratio
    raise AssertionError(f"proxy of {kind} {size} did not converge")  # convex: it always does


def intersect(kind: str, size, origins: np.ndarray, directions: np.ndarray):
    """Exact first hits of rays on primitives of one kind, each ray in its primitive's frame.

    size : (3,) or (N, 3) metres, one primitive or one per ray
    origins, directions : (N, 3) float64 (directions unit)
    returns t (N,) float64 metres (inf where the ray misses; hits at t > 0 only) and
    normals (N, 3) float64, unit, outward (nan where it misses)

    A cast refines a few thousand rays over a handful of kinds (and re-casts a few dozen),
    so the cost is numpy's per-call overhead, not arithmetic: each step takes every
    component, or every candidate surface of a ray, in one call. The arithmetic of each
    element is the plain formula's, operation for operation (a test holds the results equal,
    bit for bit, to that formula written term by term).
    """
    if kind not in KINDS:
        raise ValueError(f"primitive kind {kind!r}: expected one of {', '.join(KINDS)}")
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    size = np.broadcast_to(np.asarray(size, dtype=np.float64), o.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        if kind in ("sphere", "ellipsoid"):
            return _ellipsoid_hits(kind, size, o, d)
        return _round_hits(kind, size, o, d)


def _ellipsoid_hits(kind, size, o, d):
    """intersect() for spheres and ellipsoids: sum((x / axes)^2) = 1."""
    if kind == "sphere":
        r = size[:, :1]
        inv, axes2 = 1.0 / r, r * r  # (N, 1): each axis the radius
    else:
        inv, axes2 = 1.0 / size, size * size
    ok, dk = o * inv, d * inv
    dd, od, oo = dk * dk, ok * dk, ok * ok
    # The sums term by term from zero (a), zero (b) and -1 (c), as the plain formula makes them.
    a = dd[:, 0] + dd[:, 1]
    a += dd[:, 2]
    b = od[:, 0] + od[:, 1]
    b += od[:, 2]
    b += 0.0  # 0 + x: a sum of -0 terms is +0 there
    c = oo[:, 0] - 1.0
    c += oo[:, 1]
    c += oo[:, 2]
    t = _first_root(a, b, c)
    p = o + np.where(np.isfinite(t), t, np.nan)[:, None] * d  # nan normals at misses
    n = p / axes2
    return t, n / np.sqrt(np.add.reduce(n * n, axis=1, keepdims=True))  # np.linalg.norm's


def _round_hits(kind, size, o, d):
    """intersect() for capsules and cylinders: the side of the infinite cylinder kept where
    |z| <= h, and the two ends (spheres or flat caps), the nearest of the three."""
    r, h = size[:, 0], size[:, 1]
    n_rays = len(o)
    inv = 1.0 / r
    # The side: x and y of the quadric with axes (r, r, inf); z's term is zero.
    ok, dk = o[:, :2] * inv[:, None], d[:, :2] * inv[:, None]
    dd, od, oo = dk * dk, ok * dk, ok * ok
    a = dd[:, 0] + dd[:, 1]
    b = od[:, 0] + od[:, 1]
    c = oo[:, 0] - 1.0
    c += oo[:, 1]
    cand = np.empty((3, n_rays))  # side, the end at +h, the end at -h
    if kind == "capsule":
        # The spheres at the segment's ends share the side's x and y terms; row 0 (the side)
        # adds zero terms, which leave a, b + 0 and c as they are.
        dz = np.zeros((3, n_rays))
        dz[1:] = d[:, 2] * inv
        oz = np.zeros((3, n_rays))
        oz[1] = (o[:, 2] - h) * inv
        oz[2] = (o[:, 2] + h) * inv
        cand[:] = _first_root(a + dz * dz, (b + oz * dz) + 0.0, c + oz * oz)
    else:
        cand[0] = _first_root(a, b + 0.0, c)
        # The flat caps at z = +h and -h, both at once.
        zc = np.stack([h, -h])
        tc = (zc - o[:, 2]) / d[:, 2]
        px, py = o[:, 0] + tc * d[:, 0], o[:, 1] + tc * d[:, 1]
        cand[1:] = np.where((tc > 0) & (px * px + py * py <= r * r), tc, np.inf)
    z = o[:, 2] + cand[0] * d[:, 2]
    cand[0] = np.where(np.abs(z) <= h, cand[0], np.inf)
    # No candidate is nan: the first of equal ones wins, as argmin picks it.
    which = cand.argmin(axis=0)
    t = cand.min(axis=0)
    fin = np.isfinite(t)
    p = o + np.where(fin, t, np.nan)[:, None] * d
    n = np.empty((n_rays, 3))
    if kind == "capsule":
        # The side's normal is (x, y, 0) / r; an end sphere's (x, y, z -+ h) / r.
        n[:, :2] = p[:, :2] / r[:, None]
        zc = np.stack([h, h, -h])  # row 0 unused: the side's z is 0
        zc = np.take_along_axis(zc, which[None], axis=0)[0]
        n[:, 2] = np.where(which == 0, 0.0, (p[:, 2] - zc) / r)
    else:
        n[:, :2] = np.where((which == 0)[:, None], p[:, :2] / r[:, None], 0.0)
        n[:, 2] = _CAP_NORMAL_Z.take(which)
    return t, np.where(fin[:, None], n, np.nan)


# The z of a cylinder's normal on its side, its top cap and its bottom cap.
_CAP_NORMAL_Z = np.array([0.0, 1.0, -1.0])


def _first_root(a, b, c):
    """First t > 0 with a t^2 + 2 b t + c = 0 (inf where none or a <= 0), element-wise."""
    disc = b * b - a * c
    root = np.sqrt(disc)
    # The nearer root, in the form that does not cancel (b and the root of like sign).
    q = -(b + np.copysign(root, b))
    t1, t2 = q / a, c / q
    lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
    t = np.where(lo > 0, lo, np.where(hi > 0, hi, np.inf))
    # disc < 0 (or nan) already gave inf: its root is nan, and so are t1 and t2.
    return np.where(a > 0, t, np.inf)
