"""simlidar.primitives: the exact hits held, bit for bit, to the plain formula term by term."""
import numpy as np
import pytest

from simlidar.primitives import KINDS, intersect


def _quadric(o, d, axes):
    """(N,) first t > 0 on sum((x / axes)^2) = 1, axes (N, 3) (inf drops a term): the plain
    formula, one component at a time."""
    a = np.zeros(len(o))
    b = np.zeros(len(o))
    c = np.full(len(o), -1.0)
    for k in range(3):
        inv = np.where(np.isfinite(axes[:, k]), 1.0 / axes[:, k], 0.0)
        ok, dk = o[:, k] * inv, d[:, k] * inv
        a += dk * dk
        b += ok * dk
        c += ok * ok
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        q = -(b + np.copysign(root, b))
        t1, t2 = q / a, c / q
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        t = np.where(lo > 0, lo, np.where(hi > 0, hi, np.inf))
    return np.where((disc >= 0) & (a > 0), t, np.inf)


def reference_intersect(kind, size, o, d):
    """intersect()'s twin: each surface of each kind on its own, the nearest by argmin."""
    size = np.broadcast_to(np.asarray(size, dtype=np.float64), o.shape)
    if kind in ("sphere", "ellipsoid"):
        axes = np.repeat(size[:, :1], 3, axis=1) if kind == "sphere" else size
        t = _quadric(o, d, axes)
        p = o + np.where(np.isfinite(t), t, np.nan)[:, None] * d
        n = p / axes ** 2
        return t, n / np.linalg.norm(n, axis=1, keepdims=True)
    r, h = size[:, 0], size[:, 1]
    t_side = _quadric(o, d, np.stack([r, r, np.full(len(o), np.inf)], axis=1))
    with np.errstate(invalid="ignore"):
        z = o[:, 2] + t_side * d[:, 2]
        t_side = np.where(np.abs(z) <= h, t_side, np.inf)
    cands = [t_side]
    for sign in (1.0, -1.0):
        zc = sign * h
        if kind == "capsule":
            shifted = o.copy()
            shifted[:, 2] -= zc
            cands.append(_quadric(shifted, d, np.repeat(r[:, None], 3, axis=1)))
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (zc - o[:, 2]) / d[:, 2]
                px, py = o[:, 0] + tc * d[:, 0], o[:, 1] + tc * d[:, 1]
                ok = (tc > 0) & (px * px + py * py <= r * r)
            cands.append(np.where(ok, tc, np.inf))
    stack = np.stack(cands)
    which = np.argmin(stack, axis=0)
    t = stack[which, np.arange(len(o))]
    p = o + np.where(np.isfinite(t), t, np.nan)[:, None] * d
    n = np.stack([p[:, 0], p[:, 1], np.zeros(len(o))], axis=1) / r[:, None]
    for k, sign in ((1, 1.0), (2, -1.0)):
        end = which == k
        if kind == "capsule":
            n[end] = p[end] - np.stack([0 * h[end], 0 * h[end], sign * h[end]], axis=1)
            n[end] /= r[end, None]
        else:
            n[end] = [0.0, 0.0, sign]
    n[~np.isfinite(t)] = np.nan
    return t, n


def _rays(rng, n):
    """Rays at primitives of random sizes: from outside and inside, aimed near the surface
    (grazing), along the axes (zero components, -0 among them) and straight down the axis."""
    size = rng.uniform(0.05, 2.0, (n, 3))
    o = rng.normal(0, 1, (n, 3)) * rng.choice([0.1, 1.0, 5.0], (n, 1))
    target = rng.normal(0, 1, (n, 3)) * size
    d = target - o
    axis = rng.integers(0, 3, n)
    along = rng.random(n) < 0.15
    d[along] = 0.0
    d[along, axis[along]] = rng.choice([-1.0, 1.0], along.sum())
    d[rng.random(n) < 0.1] *= -1.0  # pointing away
    zeroed = rng.random((n, 3)) < 0.05
    d[zeroed] = np.where(rng.random(zeroed.sum()) < 0.5, 0.0, -0.0)
    d[np.all(d == 0, axis=1)] = [0.0, 0.0, 1.0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o[rng.random(n) < 0.05, :2] = 0.0  # on the axis: vertical rays down a cylinder's core
    return size, o, d


@pytest.mark.parametrize("kind", KINDS)
def test_intersect_is_the_plain_formula_bit_for_bit(kind):
    rng = np.random.default_rng(KINDS.index(kind))
    for n in (1, 2, 7, 300, 5000):
        size, o, d = _rays(rng, n)
        t, nrm = intersect(kind, size, o, d)
        want_t, want_n = reference_intersect(kind, size, o, d)
        assert t.dtype == np.float64 and nrm.shape == (n, 3) and nrm.dtype == np.float64
        assert t.tobytes() == want_t.tobytes()
        assert nrm.tobytes() == want_n.tobytes()
        if n >= 300:  # hits and misses both
            assert np.isfinite(t).any() and not np.isfinite(t).all()


@pytest.mark.parametrize("kind", KINDS)
def test_intersect_hits_lie_on_the_surface(kind):
    """The worked geometry, for rays from outside (a cast's rays all start outside the solid):
    hit points satisfy the primitive's implicit equation and the normals are unit and
    outward (they face away from the centre)."""
    rng = np.random.default_rng(10 + KINDS.index(kind))
    size, o, d = _rays(rng, 2000)
    far = np.linalg.norm(o, axis=1) > 3 * size.max(axis=1)
    size, o, d = size[far], o[far], d[far]
    size[:, 2] = size[:, 0] if kind == "sphere" else size[:, 2]
    t, nrm = intersect(kind, size, o, d)
    hit = np.isfinite(t)
    assert np.all(t[hit] > 0) and np.all(np.isnan(nrm[~hit]))
    p, s, n = o[hit] + t[hit, None] * d[hit], size[hit], nrm[hit]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    r, h = s[:, 0], s[:, 1]
    if kind == "sphere":
        err = np.linalg.norm(p, axis=1) - r
    elif kind == "ellipsoid":
        err = np.linalg.norm(p / s, axis=1) - 1.0
    elif kind == "capsule":
        core = np.stack([0 * r, 0 * r, np.clip(p[:, 2], -h, h)], axis=1)
        err = np.linalg.norm(p - core, axis=1) - r
    else:
        radial = np.hypot(p[:, 0], p[:, 1])
        err = np.minimum(np.abs(radial - r) * (np.abs(p[:, 2]) <= h + 1e-9) + 1e9 * (np.abs(p[:, 2]) > h + 1e-9),
                         np.abs(np.abs(p[:, 2]) - h) * (radial <= r + 1e-9) + 1e9 * (radial > r + 1e-9))
    assert np.all(np.abs(err) < 1e-9)
    assert np.all(np.einsum("ij,ij->i", n, p) > 0)


def test_intersect_names_a_bad_kind():
    with pytest.raises(ValueError, match="primitive kind 'cone'"):
        intersect("cone", [1.0, 1.0, 1.0], np.zeros((1, 3)), np.array([[1.0, 0, 0]]))


@pytest.mark.parametrize("kind", KINDS)
def test_a_rays_hit_does_not_depend_on_its_batch(kind):
    """cast() refines its rays in batches that differ with the scene and the threads: each
    ray's t and normal are the same bits alone, in any subset, and in the whole batch."""
    rng = np.random.default_rng(20 + KINDS.index(kind))
    size, o, d = _rays(rng, 3000)
    t, nrm = intersect(kind, size, o, d)
    for idx in (rng.choice(3000, 17, replace=False), np.arange(5, 9), [1234]):
        t_sub, n_sub = intersect(kind, size[idx], o[idx], d[idx])
        assert t_sub.tobytes() == t[idx].tobytes() and n_sub.tobytes() == nrm[idx].tobytes()


def test_a_sphere_is_the_ellipsoid_of_equal_axes_bit_for_bit():
    """cast() refines spheres in the ellipsoids' batch, with axes (r, r, r)."""
    rng = np.random.default_rng(30)
    size, o, d = _rays(rng, 3000)
    t, nrm = intersect("sphere", size, o, d)
    t_e, n_e = intersect("ellipsoid", np.repeat(size[:, :1], 3, axis=1), o, d)
    assert t.tobytes() == t_e.tobytes() and nrm.tobytes() == n_e.tobytes()
