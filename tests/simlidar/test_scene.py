"""simlidar.scene: the four scenes load, step, cast and label; conventions and bad input."""
import warnings

import mujoco
import numpy as np
import pytest

from simlidar.labels import GEOM_INSTANCE_OFFSET, Semantic, semantic_from_name
from simlidar.raycast import cast
from simlidar.scene import SCENES_DIR, Scene, available_scenes, geom_triangles, load_scene

SCENES = ("crowd", "lab", "slope", "street")


def os1_like():
    el = np.radians(np.linspace(22.5, -22.5, 64))
    az = np.linspace(np.pi, -np.pi, 512, endpoint=False)
    a, e = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


@pytest.fixture(scope="module", params=SCENES)
def scene(request):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no shipped sensor sits inside geometry
        return load_scene(request.param)


def test_catalogue_lists_the_four_scenes():
    assert set(SCENES) <= set(available_scenes())


def test_every_sensor_sees_labelled_ground_and_geoms(scene):
    assert scene.sensor_sites and all(s.startswith("lidar_") for s in scene.sensor_sites)
    for site in scene.sensor_sites:
        r, o = scene.sensor_pose(site)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
        h = cast(o, os1_like() @ r.T, 120.0, scene.static_scene(), scene.dynamic_targets())
        assert h.hit.mean() > 0.25, site  # open sky above the outdoor scenes
        assert (h.semantic == Semantic.GROUND).sum() > 1000, site
        geom = h.geom[h.hit]
        assert np.all(h.instance[h.hit] == GEOM_INSTANCE_OFFSET + geom)
        names = [mujoco.mj_id2name(scene.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in geom[:500]]
        assert [int(semantic_from_name(n)) for n in names] == h.semantic[h.hit][:500].tolist()
        mats = {mujoco.mj_id2name(scene.model, mujoco.mjtObj.mjOBJ_MATERIAL, scene.model.geom_matid[g])
                for g in np.unique(geom)}
        assert {h.material_names[k] for k in np.unique(h.material[h.hit])} == mats


def test_scene_declares_region_paths_and_ground(scene):
    lo, hi = scene.subject_region
    assert np.all(hi > lo)
    rng = np.random.default_rng(0)
    p = scene.sample_subject_position(rng)
    assert lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]
    assert np.isfinite(p[2])
    assert len(scene.people_paths) >= (8 if scene.name == "crowd" else 2)
    for path in scene.people_paths:
        assert path.speed > 0 and path.waypoints.shape[1] == 3
        t = np.linspace(0, 30, 31)
        pos = path.position(t)
        # Feet on the ground the LiDAR sees.
        np.testing.assert_allclose(pos[:, 2], scene.ground_height(pos[:, 0], pos[:, 1]))
        step = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
        assert np.all(step <= path.speed * 1.0 + 1e-9)


def test_street_has_moving_car_ego_sensor_and_classes():
    s = load_scene("street")
    assert s.sensor_on_moving_body("lidar_car_roof") and not s.sensor_on_moving_body("lidar_tripod")
    classes = set(np.unique(s.static_mesh.semantic).tolist())
    assert {Semantic.GROUND, Semantic.BUILDING, Semantic.VEHICLE, Semantic.VEGETATION,
            Semantic.POLE} <= classes
    path = s.occluder_paths["car"]
    s.step_to(0.0)
    _, p0 = s.body_pose("car")
    s.step_to(2.5)
    r, p1 = s.body_pose("car")
    np.testing.assert_allclose(p1 - p0, [path.speed * 2.5, 0, 0], atol=1e-9)
    np.testing.assert_allclose(r[:, 0], [1, 0, 0], atol=1e-9)  # heading along travel
    # The roof sensor rides with the car.
    _, roof = s.sensor_pose("lidar_car_roof")
    np.testing.assert_allclose(roof - p1, [0.2, 0, 1.85], atol=1e-9)
    # There and back: after reaching the end it drives back, facing the other way.
    t_back = path.length / path.speed + 1.0
    s.step_to(t_back)
    r, p2 = s.body_pose("car")
    np.testing.assert_allclose(p2, path.end - [path.speed, 0, 0], atol=1e-9)
    np.testing.assert_allclose(r[:, 0], [-1, 0, 0], atol=1e-9)
    # The car is hit as a vehicle where it stands, from the tripod.
    s.step_to(45.0 / 8.0)  # the car in front of the tripod (x = 0)
    rot, o = s.sensor_pose("lidar_tripod")
    h = cast(o, os1_like() @ rot.T, 120.0, s.static_scene(), s.dynamic_targets())
    car_geoms = {g for g in range(s.model.ngeom)
                 if s.model.geom_bodyid[g] == mujoco.mj_name2id(s.model, mujoco.mjtObj.mjOBJ_BODY, "car")}
    on_car = np.isin(h.geom, list(car_geoms))
    assert on_car.sum() > 200 and np.all(h.semantic[on_car] == Semantic.VEHICLE)
    assert np.all(np.abs(h.point[on_car, 0]) < 2.3)


def test_free_body_rolls_and_replay_is_deterministic():
    s = load_scene("lab")
    s.step_to(1.5)
    _, a = s.body_pose("ball")
    s.step_to(0.5)  # back in time: reset and replay
    s.step_to(1.5)
    _, b = s.body_pose("ball")
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a[:2] - [-4, -1]) > 0.5  # it rolled
    assert abs(a[2] - 0.2) < 0.01  # on the floor


def test_geoms_tessellate_to_closed_outward_surfaces():
    s = load_scene("lab")
    import trimesh
    for gid in range(s.model.ngeom):
        kind = s.model.geom_type[gid]
        if kind in (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_HFIELD)):
            continue
        v, f = geom_triangles(s.model, gid, 16)
        m = trimesh.Trimesh(v, f, process=True)
        name = mujoco.mj_id2name(s.model, mujoco.mjtObj.mjOBJ_GEOM, gid)
        assert m.is_watertight and m.volume > 0, name
    box = mujoco.mj_name2id(s.model, mujoco.mjtObj.mjOBJ_GEOM, "clutter_table")
    v, f = geom_triangles(s.model, box)
    assert len(f) == 12
    np.testing.assert_allclose(np.abs(v).max(0), s.model.geom_size[box])


def test_unknown_scene_lists_the_valid_names():
    with pytest.raises(ValueError) as err:
        load_scene("moon")
    msg = str(err.value)
    assert "\n" not in msg and all(n in msg for n in SCENES)


def test_mjcf_errors_carry_file_and_line(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco>\n<worldbody>\n<geom type='boxx' size='1 1 1'/>\n</worldbody>\n</mujoco>\n")
    with pytest.raises(ValueError) as err:
        load_scene(bad)
    assert str(bad) in str(err.value) and "line 3" in str(err.value)


def test_sensor_inside_geometry_warns(tmp_path):
    xml = tmp_path / "inside.xml"
    xml.write_text("""<mujoco><worldbody>
      <geom name="ground_floor" type="plane" size="5 5 0.1"/>
      <geom name="building_block" type="box" pos="0 0 1" size="1 1 1"/>
      <site name="lidar_buried" pos="0.2 0 1"/>
      <site name="lidar_ok" pos="3 0 1"/>
    </worldbody></mujoco>""")
    with pytest.warns(UserWarning, match="lidar_buried.*building_block") as rec:
        load_scene(xml)
    assert not any("lidar_ok" in str(w.message) for w in rec)


def test_bad_custom_fields(tmp_path):
    xml = tmp_path / "badpath.xml"
    xml.write_text("""<mujoco><custom><numeric name="path_nobody" data="1 0 0 0 1 0 0"/></custom>
      <worldbody><geom name="ground_floor" type="plane" size="5 5 0.1"/></worldbody></mujoco>""")
    with pytest.raises(ValueError, match="path_nobody"):
        load_scene(xml)
    with pytest.raises(ValueError, match="unknown sensor site 'lidar_x'; valid: lidar_tripod"):
        load_scene("lab").sensor_pose("lidar_x")


def _position_heading_twin(path, t):
    """Path.position and heading as they were before the legs were kept: all from the waypoints."""
    t = np.asarray(t, dtype=np.float64)
    w = path.waypoints
    length = float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())
    if length == 0 or path.speed == 0:
        s, sign = np.zeros_like(t), np.ones_like(t)
    else:
        s = np.mod(path.speed * t, 2 * length)
        back = s > length
        s, sign = np.where(back, 2 * length - s, s), np.where(back, -1.0, 1.0)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    pos = np.stack([np.interp(s, cum, w[:, k]) for k in range(3)], axis=-1)
    if path.ground is not None:
        pos[..., 2] = path.ground(pos[..., 0], pos[..., 1])
    d = np.diff(w, axis=0)
    k = np.clip(np.searchsorted(np.cumsum(np.linalg.norm(d, axis=1)), s, side="left"), 0, len(d) - 1)
    yaw = np.arctan2(d[k, 1], d[k, 0])
    return pos, np.where(sign > 0, yaw, yaw + np.pi)


def test_path_position_and_heading_equal_their_twin_bit_for_bit():
    from simlidar.scene import Path
    rng = np.random.default_rng(2)
    paths = [p for name in ("street", "crowd") for p in
             list(load_scene(name).occluder_paths.values()) + list(load_scene(name).people_paths)]
    paths += [Path("r", np.cumsum(rng.normal(size=(5, 3)), 0), 1.3), Path("still", np.zeros((2, 3)), 1.0)]
    for path in paths:
        for t in [0.0, 0.25, 3.7, 1e3, rng.uniform(0, 60, 50), rng.uniform(0, 60, (4, 3))]:
            pos, yaw = _position_heading_twin(path, t)
            np.testing.assert_array_equal(path.position(t), pos)
            np.testing.assert_array_equal(path.heading(t), yaw)
        assert path.length == float(np.linalg.norm(np.diff(path.waypoints, axis=0), axis=1).sum())
