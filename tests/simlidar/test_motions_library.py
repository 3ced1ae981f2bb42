"""The procedural library, checked on the real default body's mesh (independent of the planner)."""
import numpy as np
import pytest

from simlidar import motions
from simlidar import rotations as rot
from simlidar.body import load_body
from simlidar.skeleton import JOINT_INDEX

FPS = 30.0
LOCO = ["walk", "jog", "run", "walk_curve", "side_step", "walk_backward", "turn_in_place"]


@pytest.fixture(scope="module")
def body():
    return load_body()


def _posed(body, m):
    verts, joints = body.forward(m.pose, m.betas, m.trans)
    return verts.astype(np.float64), joints.astype(np.float64)


def _foot_vertices(body, side):
    parts = (JOINT_INDEX[f"{side}_ankle"], JOINT_INDEX[f"{side}_foot"])
    return np.flatnonzero(np.isin(body.part_labels, parts))


def stance_slips(verts, idx, touch=0.01):
    """Horizontal slide (m) of one foot over each of its ground contacts, measured on the mesh.

    A contact is a run of frames whose lowest foot vertex is within `touch` of the ground;
    per frame step, the slide is the mean horizontal motion of the vertices touching the ground
    in both frames, summed over the contact.
    """
    foot = verts[:, idx]                                   # (T, n, 3)
    low = foot[..., 2] < touch
    on = low.any(1)
    slips, cur = [], 0.0
    for t in range(1, len(foot)):
        both = low[t] & low[t - 1]
        if on[t] and on[t - 1] and both.any():
            cur += np.linalg.norm(foot[t, both, :2] - foot[t - 1, both, :2], axis=1).mean()
        elif cur > 0 or not on[t]:
            if cur > 0:
                slips.append(cur)
            cur = 0.0
    if cur > 0:
        slips.append(cur)
    return np.array(slips)


@pytest.mark.parametrize("name", motions.ACTIONS)
def test_deterministic_for_a_seed_and_different_across_seeds(name):
    a = motions.make(name, np.random.default_rng(7), duration=motions.DEFAULT_DURATION.get(name, 3.0))
    b = motions.make(name, np.random.default_rng(7), duration=motions.DEFAULT_DURATION.get(name, 3.0))
    c = motions.make(name, np.random.default_rng(8), duration=motions.DEFAULT_DURATION.get(name, 3.0))
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.trans, b.trans)
    assert a.pose.shape[1:] == (24, 3) and a.trans.shape == (len(a), 3) and a.fps == FPS
    assert not (a.pose.shape == c.pose.shape and np.allclose(a.pose, c.pose))


@pytest.mark.parametrize("name", motions.ACTIONS)
def test_feet_on_ground_and_no_jumps(body, name):
    m = motions.make(name, np.random.default_rng(3))
    verts, joints = _posed(body, m)
    low = verts[..., 2].min(1)
    # Never below the ground by more than 1 cm (mix: transitions may sink a little more).
    assert low.min() > (-0.04 if name == "mix" else -0.01), low.min()
    if name not in ("jog", "run", "jump", "mix"):
        # someone is always standing on the ground
        assert np.abs(low).max() < 0.01, np.abs(low).max()
    # No frame-to-frame teleport: joints stay under 15 m/s (a kicking or sprinting foot), and no
    # isolated spike several times faster than both neighbouring frame steps.
    d = np.linalg.norm(np.diff(joints, axis=0), axis=-1)   # (T-1, 24)
    assert d.max() * m.fps < 15.0
    spike = d[1:-1] > 3 * np.maximum(d[:-2], d[2:]) + 0.01
    assert not spike.any()


@pytest.mark.parametrize("name,speed", [("walk", 0.8), ("walk", 1.3), ("walk", 1.8), ("jog", 2.5),
                                        ("run", 2.5), ("run", 4.0), ("run", 6.0), ("walk_backward", 0.9),
                                        ("side_step", 0.4)])
def test_measured_speed_matches_requested(body, name, speed):
    m = motions.make(name, np.random.default_rng(1), speed=speed, duration=4.0)
    _, joints = _posed(body, m)
    pelvis = joints[:, 0, :2]
    measured = np.linalg.norm(pelvis[-1] - pelvis[0]) / m.duration
    assert measured == pytest.approx(speed, rel=0.10)


@pytest.mark.parametrize("name", LOCO + ["idle", "squat", "kick", "jump", "bend_pick_up"])
def test_stance_foot_slips_less_than_2cm(body, name):
    m = motions.make(name, np.random.default_rng(2), duration=motions.DEFAULT_DURATION.get(name, 4.0))
    verts, _ = _posed(body, m)
    for side in ("left", "right"):
        slips = stance_slips(verts, _foot_vertices(body, side))
        assert len(slips) > 0
        assert slips.max() < 0.02, (side, slips.max())


def test_double_stance_and_squat_ends_touch_ground(body):
    m = motions.make("walk", np.random.default_rng(4), speed=1.2)
    verts, _ = _posed(body, m)
    lows = [verts[:, _foot_vertices(body, s), 2].min(1) for s in ("left", "right")]
    both = (lows[0] < 0.01) & (lows[1] < 0.01)
    assert both.sum() > 5                                 # walking has double support
    assert np.abs(verts[both][..., 2].min(1)).max() < 0.01
    s = motions.make("squat", np.random.default_rng(4))
    v, j = _posed(body, s)
    for f in (0, -1):
        assert abs(v[f, :, 2].min()) < 0.01
    assert j[:, 0, 2].min() < j[0, 0, 2] - 0.2            # it really squats


def _local_angles(m, joint):
    return rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(m.pose[:, JOINT_INDEX[joint]]))


@pytest.mark.parametrize("name", motions.ACTIONS)
def test_knees_and_elbows_bend_one_way_within_limits(name):
    m = motions.make(name, np.random.default_rng(5))
    lim = np.deg2rad(150)
    for side in ("left", "right"):
        knee = _local_angles(m, f"{side}_knee")
        assert knee[:, 0].min() > -np.deg2rad(2) and knee[:, 0].max() < lim
        assert np.abs(knee[:, 1:]).max() < np.deg2rad(5)   # a hinge
        elbow = _local_angles(m, f"{side}_elbow")
        flex = -elbow[:, 1] if side == "left" else elbow[:, 1]
        assert flex.min() > -np.deg2rad(2) and flex.max() < lim
        assert np.abs(elbow[:, [0, 2]]).max() < np.deg2rad(5)


def test_faces_travel_direction_and_heading():
    m = motions.make("walk", np.random.default_rng(0), speed=1.2, heading=0.0)
    np.testing.assert_allclose(m.pose[0, 0], [np.pi / 2, 0, 0], atol=0.2)   # upright, facing -y
    assert m.trans[-1, 1] < m.trans[0, 1] - 3.0
    m2 = motions.make("walk", np.random.default_rng(0), speed=1.2, heading=np.pi / 2, start=(5.0, 1.0))
    assert m2.trans[-1, 0] > m2.trans[0, 0] + 3.0          # heading pi/2 faces +x


@pytest.mark.parametrize("kw,match", [
    (dict(name="dance"), "walk"), (dict(name="walk", speed=9.0), "speed"), (dict(name="wave", speed=1.0), "speed"),
    (dict(name="walk", fps=0.0), "fps"), (dict(name="walk", handedness="both"), "handedness"),
    (dict(name="walk", betas=np.zeros(3)), "betas"), (dict(name="walk", amplitude=0.0), "amplitude"),
])
def test_bad_arguments(kw, match):
    name = kw.pop("name")
    with pytest.raises(ValueError, match=match):
        motions.make(name, np.random.default_rng(0), **kw)
    with pytest.raises(ValueError, match="rng"):
        motions.make("walk", 0)


def test_mix_is_continuous_sequence():
    m = motions.make("mix", np.random.default_rng(11), duration=10.0)
    assert m.name.startswith("mix:") and m.name.count("+") >= 1
    assert len(m) == 301
    q = rot.axis_angle_to_quat(m.pose)
    # angle between successive rotations of every joint: bounded, no pops at the joins
    dot = np.abs(np.sum(q[1:] * q[:-1], -1)).clip(max=1)
    assert (2 * np.arccos(dot)).max() < np.deg2rad(45)
