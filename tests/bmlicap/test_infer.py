"""bmlicap.infer: the PLY/PCD reader, streaming equal to batch on full windows, the command line."""
import numpy as np
import pytest
import torch

from bmlicap import infer, train
from bmlicap.baselines import LiDARCap, make_config
from bmlicap.pointcloud_io import PointCloudFormatError, read_points
from simlidar.export import write_pcd, write_ply
from tiny_data import TINY, write_tiny_dataset


# ----------------------------------------------------------------------------- reader

@pytest.mark.parametrize("writer,suffix", [(write_ply, "ply"), (write_pcd, "pcd")])
@pytest.mark.parametrize("binary", [True, False])
def test_reader_round_trip(tmp_path, writer, suffix, binary):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(57, 3)).astype(np.float32)
    fields = {"intensity": rng.random(57).astype(np.float32), "ring": rng.integers(0, 32, 57).astype(np.uint16),
              "body_label": rng.random(57) > 0.5}
    path = writer(tmp_path / f"f.{suffix}", pts, fields, binary=binary)
    got = read_points(path)
    assert got.dtype == np.float32 and got.shape == (57, 3)
    np.testing.assert_allclose(got, pts, atol=0 if binary else 1e-6)
    assert read_points(writer(tmp_path / f"e.{suffix}", np.zeros((0, 3), np.float32), binary=binary)).shape == (0, 3)


def test_reader_errors(tmp_path):
    (tmp_path / "a.ply").write_bytes(b"not a ply")
    # compressed PCD is read (pypcd4), but this one holds no data after its header
    (tmp_path / "b.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                    "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary_compressed\n")
    (tmp_path / "c.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    (tmp_path / "d.xyz").write_text("1 2 3\n")
    path = write_ply(tmp_path / "e.ply", np.ones((10, 3), np.float32))
    path.write_bytes(path.read_bytes()[:-7])  # truncated
    for name, words in (("a.ply", "magic"), ("b.pcd", "malformed PCD"), ("c.ply", "no y/z"),
                        ("d.xyz", "unknown"), ("e.ply", "truncated")):
        with pytest.raises(PointCloudFormatError, match=words) as e:
            read_points(tmp_path / name)
        assert "\n" not in str(e.value) and name in str(e.value)


# ----------------------------------------------------------------------------- streaming == batch

def _clouds(n, rng, empty=()):
    out = []
    for t in range(n):
        m = 0 if t in empty else int(rng.integers(40, 200))  # fewer and more than P points
        c = np.array([8.0 + 0.05 * t, 1.0, 0.2])
        out.append((c + 0.4 * rng.normal(size=(m, 3))).astype(np.float32))
    return out


@pytest.mark.parametrize("model", ["lidarcap", "lidarcap-transformer"])
def test_streaming_equals_batch_on_full_windows(model):
    torch.manual_seed(0)
    net = LiDARCap(make_config(model, "small")).eval()
    pred = infer.Predictor(net, np.zeros(10, np.float32))
    rng = np.random.default_rng(1)
    W, P, n = 5, 96, 11
    clouds = _clouds(n, rng, empty=(6,))
    stream = infer.StreamingInference(pred, window=W, points=P, seed=3)
    got = [stream.push(c) for c in clouds]  # draws the same points as the batch path below
    r = np.random.default_rng(3)
    frames = [infer.prepare_frame(c, P, r) for c in clouds]
    starts = list(range(n - W + 1))
    batch = infer.predict_windows(pred, frames, starts, W)
    for w, s in enumerate(starts):
        t = s + W - 1
        for k in ("pose", "joints", "trans", "betas"):
            np.testing.assert_allclose(got[t][k], batch[k][w, -1], atol=2e-5, err_msg=f"{k} frame {t}")
    # the window is centred on all raw points of its frames, predictions moved back
    raw = np.concatenate([f.raw for f in frames[:W]]).astype(np.float64).mean(0)
    np.testing.assert_allclose(infer.window_center(frames[:W]), raw, atol=1e-6)
    # a partial window (the first frames) still answers, in the input's frame
    assert got[0]["joints"].shape == (24, 3) and np.isfinite(got[0]["joints"]).all()


# ----------------------------------------------------------------------------- command line

@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("infer")
    data = write_tiny_dataset(root / "tiny.h5", sequences=2, frames=9)
    assert train.main(["--data", str(data), "--out", str(root / "run"), "--epochs", "1", "--quiet"] + TINY) == 0
    return root, data


def test_cli_hdf5_batch_stream_and_meshes(run):
    root, data = run
    ckpt = str(root / "run" / "best.pt")
    assert infer.main(["--ckpt", ckpt, "--input", str(data), "--out", str(root / "b"), "--meshes", "--quiet"]) == 0
    assert infer.main(["--ckpt", ckpt, "--input", str(data), "--out", str(root / "s"), "--stream", "--quiet"]) == 0
    for seq in ("tiny_0000", "tiny_0001"):
        b, s = np.load(root / "b" / f"{seq}.npz"), np.load(root / "s" / f"{seq}.npz")
        for d in (b, s):
            assert d["pose"].shape == (9, 24, 3) and d["joints"].shape == (9, 24, 3)
            assert d["betas"].shape == (9, 10) and d["trans"].shape == (9, 3) and float(d["fps"]) > 0
            assert str(d["ckpt"]) == ckpt and '"window"' in str(d["config"])
        assert str(b["mode"]) == "batch" and str(s["mode"]) == "stream" and int(b["window"]) == 4
        # the last frame of the first full window (batch windows 0-3, 4-7, 5-8) is the same in both
        # (float32 at 9 m: the two routes batch their matrix products differently, a few ulps apart)
        for t in (3, 8):
            np.testing.assert_allclose(b["joints"][t], s["joints"][t], rtol=1e-5, atol=2e-5)
        meshes = sorted((root / "b" / f"{seq}_meshes").glob("*.ply"))
        assert len(meshes) == 9 and not list((root / "b" / f"{seq}_meshes").glob(".*"))
        from simlidar.body import load_body
        body = load_body()
        v = read_points(meshes[2])
        verts, joints = body.forward(b["pose"][2:3], b["betas"][2:3], b["trans"][2:3])
        np.testing.assert_allclose(v, verts[0], atol=1e-5)
        np.testing.assert_allclose(joints[0], b["joints"][2], atol=1e-4)  # trans places the mesh on the joints


def test_cli_folder_of_frames_and_bad_input(run, tmp_path, capsys):
    root, data = run
    ckpt = str(root / "run" / "best.pt")
    rng = np.random.default_rng(0)
    frames = tmp_path / "frames"
    for t, c in enumerate(_clouds(6, rng)):
        (write_ply if t % 2 else write_pcd)(frames / f"f{t:03d}.{'ply' if t % 2 else 'pcd'}", c, binary=t % 3 != 0)
    assert infer.main(["--ckpt", ckpt, "--input", str(frames), "--out", str(tmp_path / "o"), "--fps", "12",
                       "--stream", "--quiet"]) == 0
    d = np.load(tmp_path / "o" / "frames.npz")
    assert d["joints"].shape == (6, 24, 3) and float(d["fps"]) == 12.0
    # the body sits where the points are (input frame, not the centred one)
    assert np.linalg.norm(d["joints"][:, 0].mean(0) - [8.1, 1.0, 0.2]) < 3.0
    capsys.readouterr()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "x.ply").write_text("garbage")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    for argv in (["--ckpt", ckpt, "--input", str(tmp_path / "bad")],
                 ["--ckpt", ckpt, "--input", str(tmp_path / "missing")],
                 ["--ckpt", str(tmp_path / "junk.pt"), "--input", str(frames)],
                 ["--ckpt", ckpt, "--input", str(frames), "--window", "0"],
                 ["--ckpt", ckpt, "--input", str(tmp_path)]):  # a folder without frames
        assert infer.main(argv + ["--out", str(tmp_path / "x"), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err


# ----------------------------------------------------------------------------- Rerun recording

def _read_rrd(path, entities):
    pytest.importorskip("rerun", reason="rerun-sdk is the optional 'viewer' extra")
    pytest.importorskip("datafusion", reason="reading a recording back needs rerun-sdk[catalog]")
    from simlidar.view import read_recording
    return read_recording(path, entities)


@pytest.mark.slow
def test_cli_save_rrd_puts_prediction_beside_truth(run, tmp_path):
    import subprocess
    import sys
    pytest.importorskip("rerun", reason="rerun-sdk is the optional 'viewer' extra")
    from bmlicap import data as bdata
    root, data = run
    out = tmp_path / "infer.rrd"
    r = subprocess.run([sys.executable, "-m", "bmlicap.infer", "--ckpt", str(root / "run" / "best.pt"),
                        "--input", str(data), "--out", str(tmp_path / "o"), "--save-rrd", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    truth = {s.name.replace("/", "_"): bdata.with_joints(s).joints for s in bdata.read(data)}
    for seq in ("tiny_0000", "tiny_0001"):
        base = f"/sequences/{seq}"
        paths, df = _read_rrd(out, [f"{base}/prediction/skeleton", f"{base}/truth/skeleton"])
        for e in ("input", "prediction/mesh", "prediction/skeleton/bones", "truth/skeleton"):
            assert f"{base}/{e}" in paths
        assert df["frame"].tolist() == list(range(9))
        pred = np.load(tmp_path / "o" / f"{seq}.npz")["joints"]
        for t in range(9):
            np.testing.assert_allclose(np.stack(df[f"{base}/prediction/skeleton:Points3D:positions"][t]), pred[t],
                                       atol=1e-6)
            np.testing.assert_allclose(np.stack(df[f"{base}/truth/skeleton:Points3D:positions"][t]), truth[seq][t],
                                       atol=1e-5)
    r = subprocess.run([sys.executable, "-m", "bmlicap.infer", "--ckpt", str(root / "run" / "best.pt"),
                        "--input", str(data), "--out", str(tmp_path / "p"), "--save-rrd", str(tmp_path / "x.txt")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "expected a file ending in .rrd" in r.stderr and not (tmp_path / "p").exists()


def test_recording_draws_each_level_of_a_multilevel_prediction(tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk is the optional 'viewer' extra")
    from bmlicap.view import InferenceRecording
    rng = np.random.default_rng(0)
    T, L = 4, 3
    levels = rng.normal(size=(T, L, 24, 3)).astype(np.float32)
    res = {"joints": levels[:, -1], "pose": np.zeros((T, 24, 3), np.float32), "betas": np.zeros((T, 10), np.float32),
           "trans": np.zeros((T, 3), np.float32), "level_joints": levels}
    rec = InferenceRecording(str(tmp_path / "levels.rrd"))
    rec.add("walk/1", 10.0, [rng.normal(size=(50, 3)) for _ in range(T)], res)
    rec.close()
    paths, df = _read_rrd(tmp_path / "levels.rrd", ["/sequences/walk_1/prediction/levels/1"])
    assert {f"/sequences/walk_1/prediction/levels/{k}/root" for k in range(L)} <= set(paths)
    assert "/sequences/walk_1/truth/skeleton" not in paths, "no truth was given"
    np.testing.assert_allclose(np.stack(df["/sequences/walk_1/prediction/levels/1:Points3D:positions"][2]),
                               levels[2, 1], atol=1e-6)
    np.testing.assert_allclose(df["time"].dt.total_seconds(), np.arange(T) / 10.0)
