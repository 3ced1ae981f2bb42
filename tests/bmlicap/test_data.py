"""Readers tested on small files written in each real format (REFERENCE.md section 1), then
windowing, fixed-P sampling, normalisation and mixing."""
import json
import pickle

import h5py
import numpy as np
import pytest

from bmlicap import data
from bmlicap.readers import DatasetFormatError


def _smpl(rng, n):
    pose = (0.2 * rng.normal(size=(n, 72))).astype(np.float32)
    betas = (0.5 * rng.normal(size=(n, 10))).astype(np.float32)
    trans = (rng.normal(size=(n, 3)) + [8.0, 1.0, 0.0]).astype(np.float32)
    return pose, betas, trans


def _cloud(rng, n, centre):
    return (rng.normal(scale=0.3, size=(n, 3)) + centre).astype(np.float32)


# ----------------------------------------------------------------------------- LiDARHuman26M

def _write_lidarcap(path, rng, n=20, dtype=np.float64, masked=False, nested=False, extra=True):
    pose, betas, trans = _smpl(rng, n)
    # one capture: a person walking 5 cm a frame (a jump of metres would be a seam between two)
    trans = (trans[0] + 0.05 * np.arange(n)[:, None]).astype(np.float32)
    full = rng.normal(scale=0.5, size=(n, 24, 3))
    pts = np.stack([_cloud(rng, 512, t) for t in trans])
    num = rng.integers(100, 513, n)
    pts[0, 3] = np.nan  # a NaN point the reader must drop
    num[1] = 512
    arrays = {"pose": pose, "shape": betas, "trans": trans, "full_joints": full, "points_num": num,
              ("masked_point_clouds" if masked else "point_clouds"): pts}
    if masked:
        arrays["point_clouds"] = np.zeros_like(pts)  # must be ignored in favour of the masked ones
    if extra:
        arrays.update(rotmats=np.tile(np.eye(3), (n, 24, 1, 1)), lidar_to_mocap_RT=np.tile(np.eye(4), (n, 1, 1)),
                      body_label=np.ones((n, 512), bool), backgrounds=np.zeros((n, 512, 3)))
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            v = np.asarray(v)
            if nested:
                v = v.reshape((n // 4, 4) + v.shape[1:])  # the (S, 16, ...) variant, 4 frames here
            f[k] = v.astype(dtype) if v.dtype.kind == "f" else v
    return pose, betas, trans, full, pts, num


@pytest.mark.parametrize("masked,nested", [(False, False), (True, False), (False, True)])
def test_lidarcap_hdf5_round_trip(tmp_path, rng, masked, nested):
    path = tmp_path / "lidarcap_test.hdf5"
    pose, betas, trans, full, pts, num = _write_lidarcap(path, rng, masked=masked, nested=nested)
    (seq,) = data.read(path)
    assert seq.source == "lidarhuman26m" and seq.name == "lidarcap_test" and seq.fps == 10.0 and len(seq) == 20
    np.testing.assert_allclose(seq.pose, pose.reshape(20, 24, 3), rtol=1e-6)
    np.testing.assert_allclose(seq.betas, betas, rtol=1e-6)
    np.testing.assert_allclose(seq.joints, full + trans[:, None], rtol=1e-5)  # full_joints lack trans
    assert seq.pose.dtype == np.float32 and seq.points[0].dtype == np.float32  # float64 files come in as float32
    # the NaN is dropped; points_num distinct finite rows remain (the packer drops NaNs before counting)
    assert len(seq.points[0]) == num[0] and np.isfinite(seq.points[0]).all()
    assert len(seq.points[1]) == 512
    np.testing.assert_allclose(seq.points[2], pts[2, :num[2]], rtol=1e-6)
    assert set(seq.extras) == {"rotmats", "lidar_to_mocap_RT", "body_label", "backgrounds"}


def test_lidarcap_parity_windows_are_points_minus_trans(tmp_path, rng):
    path = tmp_path / "x.hdf5"
    _write_lidarcap(path, rng, n=40, extra=False)
    seqs = data.read(path)
    cfg = data.WindowConfig(frames=16, normalise="trans")
    wins = list(data.make_windows(seqs[0], cfg, np.random.default_rng(1)))
    assert [w.start for w in wins] == [0, 16]  # non-overlapping, start 16 * index
    w = wins[1]
    np.testing.assert_allclose(w.center, seqs[0].trans[16:32])
    np.testing.assert_allclose(w.trans, 0.0, atol=1e-6)
    # joints in the parity frame are the file's full_joints
    with h5py.File(path) as f:
        np.testing.assert_allclose(w.joints, f["full_joints"][16:32], atol=1e-5)


def test_lidarhuman26m_raw_layout(tmp_path, rng):
    import trimesh

    root = tmp_path / "LiDARHuman26M"
    pose, betas, trans = _smpl(rng, 3)
    for i in range(3):
        pdir = root / "labels" / "3d" / "pose" / "5"
        pdir.mkdir(parents=True, exist_ok=True)
        (pdir / f"{i + 1:06d}.json").write_text(json.dumps(
            {"beta": betas[i].tolist(), "pose": pose[i].tolist(), "trans": trans[i].tolist()}))
        if i != 1:  # frame 2 has no human points
            sdir = root / "labels" / "3d" / "segment" / "5"
            sdir.mkdir(parents=True, exist_ok=True)
            trimesh.PointCloud(_cloud(rng, 30 + i, trans[i])).export(sdir / f"{i + 1:06d}.ply")
    (seq,) = data.read(root)
    assert seq.name == "5" and len(seq) == 3 and seq.joints is None
    assert [len(p) for p in seq.points] == [30, 0, 32]
    np.testing.assert_allclose(seq.trans, trans, rtol=1e-6)
    np.testing.assert_array_equal(seq.extras["frame_id"], [1, 2, 3])


# ----------------------------------------------------------------------------- SLOPER4D

@pytest.mark.parametrize("spelling", ["opt", "plain"])
def test_sloper4d_both_key_spellings(tmp_path, rng, spelling):
    n = 12
    pose, _, trans = _smpl(rng, n)
    frames = np.arange(100, 100 + n)  # absolute frame numbers, as in frame_num and lidar_traj column 0
    point_frame = frames[[0, 2, 3, 7]]
    clouds = [_cloud(rng, 40 + i, trans[f - 100]).astype(np.float64) for i, f in enumerate(point_frame)]
    traj = np.concatenate([frames[:, None], rng.normal(size=(n, 3)), np.tile([0, 0, 0, 1], (n, 1)),
                           frames[:, None] / 20.0], 1)
    sp = {"beta": rng.normal(size=10).astype(np.float32), "gender": "male", "point_clouds": clouds,
          "point_frame": point_frame}
    sp.update({"opt_pose": pose, "opt_trans": trans} if spelling == "opt" else {"pose": pose, "trans": trans})
    d = {"framerate": 20, "total_frames": n, "frame_num": frames.tolist(), "first_person": {"lidar_traj": traj},
         "second_person": sp}
    path = tmp_path / "seq009_running_002_labels.pkl"
    path.write_bytes(pickle.dumps(d, protocol=4))
    if spelling == "plain":  # only the baseline poses: refused, never read as the optimised ones
        with pytest.raises(DatasetFormatError, match="opt_pose"):
            data.read(path)
        return
    (seq,) = data.read(path)
    assert seq.source == "sloper4d" and seq.name == "seq009_running_002" and seq.fps == 20.0
    np.testing.assert_allclose(seq.pose.reshape(n, 72), pose)
    assert [len(p) for p in seq.points] == [40, 0, 41, 42, 0, 0, 0, 43, 0, 0, 0, 0]
    np.testing.assert_allclose(seq.betas[5], sp["beta"])


def test_sloper4d_opt_spelling_wins_over_plain(tmp_path, rng):
    pose, _, trans = _smpl(rng, 2)
    d = {"framerate": 20, "second_person": {"opt_pose": pose, "opt_trans": trans, "pose": pose * 0,
                                            "trans": trans * 0, "beta": np.zeros(10), "point_clouds": [],
                                            "point_frame": []}}
    path = tmp_path / "s_labels.pkl"
    path.write_bytes(pickle.dumps(d))
    np.testing.assert_allclose(data.read(path)[0].trans, trans)


# ----------------------------------------------------------------------------- FreeMotion / NoiseMotion

def _livehps_frames(rng, motions=(("m1", 5), ("m2", 3)), views=3):
    out = []
    for mid, n in motions:
        pose, betas, trans = _smpl(rng, n)
        for i in range(n):
            fr = {"motion_id": mid, "gt": pose[i], "shape": betas[0]}
            if views == 1:
                fr["pc"] = _cloud(rng, 50, 0)
            for v in range(1, views + 1 if views > 1 else 1):
                fr[f"pc_{v}"] = _cloud(rng, 50 + v, 0)
                fr[f"T_{v}"] = trans[i] + v
            out.append(fr)
    return out


def test_freemotion_three_views(tmp_path, rng):
    frames = _livehps_frames(rng)
    path = tmp_path / "fm_test2.pkl"
    path.write_bytes(pickle.dumps(frames))
    seqs = data.read(path, view=2)
    assert [s.name for s in seqs] == ["m1", "m2"] and [len(s) for s in seqs] == [5, 3]
    assert all(len(p) == 52 for p in seqs[0].points)
    # LiveHPS's T is the pelvis position (its test adds it to root-aligned joints)
    np.testing.assert_allclose(seqs[1].joints[0, 0], frames[5]["T_2"], atol=1e-5)
    np.testing.assert_allclose(seqs[1].extras["pelvis"][0], frames[5]["T_2"])
    np.testing.assert_allclose(seqs[1].pose[2].reshape(72), frames[7]["gt"])


def test_noisemotion_single_view_pc_key(tmp_path, rng):
    frames = _livehps_frames(rng, motions=(("a", 4), ("b", 2), ("a", 2)), views=1)
    path = tmp_path / "noisemotion.pkl"
    path.write_bytes(pickle.dumps(frames, protocol=2))
    seqs = data.read(path, source="noisemotion")
    assert [s.name for s in seqs] == ["a", "b", "a#1"] and seqs[0].source == "noisemotion"
    np.testing.assert_allclose(seqs[0].joints[:, 0], 0.0, atol=1e-6)  # no T_1: the pelvis at zeros, as LiveHPS
    with pytest.raises(DatasetFormatError, match="pc_2"):
        data.read(path, view=2)


# ----------------------------------------------------------------------------- bad files

def test_corrupt_and_foreign_files_give_one_clear_error(tmp_path):
    bad = tmp_path / "broken.hdf5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetFormatError, match="broken.hdf5"):
        data.read(bad)
    other = tmp_path / "sim.h5"
    with h5py.File(other, "w") as f:
        f["something"] = np.zeros(3)
    with pytest.raises(DatasetFormatError, match="simlidar-dataset"):
        data.read(other)
    junk = tmp_path / "x_labels.pkl"
    junk.write_bytes(b"\x80\x04garbage")
    with pytest.raises(DatasetFormatError, match="x_labels.pkl"):
        data.read(junk)
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps([{"motion_id": 1, "f": __import__("os").getcwd}]))
    with pytest.raises(DatasetFormatError, match="refusing"):
        data.read(evil)
    with pytest.raises(DatasetFormatError, match="no such file"):
        data.read(tmp_path / "missing.pkl")


# ----------------------------------------------------------------------------- windows

def test_fix_point_count_repeat_sample_and_fps(rng):
    few = _cloud(rng, 10, 0)
    pts, mask = data.fix_point_count(few, 32, rng)
    assert pts.shape == (32, 3) and mask.sum() == 10
    np.testing.assert_array_equal(pts[:10], few)
    assert all(any(np.array_equal(p, q) for q in few) for p in pts)  # only repeats of real points
    many = _cloud(rng, 300, 0)
    for method in ("random", "fps"):
        pts, mask = data.fix_point_count(many, 64, rng, method)
        assert mask.all() and len(np.unique(pts, axis=0)) == 64
    empty, mask = data.fix_point_count(np.full((3, 3), np.nan), 8, rng)
    assert not mask.any() and np.all(empty == 0)
    with pytest.raises(ValueError, match="method"):
        data.fix_point_count(few, 8, rng, "grid")


def _toy_sequence(rng, n=40, name="toy"):
    pose, betas, trans = _smpl(rng, n)
    joints = rng.normal(scale=0.5, size=(n, 24, 3)).astype(np.float32) + trans[:, None]
    points = [_cloud(rng, int(k), t) for k, t in zip(rng.integers(20, 80, n), trans)]
    points[5] = np.zeros((0, 3), np.float32)
    return data.Sequence(name, "test", 10.0, pose, betas, trans, points, joints)


def test_windows_centroid_normalisation_and_shapes(rng):
    seq = _toy_sequence(rng)
    cfg = data.WindowConfig(frames=8, stride=4, points=64)
    wins = list(data.make_windows(seq, cfg, np.random.default_rng(0)))
    assert [w.start for w in wins] == list(range(0, 33, 4))
    w = wins[1]  # frames 4..11, frame 5 empty
    assert w.points.shape == (8, 64, 3) and w.mask.shape == (8, 64) and w.joints.shape == (8, 24, 3)
    assert not w.observed[1] and np.all(w.points[1] == 0)
    real = np.concatenate([seq.points[t] for t in range(4, 12)])  # centred on all measured points
    np.testing.assert_allclose(w.center[0], real.mean(0), atol=1e-5)
    np.testing.assert_allclose(w.joints + w.center[:, None], seq.joints[4:12], atol=1e-5)
    np.testing.assert_allclose(w.trans + w.center, seq.trans[4:12], atol=1e-5)
    w32 = next(data.make_windows(seq, data.WindowConfig(frames=32), np.random.default_rng(0)))
    assert w32.points.shape == (32, 512, 3)


def test_window_dataset_is_repeatable_and_collates(rng):
    seqs = [_toy_sequence(rng, 20, "a"), _toy_sequence(rng, 36, "b")]
    ds = data.WindowDataset(seqs, data.WindowConfig(frames=16, points=32), seed=3)
    assert len(ds) == 1 + 2
    a, b = ds.window(2), ds.window(2)
    np.testing.assert_array_equal(a.points, b.points)
    assert a.sequence == "b" and a.start == 16
    batch = ds[0]
    assert tuple(batch["points"].shape) == (1, 16, 32, 3) and tuple(batch["pose"].shape) == (1, 16, 24, 3)
    ds.set_epoch(1)
    assert not np.array_equal(ds.window(2).points, a.points)


def test_with_joints_uses_the_body(body, rng):
    seq = _toy_sequence(rng, 8)
    seq.joints = None
    filled = data.with_joints(seq, body)
    _, j = body.forward(seq.pose, seq.betas, seq.trans)
    np.testing.assert_allclose(filled.joints, j, atol=1e-5)


def test_mixed_sampler_ratios():
    s = data.MixedSampler([100, 10], [0.7, 0.3], num_samples=4000, seed=1)
    idx = np.array(list(s))
    assert idx.min() >= 0 and idx.max() < 110
    assert abs((idx >= 100).mean() - 0.3) < 0.03
    assert list(s) == list(idx)  # same epoch, same draw
    with pytest.raises(ValueError, match="ratios"):
        data.MixedSampler([1, 1], [0, 0], 5)


def test_window_config_rejects_bad_values():
    with pytest.raises(ValueError, match="normalise"):
        data.WindowConfig(normalise="mean")
    with pytest.raises(ValueError, match="frames"):
        data.WindowConfig(frames=0)


def test_read_many_keeps_names_unique_across_generate_folders(tmp_path):
    # every simlidar.generate output is a dataset.h5: without this, two folders' sequence 0 shared a
    # name and evaluate stitched their windows into one sequence
    from tiny_data import write_tiny_dataset
    bdata = data
    paths = []
    for scene in ("street", "crowd"):
        (tmp_path / scene).mkdir()
        paths.append(write_tiny_dataset(tmp_path / scene / "dataset.h5", sequences=2, frames=6, seed=len(paths)))
    seqs = bdata.read_many(paths)
    names = [s.name for s in seqs]
    assert len(names) == 4 and len(set(names)) == 4
    assert names[:2] == [s.name for s in bdata.read(paths[0])]  # the first path keeps its names
    np.testing.assert_array_equal(seqs[2].trans, bdata.read(paths[1])[0].trans)
