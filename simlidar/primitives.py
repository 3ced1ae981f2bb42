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
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    size = np.broadcast_to(np.asarray(size, dtype=np.float64), o.shape)
    if kind in ("sphere", "ellipsoid"):
        axes = np.repeat(size[:, :1], 3, axis=1) if kind == "sphere" else size
        t = _quadric(o, d, axes)
        p = o + np.where(np.isfinite(t), t, np.nan)[:, None] * d  # nan normals at misses
        n = p / axes ** 2
        return t, n / np.linalg.norm(n, axis=1, keepdims=True)
    if kind not in ("capsule", "cylinder"):
        raise ValueError(f"primitive kind {kind!r}: expected one of {', '.join(KINDS)}")
    r, h = size[:, 0], size[:, 1]
    rr = np.stack([r, r, np.full(len(o), np.inf)], axis=1)
    # The side of the infinite cylinder, kept where |z| <= h.
    t_side = _quadric(o, d, rr)
    with np.errstate(invalid="ignore"):
        z = o[:, 2] + t_side * d[:, 2]
        t_side = np.where(np.abs(z) <= h, t_side, np.inf)
    cands = [t_side]
    for sign in (1.0, -1.0):
        zc = sign * h
        if kind == "capsule":  # the spheres at the segment's ends
            shifted = o.copy()
            shifted[:, 2] -= zc
            cands.append(_quadric(shifted, d, np.repeat(r[:, None], 3, axis=1)))
        else:  # the flat caps
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (zc - o[:, 2]) / d[:, 2]
                px, py = o[:, 0] + tc * d[:, 0], o[:, 1] + tc * d[:, 1]
                ok = (tc > 0) & (px * px + py * py <= r * r)
            cands.append(np.where(ok, tc, np.inf))
    stack = np.stack(cands)
    which = np.argmin(stack, axis=0)
    t = stack[which, np.arange(len(o))]
    p = o + np.where(np.isfinite(t), t, np.nan)[:, None] * d
    n = np.stack([p[:, 0], p[:, 1], np.zeros(len(o))], axis=1) / r[:, None]  # the side
    for k, sign in ((1, 1.0), (2, -1.0)):
        end = which == k
        if kind == "capsule":
            n[end] = p[end] - np.stack([0 * h[end], 0 * h[end], sign * h[end]], axis=1)
            n[end] /= r[end, None]
        else:
            n[end] = [0.0, 0.0, sign]
    n[~np.isfinite(t)] = np.nan
    return t, n


def _quadric(o: np.ndarray, d: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(N,) first t > 0 where the ray meets sum((x / axes)^2) = 1; axes (N, 3) (inf drops
    a term)."""
    a = np.zeros(len(o))
    b = np.zeros(len(o))
    c = np.full(len(o), -1.0)
    for k in range(3):  # component by component: a few small arrays, no (N, 3) temporaries
        inv = np.where(np.isfinite(axes[:, k]), 1.0 / axes[:, k], 0.0)
        ok, dk = o[:, k] * inv, d[:, k] * inv
        a += dk * dk
        b += ok * dk
        c += ok * ok
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        # The nearer root, in the form that does not cancel (b and the root of like sign).
        q = -(b + np.copysign(root, b))
        t1, t2 = q / a, c / q
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        t = np.where(lo > 0, lo, np.where(hi > 0, hi, np.inf))
    return np.where((disc >= 0) & (a > 0), t, np.inf)
