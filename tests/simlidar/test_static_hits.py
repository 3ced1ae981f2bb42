"""The static-hit cache of a still sensor: the same hits as a full cast, bit for bit."""
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from simlidar import effects as fx
from simlidar import motions
from simlidar.capture import Actor, Capture
from simlidar.labels import SUBJECT, person_instance
from simlidar.raycast import Mesh, MovingMesh, cast
from simlidar.scene import load_scene
from simlidar.sensors import get_sensor
from simlidar.raycast import StaticHitCache

FIELDS = ("range", "normal", "incidence", "instance", "semantic", "part", "geom", "material", "source",
          "triangle")


def assert_same_hits(a, b):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), f
    assert a.material_names == b.material_names


@pytest.fixture(scope="module")
def street():
    return load_scene("street")


def test_cached_casts_equal_full_casts(street):
    """Rays of a sweep against the street's static scene (poles and trees are exact
    primitives), the car rigidly posed, the car moving per ray and a stand-in person: each
    cast through the cache equals cast() of the same rays, the first time and when reused,
    and a row whose direction changed is cast again (one component one ulp off too)."""
    street.step_to(5.3)
    r, o = street.sensor_pose("lidar_tripod")
    d = get_sensor("ouster-os1-64", "512x10").pattern(0).directions.astype(np.float64) @ r.T
    static = street.static_scene()
    car = street.dynamic_targets()
    cap = trimesh.creation.capsule(height=1.2, radius=0.25, count=[24, 32])
    person = Mesh.person(cap.vertices + [1.0, -1.0, 0.85], cap.faces, SUBJECT, 0)
    n = len(d)
    rng = np.random.default_rng(0)
    cache = StaticHitCache(static, o, 120.0, n)
    for round_ in range(3):
        rows = np.sort(rng.choice(n, n // 2, replace=False)) if round_ < 2 else np.arange(n)
        slot = rng.integers(0, 4, len(rows))
        moving = MovingMesh(car[0], np.stack([car[0].rotation] * 4),
                            car[0].translation + np.outer(np.arange(4) * 0.05, [1.0, 0, 0]), slot)
        for dynamic in ([], car, [moving, person]):
            assert_same_hits(cache.cast(rows, d[rows], dynamic, threads=2),
                             cast(o, d[rows], 120.0, static, dynamic, threads=2))
    assert cache.reused > n
    assert (cache.hits["source"] == 0).mean() > 0.5 and cache.known.all()
    turned = d.copy()
    turned[:100] = d[100:200]
    assert_same_hits(cache.cast(np.arange(n), turned, car), cast(o, turned, 120.0, static, car))
    # One component of a row one ulp off is a changed direction too: x, y, z in turn.
    nudged = turned.copy()
    for axis in range(3):
        rows = slice(10 * axis, 10 * axis + 10)
        nudged[rows, axis] = np.nextafter(nudged[rows, axis], np.inf)
    before = cache.reused
    assert_same_hits(cache.cast(np.arange(n), nudged, car), cast(o, nudged, 120.0, static, car))
    assert cache.reused - before == n - 30


def _effects(preset):
    if preset == "jitter-1":
        # One jittered sub-ray is the central ray (DivergenceConfig: n_sub = 1 casts it alone),
        # so the still sensor keeps it across sweeps, as it does a ring's.
        return replace(fx.effects_preset("realistic"),
                       divergence=fx.DivergenceConfig(enabled=True, n_sub=1, pattern="jitter"))
    return fx.effects_preset(preset)


@pytest.mark.parametrize("preset", ["realistic", "clean", "jitter-1"])
def test_a_still_sensor_captures_the_same_with_and_without_the_cache(body, street, preset):
    # The pedestrians on their paths, and a subject crossing 3.5 m in front of the tripod, so that many
    # beams' cones meet a person's box (cast) and the rest take the kept static-only beams.
    rng = np.random.default_rng(0)
    walk = motions.make("walk", rng, fps=30.0, duration=6.0, speed=1.4, heading=np.pi / 2, start=(-7.5, -3.0))
    lift = walk.trans.copy()
    lift[:, 2] += np.nan_to_num(street.ground_height(lift[:, 0], lift[:, 1]))
    actors = [Actor(walk.replace(trans=lift), 1)] + [
        Actor(motions.make("walk", rng, fps=30.0, duration=2.0, speed=1.3), person_instance(i + 2), path=p)
        for i, p in enumerate(street.people_paths)]

    def frames(reuse):
        cap = Capture(street, get_sensor("ouster-os1-64", "512x10"), body, actors,
                      effects=_effects(preset), mount="lidar_tripod", start_time=5.3,
                      reuse_static_hits=reuse)
        out = [cap.capture(k, np.random.default_rng(k)) for k in range(3)]
        return out, cap

    (a, cap_a), (b, _) = frames(True), frames(False)
    assert cap_a._still_cache[1].reused > 0
    kept = cap_a._still_beams[1]
    # Later sweeps take most beams as kept; people's beams are cast every sweep.
    assert kept.served > 2 * 0.8 * cap_a.sensor.points_per_frame
    assert kept.served < 3 * cap_a.sensor.points_per_frame
    # Every beam's static-only return is kept from the first sweep on, the people's too.
    assert kept.known.all()
    assert all((s.instance == 1).sum() > 100 for s in a)
    for sa, sb in zip(a, b):
        assert sa.rays_cast == sb.rays_cast
        for f in sa.POINT_FIELDS:
            x, y = getattr(sa, f), getattr(sb, f)
            assert x.dtype == y.dtype and np.array_equal(x, y), f
