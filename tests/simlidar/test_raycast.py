"""simlidar.raycast: MuJoCo's mj_multiRay as the oracle, threading, merging, ROI equality."""
import mujoco
import numpy as np
import pytest
import trimesh

from simlidar.labels import GEOM_INSTANCE_OFFSET, NO_HIT, SUBJECT, Semantic
from simlidar.raycast import EmbreeMesh, Mesh, RoiSelector, _build_embree, angular_box, cast
from simlidar.scene import Scene, geom_triangles, load_scene
from simlidar.rotations import rot_z

PRIMITIVES = """
<mujoco>
  <compiler angle="degree"/>
  <worldbody>
    <geom name="ground_plane" type="plane" size="20 20 0.1"/>
    <geom name="clutter_box" type="box" pos="3 0 1" size="0.5 0.7 1" euler="0 0 30"/>
    <geom name="clutter_box_tilted" type="box" pos="-1 -4 1.2" size="0.4 0.3 0.5" euler="25 10 40"/>
    <geom name="clutter_sphere" type="sphere" pos="-3 1 1" size="0.8"/>
    <geom name="clutter_capsule" type="capsule" pos="0 3 1.2" size="0.4 0.6" euler="30 0 0"/>
    <geom name="clutter_cylinder" type="cylinder" pos="1 -3 0.9" size="0.5 0.8" euler="20 0 15"/>
    <geom name="clutter_ellipsoid" type="ellipsoid" pos="4 3 1" size="0.6 0.3 0.9" euler="10 20 30"/>
  </worldbody>
</mujoco>
"""


def fibonacci_directions(n):
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def surface_distance(kind, size, p):
    """Signed distance of points p (N, 3), geom frame, to the true primitive surface."""
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.linalg.norm(p, axis=1) - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(p[:, 2], -size[1], size[1])
        return np.linalg.norm(p - np.stack([0 * z, 0 * z, z], 1), axis=1) - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return np.maximum(np.hypot(p[:, 0], p[:, 1]) - size[0], np.abs(p[:, 2]) - size[1])
    raise AssertionError(kind)


@pytest.fixture(scope="module")
def primitives():
    model = mujoco.MjModel.from_xml_string(PRIMITIVES)
    return Scene(model, name="primitives")


@pytest.mark.parametrize("origin", [(0.0, 0.0, 1.5), (1.0, -1.0, 2.6), (-5.0, 4.0, 0.7)])
def test_ranges_agree_with_mujoco_mj_multiray(primitives, origin):
    m, d = primitives.model, primitives.data
    origin = np.array(origin)
    dirs = fibonacci_directions(20000)
    geomid = np.zeros(len(dirs), np.int32)
    dist = np.zeros(len(dirs))
    normal = np.zeros(3 * len(dirs))
    mujoco.mj_multiRay(m, d, origin, dirs.ravel(), None, 1, -1, geomid, dist, normal,
                       len(dirs), 1e6)
    normal = normal.reshape(-1, 3)
    hits = cast(origin, dirs, 1e3, primitives.static_scene(), threads=2)
    mj_hit = geomid >= 0
    assert mj_hit.sum() > 5000
    # Curved primitives are exact (circumscribed proxies plus analytic hits): every ray agrees
    # with MuJoCo on hit or miss and on the geom, silhouettes and grazing rays included, so
    # no ray slips past a silhouette to what lies behind.
    np.testing.assert_array_equal(hits.hit, mj_hit)
    np.testing.assert_array_equal(hits.geom[mj_hit], geomid[mj_hit])
    assert np.array_equal(hits.instance[mj_hit], GEOM_INSTANCE_OFFSET + geomid[mj_hit])
    curved = ~np.isin(m.geom_type[np.maximum(geomid, 0)],
                      [mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX]) & mj_hit
    assert curved.sum() > 200
    # Ranges: float32 precision everywhere (Embree and our stored ranges are float32: ~1e-7
    # relative, a few ulps plus the rounding of origin and vertices), far inside the issue's
    # 2 mm bound on curved primitives.
    err = np.abs(hits.range[mj_hit] - dist[mj_hit])
    assert np.all(err <= 2e-6 * dist[mj_hit] + 2e-6), err.max()
    assert err[curved[mj_hit]].max() < 2e-3
    # and the surface normals, hence the incidence angles, are the analytic ones
    cos_mj = np.abs(np.einsum("ij,ij->i", normal[mj_hit], dirs[mj_hit]))
    np.testing.assert_allclose(np.cos(hits.incidence[mj_hit]), cos_mj, atol=2e-5)


def test_proxies_circumscribe_their_primitives(primitives):
    """Every face plane of a curved primitive's proxy lies outside the true surface."""
    m = primitives.model
    from simlidar.primitives import _support, proxy_mesh
    for gid in range(m.ngeom):
        kind = {2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder"}.get(int(m.geom_type[gid]))
        if kind is None:
            continue
        v, f = proxy_mesh(kind, m.geom_size[gid], 12)
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        offset = np.einsum("ij,ij->i", n, tri[:, 0])
        assert np.all(offset >= _support(kind, m.geom_size[gid], n) + 0.99e-4), kind
        # and hugs it: 12 segments put no corner more than about r (1 / cos(pi / 12)^2 - 1)
        # = 0.072 r out (a triangle of a quad spans a cell's diagonal)
        if kind != "ellipsoid":
            out = surface_distance(m.geom_type[gid], m.geom_size[gid], v)
            assert out.min() > 0 and out.max() < 0.09 * m.geom_size[gid][0] + 2e-4, (kind, out.max())


def test_hfield_agrees_with_mujoco_mj_ray():
    scene = load_scene("slope")
    m, d = scene.model, scene.data
    rng = np.random.default_rng(3)
    xy = rng.uniform(-19.5, 19.5, size=(300, 2))
    hfield = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground_terrain")
    ours = scene.ground_height(xy[:, 0], xy[:, 1])
    top = 50.0
    group = np.zeros(6, np.uint8)
    group[m.geom_group[hfield]] = 1
    for (x, y), z in zip(xy, ours):
        gid = np.array([-1], np.int32)
        dist = mujoco.mj_ray(m, d, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]), group, 1, -1, gid)
        if gid[0] != hfield:
            continue  # a tree or a rock above the ground
        # Same triangulation as MuJoCo's: float32 precision of a ~50 m ray.
        assert abs((top - dist) - z) < 2e-5, (x, y, top - dist, z)


def sweep(n_rings=128, n_cols=1024):
    try:
        from simlidar.sensors import get_sensor
        return get_sensor("ouster-os1-128").pattern(0).directions.astype(np.float64)
    except ImportError:  # before the sensor catalog exists: OS1-128-like rays
        el = np.radians(np.linspace(22.5, -22.5, n_rings))
        az = np.linspace(np.pi, -np.pi, n_cols, endpoint=False)
        a, e = np.meshgrid(az, el, indexing="ij")
        return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def stand_in_body(centre, instance=SUBJECT, count=(60, 60)):
    """A capsule person (0.25 m radius, 1.7 m tall) with two 'parts' (upper/lower half)."""
    cap = trimesh.creation.capsule(height=1.2, radius=0.25, count=list(count))
    v = cap.vertices + np.array([0, 0, 0.85]) + centre
    part = (v[cap.faces].mean(1)[:, 2] > centre[2] + 0.85).astype(np.int16)
    return Mesh.person(v, cap.faces, instance, part, material=part, material_names=("skin", "cloth"))


@pytest.fixture(scope="module")
def street():
    return load_scene("street")


def test_threads_give_identical_hits(street):
    r, o = street.sensor_pose("lidar_tripod")
    dirs = sweep() @ r.T
    body = EmbreeMesh(stand_in_body(np.array([0.0, 6.0, 0.15])))
    one = cast(o, dirs, 120.0, street.static_scene(), street.dynamic_targets() + [body], threads=1)
    two = cast(o, dirs, 120.0, street.static_scene(), street.dynamic_targets() + [body], threads=2)
    for key in ("range", "instance", "semantic", "part", "geom", "material", "triangle", "source"):
        assert np.array_equal(getattr(one, key), getattr(two, key)), key
    assert np.array_equal(one.point, two.point, equal_nan=True)
    # The person is seen, labelled by part and material.
    person = one.instance == SUBJECT
    assert person.sum() > 100
    assert set(np.unique(one.part[person])) == {0, 1}
    assert np.all(one.semantic[person] == Semantic.PERSON)
    assert set(np.unique(np.array(one.material_names)[one.material[person]])) == {"skin", "cloth"}


def test_hit_geometry_is_consistent(street):
    r, o = street.sensor_pose("lidar_tripod")
    dirs = sweep() @ r.T
    h = cast(o, dirs, 120.0, street.static_scene(), street.dynamic_targets())
    hit = h.hit
    assert 0.5 < hit.mean() < 1.0
    np.testing.assert_allclose(h.point[hit], o + h.range[hit, None] * dirs[hit], atol=1e-4)
    assert np.all(np.isinf(h.range[~hit])) and np.all(h.instance[~hit] == NO_HIT)
    assert np.all(h.semantic[~hit] == Semantic.UNLABELLED)
    cos = np.einsum("ij,ij->i", h.normal[hit], dirs[hit])
    assert np.all(cos <= 1e-6)  # normals face the ray
    np.testing.assert_allclose(np.linalg.norm(h.normal[hit], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(h.incidence[hit], np.arccos(np.clip(-cos, 0, 1)), atol=1e-3)
    # Downward rays on the open road meet the ground at the height of the road (z = 0).
    road = h.geom == mujoco.mj_name2id(street.model, mujoco.mjtObj.mjOBJ_GEOM, "ground_road")
    np.testing.assert_allclose(h.point[road][:, 2], 0.0, atol=1e-4)
    assert np.all(h.semantic[road] == Semantic.GROUND)
    assert np.all(h.range[hit] < 120.0)


def test_nearer_source_wins_and_rigid_pose_equals_rebuilt_mesh():
    box = trimesh.creation.box(extents=[1, 1, 1])
    wall = Mesh(box.vertices * [0.2, 10, 10] + [10, 0, 0], box.faces, 1000, 2, -1, 0, 0)
    static = EmbreeMesh(wall)
    local = Mesh(box.vertices, box.faces, 2, int(Semantic.PERSON), 3, -1, 0)
    rot = trimesh.transformations.rotation_matrix(0.7, [0.3, 0.2, 1.0])[:3, :3]
    moved = EmbreeMesh(local).moved(rot, [5.0, 0.2, 0.1])
    rebuilt = local.with_vertices(local.vertices @ rot.T + [5.0, 0.2, 0.1])
    dirs = fibonacci_directions(4000)
    dirs = dirs[dirs[:, 0] > 0.3]
    a = cast(np.zeros(3), dirs, 50.0, static, [moved])
    b = cast(np.zeros(3), dirs, 50.0, static, [rebuilt])
    np.testing.assert_allclose(a.range, b.range, rtol=1e-5)
    assert np.array_equal(a.instance, b.instance)
    np.testing.assert_allclose(a.normal[a.hit], b.normal[b.hit], atol=1e-5)
    assert (a.instance == 2).sum() > 10 and (a.instance == 1000).sum() > 10
    # Where the cube is hit it is in front of the wall: the wall is 10 m away.
    assert np.all(a.range[a.instance == 2] < 10.0)
    assert np.all(a.part[a.instance == 2] == 3) and np.all(a.part[a.instance == 1000] == -1)
    # Only the cube: the same hits where it is nearest.
    c = cast(np.zeros(3), dirs, 50.0, None, [moved])
    np.testing.assert_allclose(c.range[a.instance == 2], a.range[a.instance == 2])
    # max_range cuts hits off.
    d = cast(np.zeros(3), dirs, 7.0, static, [moved])
    assert not (d.instance == 1000).any() and np.all(d.range[d.hit] < 7.0)


def test_fast_mesh_construction_matches_plain_construction():
    mesh = stand_in_body(np.zeros(3), count=(40, 40))
    dirs = fibonacci_directions(5000)
    origin = np.array([0.8, 0.2, 1.0], np.float32)
    fast = _build_embree(mesh.vertices, mesh.faces, fast=True)
    plain = _build_embree(mesh.vertices, mesh.faces, fast=False)
    o = np.broadcast_to(origin, dirs.shape).astype(np.float32)
    a = fast.run(o, dirs.astype(np.float32), output=1)
    b = plain.run(o, dirs.astype(np.float32), output=1)
    assert np.array_equal(a["primID"], b["primID"]) and np.array_equal(a["tfar"], b["tfar"])
    assert (a["primID"] >= 0).sum() > 100


def test_roi_cast_equals_full_sweep_and_misses_nothing(street):
    """The capture's region of interest: a RoiSelector made from the sensor-frame directions
    picks the rays into the people's boxes, and casting only those gives the full sweep's hits."""
    r, o = street.sensor_pose("lidar_tripod")
    dirs_sensor = sweep()
    dirs = dirs_sensor @ r.T
    people = [stand_in_body(np.array([0.5, 6.0, 0.15])),
              stand_in_body(np.array([-2.0, 5.0, 0.15]), instance=2)]
    targets = [EmbreeMesh(p) for p in people]
    dyn = street.dynamic_targets() + targets
    full = cast(o, dirs, 120.0, street.static_scene(), dyn)
    boxes = np.stack([t.world_bounds() for t in targets])
    for selector, directions, rotation in ((RoiSelector(dirs), dirs, None),
                                           (RoiSelector(dirs_sensor), dirs_sensor, r)):
        index = selector.select(o, boxes, margin=np.radians(0.5), rotation=rotation)
        assert 0 < len(index) < 0.05 * len(dirs) and np.all(np.diff(index) > 0)
        roi = cast(o, dirs[index], 120.0, street.static_scene(), dyn)
        sub = full.take(index)
        for key in ("range", "instance", "semantic", "part", "geom", "material", "triangle"):
            assert np.array_equal(getattr(roi, key), getattr(sub, key)), key
        assert np.array_equal(roi.point, sub.point, equal_nan=True)
        outside = np.ones(len(dirs), bool)
        outside[index] = False
        assert not np.isin(full.instance[outside], [1, 2]).any()
        assert np.isin(full.instance[index], [1, 2]).sum() > 100


def test_angular_box_wraps_behind_the_sensor_and_overhead():
    dirs = sweep()
    box = np.array([[-8.0, -0.5, -1.0], [-7.0, 0.5, 1.0]])  # straddles azimuth +-pi
    mesh = Mesh(trimesh.creation.box(bounds=box).vertices, trimesh.creation.box(bounds=box).faces,
                1, int(Semantic.PERSON), 0, -1, 0)
    index = RoiSelector(dirs).select(np.zeros(3), box, margin=1e-4)
    full = cast(np.zeros(3), dirs, 50.0, None, [mesh])
    assert full.hit.sum() > 50
    assert set(np.flatnonzero(full.hit)) <= set(index.tolist())
    az = np.arctan2(dirs[index, 1], dirs[index, 0])
    assert np.all(np.abs(az) > np.pi / 2)
    _, half, _, _ = angular_box(np.array([0.0, 0.0, 5.0]), np.array([[-1, -1, 0], [1, 1, 1.0]]))
    assert half >= np.pi  # above the box: every azimuth


def test_cones_near_boxes_flag_every_beam_a_sub_ray_of_which_enters_a_box():
    from simlidar.effects import subray_directions
    from simlidar.raycast import cones_near_boxes
    from simlidar.raycast.casting import _slab_enter

    rng = np.random.default_rng(3)
    origin = np.array([0.5, -1.0, 1.2])
    axes = rng.normal(size=(4000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    reached = tighter = 0
    for trial in range(24):
        # 32 sub-rays on the cone's rim (at alpha) and its axis, ring pattern, circular beam;
        # a wide cone every other trial, where the azimuth span grows toward the poles.
        alpha = np.radians(0.5 if trial % 2 else 8.0)
        subs = subray_directions(axes, 2 * alpha, 33).astype(np.float64)  # (K, 33, 3)
        centre = origin + rng.normal(size=3) * rng.uniform(1, 20)
        half = rng.uniform(0.05, 1.5, size=3)
        box = np.stack([centre - half, centre + half])
        flag = cones_near_boxes(origin, axes, alpha, [box])
        enters = (_slab_enter(origin, subs.reshape(-1, 3), box[0], box[1]) < np.inf).reshape(len(axes), -1)
        assert not (enters.any(axis=1) & ~flag).any()  # a superset: no beam that reaches the box left out
        # Only cones that meet the box's circumscribed sphere (its angle worked out another way,
        # atan2 of cross and dot; beams within 1e-5 rad of the edge not judged), and fewer than
        # all of those where the box's angular extent is narrower than the sphere's.
        reached += int(enters.any(axis=1).sum())
        v, rho = centre - origin, float(np.linalg.norm(half))
        if np.linalg.norm(v) <= rho:
            assert flag.all()
            continue
        angle = np.arctan2(np.linalg.norm(np.cross(axes, v), axis=1), axes @ v)
        limit = np.arcsin(rho / np.linalg.norm(v)) + alpha
        clear = np.abs(angle - limit) > 1e-5
        sphere = angle <= limit
        assert not (flag & ~sphere & clear).any()
        tighter += int((sphere & ~flag).sum())
    assert reached > 100 and tighter > 100
    inside = np.stack([origin - 1, origin + 1])
    assert cones_near_boxes(origin, axes, alpha, [inside]).all()
    empty = np.stack([np.full(3, np.inf), np.full(3, -np.inf)])  # an empty mesh's box
    assert not cones_near_boxes(origin, axes, alpha, [empty]).any()
    assert not cones_near_boxes(origin, axes, alpha, []).any()


def test_bad_input():
    mesh = stand_in_body(np.zeros(3), count=(8, 8))
    with pytest.raises(ValueError, match="directions"):
        cast(np.zeros(3), np.zeros((4, 2)), 10.0, None, [mesh])
    with pytest.raises(ValueError, match="origins"):
        cast(np.zeros((3, 3)), np.ones((4, 3)), 10.0, None, [mesh])
    with pytest.raises(ValueError, match="max_range"):
        cast(np.zeros(3), np.ones((4, 3)), 0.0, None, [mesh])
    with pytest.raises(ValueError, match="threads"):
        cast(np.zeros(3), np.ones((4, 3)), 1.0, None, [mesh], threads=0)
    with pytest.raises(ValueError, match="non-zero"):
        cast(np.zeros(3), np.zeros((4, 3)), 1.0, None, [mesh])
    with pytest.raises(ValueError, match="faces"):
        Mesh(np.zeros((3, 3)), [[0, 1, 5]], 1, 1, 1, 1, 0)
    with pytest.raises(ValueError, match="directions"):
        RoiSelector(np.ones((5, 2)))
    with pytest.raises(ValueError, match="margin"):
        RoiSelector(np.ones((5, 3))).select(np.zeros(3), np.ones((2, 3)), margin=-1.0)


def test_moving_primitives_are_exact_too():
    """The lab's rolling ball and pushed cart (dynamic bodies with curved geoms), mid-roll:
    every ray MuJoCo sees agrees here on hit, geom and range (float32)."""
    lab = load_scene("lab")
    lab.step_to(0.8)
    m, d = lab.model, lab.data
    for name in ("clutter_ball", "clutter_cart_post"):
        centre = d.geom_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)]
        origin = centre + np.array([-2.0, 1.0, 0.6])
        dirs = centre + 0.3 * fibonacci_directions(4000) - origin  # a cloud around the geom
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        geomid = np.zeros(len(dirs), np.int32)
        dist = np.zeros(len(dirs))
        mujoco.mj_multiRay(m, d, origin, dirs.ravel(), None, 1, -1, geomid, dist, None, len(dirs), 1e6)
        hits = cast(origin, dirs, 1e3, lab.static_scene(), lab.dynamic_targets(), threads=1)
        mj_hit = geomid >= 0
        np.testing.assert_array_equal(hits.hit, mj_hit)
        np.testing.assert_array_equal(hits.geom[mj_hit], geomid[mj_hit])
        err = np.abs(hits.range - dist)
        moving = np.isin(geomid, [g for g in range(m.ngeom) if m.body_weldid[m.geom_bodyid[g]] != 0
                                  and m.geom_type[g] in (2, 3, 4, 5)])
        assert moving.sum() > 10, name
        # the moving primitives' ranges: float32 precision
        assert np.all(err[moving] <= 2e-6 * dist[moving] + 2e-6), (name, err[moving].max())
        # (flat surfaces hit at grazing angles lose more to float32: not at issue here)
        assert np.all(err[mj_hit] <= 1e-4), (name, err[mj_hit].max())


def test_the_sphere_precull_keeps_every_ray_the_slab_test_keeps():
    """_near_box is a superset of the slab test's rays, for rays aimed at the box's corners
    and edges (grazing), far boxes, one origin or one per ray, and a nearest hit so far."""
    from simlidar.raycast.casting import _near_box, _slab_enter
    rng = np.random.default_rng(3)
    for trial in range(20):
        lo = rng.uniform(-50, 50, 3)
        hi = lo + rng.uniform(0.05, 3.0, 3)
        corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T
        single = trial % 2 == 0
        o = rng.uniform(-60, 60, 3) if single else rng.uniform(-60, 60, (4000, 3))
        aim = corners[rng.integers(0, 8, 4000)] + rng.normal(0, 1e-4, (4000, 3))
        aim[:2000] = rng.uniform(lo - 0.5, hi + 0.5, (2000, 3))
        d = aim - o
        d32 = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        best = rng.uniform(0, 150, 4000).astype(np.float32)
        want = np.flatnonzero(_slab_enter(o, d32, lo, hi) < best)
        got = _near_box(o, d32, lo, hi, best)
        assert np.isin(want, got).all()
        assert len(got) < 4000  # it does cull


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_column_bounds_are_numpys_min_and_max(dtype):
    from simlidar.raycast.mesh import column_bounds
    rng = np.random.default_rng(5)
    v = rng.normal(0, 3, (13718, 3)).astype(dtype)
    b = column_bounds(v)
    assert b.dtype == v.dtype and b.shape == (2, 3)
    np.testing.assert_array_equal(b, np.stack([v.min(0), v.max(0)]))
    v[7, 1] = np.nan  # a NaN wins in both, as min(0) and max(0) give it
    np.testing.assert_array_equal(column_bounds(v), np.stack([v.min(0), v.max(0)]))
    np.testing.assert_array_equal(column_bounds(v[:, :2]), np.stack([v[:, :2].min(0), v[:, :2].max(0)]))


def test_roi_one_box_gives_what_the_many_box_path_gives():
    """select() sorts a single box's rays instead of np.unique: the same rays, ascending."""
    dirs = sweep()
    selector = RoiSelector(dirs)
    boxes = [np.array([[-8.0, -0.5, -1.0], [-7.0, 0.5, 1.0]]),  # straddles azimuth +-pi
             np.array([[-3.0, -3.0, 0.5], [3.0, 3.0, 1.0]]),    # around the origin: every azimuth
             np.array([[2.0, 5.0, -1.5], [2.6, 5.5, 0.3]])]
    rotation = rot_z(0.4)
    for box in boxes:
        for rot in (None, rotation):
            one = selector.select(np.array([0.1, -0.2, 0.0]), box, margin=np.radians(0.3), rotation=rot)
            two = selector.select(np.array([0.1, -0.2, 0.0]), np.stack([box, box]), margin=np.radians(0.3),
                                  rotation=rot)
            assert len(one) > 10 and one.dtype == np.int64 and np.all(np.diff(one) > 0)
            np.testing.assert_array_equal(one, two)


def _hits_bytes(h):
    return {k: getattr(h, k).tobytes() for k in ("range", "normal", "incidence", "instance", "semantic",
                                                 "part", "geom", "material", "source", "triangle")}


@pytest.mark.parametrize("scene_name", ["street", "lab"])
def test_a_cast_split_over_threads_equals_one_thread_bit_for_bit(scene_name, monkeypatch):
    """Each thread casts and labels its own run of rays: every field, normals and incidence
    included, equals the one-thread cast, for splits into 2, 3 and 7 parts (small parts, so a
    part holds one or two of a mesh's rays), with a mover, a moving mesh posed per ray, a person,
    exact primitives (the lab's rolling ball), per-ray origins and non-unit float64 directions."""
    from simlidar.raycast import MovingMesh
    from simlidar.raycast import casting
    scene = load_scene(scene_name)
    scene.step_to(0.8)
    rot, origin = (scene.sensor_pose("lidar_tripod") if scene_name == "street"
                   else (np.eye(3), np.array([0.0, 0.0, 1.2])))
    rng = np.random.default_rng(11)
    dirs = sweep() @ rot.T
    dirs = dirs[rng.choice(len(dirs), 6000, replace=False)]
    movers = scene.dynamic_targets()
    slot = np.arange(len(dirs)) * 5 // len(dirs)
    moving = MovingMesh(movers[0], np.stack([movers[0].rotation] * 5),
                        movers[0].translation + np.linspace(0, 0.8, 5)[:, None] * [1.0, 0.3, 0.0], slot)
    body = stand_in_body(origin + np.array([3.0, 1.0, -1.5]), count=(20, 20))
    static = scene.static_scene()
    cases = [(origin, dirs.astype(np.float32), movers + [body]),
             (origin, 1.5 * dirs, movers + [moving, body]),
             (origin + rng.normal(0, 0.05, dirs.shape), dirs.astype(np.float32), [moving, body])]
    monkeypatch.setattr(casting, "_MIN_RAYS_PER_PART", 8)
    for o, d, dynamic in cases:
        one = _hits_bytes(cast(o, d, 60.0, static, dynamic, threads=1))
        assert any(np.frombuffer(one["source"], np.int16) >= 1)
        for threads in (2, 3, 7):
            split = _hits_bytes(cast(o, d, 60.0, static, dynamic, threads=threads))
            assert split == one, [k for k in one if split[k] != one[k]]


def test_moving_mesh_at_poses_equals_one_made_of_those_poses():
    """A sweep's mover posed at all its firing times, then taken at a sector's rows
    (MovingMesh.at_poses), is the MovingMesh made of those rows alone: the same box bit for
    bit, the same rays in its frame, the same hits of a cast."""
    from simlidar.raycast import MovingMesh
    from simlidar.rotations import axis_angle_to_matrix
    scene = load_scene("street")
    scene.step_to(0.8)
    car = scene.dynamic_targets()[0]
    rng = np.random.default_rng(4)
    n = 40
    rotations = axis_angle_to_matrix(np.c_[np.zeros((n, 2)), np.linspace(0, 0.4, n)]) @ car.rotation
    translations = car.translation + np.linspace(0, 1.2, n)[:, None] * [1.0, 0.2, 0.0]
    swept = MovingMesh(car, rotations, translations, np.zeros(0, np.intp))
    _, origin = scene.sensor_pose("lidar_tripod")
    box = swept.world_bounds()  # rays aimed into the box the car sweeps, most of them hit it
    aim = rng.uniform(box[0], box[1], (3000, 3)) - origin
    dirs = (aim / np.linalg.norm(aim, axis=1, keepdims=True)).astype(np.float32)
    for poses in (np.arange(7, 19), np.array([3]), np.sort(rng.choice(n, 9, replace=False))):
        slot = rng.integers(0, len(poses), len(dirs))
        own = MovingMesh(car, rotations[poses], translations[poses], slot)
        taken = swept.at_poses(poses, slot)
        assert own.world_bounds().tobytes() == taken.world_bounds().tobytes()
        assert own.rotation.tobytes() == taken.rotation.tobytes()
        rays = np.arange(0, len(dirs), 3)
        for a, b in zip(own.to_local(origin, dirs[rays], rays), taken.to_local(origin, dirs[rays], rays)):
            assert a.tobytes() == b.tobytes()
        static = scene.static_scene()
        one = _hits_bytes(cast(origin, dirs, 60.0, static, [own]))
        assert (np.frombuffer(one["source"], np.int16) == 1).sum() > 300
        assert _hits_bytes(cast(origin, dirs, 60.0, static, [taken])) == one


def test_rows_matmul_gives_a_row_what_it_gets_among_many():
    """numpy's single-row product (gemv) may round otherwise than the many-row one (gemm):
    rows_matmul gives one row, two rows or a subset what the full product gives them."""
    from simlidar.raycast.mesh import rows_matmul
    rng = np.random.default_rng(2)
    for dtype in (np.float32, np.float64):
        a = rng.normal(size=(5000, 3)).astype(dtype)
        m = np.linalg.qr(rng.normal(size=(3, 3)))[0].astype(dtype)
        full = a @ m
        for i in range(0, 5000, 7):
            assert rows_matmul(a[i:i + 1], m).tobytes() == full[i:i + 1].tobytes()
        pick = rng.choice(5000, 2)
        assert rows_matmul(a[pick], m).tobytes() == full[pick].tobytes()
        assert rows_matmul(a[0], m).tobytes() == (a[0] @ m).tobytes()  # a vector: as numpy gives it


def test_labels_match_their_einsum_twins(street):
    """The component-by-component float32 dot products equal einsum's: the normalisation of
    non-unit float32 directions, and each hit's incidence from its facing normal."""
    from simlidar.raycast.casting import _check_rays
    r, o = street.sensor_pose("lidar_tripod")
    dirs = (sweep() @ r.T).astype(np.float32)
    long = dirs * np.float32(1.7)
    _, d32, _ = _check_rays(o, long)
    assert d32.tobytes() == (long / np.sqrt(np.einsum("ij,ij->i", long, long))[:, None]).tobytes()
    h = cast(o, dirs, 120.0, street.static_scene(), street.dynamic_targets(), threads=1)
    cos = np.einsum("ij,ij->i", h.normal, dirs)
    assert np.all(cos[h.hit] <= 0)
    want = np.arccos(np.minimum(np.abs(cos), np.float32(1.0)))
    assert h.incidence.tobytes() == want.tobytes()


def test_a_forked_child_casts_on_threads_after_the_parent_used_its_pool(tmp_path):
    """The generator forks its workers beside the caster's idle pool threads; a child that then
    casts on two threads must get threads of its own, not queue work for its parent's dead ones.
    Run in a subprocess with a time limit, so a hang fails rather than stalls the suite."""
    import subprocess
    import sys
    import textwrap
    script = textwrap.dedent("""
        import os, sys
        import numpy as np
        from simlidar.raycast import cast
        from simlidar.scene import load_scene
        street = load_scene("street")
        r, o = street.sensor_pose("lidar_tripod")
        rng = np.random.default_rng(0)
        d = rng.normal(size=(40000, 3)); d[:, 2] = -abs(d[:, 2]) * 0.2
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        parent = cast(o, d, 60.0, street.static_scene(), threads=2).range
        pid = os.fork()
        if pid == 0:
            child = cast(o, d, 60.0, street.static_scene(), threads=2).range
            os._exit(0 if np.array_equal(child, parent, equal_nan=True) else 3)
        _, status = os.waitpid(pid, 0)
        sys.exit(os.waitstatus_to_exitcode(status))
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]


@pytest.mark.parametrize("origin", [(0.0, 0.0, 1.5), (-5.0, 4.0, 0.7)])
def test_nearest_is_casts_source_and_triangle(primitives, origin):
    """casting.nearest, the visible-share probes' lean route, against cast(): the same source
    and triangle bit for bit, with static primitives (proxy shells and their re-casts), a
    person's mesh in front of them, moving primitives (the lab's ball mid-roll) and a
    max_range that cuts hits off."""
    from simlidar.raycast.casting import nearest
    dirs = fibonacci_directions(6000)
    body = EmbreeMesh(stand_in_body(np.array([origin[0] + 1.5, origin[1] + 0.5, 0.0])), deforming=True)
    for max_range in (50.0, 3.0):
        want = cast(origin, dirs, max_range, primitives.static_scene(), [body], threads=2)
        src, tri = nearest(origin, dirs, max_range, primitives.static_scene(), [body], threads=2)
        assert np.array_equal(src, want.source) and np.array_equal(tri, want.triangle)
        if max_range == 50.0:
            assert (want.source == 1).sum() > 10 and (want.source == 0).sum() > 100
    lab = load_scene("lab")
    lab.step_to(0.8)
    centre = lab.data.geom_xpos[mujoco.mj_name2id(lab.model, mujoco.mjtObj.mjOBJ_GEOM, "clutter_ball")]
    o = centre + np.array([-2.0, 1.0, 0.6])
    d = centre + 0.3 * fibonacci_directions(3000) - o
    want = cast(o, d, 1e3, lab.static_scene(), lab.dynamic_targets(), threads=1)
    src, tri = nearest(o, d, 1e3, lab.static_scene(), lab.dynamic_targets(), threads=1)
    assert np.array_equal(src, want.source) and np.array_equal(tri, want.triangle)
    assert (want.source >= 1).sum() > 10
    with pytest.raises(ValueError, match="max_range"):
        nearest(o, d, 0.0, lab.static_scene())


def test_refining_some_proxy_rays_gives_them_the_bits_of_refining_all(primitives):
    """_exact_primitives batches rays by mesh and kind, and re-casts the ones that slip
    through a proxy's shell: a ray refined with a few others (or alone) gets the range,
    source, triangle and normal it gets among all of them, on every kind of primitive."""
    from simlidar.raycast import casting as rc
    static = primitives.static_scene()
    o, d32, d_in = rc._check_rays(np.array([0.3, -0.2, 1.4]), fibonacci_directions(40000))
    first = rc._nearest(o, d32, np.full(len(d32), np.float32(50.0), np.float32), [static], [0], 1)
    on_proxy = np.flatnonzero((first[1] == 0) & (static.mesh.primitive[np.maximum(first[2], 0)] >= 0))
    kinds = {static.mesh.primitives[static.mesh.primitive[first[2][r]]].kind for r in on_proxy}
    assert kinds == {"sphere", "capsule", "cylinder", "ellipsoid"}

    def refine(rays):
        log = []
        best, src, prim, (over, normals) = rc._exact_primitives(
            o, d32, *(a.copy() for a in first), [static], [0], 50.0, 1, d_in, first=rays, recast_log=log)
        by_ray = {int(r): n.tobytes() for r, n in zip(over, normals)}
        return best, src, prim, by_ray, log

    all_best, all_src, all_prim, all_normals, log = refine(on_proxy)
    assert log and len(all_normals) > 1000  # some rays slipped through a shell and were cast again
    rng = np.random.default_rng(3)
    slipped = np.concatenate(log)
    for rays in (np.sort(rng.choice(on_proxy, 40, replace=False)), on_proxy[:1], slipped[:1],
                 np.sort(np.concatenate([slipped[:3], on_proxy[::97]]))):
        best, src, prim, normals, _ = refine(rays)
        assert best[rays].tobytes() == all_best[rays].tobytes()
        assert src[rays].tobytes() == all_src[rays].tobytes() and prim[rays].tobytes() == all_prim[rays].tobytes()
        assert normals == {int(r): all_normals[int(r)] for r in rays if int(r) in all_normals}


def test_each_runs_every_part_once_over_its_workers():
    """cast()'s split runs each of its runs once, in the calling thread or the pool's, and a
    failing run's error reaches the caller."""
    import threading
    from simlidar.raycast import casting as rc
    for parts, threads in ((1, 2), (4, 2), (7, 3), (2, 5)):
        done, names = [], set()

        def work(k):
            done.append(k)
            names.add(threading.current_thread().name)

        rc._each(work, parts, threads)
        assert sorted(done) == list(range(parts))
        assert all(n == threading.current_thread().name or n.startswith(rc.POOL_THREAD_PREFIX) for n in names)

    def fail(k):
        if k == 3:
            raise RuntimeError("run 3")

    with pytest.raises(RuntimeError, match="run 3"):
        rc._each(fail, 6, 2)


def test_with_vertices_equals_a_mesh_made_anew():
    """Mesh.with_vertices reuses the checked faces and labels: every field equals (values and
    dtypes) those of a Mesh made from scratch on the new vertices; a mesh with primitives still
    drops them."""
    from dataclasses import fields
    from simlidar.primitives import Primitive
    box = trimesh.creation.box(extents=[1, 1, 1])
    part = np.arange(len(box.faces), dtype=np.int64) % 5
    template = Mesh.person(np.zeros_like(box.vertices), box.faces, 7, part, part % 2, ("skin", "clothing"))
    v = (box.vertices * 0.4 + [1.0, 2.0, 0.5]).astype(np.float32)
    fast = template.with_vertices(v)
    fresh = Mesh.person(v, box.faces, 7, part, part % 2, ("skin", "clothing"))
    for f in fields(Mesh):
        a, b = getattr(fast, f.name), getattr(fresh, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b) and a.flags.c_contiguous, f.name
        else:
            assert a == b, f.name
    assert fast.vertices.dtype == np.float64 and fast.faces is template.faces
    with pytest.raises(ValueError, match="vertices must be"):
        template.with_vertices(v[:-1])
    prim = Mesh(box.vertices, box.faces, 1000, 2, -1, 0, 0, primitive=0,
                primitives=(Primitive("sphere", np.full(3, 0.5), np.eye(3), np.zeros(3)),))
    plain = prim.with_vertices(box.vertices + 1.0)
    assert plain.primitives == () and np.all(plain.primitive == -1)
