"""simlidar dataset files as LiDARCap's own loader reads them (github jingyi-zhang/LiDARCap,
datasets/lidarcap_dataset.py), restated here: the flat arrays cut into windows of 16 rows from
row 0, ``boundary_label`` read unconditionally, 512 points per frame asserted."""
import h5py
import numpy as np
import pytest

from simlidar.dataset import DatasetWriter, SequenceInfo, open_dataset


def lidarcap_loader_windows(path, seqlen=16):
    """What LiDARCap's TemporalDataset hands out, restated (no augmentation, no normalisation)."""
    out = []
    with h5py.File(path, "r") as f:
        assert f["pose"][0].shape == (72,)
        for i in range(len(f["pose"]) // seqlen):
            l, r = i * seqlen, (i + 1) * seqlen
            pts = f["masked_point_clouds"][l:r] if "masked_point_clouds" in f else f["point_clouds"][l:r]
            item = {"pose": f["pose"][l:r], "betas": f["shape"][l:r], "trans": f["trans"][l:r],
                    "points": pts, "points_num": f["points_num"][l:r], "full_joints": f["full_joints"][l:r],
                    "body_label": f["body_label"][l:r] if "body_label" in f else np.ones(pts.shape[:2]),
                    "boundary_label": f["boundary_label"][l:r]}  # read without a check, as theirs does
            assert item["pose"].shape == (seqlen, 72) and item["full_joints"].shape == (seqlen, 24, 3) \
                and item["points"].shape == (seqlen, 512, 3)
            out.append(item)
    return out


def write_walkers(path, lengths=(20, 20, 33), P=512, rng=None, **kw):
    """Sequences of a person walking 5 cm a frame, each started metres from the last one's end."""
    from simlidar.body import load_body

    rng = np.random.default_rng(0) if rng is None else rng
    body = load_body()
    w = DatasetWriter(path, config={"test": "lidarcap"}, seed=0, points=P, compression=None, **kw)
    sizes = {}
    for k, T in enumerate(lengths):
        pose = (0.1 * rng.normal(size=(T, 72))).astype(np.float32)
        betas = np.tile(rng.normal(size=10), (T, 1)).astype(np.float32)
        trans = (np.array([5.0 + 3 * k, 2.0 * k, 0.0]) + 0.05 * np.arange(T)[:, None] * [1, 0, 0]).astype(np.float32)
        _, joints = body.forward(pose.reshape(T, 24, 3), betas, trans)
        n = rng.integers(30, 2 * P, T)  # real crop points, some above P
        clouds = (trans[:, None] + 0.3 * rng.normal(size=(T, P, 3))).astype(np.float32)
        for t in np.flatnonzero(n < P):  # the real rows first, then copies of them
            clouds[t, n[t]:] = clouds[t, np.arange(P - n[t]) % n[t]]
        sizes[k] = n
        w.write_sequence(SequenceInfo(k, "t", "os1", "walk", 10.0, k), {
            "pose": pose, "shape": betas, "trans": trans, "full_joints": np.asarray(joints) - trans[:, None],
            "point_clouds": clouds, "points_num": n.astype(np.int32), "body_label": np.ones((T, P), np.uint8),
            "body_part": np.zeros((T, P), np.int8), "visible_share": np.full(T, 0.4, np.float32),
            "joint_visibility": np.full((T, 24), 0.4, np.float32),
            "sensor_rotation": np.tile(np.eye(3, dtype=np.float32), (T, 1, 1)),
            "sensor_origin": np.zeros((T, 3), np.float32), "timestamp": np.arange(T) / 10.0})
    return w.finalize(), sizes


def test_lidarcaps_loader_reads_the_file_and_no_window_spans_two_sequences(tmp_path):
    path, sizes = write_walkers(tmp_path / "d.h5")
    wins = lidarcap_loader_windows(path)
    assert len(wins) == 2 + 2 + 3  # 20, 20 and 33 frames take 32, 32 and 48 rows
    with open_dataset(path) as ds:
        seq_of = ds.array("sequence_index")
        assert len(ds) == 73 and ds.rows == 112 and ds.pad_to == 16
        assert [s.start for s in ds.sequences] == [0, 32, 64]
        for i, w in enumerate(wins):
            assert len(set(seq_of[16 * i:16 * i + 16])) == 1
            step = np.linalg.norm(np.diff(w["trans"], axis=0), axis=1).max()
            assert step < 0.06  # 5 cm a frame; the seams are metres apart
            np.testing.assert_array_equal(w["boundary_label"], w["body_label"])
        for s in ds.sequences:  # LiDARCap's points_num: min(512, n)
            np.testing.assert_array_equal(ds.sequence(ds.sequences.index(s))["points_num"],
                                          np.minimum(sizes[s.index], 512))
            pad = ds.array("pose")[s.start + s.length:s.start + -(-s.length // 16) * 16]
            assert (pad == ds.array("pose")[s.start + s.length - 1]).all()  # copies of the last frame
        assert ds.summary()["frames"] == 73
    from bmlicap import data
    seqs = data.read(path)
    assert [len(s) for s in seqs] == [20, 20, 33] and [s.betas_convention for s in seqs] == ["file"] * 3
    # stride-4 windows (the small preset's) stay inside their sequences
    ws = data.WindowDataset(seqs, data.WindowConfig(16, 4, 64))
    assert len(ws) == 2 + 2 + 5
    for q, a in ws.index:
        assert a + 16 <= len(seqs[q])
        assert np.linalg.norm(np.diff(seqs[q].trans[a:a + 16], axis=0), axis=1).max() < 0.06


def test_zero_beta_full_joints_option_is_recorded_and_read(tmp_path, body):
    path, _ = write_walkers(tmp_path / "z.h5", lengths=(20,), full_joints_betas="zero")
    with open_dataset(path) as ds:
        assert ds.attrs["full_joints_betas"] == "zero"
        s = ds.sequence(0)
        _, J = body.forward(s["pose"].reshape(-1, 24, 3), np.zeros((len(s["pose"]), 10), np.float32))
        np.testing.assert_allclose(s["full_joints"], J, atol=1e-5)
    from bmlicap import data
    (seq,) = data.read(path)
    assert seq.betas_convention == "zero" and seq.joints is None  # refilled from the file's betas
    real, _ = write_walkers(tmp_path / "r.h5", lengths=(20,))
    with open_dataset(real) as a, open_dataset(path) as b:
        assert a.attrs["full_joints_betas"] == "file" and a.attrs["config_hash"] != b.attrs["config_hash"]
    with pytest.raises(ValueError, match="full_joints_betas"):
        DatasetWriter(tmp_path / "x.h5", config={}, seed=0, full_joints_betas="mean")


def test_lidarcap_files_are_cut_at_their_seams(tmp_path, rng):
    """A file as LiDARCap's packer lays out captures of 20 and 40 frames: 20 padded to 32 with
    copies of the last frame, and a second capture that starts 4 m away without padding."""
    from bmlicap import data

    def capture(T, x0):
        trans = (np.array([x0, 0, 0]) + 0.05 * np.arange(T)[:, None] * [1, 0, 0])
        return (0.1 * rng.normal(size=(T, 72)), trans, rng.normal(size=(T, 512, 3)) + trans[:, None])

    parts = [capture(20, 5.0), capture(32, 9.0), capture(16, 20.0)]
    pose, trans, pts = (np.concatenate(x) for x in zip(*parts))
    pad = np.r_[np.arange(20), np.full(12, 19)]
    idx = np.r_[pad, 20 + np.arange(48)]
    n = len(idx)
    with h5py.File(tmp_path / "lidarcap_test.hdf5", "w") as f:
        f["pose"], f["trans"], f["point_clouds"] = pose[idx], trans[idx], pts[idx]
        f["shape"], f["full_joints"] = np.zeros((n, 10)), np.zeros((n, 24, 3))
        f["points_num"] = np.full(n, 512.0)
    seqs = data.read(tmp_path / "lidarcap_test.hdf5")
    assert [len(s) for s in seqs] == [20, 32, 16]
    assert [s.name for s in seqs] == ["lidarcap_test/0", "lidarcap_test/1", "lidarcap_test/2"]
    np.testing.assert_allclose(seqs[1].trans, trans[20:52], rtol=1e-6)
