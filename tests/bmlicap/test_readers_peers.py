"""FreeMotion / NoiseMotion and SLOPER4D files written in their publishers' layouts, read as
the publishers' code reads them (LiveHPS ``dataset/Livehps_dataset.py`` and ``test.py``;
SLOPER4D ``src/data_loader.py``), restated in the tests."""
import pickle

import numpy as np
import pytest

from bmlicap import data
from bmlicap.readers import DatasetFormatError
from bmlicap.readers.sloper4d import gendered_smpl_path


def _poses(rng, n):
    return (0.2 * rng.normal(size=(n, 72))).astype(np.float32), (0.5 * rng.normal(size=10)).astype(np.float32)


def test_livehps_T_is_the_pelvis_position(tmp_path, rng, body):
    n = 6
    pose, beta = _poses(rng, n)
    true_trans = (np.array([4.0, 1.0, 0.0]) + 0.05 * np.arange(n)[:, None]).astype(np.float32)
    verts, joints = (np.asarray(a) for a in body.forward(pose.reshape(n, 24, 3), np.tile(beta, (n, 1)), true_trans))
    frames = []
    for t in range(n):
        T = joints[t, 0]  # LiveHPS: points - T line up with the mesh minus its root joint
        pc = verts[t, rng.choice(len(verts[t]), 80, replace=False)]
        frames.append({"motion_id": "m", "gt": pose[t], "shape": beta, "pc_1": pc, "T_1": T})
    path = tmp_path / "fm_test2.pkl"
    path.write_bytes(pickle.dumps(frames))
    (seq,) = data.read(path)
    np.testing.assert_allclose(seq.joints, joints, atol=2e-5)
    np.testing.assert_allclose(seq.trans, true_trans, atol=2e-5)
    # reading T as SMPL's translation puts every joint off by the body's pelvis offset
    _, as_trans = body.forward(pose.reshape(n, 24, 3), np.tile(beta, (n, 1)), np.stack([f["T_1"] for f in frames]))
    assert np.linalg.norm(np.asarray(as_trans) - joints, axis=-1).mean() > 0.02


def test_noisemotion_packer_layout_no_motion_id_and_gt_per_view(tmp_path, rng):
    n = 5
    gts = (0.2 * rng.normal(size=(n, 3, 72))).astype(np.float32)
    frames = [{"gt": gts[t], "shape": np.zeros(10), "pc": rng.normal(size=(40, 3)), "pc_2": rng.normal(size=(41, 3)),
               "T_1": np.zeros(3), "T_2": np.ones(3)} for t in range(n)]
    path = tmp_path / "noise_test.pkl"
    path.write_bytes(pickle.dumps(frames, protocol=2))
    (s2,) = data.read(path, view=2, source="noisemotion")
    assert s2.name == "noise_test" and len(s2) == n and s2.source == "noisemotion"
    np.testing.assert_allclose(s2.pose.reshape(n, 72), gts[:, 1])  # view 2's row
    (s1,) = data.read(path)
    np.testing.assert_allclose(s1.pose.reshape(n, 72), gts[:, 0])
    assert len(s1.points[0]) == 40 and len(s2.points[0]) == 41


def _sloper(tmp_path, rng, n=10, first=500, total=None, opt=True, gender="male"):
    pose, beta = _poses(rng, n)
    trans = (np.array([2.0, 0, 0]) + 0.05 * np.arange(n)[:, None]).astype(np.float32)
    frame_num = list(range(first, first + n))
    point_frame = [first, first + 3, first + n - 1]
    clouds = [rng.normal(size=(30 + i, 3)) for i in range(3)]
    sp = {"beta": beta, "gender": gender, "point_clouds": clouds, "point_frame": point_frame}
    sp.update({"opt_pose": pose, "opt_trans": trans} if opt else {"pose": pose, "trans": trans})
    d = {"framerate": 20, "frame_num": frame_num, "second_person": sp,
         "first_person": {"lidar_traj": np.c_[np.array(frame_num), np.zeros((n, 8))]}}
    if total is not None:
        d["total_frames"] = total
    path = tmp_path / "seq002_football_001_labels.pkl"
    path.write_bytes(pickle.dumps(d, protocol=4))
    return path, pose, beta, trans


def test_sloper4d_frames_through_frame_num_and_truncated_to_total_frames(tmp_path, rng, monkeypatch):
    monkeypatch.delenv("SMPL_MODEL_DIR", raising=False)
    path, pose, _, trans = _sloper(tmp_path, rng, first=500)
    (seq,) = data.read(path)  # ids from 500: the official loader maps them through frame_num
    assert [len(p) for p in seq.points] == [30, 0, 0, 31, 0, 0, 0, 0, 0, 32]
    path, pose, _, trans = _sloper(tmp_path, rng, first=500, total=8)
    (seq,) = data.read(path)
    assert len(seq) == 8 and [len(p) for p in seq.points] == [30, 0, 0, 31, 0, 0, 0, 0]  # the last cloud is past 8
    np.testing.assert_allclose(seq.trans, trans[:8])
    np.testing.assert_array_equal(seq.extras["frame_num"], np.arange(500, 508))
    assert seq.joints is None and seq.joints_body is None  # no gendered SMPL here


def test_sloper4d_refuses_baseline_poses_in_place_of_optimised(tmp_path, rng):
    path, *_ = _sloper(tmp_path, rng, opt=False)
    with pytest.raises(DatasetFormatError, match="opt_pose"):
        data.read(path)


def test_sloper4d_uses_the_gendered_smpl_when_the_user_has_it(tmp_path, rng, monkeypatch):
    from simlidar import default_body
    from simlidar.body import load_body

    d = default_body.load()
    smpl = tmp_path / "smpl"
    smpl.mkdir()
    np.savez(smpl / "SMPL_MALE.npz", v_template=1.1 * d["v_template"].astype(np.float64),
             shapedirs=d["shapedirs"].astype(np.float64), J_regressor=d["J_regressor"].astype(np.float64),
             weights=d["weights"].astype(np.float64), kintree_table=d["kintree_table"], f=d["f"].astype(np.uint32))
    monkeypatch.setenv("SMPL_MODEL_DIR", str(smpl))
    assert gendered_smpl_path("male") == smpl / "SMPL_MALE.npz" and gendered_smpl_path("female") is None
    path, pose, beta, trans = _sloper(tmp_path, rng)
    (seq,) = data.read(path)
    assert seq.joints_body == str(smpl / "SMPL_MALE.npz")
    _, J = load_body(smpl / "SMPL_MALE.npz").forward(pose.reshape(-1, 24, 3), np.tile(beta, (len(pose), 1)), trans)
    np.testing.assert_allclose(seq.joints, J, atol=1e-5)
    from bmlicap.evaluate import scoring_sequences
    np.testing.assert_array_equal(scoring_sequences([seq])[0].joints, seq.joints)  # the authors' ground truth stays
