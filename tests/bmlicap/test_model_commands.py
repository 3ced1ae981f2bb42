"""``--model bmlicap`` through the commands: train as a subprocess, resume identical, evaluate,
infer (batch, --stream equal to batch on full windows, --attention), a bad option in one line."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from bmlicap import evaluate, infer, train
from bmlicap.configs import from_dict
from bmlicap.model import BMLiCap, make_config
from tiny_data import write_tiny_dataset

# 8-frame windows, a two-level schedule spanning them, and a one-layer TMT: seconds, not minutes
TINY = ["--model", "bmlicap", "--set", "window.frames=8", "--set", "net.frames=8", "--set", "net.schedule=[4,8]",
        "--set", "window.points=32", "--set", "window.stride=2", "--set", "optim.batch_size=3",
        "--set", "optim.warmup_steps=2", "--set", "optim.lr=3e-3", "--set", "net.width=16", "--set", "net.layers=1",
        "--set", "net.heads=2", "--set", "net.ff=32", "--set", "net.head_hidden=16"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny.h5", sequences=4, frames=12)


@pytest.fixture(scope="module")
def straight(tiny, tmp_path_factory):
    """A two-epoch run, made the way a user makes it."""
    out = tmp_path_factory.mktemp("runs") / "straight"
    r = subprocess.run([sys.executable, "-m", "bmlicap.train", "--data", str(tiny), "--out", str(out), "--epochs", "2",
                        "--quiet", "--seed", "3"] + TINY, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def _weights(path):
    return torch.load(path, weights_only=True)["model"]


@pytest.mark.slow  # a subprocess training run (about 15 s on 2 busy cores)
def test_a_run_records_bmlicap(straight):
    rec = json.loads((straight / "config.json").read_text())
    assert rec["model"] == "bmlicap" and rec["config"]["net"]["schedule"] == [4, 8]
    cfg = from_dict(train.TrainConfig, rec["config"])
    assert cfg.loss.motion == 0.5 and cfg.loss.theta == 1.0 and cfg.loss.fk == 1.0
    rows = (straight / "log.csv").read_text().strip().splitlines()
    assert rows[0] == "epoch,step,lr,loss,motion,theta,fk,joints,val_mpjpe_mm,minutes" and len(rows) == 3
    assert all(np.isfinite(float(x)) for x in rows[-1].split(","))


@pytest.mark.slow  # a subprocess training run (about 15 s on 2 busy cores)
def test_resume_continues_identically(tiny, straight, tmp_path):
    out = tmp_path / "resumed"
    base = ["--data", str(tiny), "--out", str(out), "--epochs", "2", "--quiet", "--seed", "3"] + TINY
    assert train.main(base + ["--max-minutes", "1e-9"]) == 0  # stops inside the first epoch
    assert train.main(["--out", str(out), "--resume", "--quiet"]) == 0
    a, b = _weights(out / "last.pt"), _weights(straight / "last.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.slow  # a subprocess training run (about 15 s on 2 busy cores)
def test_evaluate_and_infer(tiny, straight, tmp_path):
    ckpt = str(straight / "best.pt")
    rows = evaluate.main(["--ckpt", ckpt, "--data", str(tiny), "--out", str(tmp_path / "ev"), "--quiet", "--no-pve"])
    assert rows == 0
    md = (tmp_path / "ev" / "metrics.md").read_text()
    assert "| bmlicap | all |" in md and "bmlicap (regressed joints)" in md
    assert infer.main(["--ckpt", ckpt, "--input", str(tiny), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert infer.main(["--ckpt", ckpt, "--input", str(tiny), "--out", str(tmp_path / "s"), "--stream", "--quiet"]) == 0
    b, s = np.load(tmp_path / "b" / "tiny_0000.npz"), np.load(tmp_path / "s" / "tiny_0000.npz")
    assert b["joints"].shape == s["joints"].shape == (12, 24, 3)
    # frame 11 ends the batch window 4-11 (batch windows 0-7, 4-11) and the stream window at it
    np.testing.assert_allclose(b["joints"][11], s["joints"][11], atol=2e-5)


@pytest.mark.slow  # a subprocess training run (about 15 s on 2 busy cores)
def test_attention_png_and_bad_window(tiny, straight, tmp_path):
    png = tmp_path / "att.png"
    r = subprocess.run([sys.executable, "-m", "bmlicap.infer", "--ckpt", str(straight / "best.pt"), "--input", str(tiny),
                        "--out", str(tmp_path / "o"), "--attention", str(png), "--attention-start", "2", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = subprocess.run([sys.executable, "-m", "bmlicap.infer", "--ckpt", str(straight / "best.pt"), "--input", str(tiny),
                        "--out", str(tmp_path / "o2"), "--window", "9", "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "at most 8" in r.stderr
    assert not (tmp_path / "o2").exists()


def test_streaming_equals_batch_on_full_windows():
    torch.manual_seed(0)
    net = BMLiCap(make_config("small")).eval()
    pred = infer.Predictor(net, np.zeros(10, np.float32))
    rng = np.random.default_rng(1)
    W, P, n = 16, 96, 19
    clouds = []
    for t in range(n):
        m = 0 if t == 9 else int(rng.integers(40, 200))
        clouds.append((np.array([8.0 + 0.05 * t, 1.0, 0.2]) + 0.4 * rng.normal(size=(m, 3))).astype(np.float32))
    stream = infer.StreamingInference(pred, window=W, points=P, seed=3)
    got = [stream.push(c) for c in clouds]
    r = np.random.default_rng(3)
    frames = [infer.prepare_frame(c, P, r) for c in clouds]
    starts = list(range(n - W + 1))
    batch = infer.predict_windows(pred, frames, starts, W)
    for w, s in enumerate(starts):
        for k in ("pose", "joints", "trans"):
            np.testing.assert_allclose(got[s + W - 1][k], batch[k][w, -1], atol=5e-5, err_msg=f"{k} frame {s + W - 1}")
    assert np.isfinite(got[0]["joints"]).all()  # a partial window answers too


@pytest.mark.slow  # pretraining then a training run
def test_pretrain_for_bmlicap_then_init_encoder(tiny, tmp_path, capsys):
    from bmlicap import pretrain

    pre = tmp_path / "pre"
    assert pretrain.main(["--data", str(tiny), "--out", str(pre), "--model", "bmlicap", "--epochs", "1",
                          "--batch-size", "8", "--points", "32", "--quiet"]) == 0
    enc = torch.load(pre / "encoder.pt", weights_only=True)["encoder"]
    run = tmp_path / "run"
    assert train.main(["--data", str(tiny), "--out", str(run), "--epochs", "1", "--quiet", "--init-encoder",
                       str(pre / "encoder.pt")] + TINY + ["--set", "optim.lr=1e-12", "--set", "optim.shared_lr=0"]) == 0
    assert "encoder initialised" in capsys.readouterr().out
    got = _weights(run / "last.pt")
    for k, v in enc.items():  # a vanishing learning rate keeps the loaded weights (BatchNorm statistics move)
        if "running" not in k and "num_batches" not in k:
            torch.testing.assert_close(got[f"encoder.{k}"], v, atol=1e-6, rtol=0)
    capsys.readouterr()
    assert pretrain.main(["--data", str(tiny), "--out", str(tmp_path / "x"), "--model", "lidarcap",
                          "--encoder", "paper32", "--quiet"]) == 2
    assert "paper32" in capsys.readouterr().err and not (tmp_path / "x").exists()
