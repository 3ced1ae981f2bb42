"""The simlidar dataset reader: a small file written by simlidar.dataset.DatasetWriter, read back
per sequence with the validity of every crop row from points_num (and body_label)."""
import h5py
import numpy as np
import pytest

from bmlicap import data
from bmlicap.readers import DatasetFormatError
from simlidar.dataset import DatasetWriter, SequenceInfo, placeholder_crop

P = 16


def _frames(rng, T, seq_offset, points_num):
    """T frames whose crop rows are ``points_num[t]`` distinct points (then repeats), like simlidar.crop."""
    pose = (0.2 * rng.normal(size=(T, 72))).astype(np.float32)
    trans = (rng.normal(size=(T, 3)) + [seq_offset, 0.0, 0.0]).astype(np.float32)
    clouds, labels, parts = [], [], []
    for t, n in enumerate(points_num):
        if n == 0:
            c = placeholder_crop(P)
            clouds.append(c["point_clouds"]), labels.append(c["body_label"]), parts.append(c["body_part"])
            continue
        real = (trans[t] + rng.normal(scale=0.3, size=(min(n, P), 3))).astype(np.float32)
        idx = np.concatenate([np.arange(len(real)), rng.integers(0, len(real), P - len(real))])
        lab = (rng.random(len(real)) < 0.8).astype(np.uint8)  # a share of clutter in the box
        part = np.where(lab > 0, rng.integers(0, 24, len(real)), -1).astype(np.int8)
        clouds.append(real[idx]), labels.append(lab[idx]), parts.append(part[idx])
    return {
        "pose": pose, "shape": rng.normal(size=(T, 10)).astype(np.float32), "trans": trans,
        "full_joints": rng.normal(scale=0.5, size=(T, 24, 3)).astype(np.float32),
        "point_clouds": np.stack(clouds), "points_num": np.asarray(points_num, np.int32),
        "body_label": np.stack(labels), "body_part": np.stack(parts),
        "visible_share": rng.random(T).astype(np.float32), "joint_visibility": rng.random((T, 24)).astype(np.float32),
        "sensor_rotation": np.tile(np.eye(3, dtype=np.float32), (T, 1, 1)),
        "sensor_origin": np.zeros((T, 3), np.float32), "timestamp": np.arange(T) / 10.0 + 0.05,
    }


@pytest.fixture
def simfile(tmp_path, rng):
    path = tmp_path / "sim.h5"
    seqs = {3: _frames(rng, 5, 5.0, [20, 7, 0, 16, 3]), 8: _frames(rng, 7, 9.0, [12] * 7)}
    w = DatasetWriter(path, config={"scene": "test"}, seed=1, points=P)
    w.write_sequence(SequenceInfo(3, "street", "vlp16", "walk", 10.0, 11), seqs[3])
    w.write_sequence(SequenceInfo(8, "street", "vlp16", "run", 20.0, 12), seqs[8])
    w.finalize()
    return path, seqs


def test_reads_each_sequence_with_its_table_row(simfile):
    path, seqs = simfile
    out = data.read(path)
    assert [s.name for s in out] == ["sim/0003", "sim/0008"]
    assert [s.source for s in out] == ["simlidar"] * 2 and [s.fps for s in out] == [10.0, 20.0]
    assert [len(s) for s in out] == [5, 7]
    for s, k in zip(out, (3, 8)):
        f = seqs[k]
        np.testing.assert_array_equal(s.pose, f["pose"].reshape(-1, 24, 3))
        np.testing.assert_array_equal(s.betas, f["shape"])
        np.testing.assert_allclose(s.joints, f["full_joints"] + f["trans"][:, None], rtol=1e-6)  # joints gain trans
        assert s.extras["body_part"].shape == (len(s), P) and s.extras["joint_visibility"].shape == (len(s), 24)
        assert (s.extras["sequence_index"] == k).all()


def test_points_are_the_measured_rows_only(simfile):
    path, seqs = simfile
    s = data.read(path)[0]
    f = seqs[3]
    assert [len(p) for p in s.points] == [P, 7, 0, P, 3]  # min(points_num, P); the hidden frame has none
    np.testing.assert_array_equal(s.points[1], f["point_clouds"][1, :7])
    # the oracle segmentation keeps the subject's rows among the measured ones
    sub = data.read(path, subject_only=True)[0]
    assert len(sub.points[1]) == int(f["body_label"][1, :7].sum())
    # windows carry the mask: measured rows True, repeats and the hidden frame False
    (w,) = data.make_windows(s, data.WindowConfig(frames=5, points=P))
    assert w.mask.sum(1).tolist() == [P, 7, 0, P, 3]
    assert not w.observed[2] and np.all(w.points[2] == 0)


def test_windows_never_cross_sequences(simfile):
    path, _ = simfile
    ds = data.WindowDataset(data.read(path), data.WindowConfig(frames=4, stride=1, points=P))
    # 5 frames -> 2 windows, 7 frames -> 4 windows; none spanning both
    assert ds.index == [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (1, 3)]
    assert {ds.window(i).sequence for i in range(2)} == {"sim/0003"}


def test_foreign_and_damaged_simlidar_files(tmp_path, simfile):
    path, _ = simfile
    bad = tmp_path / "bad.h5"
    with h5py.File(path, "r") as src, h5py.File(bad, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        for k in ("pose", "trans", "point_clouds"):
            dst[k] = src[k][()]
    with pytest.raises(DatasetFormatError, match="bad.h5"):
        data.read(bad)  # marked as a simlidar file but lacking its keys: refused, not read as LiDARCap


@pytest.mark.slow
def test_generated_file_reads(tmp_path):
    """One generated sequence of 4 frames through the real generator."""
    import subprocess
    import sys
    out = tmp_path / "gen"
    subprocess.run([sys.executable, "-m", "simlidar.generate", "--sequences", "1", "--frames", "4", "--out", str(out),
                    "--quiet", "--points", "64"], check=True, capture_output=True)
    (s,) = data.read(out / "dataset.h5")
    assert len(s) == 4 and s.source == "simlidar" and all(len(p) <= 64 for p in s.points)
