"""simlidar.crop: the one resampler (its real-points-first rule, FPS against pointnet2's twin),
the subject crop (n < P, n > P, hidden), the writer's check of the rule, and recovering the
points a crop of more than P drops."""
import h5py
import numpy as np
import pytest
import torch

from simlidar import crop as C
from simlidar.dataset import DatasetError, DatasetWriter, SequenceInfo, open_dataset


def test_fps_worked_example_on_a_line():
    # 0..10 on a line from 0: 10 is farthest, then 5, then a tie of 2 at {2, 3, 7, 8}: lowest index
    pts = np.c_[np.arange(11.0), np.zeros(11), np.zeros(11)]

    class Start0:
        def integers(self, n):
            return 0

    np.testing.assert_array_equal(C.farthest_point_indices(pts, 4, Start0()), [0, 10, 5, 2])


def test_fps_matches_pointnet2s_twin(rng):
    from bmlicap.pointnet2 import farthest_point_sample

    for n, k in ((50, 50), (300, 64), (1000, 512)):
        pts = rng.normal(size=(n, 3)).astype(np.float32)
        ours = C.farthest_point_indices(pts, k, np.random.default_rng(n))
        start = torch.tensor([int(np.random.default_rng(n).integers(n))])
        theirs = farthest_point_sample(torch.from_numpy(pts)[None], k, start)[0].numpy()
        np.testing.assert_array_equal(ours, theirs)


def test_fps_never_picks_a_point_twice_among_duplicates(rng):
    pts = np.repeat(rng.normal(size=(3, 3)), 4, axis=0)  # 12 rows, 3 distinct points
    idx = C.farthest_point_indices(pts, 12, rng)
    assert sorted(idx) == list(range(12))


@pytest.mark.parametrize("method", C.SAMPLING)
def test_resample_rule_real_points_first(method, rng):
    pts = rng.normal(size=(40, 3))
    few = C.resample_indices(10, 32, pts[:10], method, rng)  # n < k: every point in order, then repeats
    np.testing.assert_array_equal(few[:10], np.arange(10))
    assert few.shape == (32,) and few.min() >= 0 and few.max() < 10
    many = C.resample_indices(40, 32, pts, method, rng)  # n >= k: a k-subset
    assert len(set(many.tolist())) == 32 and many.max() < 40
    if method == "random":
        assert np.all(np.diff(many) > 0)  # index order
    same = C.resample_indices(40, 40, pts, method, rng)
    assert sorted(same.tolist()) == list(range(40))


def test_resample_refuses_bad_input(rng):
    with pytest.raises(ValueError, match="sampling is 'grid'"):
        C.resample_indices(5, 4, np.zeros((5, 3)), "grid", rng)
    with pytest.raises(ValueError, match="0 points to 4"):
        C.resample_indices(0, 4, np.zeros((0, 3)), "random", rng)


def _scene(rng, n_subject, n_other=20):
    """A scan: ``n_subject`` subject points inside the box, others inside (ground) and outside."""
    subj = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 1.7], (n_subject, 3))
    ground = np.c_[rng.uniform(-0.3, 0.3, (n_other, 2)), np.zeros(n_other)]
    far = rng.uniform(3, 5, (n_other, 3))
    pts = np.vstack([subj, ground, far]).astype(np.float32)
    inst = np.r_[np.ones(n_subject), np.zeros(2 * n_other)].astype(int)
    part = np.r_[rng.integers(0, 24, n_subject), np.full(2 * n_other, -1)]
    box = np.array([[-0.3, -0.3, 0.0], [0.3, 0.3, 1.7]])
    return pts, inst, part, box


@pytest.mark.parametrize("method", C.SAMPLING)
def test_crop_with_fewer_points_than_P(method, rng):
    pts, inst, part, box = _scene(rng, 30, 10)
    c = C.subject_crop(pts, inst, part, box, 1, 64, method, rng)
    inside = pts[:40]  # subject and ground, in scan order
    assert c.points_num == 40
    np.testing.assert_array_equal(c.points[:40], inside)
    np.testing.assert_array_equal(c.body_label[:40], np.r_[np.ones(30), np.zeros(10)])
    np.testing.assert_array_equal(c.body_part[:40], np.r_[part[:30], np.full(10, -1)])
    # the rest repeat real rows with their labels
    rows = {tuple(r) for r in np.c_[c.points[:40], c.body_label[:40], c.body_part[:40]]}
    assert all(tuple(r) in rows for r in np.c_[c.points[40:], c.body_label[40:], c.body_part[40:]])


@pytest.mark.parametrize("method", C.SAMPLING)
def test_crop_with_more_points_than_P_records_how_many_there_were(method, rng):
    pts, inst, part, box = _scene(rng, 200, 40)
    c = C.subject_crop(pts, inst, part, box, 1, 64, method, rng)
    assert c.points_num == 240  # before resampling: what the file keeps as crop_points_num
    inside = {tuple(p) for p in pts[:240]}
    assert len({tuple(p) for p in c.points}) == 64 and all(tuple(p) in inside for p in c.points)
    on_subject = {tuple(p) for p in pts[:200]}
    np.testing.assert_array_equal(c.body_label, [tuple(p) in on_subject for p in c.points])


def test_hidden_subject_gives_the_placeholder(rng):
    pts, inst, part, box = _scene(rng, 5, 5)
    c = C.subject_crop(pts, np.zeros_like(inst), part, box, 1, 16, "fps", rng)
    assert c.points_num == 0 and not c.points.any() and not c.body_label.any() and (c.body_part == -1).all()


def test_mixed_pixels_are_not_labelled_as_the_body(rng):
    pts, inst, part, box = _scene(rng, 10, 0)
    offset = np.r_[np.zeros(5), np.full(5, 0.5)]
    c = C.subject_crop(pts, inst, part, box, 1, 10, "random", rng, label_offset=offset)
    np.testing.assert_array_equal(c.body_label, np.r_[np.ones(5), np.zeros(5)])
    np.testing.assert_array_equal(c.body_part[5:], -1)


# ----------------------------------------------------------------------------- the file's rule

def _frames(crops):
    T, P = len(crops), len(crops[0].points)
    return {"pose": np.zeros((T, 72)), "shape": np.zeros((T, 10)), "trans": np.zeros((T, 3)),
            "full_joints": np.zeros((T, 24, 3)), "point_clouds": np.stack([c.points for c in crops]),
            "points_num": np.array([c.points_num for c in crops]),
            "body_label": np.stack([c.body_label for c in crops]), "body_part": np.stack([c.body_part for c in crops]),
            "visible_share": np.zeros(T), "joint_visibility": np.zeros((T, 24)),
            "sensor_rotation": np.tile(np.eye(3), (T, 1, 1)), "sensor_origin": np.zeros((T, 3)),
            "timestamp": np.arange(T) / 10.0}


def test_writer_keeps_the_pre_resampling_count_and_refuses_zero_padding(tmp_path, rng):
    P = 32
    crops = [C.subject_crop(*_scene(rng, n, 5), 1, P, "fps", rng) for n in (10, 100, 0, 3)]
    w = DatasetWriter(tmp_path / "d.h5", config={"t": 1}, seed=0, points=P)
    w.write_sequence(SequenceInfo(0, "s", "x", "walk", 10.0, 0), _frames(crops))
    with open_dataset(w.finalize()) as ds:
        np.testing.assert_array_equal(ds.array("points_num")[:4], [15, P, 0, 8])
        np.testing.assert_array_equal(ds.array("crop_points_num")[:4], [15, 105, 0, 8])
        assert ds.summary()["resampled_frames"] == 1 and ds.summary()["crop_points_num_max"] == 105

    padded = _frames(crops)
    padded["point_clouds"][0, 15:] = 0.0  # zeros after the real points, not repeats
    w = DatasetWriter(tmp_path / "bad.h5", config={"t": 1}, seed=0, points=P)
    with pytest.raises(DatasetError, match=r"frame 0: crop row 15 is not a copy of one of the first points_num = 15"):
        w.write_sequence(SequenceInfo(0, "s", "x", "walk", 10.0, 0), padded)
    short = _frames(crops)
    short["crop_points_num"] = short["points_num"] - 1
    with pytest.raises(DatasetError, match="frame 0: crop_points_num is 14 with points_num 15"):
        w.write_sequence(SequenceInfo(0, "s", "x", "walk", 10.0, 0), short)
    assert not (tmp_path / "bad.h5").exists()


def test_files_without_crop_points_num_still_read(tmp_path, rng):
    P = 16
    crops = [C.subject_crop(*_scene(rng, n, 2), 1, P, "random", rng) for n in (5, 50)]
    w = DatasetWriter(tmp_path / "d.h5", config={"t": 1}, seed=0, points=P)
    w.write_sequence(SequenceInfo(0, "s", "x", "walk", 10.0, 0), _frames(crops))
    path = w.finalize()
    with h5py.File(path, "a") as f:  # what a file of generator 0.1.0 holds
        del f["crop_points_num"]
    with open_dataset(path) as ds:
        np.testing.assert_array_equal(ds.array("crop_points_num"), ds.array("points_num"))
        assert ds.frame(1)["crop_points_num"] == P
    from bmlicap.readers.simlidar import read_simlidar_hdf5
    (s,) = read_simlidar_hdf5(path)
    assert [len(p) for p in s.points] == [7, P]
    np.testing.assert_array_equal(s.extras["crop_points_num"], [7, P])


@pytest.mark.slow
def test_generating_again_with_more_points_recovers_what_the_resampler_dropped():
    """The module doc's recipe: --points >= crop_points_num gives the same sweep, every real point."""
    from simlidar.generate import GenerateConfig, Generator

    small = dict(scene="street", sequences=1, frames=2, points=32, noise="realistic", occluders=0.0)
    a = Generator(GenerateConfig(**small)).sequence(0)[0]
    assert (a["crop_points_num"] > 32).all()
    big = int(a["crop_points_num"].max())
    b = Generator(GenerateConfig(**dict(small, points=big))).sequence(0)[0]
    np.testing.assert_array_equal(b["crop_points_num"], a["crop_points_num"])
    for t in range(2):
        n = int(a["crop_points_num"][t])
        real = {tuple(p) for p in b["point_clouds"][t, :n]}
        assert len(real) == n and all(tuple(p) in real for p in a["point_clouds"][t])
