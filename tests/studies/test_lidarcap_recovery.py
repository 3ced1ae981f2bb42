"""The LiDARCap point-recovery study: a worked example and its command line."""
import json
import subprocess
import sys

import numpy as np

from studies import lidarcap_recovery as study


def test_worked_example_repeat_padding_keeps_points_num_over_k():
    rng = np.random.default_rng(0)
    frames = [rng.normal(size=(n, 3)).astype(np.float32) for n in (20, 20, 100)]
    r = study.measure(frames, rng)
    # 20 points repeated 25 times: the first 20 rows hold one point; 100 repeated 5 times: 20
    assert r["before"]["median_distinct"] == 1 and r["after"]["median_distinct"] == 20
    np.testing.assert_allclose(r["before"]["share_of_distinct"], (1 / 20 + 1 / 20 + 20 / 100) / 3)
    assert r["after"]["share_of_distinct"] == 1.0 and r["after"]["true_mask_share"] == 1.0


def _simlidar_file(path, rng, sizes=(7, 30, 64, 0)):
    from simlidar.dataset import DatasetWriter, SequenceInfo

    P, T = 64, len(sizes)
    clouds = np.zeros((T, P, 3), np.float32)
    for t, n in enumerate(sizes):
        if n:
            real = rng.normal(size=(n, 3)).astype(np.float32)
            clouds[t] = real[np.r_[np.arange(n), rng.integers(0, n, P - n)]]  # real rows first, then repeats
    w = DatasetWriter(path, config={"test": True}, seed=0, points=P)
    label = (np.asarray(sizes) > 0)[:, None].repeat(P, 1).astype(np.uint8)
    w.write_sequence(SequenceInfo(0, "t", "vlp16", "walk", 10.0, 0), {
        "pose": np.zeros((T, 72), np.float32), "shape": np.zeros((T, 10), np.float32), "trans": np.zeros((T, 3), np.float32),
        "full_joints": np.zeros((T, 24, 3), np.float32), "point_clouds": clouds, "points_num": np.asarray(sizes, np.int32),
        "body_label": label, "body_part": np.where(label > 0, 0, -1).astype(np.int8),
        "visible_share": np.zeros(T, np.float32), "joint_visibility": np.zeros((T, 24), np.float32),
        "sensor_rotation": np.tile(np.eye(3, dtype=np.float32), (T, 1, 1)), "sensor_origin": np.zeros((T, 3), np.float32),
        "timestamp": np.arange(T) / 10.0})
    return w.finalize()


def test_command_line(tmp_path):
    path = _simlidar_file(tmp_path / "d.h5", np.random.default_rng(1))
    run = subprocess.run([sys.executable, "-m", "studies.lidarcap_recovery", "--data", str(path), "--out",
                          str(tmp_path / "out")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "| after | 30 of 30 | 100.0 % | 100.0 % |" in run.stdout
    rec = json.loads((tmp_path / "out" / "recovery.json").read_text())
    assert rec["frames"] == 3 and rec["seed"] == 0 and rec["config"]["P"] == 512  # the hidden frame is skipped
    bad = subprocess.run([sys.executable, "-m", "studies.lidarcap_recovery", "--data", str(tmp_path / "none.h5"),
                          "--out", str(tmp_path / "o2")], capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "none.h5" in bad.stderr
    assert not (tmp_path / "o2").exists()
