"""Embree called directly: the same hits as embreex, watertight at shared edges."""
import numpy as np
import pytest

from simlidar.raycast import embree_direct as ed
from simlidar.raycast import _build_embree

pytestmark = pytest.mark.skipif(not ed.available(), reason="Embree's library is not reachable through embreex")


def test_same_hits_as_embreex_on_the_body(body):
    v = body.rest_vertices()
    rng = np.random.default_rng(0)
    n = 5000  # not a multiple of 16: the last packet is partly masked off
    o = np.tile(np.float32([0.1, 0.3, 4.0]), (n, 1))
    aim = v[rng.integers(0, len(v), n)] + rng.normal(0, 0.05, (n, 3))
    d = (aim - o) / np.linalg.norm(aim - o, axis=1, keepdims=True)
    d = d.astype(np.float32)
    tfar = np.full(n, 50, np.float32)
    ref = _build_embree(v, body.faces).run(o, d, dists=tfar.copy(), output=1)
    out = ed.DirectScene(v, body.faces).run(o, d, tfar.copy())
    hit_ref, hit = ref["primID"] >= 0, out["primID"] >= 0
    assert 0.2 < hit.mean() < 0.99
    assert (hit_ref != hit).mean() < 1e-3  # grazing rays may differ between two BVHs
    both = hit_ref & hit
    np.testing.assert_allclose(out["tfar"][both], ref["tfar"][both], rtol=1e-5)
    assert (out["primID"][both] == ref["primID"][both]).mean() > 0.999
    np.testing.assert_array_equal(out["tfar"][~hit], 50)  # misses keep their tfar


def test_rays_through_shared_edges_and_vertices_do_not_slip():
    # A fan of triangles around a vertex at the origin, in the plane z = 1.
    k = 12
    ring = np.stack([np.cos(np.arange(k) * 2 * np.pi / k), np.sin(np.arange(k) * 2 * np.pi / k), np.ones(k)], 1)
    v = np.vstack([[0, 0, 1], ring]).astype(np.float32)
    f = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    spokes = ring * np.array([0.5, 0.5, 1.0])  # the middle of every edge from the centre
    aims = np.vstack([[0, 0, 1], spokes])
    o = np.zeros((len(aims), 3), np.float32)
    d = (aims / np.linalg.norm(aims, axis=1, keepdims=True)).astype(np.float32)
    out = ed.DirectScene(v, f).run(o, d, np.full(len(d), 10, np.float32))
    assert np.all(out["primID"] >= 0), "a watertight mesh lets no ray through"
    np.testing.assert_allclose(out["tfar"], np.linalg.norm(aims, axis=1), rtol=1e-6)


def test_empty_ray_set():
    v = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1]], np.float32)
    out = ed.DirectScene(v, [[0, 1, 2]]).run(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
    assert out["tfar"].shape == (0,) and out["primID"].shape == (0,)


def test_the_old_import_path_still_works():
    import simlidar.embree_direct as old

    assert old.DirectScene is ed.DirectScene and old.available is ed.available


def test_scenes_on_one_faces_array_share_its_uint32_copy(body):
    """A person's scenes read one uint32 copy of the body's faces (made once per faces array),
    and hit what a scene on its own copy hits, bit for bit."""
    faces = np.ascontiguousarray(body.faces, dtype=np.int32)
    v = body.rest_vertices()
    a, b = ed.DirectScene(v, faces), ed.DirectScene(v + np.float32(0.01), faces)
    own = ed.DirectScene(v, faces.copy())
    assert a._f is b._f and a._f is not own._f and not a._f.flags.writeable
    assert a._f.dtype == np.uint32 and np.array_equal(a._f, faces)
    rng = np.random.default_rng(1)
    o = np.float32([0.1, 0.3, 4.0])
    aim = v[rng.integers(0, len(v), 3000)]
    d = ((aim - o) / np.linalg.norm(aim - o, axis=1, keepdims=True)).astype(np.float32)
    ra, ro = a.run(o, d, np.full(len(d), 50, np.float32)), own.run(o, d, np.full(len(d), 50, np.float32))
    assert (ra["primID"] >= 0).mean() > 0.5
    assert ra["tfar"].tobytes() == ro["tfar"].tobytes() and ra["primID"].tobytes() == ro["primID"].tobytes()


def test_only_the_build_and_the_traversal_let_go_of_the_gil():
    """The set-up calls keep the GIL (a PyDLL's), so a thread does not wait to take it back
    after each microsecond call; the BVH build and the packets' traversal let it go."""
    import ctypes
    if not ed.available():
        pytest.skip("Embree cannot be called directly here")
    calls, _ = ed._library()
    names = [n for n in vars(calls)]
    assert {"rtcCommitScene", "rtcIntersect16", "rtcNewScene", "rtcSetSharedGeometryBuffer"} <= set(names)
    for name in names:
        holds = bool(getattr(calls, name)._flags_ & ctypes._FUNCFLAG_PYTHONAPI)
        assert holds == (name not in ed._RELEASE_GIL), name
