"""bmlicap.pretrain: single-frame samples, the loss falls, and train --init-encoder takes its encoder."""
import numpy as np
import pytest
import torch

from bmlicap import pretrain, train
from tiny_data import TINY, write_tiny_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("pre") / "tiny.h5", sequences=3, frames=8)


def test_frames_are_centred_and_labelled(tiny):
    fs = pretrain.FrameSet([tiny], points=20)
    assert len(fs) == 24
    p, j, parts = fs.sample(0, np.random.default_rng(0), augment=False)
    assert p.shape == (20, 3) and j.shape == (24, 3) and parts.shape == (20,)
    pts, _, joints = fs.frames[0]
    np.testing.assert_allclose(j, joints - pts.mean(0), atol=1e-5)  # joints share the points' centring
    assert parts.min() >= 0 and parts.max() <= 24
    # the turn about z moves points and joints together: their distances stay
    p2, j2, _ = fs.sample(0, np.random.default_rng(0), augment=True)
    np.testing.assert_allclose(np.linalg.norm(j2, axis=1), np.linalg.norm(j, axis=1), atol=1e-5)


def test_pretrain_then_init_encoder(tiny, tmp_path, capsys):
    out = tmp_path / "pre"
    assert pretrain.main(["--data", str(tiny), "--out", str(out), "--epochs", "3", "--batch-size", "8",
                          "--points", "32", "--quiet"]) == 0
    ck = torch.load(out / "encoder.pt", weights_only=True)
    assert ck["kind"] == "encoder" and ck["log"][-1]["loss"] < ck["log"][0]["loss"]
    run = tmp_path / "run"
    assert train.main(["--data", str(tiny), "--out", str(run), "--epochs", "1", "--quiet", "--init-encoder",
                       str(out / "encoder.pt")] + TINY) == 0
    assert "encoder initialised" in capsys.readouterr().out
    # a paper-width model refuses the small encoder in one line
    capsys.readouterr()
    assert train.main(["--data", str(tiny), "--out", str(tmp_path / "r2"), "--quiet", "--config", "paper",
                       "--init-encoder", str(out / "encoder.pt")] + TINY) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "encoder differs" in err


def test_non_simlidar_data_is_refused(tmp_path, capsys):
    bad = tmp_path / "x.h5"
    bad.write_bytes(b"no")
    assert pretrain.main(["--data", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "x.h5" in capsys.readouterr().err
