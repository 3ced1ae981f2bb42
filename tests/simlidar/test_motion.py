"""simlidar.motion (now simlidar.motions.record, .amass, .cli): the Motion record, resampling, files, AMASS import, the preview command."""
import subprocess
import sys

import numpy as np
import pytest

from simlidar import rotations as rot
from simlidar.motion import Motion, load_amass, main  # the kept import path (simlidar.motions.*)


def _motion(T=31, fps=30.0, seed=0):
    rng = np.random.default_rng(seed)
    # a smooth rotation per joint: constant angular velocity about a fixed axis
    axis = rng.normal(size=(24, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    t = np.arange(T) / fps
    pose = axis[None] * (0.2 + 1.5 * t)[:, None, None]
    trans = np.stack([t, 2 * t, np.ones(T)], 1)
    return Motion(pose=pose, trans=trans, betas=rng.normal(size=10), fps=fps, name="test")


@pytest.mark.parametrize("field,value,msg", [
    ("pose", np.zeros((5, 23, 3)), "pose"),
    ("trans", np.zeros((4, 3)), "trans"),
    ("betas", np.zeros(16), "betas"),
    ("fps", 0.0, "fps"),
    ("fps", -30.0, "fps"),
])
def test_validation_names_the_argument(field, value, msg):
    kw = dict(pose=np.zeros((5, 24, 3)), trans=np.zeros((5, 3)), betas=np.zeros(10), fps=30.0)
    kw[field] = value
    with pytest.raises(ValueError, match=msg):
        Motion(**kw)


def test_nan_rejected():
    pose = np.zeros((5, 24, 3))
    pose[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Motion(pose=pose, trans=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="trans"):
        Motion(pose=np.zeros((5, 24, 3)), trans=np.full((5, 3), np.inf))


def test_arrays_are_read_only_and_72_accepted():
    m = Motion(pose=np.zeros((3, 72)), trans=np.zeros((3, 3)))
    assert m.pose.shape == (3, 24, 3)
    with pytest.raises(ValueError):
        m.pose[0, 0, 0] = 1.0


def test_sample_hits_frames_and_interpolates_at_constant_angular_speed():
    m = _motion()
    pose, trans = m.sample(m.times)
    np.testing.assert_allclose(pose, m.pose, atol=1e-9)
    # halfway between frames 3 and 4: the rotation about the fixed axis is the mean angle
    t = 3.5 / m.fps
    p, tr = m.sample(np.array([t]))
    np.testing.assert_allclose(p[0], 0.5 * (m.pose[3] + m.pose[4]), atol=1e-9)
    np.testing.assert_allclose(tr[0], 0.5 * (m.trans[3] + m.trans[4]), atol=1e-12)
    # outside the span: held
    p, tr = m.sample(np.array([-1.0, 99.0]))
    np.testing.assert_allclose(tr, m.trans[[0, -1]])


def _sample_one_by_one(m, times):
    """Motion.sample as it was before sample_many batched it: the exact twin."""
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    T = m.num_frames
    if T == 1:
        return np.repeat(m.pose, len(t), 0), np.repeat(m.trans, len(t), 0)
    f = np.clip(t * m.fps, 0.0, T - 1)
    i0 = np.minimum(np.floor(f).astype(np.int64), T - 2)
    w = f - i0
    q_mid = rot.slerp(rot.axis_angle_to_quat(m.pose[i0]), rot.axis_angle_to_quat(m.pose[i0 + 1]), w[:, None])
    return rot.quat_to_axis_angle(q_mid), (1.0 - w)[:, None] * m.trans[i0] + w[:, None] * m.trans[i0 + 1]


def test_sample_many_equals_each_motion_sampled_alone_bit_for_bit():
    """One batch of several motions' rows (the capture's people, a few times each) gives each
    motion what sampling it alone gave: rotations near zero and near pi, a one-frame motion,
    times outside the motion, one time and many."""
    from simlidar.motions.record import sample_many
    rng = np.random.default_rng(8)
    motions = []
    for T, scale in ((40, 0.5), (7, 3.1), (1, 1.0), (300, 1e-7), (2, 2.0)):
        pose = rng.normal(0, scale, (T, 24, 3))
        pose[:, 3] = 0.0  # a joint at rest
        motions.append(Motion(pose, rng.normal(0, 1, (T, 3)), fps=float(rng.integers(10, 60))))
    for sizes in ((1, 1, 1, 1, 1), (9, 3, 2, 40, 1), (0, 5, 0, 1, 17)):
        times = [rng.uniform(-0.5, m.duration + 0.5, n) for m, n in zip(motions, sizes)]
        batch = sample_many(motions, times)
        for m, t, (pose, trans) in zip(motions, times, batch):
            want_pose, want_trans = _sample_one_by_one(m, t)
            assert pose.tobytes() == want_pose.tobytes() and pose.shape == want_pose.shape
            assert trans.tobytes() == want_trans.tobytes()
            alone = m.sample(t)
            assert alone[0].tobytes() == pose.tobytes() and alone[1].tobytes() == trans.tobytes()
    assert sample_many([], []) == []
    with pytest.raises(ValueError, match="times"):
        sample_many(motions[:1], [np.array([0.0, np.nan])])


def test_resample_keeps_duration_and_matches_analytic_motion():
    m = _motion(T=31, fps=30.0)
    r = m.resample(100.0)
    assert r.fps == 100.0 and len(r) == 101 and r.duration == pytest.approx(m.duration)
    t = r.times
    np.testing.assert_allclose(r.trans[:, 1], 2 * t, atol=1e-12)
    # the angle grows linearly in time (slerp at constant speed)
    angle = np.linalg.norm(r.pose[:, 5], axis=1)
    np.testing.assert_allclose(angle, 0.2 + 1.5 * t, atol=1e-9)
    with pytest.raises(ValueError, match="fps"):
        m.resample(0)


def test_slerp_takes_short_path_across_pi():
    # a rotation passing through pi flips the axis-angle sign; sampling must not swing back through 0
    pose = np.zeros((2, 24, 3))
    pose[0, 1] = [0, 0, np.pi - 0.1]
    pose[1, 1] = [0, 0, -(np.pi - 0.1)]   # the same as pi + 0.1
    m = Motion(pose=pose, trans=np.zeros((2, 3)), fps=1.0)
    p, _ = m.sample(np.array([0.5]))
    assert np.linalg.norm(p[0, 1]) == pytest.approx(np.pi, abs=1e-6)


def test_with_speed_and_slice():
    m = _motion(T=61)
    fast = m.with_speed(2.0)
    assert fast.fps == m.fps and fast.duration == pytest.approx(m.duration / 2)
    np.testing.assert_allclose(fast.trans[:, 0], 2 * fast.times, atol=1e-12)
    s = m.slice(10, 20)
    assert len(s) == 10
    np.testing.assert_array_equal(s.pose, m.pose[10:20])
    with pytest.raises(ValueError, match="slice"):
        m.slice(20, 10)
    with pytest.raises(ValueError, match="factor"):
        m.with_speed(0.0)


def test_save_load_round_trip(tmp_path):
    m = _motion()
    path = m.save(tmp_path / "sub" / "m.npz")
    back = Motion.load(path)
    np.testing.assert_array_equal(back.pose, m.pose)
    np.testing.assert_array_equal(back.trans, m.trans)
    np.testing.assert_array_equal(back.betas, m.betas)
    assert back.fps == m.fps and back.name == "test"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["m.npz"]   # no temp file left
    np.savez(tmp_path / "bad.npz", foo=np.zeros(3))
    with pytest.raises(ValueError, match="expected"):
        Motion.load(tmp_path / "bad.npz")


def _amass_arrays(T=50, fps=120.0, seed=0):
    rng = np.random.default_rng(seed)
    poses = rng.normal(scale=0.3, size=(T, 156))
    return poses, rng.normal(size=(T, 3)), rng.normal(size=16), fps


def test_amass_both_layouts_agree(tmp_path):
    poses, trans, betas, fps = _amass_arrays()
    np.savez(tmp_path / "a.npz", poses=poses, trans=trans, betas=betas, mocap_framerate=fps, gender="neutral")
    np.savez(tmp_path / "b.npz", root_orient=poses[:, :3], pose_body=poses[:, 3:66], pose_hand=poses[:, 66:],
             trans=trans, betas=betas, mocap_frame_rate=fps, gender="neutral")
    a, b = load_amass(tmp_path / "a.npz"), load_amass(tmp_path / "b.npz")
    np.testing.assert_allclose(a.pose, b.pose)
    np.testing.assert_allclose(a.pose.reshape(-1, 72)[:, :66], poses[:, :66])
    assert np.all(a.pose[:, 22:] == 0)             # SMPL's hand joints zeroed
    np.testing.assert_allclose(a.betas, betas[:10])
    assert a.fps == 120.0
    r = load_amass(tmp_path / "a.npz", fps=30.0)
    assert r.fps == 30.0 and len(r) == int(np.floor(49 / 120 * 30 + 1e-9)) + 1
    np.testing.assert_allclose(r.trans[1], trans[4], atol=1e-12)   # frame 1 at 30 = frame 4 at 120


def test_amass_wrong_keys(tmp_path):
    np.savez(tmp_path / "w.npz", foo=np.zeros((3, 3)), trans=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="foo"):
        load_amass(tmp_path / "w.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot read"):
        load_amass(tmp_path / "junk.npz")


def test_amass_upright_root_is_our_upright():
    # AMASS stands people up with the root turning y-up into z-up: the head is then above the pelvis.
    up = rot.axis_angle_to_matrix(np.array([np.pi / 2, 0, 0])) @ np.array([0, 1.0, 0])
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-12)


def test_cli_unknown_action_one_line(capsys):
    assert main(["preview", "dance", "--out", "x.png"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "walk" in err[0] and "dance" in err[0]


@pytest.mark.slow
def test_cli_preview_png(tmp_path):
    out = tmp_path / "w.png"
    r = subprocess.run([sys.executable, "-m", "simlidar.motion", "preview", "walk", "--out", str(out),
                        "--duration", "1", "--frames", "3", "--skeleton"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 1000 and str(out) in r.stdout


def test_both_module_paths_run_the_same_command(tmp_path):
    # the command's new home (simlidar/motions/__main__.py) and the kept one (simlidar/motion.py)
    # answer bad input with the same single line, writing nothing
    lines = []
    for module in ("simlidar.motions", "simlidar.motion"):
        r = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", module, "preview", "dance",
                            "--out", str(tmp_path / "x.png")], capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        lines.append(r.stderr.strip().splitlines())
    assert lines[0] == lines[1] and len(lines[0]) == 1 and "dance" in lines[0][0]
    assert list(tmp_path.iterdir()) == []
