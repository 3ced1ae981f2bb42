"""End-to-end capture: labels, ground truth in the sensor frame, distortion, region of interest."""
import numpy as np
import pytest
import trimesh

from simlidar import effects as fx
from simlidar.capture import Actor, Capture, sector_of, sector_times, transform_smpl
from simlidar.labels import Semantic
from simlidar.motion import Motion
from simlidar.raycast import cast
from simlidar.rotations import rot_z
from simlidar.scene import load_scene
from simlidar.sensors import get_sensor


def _standing(body, xy, frames=20, fps=20.0, velocity=(0.0, 0.0), yaw=0.0):
    """A body standing upright on the ground, facing +x turned by yaw, drifting at velocity."""
    from simlidar.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    pose = np.zeros((frames, 24, 3))
    # canonical y-up -> world z-up (AMASS convention), then a turn about z.
    upright = axis_angle_to_matrix(np.array([np.pi / 2, 0, 0]))
    pose[:, 0] = matrix_to_axis_angle(rot_z(yaw) @ upright)
    lowest = -body.rest_vertices()[:, 1].min()
    t = np.arange(frames) / fps
    trans = np.zeros((frames, 3))
    trans[:, 0] = xy[0] + velocity[0] * t
    trans[:, 1] = xy[1] + velocity[1] * t
    trans[:, 2] = lowest
    return Motion(pose=pose, trans=trans, betas=np.zeros(10), fps=fps, name="stand")

def _walking_street(body, street):
    """A realistic OS1-64 capture of the street: a subject standing 5 m off the tripod, moving
    at 1.5 m/s, and the scene's pedestrians on their paths; returns (capture, actors)."""
    from simlidar import motions
    from simlidar.labels import person_instance
    rng = np.random.default_rng(0)
    street.step_to(0.0)
    r, o = street.sensor_pose("lidar_tripod")
    actors = [Actor(_standing(body, o[:2] + 5.0 * r[:2, 1], velocity=1.5 * r[:2, 0]), 1)] + [
        Actor(motions.make("walk", rng, fps=30.0, duration=2.0, speed=1.3), person_instance(i + 2), path=p)
        for i, p in enumerate(street.people_paths)]
    cap = Capture(street, get_sensor("ouster-os1-64", "512x10"), body, actors, mount="lidar_tripod",
                  effects=fx.effects_preset("realistic"), start_time=3.0)
    return cap, actors



@pytest.fixture(scope="module")
def street():
    return load_scene("street")


def _subject_capture(body, street, effects="clean", velocity=(0.0, 0.0), sensor="ouster-os1-128"):
    centre = street.subject_region.mean(0)
    actors = [Actor(_standing(body, centre, velocity=velocity), 1)]
    return Capture(street, get_sensor(sensor), body, actors, effects=fx.effects_preset(effects),
                   mount="lidar_tripod")


def test_transform_smpl_matches_moving_the_mesh(body, rng):
    pose = rng.normal(0, 0.3, (2, 24, 3))
    trans = rng.normal(0, 1, (2, 3))
    r, t = rot_z(0.7) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]), np.array([3.0, -2, 1])
    j0 = body.rest_joints()[0]
    p2, t2 = transform_smpl(pose, trans, j0, r, t)
    v1, _ = body.forward(pose.astype(np.float32), None, trans.astype(np.float32))
    v2, _ = body.forward(p2.astype(np.float32), None, t2.astype(np.float32))
    np.testing.assert_allclose(v2, v1 @ r.T + t, atol=2e-5)


def test_subject_points_lie_on_the_ground_truth_mesh(body, street):
    cap = _subject_capture(body, street)
    scan = cap.capture(0, np.random.default_rng(0))
    subj = scan.instance == 1
    assert subj.sum() > 30
    assert np.all(scan.semantic[subj] == Semantic.PERSON)
    assert np.all((scan.part[subj] >= 0) & (scan.part[subj] < 24))
    truth = scan.people[0]
    v, j = body.forward(truth.pose[None], truth.betas[None], truth.trans[None])
    np.testing.assert_allclose(j[0], truth.joints, atol=1e-4)
    mesh = trimesh.Trimesh(v[0], body.faces, process=False)
    pts = scan.points[subj].astype(np.float64)
    dirs = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    locs, ray_idx, _ = mesh.ray.intersects_location(np.zeros_like(pts), dirs, multiple_hits=False)
    assert len(ray_idx) == len(pts), "every subject return must see the ground-truth mesh"
    first = np.linalg.norm(locs, axis=1)
    np.testing.assert_allclose(first, np.linalg.norm(pts[ray_idx], axis=1), atol=2e-3,
                               err_msg="clean returns lie on the posed mesh, in the sensor frame")
    # Ranges agree with the points; the sensor frame's x axis looks at the subject.
    np.testing.assert_allclose(np.linalg.norm(scan.points, axis=1), scan.range, rtol=1e-5)
    assert scan.points[subj, 0].mean() > 5


def test_background_is_labelled(body, street):
    scan = _subject_capture(body, street).capture(0, np.random.default_rng(0))
    present = set(np.unique(scan.semantic).tolist())
    assert {int(Semantic.GROUND), int(Semantic.BUILDING), int(Semantic.PERSON)} <= present
    assert int(Semantic.UNLABELLED) not in present
    bg = scan.semantic != Semantic.PERSON
    assert np.all(scan.instance[bg & (scan.semantic != Semantic.CLUTTER)] >= 1000)


@pytest.mark.parametrize("effects", ["clean", "realistic", "heavy"])
def test_region_of_interest_equals_full_sweep(body, street, effects):
    """Noise, dropout and sub-ray jitter belong to rays: the region gives the sweep's points."""
    cap = _subject_capture(body, street, effects)
    full = cap.capture(0, np.random.default_rng(0))
    roi = cap.capture(0, np.random.default_rng(0), roi_only=True)
    assert roi.rays_cast < full.rays_cast / 20
    key = lambda s, m: {(int(r), int(c)): p for r, c, p in zip(s.ring[m], s.column[m], s.points[m])}
    a, b = key(full, full.instance == 1), key(roi, roi.instance == 1)
    assert len(a) > 30 and a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_region_of_the_subject_alone_equals_full_sweep_with_people_around(body, street):
    """roi_actors=[0], as the generator casts: a passer-by half in front of the subject is still
    hit, one beside the sensor is not looked for, and every ray cast returns what the full
    sweep returns for it."""
    street.step_to(0.0)
    r, o = street.sensor_pose("lidar_tripod")
    centre = street.subject_region.mean(0)
    between = o[:2] + 0.5 * (centre - o[:2]) + 0.3 * r[:2, 1]
    aside = o[:2] + 4.0 * r[:2, 1]
    actors = [Actor(_standing(body, centre), 1), Actor(_standing(body, between, velocity=(0.5, 0.3)), 2),
              Actor(_standing(body, aside), 3)]
    cap = Capture(street, get_sensor("ouster-os1-128"), body, actors, effects=fx.effects_preset("realistic"),
                  mount="lidar_tripod")
    full = cap.capture(0, np.random.default_rng(0))
    roi = cap.capture(0, np.random.default_rng(0), roi_only=True, roi_actors=[0])
    assert roi.rays_cast < full.rays_cast / 20

    def rows(s, m):
        k = np.lexsort((s.range[m], s.column[m], s.ring[m]))
        return {f: getattr(s, f)[m][k] for f in ("ring", "column", "points", "instance", "intensity")}

    cast_beams = set(zip(roi.ring.tolist(), roi.column.tolist()))
    in_roi = np.array([(a, b) in cast_beams for a, b in zip(full.ring.tolist(), full.column.tolist())], bool)
    a, b = rows(full, in_roi & (full.semantic != Semantic.CLUTTER)), rows(roi, roi.semantic != Semantic.CLUTTER)
    for f in a:
        np.testing.assert_array_equal(a[f], b[f], err_msg=f)
    assert (full.instance == 1).sum() > 30 and np.all(in_roi[full.instance == 1])
    assert (b["instance"] == 2).sum() > 10, "the passer-by in front is hit in the region"
    assert (full.instance == 3).sum() > 30 and not (b["instance"] == 3).any()


def test_distortion_smears_a_moving_subject_and_not_a_still_one(body, street):
    still = _subject_capture(body, street, "clean")
    still_sec = Capture(still.scene, still.sensor, body, still.actors,
                        effects=fx.EffectsConfig(distortion=fx.DistortionConfig(enabled=True, n_sectors=8)),
                        mount="lidar_tripod")
    a = still.capture(0, np.random.default_rng(0))
    b = still_sec.capture(0, np.random.default_rng(0))
    sa, sb = a.instance == 1, b.instance == 1
    np.testing.assert_allclose(np.sort(a.points[sa], axis=0), np.sort(b.points[sb], axis=0), atol=1e-5)
    # A fast subject to the sensor's left, fired at about a quarter of the sweep: with sectors,
    # its returns show it where it was when they were fired, not where it is mid-sweep.
    street.step_to(0.0)
    r, o = street.sensor_pose("lidar_tripod")
    place, speed = o[:2] + 8.0 * r[:2, 1], 6.0
    vel = speed * r[:2, 0] / np.linalg.norm(r[:2, 0])
    actors = [Actor(_standing(body, place, velocity=vel), 1)]
    sensor = get_sensor("ouster-os1-128")
    frozen = Capture(street, sensor, body, actors, effects=fx.effects_preset("clean"), mount="lidar_tripod")
    swept = Capture(street, sensor, body, actors, mount="lidar_tripod",
                    effects=fx.EffectsConfig(distortion=fx.DistortionConfig(enabled=True, n_sectors=32)))
    fa, fb = frozen.capture(0, np.random.default_rng(0)), swept.capture(0, np.random.default_rng(0))
    ma, mb = fa.instance == 1, fb.instance == 1
    assert ma.sum() > 30 and mb.sum() > 30
    dt = fb.time_offset[mb].mean() - sensor.frame_period / 2  # firing time minus the frozen time
    assert abs(dt) > 0.015
    shift = (fb.points[mb].mean(0) - fa.points[ma].mean(0))[:2]
    expected = speed * dt * np.array([1.0, 0.0])  # along the sensor's x axis
    np.testing.assert_allclose(shift, expected, atol=0.35 * abs(speed * dt))


def test_effects_are_seeded(body, street):
    cap = _subject_capture(body, street, "realistic")
    a = cap.capture(0, np.random.default_rng(7), roi_only=True)
    b = cap.capture(0, np.random.default_rng(7), roi_only=True)
    c = cap.capture(0, np.random.default_rng(8), roi_only=True)
    np.testing.assert_array_equal(a.points, b.points)
    assert len(a.points) != len(c.points) or not np.array_equal(a.points, c.points)


def test_joint_box_margin_holds_the_mesh(body):
    """The capture finds people by their joints' box grown by a margin: it must hold the mesh."""
    from simlidar import motions
    from simlidar.capture import _JOINT_BOX_MARGIN
    rng = np.random.default_rng(3)
    worst = 0.0
    for name in ("walk", "run", "jump", "kick", "wave", "squat", "bend_pick_up", "arm_stretch"):
        for b0 in (-2.0, 2.0):
            betas = np.r_[b0, -b0, np.zeros(8)]
            m = motions.make(name, rng, fps=10.0, betas=betas)
            v, _ = body.forward(m.pose.astype(np.float32), betas.astype(np.float32), m.trans.astype(np.float32))
            j = body.joints(m.pose.astype(np.float32), betas.astype(np.float32), m.trans.astype(np.float32))
            out = np.maximum(v.max(1) - j.max(1), j.min(1) - v.min(1)).max()
            worst = max(worst, float(out))
    assert worst < _JOINT_BOX_MARGIN, f"mesh reaches {worst:.3f} m beyond its joints' box"


def test_sampled_visibility_agrees_with_every_triangle(body, street):
    full = _subject_capture(body, street)
    full.visibility_samples = 0
    a = full.capture(0, np.random.default_rng(0), roi_only=True).people[0]
    b = _subject_capture(body, street).capture(0, np.random.default_rng(0), roi_only=True).people[0]
    assert 0.2 < a.visible_share < 0.7, "one side of a standing body, less what it hides itself"
    assert abs(a.visible_share - b.visible_share) < 0.03
    assert np.nanmax(np.abs(a.part_visibility - b.part_visibility)) < 0.2
    # The far side is hidden: a front-facing subject shows little of its back... and sees none
    # of its soles while standing on them.
    assert a.part_visibility.min() < 0.05


def test_a_scene_of_people_only_works(body, tmp_path):
    """No static geometry at all (it once failed with "mesh has no triangles")."""
    xml = tmp_path / "void.xml"
    xml.write_text('<mujoco><worldbody><site name="lidar_mast" pos="0 0 1.0"/></worldbody></mujoco>')
    void = load_scene(xml)
    assert len(void.static_mesh.faces) == 0
    cap = Capture(void, get_sensor("velodyne-vlp16"), body, [Actor(_standing(body, (6.0, 0.0)), 1)],
                  effects=fx.effects_preset("realistic"), mount="lidar_mast")
    scan = cap.capture(0, np.random.default_rng(0))
    person = scan.instance == 1
    assert person.sum() > 20
    # only the person and the clutter near it: nothing else exists
    assert np.all(person | (scan.semantic == int(Semantic.CLUTTER)))
    np.testing.assert_allclose(np.median(scan.points[person, 0]), 6.0, atol=0.3)


def test_people_are_posed_at_their_returns_firing_time(body, street):
    """A subject crossing at 6 m/s, 8 m to the sensor's left, against the exact slow twin (the
    subject posed per column, when an Ouster column fires): 3 mm slices keep the returns within
    a few mm, the old 9 sectors were off by centimetres, and the sector count no longer matters."""
    street.step_to(0.0)
    r, o = street.sensor_pose("lidar_tripod")
    actors = [Actor(_standing(body, o[:2] + 8.0 * r[:2, 1], velocity=6.0 * r[:2, 0]), 1)]
    sensor = get_sensor("ouster-os1-128")

    def points(n_sectors, tolerance):
        cap = Capture(street, sensor, body, actors, mount="lidar_tripod", effects=fx.EffectsConfig(
            distortion=fx.DistortionConfig(n_sectors=n_sectors, person_tolerance=tolerance)))
        s = cap.capture(0, np.random.default_rng(0), roi_only=True)
        m = s.instance == 1
        return {(int(a), int(b)): p for a, b, p in zip(s.ring[m], s.column[m], s.points[m])}

    def error(a, b):
        keys = a.keys() & b.keys()
        assert len(keys) > 0.9 * len(a) > 80
        return np.array([np.linalg.norm(a[k] - b[k]) for k in keys])

    twin = points(9, 1e-9)  # slices of one column
    sliced = points(9, 0.003)
    e = error(twin, sliced)
    assert np.median(e) < 1e-3 and np.quantile(e, 0.95) < 5e-3
    e_old = error(twin, points(9, 0.0))
    assert np.median(e_old) > 3e-3 and np.quantile(e_old, 0.95) > 0.03
    # one grid of slices from the sweep's start, whatever the sectors (a still sensor); the
    # slice length comes from the joints' speed between sector times: equal to 0.1 mm
    other = points(17, 0.003)
    assert other.keys() == sliced.keys()
    for k in other:
        np.testing.assert_allclose(other[k], sliced[k], atol=1e-4)


def test_a_moving_sensor_casts_each_ray_from_its_pose_when_fired(body, street):
    """OS1-64 on the street's car roof at 8 m/s against the slow twin (one sector a column):
    9 sectors with per-ray sensor poses agree to float rounding; from the sectors' poses
    they were off by centimetres."""
    sensor = get_sensor("ouster-os1-64", "512x10")

    def points(n_sectors, per_ray):
        cap = Capture(street, sensor, body, [], mount="lidar_car_roof", start_time=2.0,
                      effects=fx.EffectsConfig(distortion=fx.DistortionConfig(
                          n_sectors=n_sectors, per_ray_sensor_pose=per_ray)))
        s = cap.capture(0, np.random.default_rng(0), visibility_actors=())
        m = (s.semantic != int(Semantic.UNLABELLED)) & (s.semantic != int(Semantic.GROUND))
        return {(int(a), int(b)): p for a, b, p in zip(s.ring[m], s.column[m], s.points[m])}

    def error(a, b):
        keys = a.keys() & b.keys()
        assert len(keys) > 0.99 * len(a) > 10000
        return np.array([np.linalg.norm(a[k] - b[k]) for k in keys])

    twin = points(sensor.columns, True)
    assert np.quantile(error(twin, points(9, True)), 0.99) < 1e-3
    assert np.quantile(error(twin, points(9, False)), 0.99) > 0.02


OS1 = get_sensor("ouster-os1-128")


# Sector timing (moved here from test_effects with the functions)


@pytest.mark.parametrize("n_sectors", [1, 4, 16])
def test_sectors_partition_the_sweep(n_sectors):
    p = OS1.pattern()
    period = OS1.frame_period
    sec = sector_of(p.time_offset, period, n_sectors)
    assert sec.shape == p.time_offset.shape and sec.min() == 0 and sec.max() == n_sectors - 1
    assert np.all(np.diff(sec) >= 0)  # rays are in time order, so sectors are too
    counts = np.bincount(sec, minlength=n_sectors)
    # 1024 columns split evenly: every sector holds the same whole columns
    np.testing.assert_array_equal(counts, p.n_rays // n_sectors)
    times = sector_times(2.0, period, n_sectors)
    assert times.shape == (n_sectors,)
    width = period / n_sectors
    # each sector's time is its mid time and lies inside the span of its rays' times
    np.testing.assert_allclose(times, 2.0 + (np.arange(n_sectors) + 0.5) * width)
    t = 2.0 + p.time_offset.astype(np.float64)
    for s in range(n_sectors):
        ts = t[sec == s]
        assert ts.min() >= 2.0 + s * width - 1e-6 and ts.max() < 2.0 + (s + 1) * width + 1e-6
        assert ts.min() - 1e-6 <= times[s] <= ts.max() + width / 2
    if n_sectors == 1:
        assert not sec.any() and times[0] == pytest.approx(2.0 + period / 2)
    assert fx.sector_of is sector_of and fx.sector_times is sector_times  # the old path


def test_movers_are_posed_at_their_returns_firing_time(body, street):
    """The street's car passing 4.5 m in front of the tripod at 8 m/s, against the exact slow
    twin: the scene stepped to each firing time and only the rays fired then cast. Each ray
    seeing the car where it was when the ray fired agrees to float rounding, with no seams;
    the sectors' frozen car was off by centimetres and tore at the seams."""
    sensor = get_sensor("ouster-os1-64", "512x10")
    start = 5.3  # the car at x = -2.6 m, driving +x past the tripod (which looks along +y)
    pattern = sensor.pattern(0)
    street.step_to(start)
    r, o = street.sensor_pose("lidar_tripod")
    car = np.unique(street.body_meshes["car"].instance)
    static = street.static_scene()
    twin = {}
    for t in np.unique(pattern.time_offset):
        idx = np.flatnonzero(pattern.time_offset == t)
        street.step_to(start + float(t))
        hits = cast(o, pattern.directions[idx].astype(np.float64) @ r.T, sensor.max_range, static,
                    street.dynamic_targets())
        on = np.isin(hits.instance, car)
        twin.update(zip(zip(pattern.ring[idx[on]].tolist(), pattern.column[idx[on]].tolist()),
                        hits.range[on].astype(np.float64)))
    assert len(twin) > 500

    def car_ranges(per_ray):
        cap = Capture(street, sensor, body, [], mount="lidar_tripod", start_time=start,
                      effects=fx.EffectsConfig(distortion=fx.DistortionConfig(n_sectors=9, per_ray_movers=per_ray)))
        s = cap.capture(0, np.random.default_rng(0), visibility_actors=())
        on = np.isin(s.instance, car)
        return dict(zip(zip(s.ring[on].tolist(), s.column[on].tolist()), s.range[on].astype(np.float64)))

    now = car_ranges(True)
    assert now.keys() == twin.keys(), "no ray leaves or joins the car's silhouette"
    err = np.array([abs(now[k] - twin[k]) for k in twin])
    assert err.max() < 1e-4
    old = car_ranges(False)
    common = old.keys() & twin.keys()
    old_err = np.array([abs(old[k] - twin[k]) for k in common])
    assert len(old.keys() ^ twin.keys()) > 10 or old_err.max() > 0.02


@pytest.mark.parametrize("t0", [0.0, 3.7, 1e12])
def test_firing_times_equal_one_unique_of_the_sums(t0):
    """The movers' poses a sweep: the distinct firing times and each sub-ray's slot among them,
    made from the offsets' unique kept across sweeps, equal np.unique of t0 + offsets, also
    where t0 is so large that neighbouring offsets round to one time, and when t0 changes."""
    from types import SimpleNamespace

    from simlidar.capture import Capture
    rng = np.random.default_rng(1)
    offsets = np.sort(rng.choice(np.arange(2000), 600)).astype(np.float32) * np.float32(5e-5)
    rays = np.sort(rng.choice(len(offsets), 300, replace=False))
    host = SimpleNamespace(_firing_memo={}, effects=SimpleNamespace(divergence=SimpleNamespace(sub_rays=3)))
    for start in (t0, t0 + 0.1, t0):  # a sweep, the next, and back: the last answer not reused
        sweep = SimpleNamespace(pattern=SimpleNamespace(time_offset=offsets), t0=start)
        want_t, want_slot = np.unique(start + offsets[rays].astype(np.float64), return_inverse=True)
        for _ in range(2):  # made, then taken from the memo
            times, slot = Capture._firing_times(host, rays, sweep)
            assert np.array_equal(times, want_t) and np.array_equal(slot, np.repeat(want_slot, 3))
    if t0 == 1e12:
        assert len(want_t) < len(np.unique(offsets[rays]))


def test_world_smpl_rows_are_their_own_arithmetic():
    """The capture poses a sweep's slices in one world_smpl call an actor (Capture._slice_smpl)
    where it made one a sector: each time's row equals that time alone, bit for bit, on a
    scene path (turned, lifted) and off one."""
    from simlidar import motions
    street = load_scene("street")
    rng = np.random.default_rng(2)
    walk = motions.make("walk", rng, fps=30.0, duration=3.0, speed=1.3)
    pelvis = np.array([0.0, 0.0, 0.9])
    times = np.sort(rng.uniform(-0.5, 4.0, 40))
    for actor in (Actor(walk, 1), Actor(walk, 2, path=street.people_paths[0], path_offset=1.7)):
        pose, trans = actor.world_smpl(times, pelvis)
        for i in (0, 7, 39):
            p1, t1 = actor.world_smpl(times[i:i + 1], pelvis)
            assert np.array_equal(p1[0], pose[i]) and np.array_equal(t1[0], trans[i])
        p2, t2 = actor.world_smpl(times[[3, 20]], pelvis)
        assert np.array_equal(p2, pose[[3, 20]]) and np.array_equal(t2, trans[[3, 20]])


def test_world_smpl_many_equals_one_call_an_actor():
    """scenario.world_smpl_many (the capture's people at the sector times and the slices: one
    ground query and one rotation conversion for all walkers) gives each actor what its own
    world_smpl gives, bit for bit: several paths of the street and one path twice (one ground
    query for all of them), an actor off any path, different times and counts per actor, and
    one of them alone (the reference: its ground query and conversions its own)."""
    from simlidar import motions
    from simlidar.scenario import world_smpl_many
    street = load_scene("street")
    rng = np.random.default_rng(4)
    walk = motions.make("walk", rng, fps=30.0, duration=3.0, speed=1.3)
    paths = street.people_paths
    actors = [Actor(walk, 1)] + [Actor(walk, 2 + i, path=p, path_offset=0.9 * i) for i, p in enumerate(paths)]
    actors.append(Actor(walk, 9, path=paths[0], path_offset=5.1, start=0.4))
    pelvis = [np.array([0.0, 0.01 * i, 0.9]) for i in range(len(actors))]
    times = [np.sort(rng.uniform(-0.5, 4.0, n)) for n in rng.integers(1, 12, len(actors))]
    many = world_smpl_many(actors, times, pelvis)
    for a, t, pr, (pose, trans) in zip(actors, times, pelvis, many):
        p1, t1 = a.world_smpl(t, pr)
        assert np.array_equal(p1, pose) and np.array_equal(t1, trans)
        for i in range(len(t)):  # one time alone, too
            p2, t2 = a.world_smpl(t[i:i + 1], pr)
            assert np.array_equal(p2[0], pose[i]) and np.array_equal(t2[0], trans[i])
    # The walkers stand on the street's ground, and turn with their paths.
    lifted = [trans for a, (_, trans) in zip(actors, many) if a.path is not None]
    assert len(lifted) >= 3 and all(np.isfinite(x).all() for x in lifted)
    assert world_smpl_many([], [], []) == []


def test_a_sector_ruled_out_for_a_person_holds_none_of_its_rays():
    """Capture._may_point_at skips a person's ray selection in a sector when the box of its
    boxes at every sector time lies in azimuths the sector has no ray in: then select finds
    none for any of those boxes (boxes all around the sensor, across the -pi seam too)."""
    from types import SimpleNamespace

    from simlidar.capture import _Bodies
    from simlidar.raycast import RoiSelector
    from simlidar.rotations import rot_z
    d = get_sensor("ouster-os1-64", "512x10").pattern(0).directions.astype(np.float64)
    az = np.arctan2(d[:, 1], d[:, 0])
    rng = np.random.default_rng(3)
    ruled_out = 0
    for trial in range(60):
        lo_az = rng.uniform(-np.pi, np.pi)
        inside = np.flatnonzero(np.abs((az - lo_az + np.pi) % (2 * np.pi) - np.pi) < 0.35)
        sel = RoiSelector(d[inside])
        pose = (rot_z(rng.uniform(-np.pi, np.pi)), rng.normal(0, 1, 3))
        centre = pose[1] + rng.normal(0, 8, 3) * [1, 1, 0.1]
        walk = np.linspace(0, 1, 4)[:, None] * rng.normal(0, 0.6, 3)  # 4 sector times
        lo = centre + walk - [0.4, 0.4, 0.9]
        hi = centre + walk + [0.4, 0.4, 0.9]
        bodies = SimpleNamespace(lo=lo[None], hi=hi[None], reach={})
        margin = np.radians(0.3)
        may = Capture._may_point_at(0, sel, bodies, pose, margin, 4)
        picked = [sel.select(pose[1], np.stack([lo[s], hi[s]]), margin=margin, rotation=pose[0]) for s in range(4)]
        if not may:
            ruled_out += 1
            assert all(len(p) == 0 for p in picked), trial
    assert 10 < ruled_out < 55
    assert _Bodies.__dataclass_fields__["reach"]


def _slice_groups_twin(rays, person_rays, time_offset, t0, t_s, slice_s):
    """Capture._slice_groups with set operations (its form before the masks)."""
    n_act = len(person_rays)
    if slice_s <= 0 or not any(len(r) for r in person_rays):
        return [(rays, t_s, [k for k in range(n_act) if len(person_rays[k])])]
    near = np.unique(np.concatenate([r for r in person_rays if len(r)]))
    near = near[np.isin(near, rays, assume_unique=True)]
    groups = []
    slot = np.floor(time_offset[near].astype(np.float64) / slice_s + 1e-5).astype(np.int64)
    for q in np.unique(slot):
        rays_g = near[slot == q]
        needed = [k for k in range(n_act)
                  if len(person_rays[k]) and np.isin(rays_g, person_rays[k], assume_unique=True).any()]
        groups.append((rays_g, t0 + (q + 0.5) * slice_s, needed))
    far = np.setdiff1d(rays, near, assume_unique=True)
    if len(far) and groups:
        j = int(np.argmin([abs(g[1] - t_s) for g in groups]))
        groups[j] = (np.sort(np.concatenate([groups[j][0], far])), groups[j][1], groups[j][2])
    elif len(far):
        groups.append((far, t_s, []))
    return groups


@pytest.mark.parametrize("seed", range(6))
def test_slice_groups_equal_their_set_operation_twin(seed):
    rng = np.random.default_rng(seed)
    offsets = np.sort(rng.uniform(0, 0.1, 4000)).astype(np.float32)
    rays = np.sort(rng.choice(4000, 1500, replace=False)).astype(np.int64)
    person_rays = [np.sort(rng.choice(rays, rng.integers(0, 200), replace=False)) for _ in range(4)]
    person_rays[1] = np.unique(np.concatenate([person_rays[1], rng.choice(4000, 30)]))  # some outside rays
    if seed == 5:
        person_rays = [np.zeros(0, np.int64)] * 4
    if seed == 4:
        rays = np.unique(np.concatenate(person_rays))  # no far rays
    for slice_s in (0.0, 0.004, 0.011):
        got = Capture._slice_groups(rays, person_rays, offsets, 3.0, 3.05, slice_s)
        want = _slice_groups_twin(rays, person_rays, offsets, 3.0, 3.05, slice_s)
        assert len(got) == len(want)
        for (r1, t1, n1), (r2, t2, n2) in zip(got, want):
            assert r1.dtype == r2.dtype and np.array_equal(r1, r2) and t1 == t2 and n1 == n2


def test_per_ray_draws_are_the_rays_rows_of_one_full_draw():
    """PerRayDraws: every ray's draw is its row of one draw for all rays, whoever asks; a
    stand-in whose draws nobody else reads hands them out uncopied, one sharing them copies
    (a caller writing into its draws leaves the other's as drawn)."""
    from simlidar.capture import PerRayDraws
    want = np.random.default_rng(7).standard_normal((50, 3))
    every = PerRayDraws(np.random.default_rng(7), 50, np.arange(50))
    assert np.array_equal(every.standard_normal((50, 3)), want)
    shared = []
    a = PerRayDraws(np.random.default_rng(7), 50, np.arange(50), shared)
    b = PerRayDraws(np.random.default_rng(7), 50, np.arange(10, 20), shared)
    got = a.standard_normal((50, 3))
    got[:] = 0.0
    assert np.array_equal(b.standard_normal((10, 3)), want[10:20])
    with pytest.raises(ValueError, match="rays"):
        PerRayDraws(np.random.default_rng(7), 50, np.arange(5)).random(6)


def test_draws_made_ahead_are_the_draws_made_in_place():
    """PerRayDraws with ``ahead`` (draw_ahead's draws, made from a copy of its generator in a
    thread): every child's draws, and those after them, are the numbers drawn in place, bit for
    bit, whether the plan matches the calls, stops short of them or differs from them; the
    generator handed to draw_ahead is left as it was, and ``plan`` gives the calls made."""
    from concurrent.futures import ThreadPoolExecutor

    from simlidar.capture import PerRayDraws, draw_ahead

    def draws(ahead, rays):
        top = PerRayDraws(np.random.default_rng(11), 40, rays, ahead=ahead)
        noise, drop = top.spawn(2)
        out = [noise.standard_normal(len(rays)), drop.random(len(rays)), drop.random((len(rays), 2)),
               noise.random(len(rays))]
        return out, top.plan()

    rays = np.arange(40)
    want, plan = draws(None, rays)
    assert plan == [[("standard_normal", (40,)), ("random", (40,))], [("random", (40,)), ("random", (40, 2))]]
    short = [plan[0][:1], plan[1][:1]]
    wrong = [[("random", (40,))] + plan[0][1:], plan[1]]  # the first call of the first child differs
    rng = np.random.default_rng(11)
    state = rng.bit_generator.state
    with ThreadPoolExecutor(max_workers=1) as pool:
        for p in (plan, short, wrong, plan[:1]):  # plan[:1]: one child where two are spawned
            for r in (rays, np.arange(5, 25)):
                got, again = draws(pool.submit(draw_ahead, rng, p), r)
                assert again == plan
                for g, w in zip(got, want):
                    w = w if len(r) == 40 else w[5:25]
                    assert g.dtype == w.dtype and np.array_equal(g, w)
    assert rng.bit_generator.state == state


def test_a_merge_from_a_copy_made_ahead_is_the_merge_from_the_store():
    """_BeamCache.merged from ``copied()`` (made in the builder thread) gives what it gives from
    its own copy, field for field; a copy made before a put, or another store's, is not used;
    and the store is left as it was."""
    from concurrent.futures import Future

    from simlidar.capture import _BeamCache, _beam_fields, _Beams

    rng = np.random.default_rng(3)

    def beams(rays):
        n = len(rays)
        ids = {"incidence": rng.random(n, np.float32), "instance": rng.integers(0, 9, n).astype(np.int32)}
        return _Beams(np.asarray(rays), rng.random(n), rng.random(n), None, rng.random(n) < 0.5, ids)

    def done(value):
        f = Future()
        f.set_result(value)
        return f

    def fields(b):
        return {k: v for k, v in _beam_fields(b).items() if v is not None}

    store, other = _BeamCache(20), _BeamCache(20)
    store.put(beams(np.arange(20)))
    other.put(beams(np.arange(20)))
    kept, fresh = np.arange(0, 20, 2), beams(np.arange(1, 20, 2))
    want = fields(store.merged(kept, [fresh]))
    before = {k: v.copy() for k, v in store.fields.items() if v is not None}
    for ahead, used in ((store.copied(), True), (other.copied(), False), (None, False)):
        made = done(ahead)
        got = store.merged(kept, [fresh], made)
        assert fields(got).keys() == want.keys()
        assert all(np.array_equal(fields(got)[k], want[k]) for k in want)
        assert (ahead is not None and fields(got)["range"] is ahead[2]["range"]) == used
    stale = store.copied()
    store.put(beams(np.arange(20)))  # the store changes after the copy: the copy is dropped
    assert stale[1] != store.version
    want = fields(store.merged(kept, [fresh]))
    got = fields(store.merged(kept, [fresh], done(stale)))
    assert all(np.array_equal(got[k], want[k]) for k in want)
    assert not all(np.array_equal(before[k], store.fields[k]) for k in before)  # (the put changed it)
    assert _BeamCache(5).copied() is None


def test_a_sweep_skins_each_distinct_pose_once(body, street):
    """Capture._pose_sweep skins a person posed bit for bit the same in two places (a slice
    across a sector's edge, the stamp at a slice's time) once: no two rows of a batch share an
    actor, a pose and a trans, and a walking subject's sliced sweep asks for such repeats.
    (The output is unchanged: the golden captures.)"""
    cap, actors = _walking_street(body, street)
    asked, skinned = [], []
    skin = cap._skin

    def counting(k_list, pose, trans):
        rows = [(k, p.tobytes(), t.tobytes()) for k, p, t in zip(k_list, np.asarray(pose), np.asarray(trans))]
        skinned.append(rows)
        return skin(k_list, pose, trans)

    cap._skin = counting
    build = cap._person_built

    def asking(built, k, t, verts, pool=None):
        asked.append((k, t))
        return build(built, k, t, verts, pool)

    cap._person_built = asking
    for k in range(3):
        scan = cap.capture(k, np.random.default_rng(k))
        assert (scan.instance == 1).sum() > 50
    for rows in skinned:
        assert len(set(rows)) == len(rows)
    # Every actor's body at the stamp (truth for all) and every slice's: more bodies than
    # rows skinned, over the sweeps.
    assert len(asked) + 3 * len(actors) > sum(len(rows) for rows in skinned)


def test_a_sweep_frees_each_person_scene_after_its_last_cast(body, street):
    """Capture._done_with lets go of a person's Embree scene once the last cast that uses it is
    done: after each cast, the only person meshes alive are those a later cast of the sweep
    still uses (and a visibility mesh built on the spot), and none outlives its sweep. (A
    sweep's scenes freed together at its end made the next sweep's builds fault their memory
    in again; the output is unchanged: the golden captures.)"""
    import weakref
    cap, actors = _walking_street(body, street)
    refs, checks, seen = [], [], weakref.WeakSet()  # a mesh's weak reference; the futures met
    build, done_with = cap._person_built, cap._done_with

    def recording(built, k, t, verts, pool=None):
        fut = build(built, k, t, verts, pool)
        if fut not in seen:  # a shared build is met again: one reference to its mesh
            seen.add(fut)
            fut.add_done_callback(lambda f: refs.append(weakref.ref(f.result())))
        return fut

    def checking(plan, gi, out):
        done_with(plan, gi, out)
        alive = sum(ref() is not None for ref in refs)
        checks.append(alive)
        assert alive <= len(out.users) + 1

    cap._person_built, cap._done_with = recording, checking
    for k in range(3):
        cap.capture(k, np.random.default_rng(k))
        assert all(ref() is None for ref in refs)
    assert len(refs) > 10 and len(checks) > 10


def test_a_still_sensor_builds_only_the_people_a_cone_reaches(body):
    """Capture._pose_sweep builds a person's mesh for a cast only when some beam's cone meets
    its box (or a visible share is measured among the cast's people): the crowd's sweeps
    built with every needed person (the cull switched off) are the same bit for bit, with
    more builds."""
    from simlidar.scenario import passersby
    crowd = load_scene("crowd")
    rng = np.random.default_rng(3)
    others, betas = passersby(crowd, rng, 3.0, 1.0)
    actors = [Actor(_standing(body, crowd.subject_region.mean(0), velocity=(0.8, 0.3)), 1)] + others

    def frames(cull):
        cap = Capture(crowd, get_sensor("ouster-os1-64", "512x10"), body, actors, mount="lidar_mast",
                      betas=np.stack([np.zeros(10)] + betas), effects=fx.effects_preset("realistic"),
                      start_time=1.0)
        if not cull:
            pose_sweep = cap._pose_sweep
            cap._pose_sweep = lambda plans, sweep, bodies, out, pool, still=None, seen_in=(): pose_sweep(
                plans, sweep, bodies, out, pool)
        return [cap.capture(k, np.random.default_rng(k)) for k in range(3)], cap

    (a, cap_a), (b, cap_b) = frames(True), frames(False)
    assert len(actors) > 10 and cap_a.builds < 0.9 * cap_b.builds
    for sa, sb in zip(a, b):
        assert (sa.semantic == int(Semantic.PERSON)).sum() > 500
        assert sa.rays_cast == sb.rays_cast
        for f in sa.POINT_FIELDS:
            x, y = getattr(sa, f), getattr(sb, f)
            assert x.dtype == y.dtype and np.array_equal(x, y), f
        for pa, pb in zip(sa.people, sb.people):  # (nan where not measured: compared as bytes)
            assert pa.part_visibility.tobytes() == pb.part_visibility.tobytes()
            assert np.float64(pa.visible_share).tobytes() == np.float64(pb.visible_share).tobytes()
        assert np.isfinite(sa.people[0].visible_share)


def test_pose_track_rows_are_their_own_arithmetic():
    """The movers are posed once a sweep at all its firing times (Capture._mover_poses) where
    each sector posed them at its own: a _PoseTrack's pose at a time equals, bit for bit, the
    one it gives that time among others, turning and moving, inside and outside its times."""
    from simlidar.capture import _PoseTrack
    from simlidar.rotations import axis_angle_to_matrix
    rng = np.random.default_rng(5)
    times = np.linspace(2.0, 2.1, 9)
    rotations = axis_angle_to_matrix(rng.normal(0, 0.3, (9, 3)))
    track = _PoseTrack(times, rotations, rng.uniform(-5, 5, (9, 3)))
    t_all = np.unique(rng.uniform(1.99, 2.11, 1024))
    r_all, o_all = track.at(t_all)
    for pick in (np.arange(100, 214), np.array([0]), np.sort(rng.choice(1024, 37, replace=False))):
        r, o = track.at(t_all[pick])
        assert np.array_equal(r, r_all[pick]) and np.array_equal(o, o_all[pick])
