"""The generator command: files that read back, determinism, shards, resume after a kill, bad input."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from simlidar.dataset import LIDARCAP_KEYS, open_dataset
from simlidar.generate import main

REPO = Path(__file__).resolve().parents[2]
SMALL = ["--sequences", "2", "--frames", "4", "--quiet", "--motions", "walk,idle", "--points", "128"]


def _run(tmp_path, name, *extra):
    out = tmp_path / name
    assert main(SMALL + ["--out", str(out), *extra]) == 0
    return out / "dataset.h5"


def _arrays(path):
    with h5py.File(path, "r") as f:
        out = {}
        f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
        return out


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("gen"), "a")


def test_lidarcap_keys_and_alignment(small):
    with h5py.File(small, "r") as f:  # plain h5py, as LiDARCap's loaders read it
        for k in LIDARCAP_KEYS:
            assert k in f
        pose, trans, joints, pts, num = (f[k][()] for k in ("pose", "trans", "full_joints", "point_clouds", "points_num"))
        label = f["body_label"][()]
    n = len(pose)
    assert pose.shape == (n, 72) and joints.shape == (n, 24, 3) and pts.shape == (n, 128, 3)
    assert pose.dtype == np.float32 and pts.dtype == np.float32
    assert np.all(num > 0)
    # point_clouds - trans lines up with full_joints: subject points lie near the skeleton.
    for i in range(n):
        body_pts = pts[i][label[i] > 0] - trans[i]
        d = np.linalg.norm(body_pts[:, None] - joints[i][None], axis=2).min(1)
        assert np.median(d) < 0.15 and d.max() < 0.45


def test_metadata_and_determinism(small, tmp_path):
    with open_dataset(small) as ds:
        assert ds.config["scene"] == "street" and ds.config["seed"] == 0
        assert [s.motion for s in ds.sequences] and all(s.motion in ("walk", "idle") for s in ds.sequences)
        vis = ds.array("visible_share")
        assert np.all((vis > 0.05) & (vis < 0.8))
    again = _run(tmp_path, "b")
    a, b = _arrays(small), _arrays(again)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    other = _run(tmp_path, "c", "--seed", "1")
    assert not np.array_equal(_arrays(other)["pose"], a["pose"])


def test_shards_merge_to_the_whole_run(small, tmp_path):
    from simlidar.dataset import merge
    out = tmp_path / "shards"
    for k in (0, 1):
        assert main(SMALL + ["--out", str(out), "--shard", f"{k}/2"]) == 0
    merged = merge([out / "shard-0-of-2.h5", out / "shard-1-of-2.h5"], tmp_path / "merged.h5")
    a, b = _arrays(small), _arrays(merged)
    for k in ("pose", "point_clouds", "full_joints", "visible_share", "sequences/seed"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_hidden_subject_is_kept_with_the_placeholder(tmp_path):
    import yaml
    spec = yaml.safe_load((REPO / "examples" / "custom_sensor.yaml").read_text())
    spec["max_range"] = 3.0  # the subject stands 6-15 m away: never seen
    sensor = tmp_path / "short.yaml"
    sensor.write_text(yaml.safe_dump(spec))
    path = _run(tmp_path, "hidden", "--sensor", str(sensor), "--noise", "clean")
    with open_dataset(path) as ds:
        assert np.all(ds.array("points_num") == 0)
        assert np.all(ds.array("point_clouds") == 0) and np.all(ds.array("body_part") == -1)
        assert len(ds) == 8


@pytest.mark.slow
def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    args = [sys.executable, "-m", "simlidar.generate", "--sequences", "4", "--frames", "3", "--points", "64",
            "--motions", "walk", "--quiet", "--noise", "clean"]
    whole = tmp_path / "whole"
    subprocess.run(args + ["--out", str(whole)], check=True, cwd=REPO, capture_output=True)
    cut = tmp_path / "cut"
    proc = subprocess.Popen(args + ["--out", str(cut)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = cut / ".dataset.h5.parts"
    deadline = time.time() + 240
    while time.time() < deadline and not (parts.exists() and any(parts.glob("seq-*.h5"))):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (cut / "dataset.h5").exists(), "nothing finished may carry the final name"
    done = subprocess.run(args + ["--out", str(cut), "--resume"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "resumed" in done.stdout
    a, b = _arrays(whole / "dataset.h5"), _arrays(cut / "dataset.h5")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not parts.exists()


@pytest.mark.parametrize("extra,needle", [
    (["--scene", "moon"], "street"),
    (["--speed", "3,1"], "speed"),
    (["--motions", "moonwalk"], "moonwalk"),
    (["--shard", "2/2"], "shard"),
    (["--occluders", "1.5"], "occluders"),
    (["--noise", "loud"], None),  # argparse's own one-line refusal
])
def test_bad_input_is_one_line(tmp_path, capsys, extra, needle):
    try:
        code = main(SMALL + ["--out", str(tmp_path / "x"), *extra])
    except SystemExit as exc:  # argparse's choices
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "Traceback" not in "\n".join(err)
    if needle is not None:
        assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "x" / "dataset.h5").exists()


def test_existing_output_and_unwritable_folder(small, tmp_path, capsys):
    out = small.parent
    before = small.read_bytes()
    assert main(SMALL + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "overwrite" in err[0]
    assert small.read_bytes() == before
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(SMALL + ["--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a_file" in err[0]


def test_config_file_and_unknown_keys(tmp_path, capsys):
    cfg = tmp_path / "job.yaml"
    cfg.write_text("sequences: 1\nframes: 2\nmotions: {idle: 1}\npoints: 32\nnoise: clean\n")
    out = tmp_path / "cfg"
    assert main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    with open_dataset(out / "dataset.h5") as ds:
        assert len(ds) == 2 and ds.points == 32 and ds.config["noise"] == "clean"
    cfg.write_text("sequences: 1\nflavour: mint\n")
    assert main(["--config", str(cfg), "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "flavour" in err[0]


@pytest.mark.parametrize("text,needle", [
    ("fps: fast\n", "fps"), ("occluders: lots\n", "occluders"), ("motions: [[walk]]\n", "motions"),
    ("motions: 5\n", "motions"), ("motions: {walk: abc}\n", "motions"), ("frames: 2.5\n", "frames"),
    ("speed: [1]\n", "speed"), ("full_scans: maybe\n", "full_scans"),
])
def test_config_values_of_the_wrong_type_are_one_line(tmp_path, capsys, text, needle):
    cfg = tmp_path / "job.yaml"
    cfg.write_text(text)
    assert main(["--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]


def test_timestamps_are_mid_sweep(small):
    with open_dataset(small) as ds:
        t = ds.sequence(0)["timestamp"]
    np.testing.assert_allclose(t, 0.05 + 0.1 * np.arange(len(t)), atol=1e-9)
