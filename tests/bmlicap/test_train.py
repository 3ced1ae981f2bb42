"""bmlicap.train on a tiny simlidar file: a run, resume continuing identically (between epochs and
inside one), checkpoints readable with weights_only, and one clear line for bad input."""
import json

import numpy as np
import pytest
import torch

from bmlicap import train
from bmlicap.configs import from_dict, override, to_dict
from tiny_data import TINY


def _weights(path):
    return torch.load(path, weights_only=True)["model"]


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_a_run_writes_its_folder(straight):
    assert {p.name for p in straight.iterdir()} >= {"config.json", "log.csv", "last.pt", "best.pt"}
    rec = json.loads((straight / "config.json").read_text())
    assert rec["seed"] == 3 and rec["model"] == "lidarcap" and rec["config"]["window"]["points"] == 32
    cfg = from_dict(train.TrainConfig, rec["config"])  # the record rebuilds the configuration
    assert cfg.optim.epochs == 2 and cfg.net == train.preset().net
    rows = (straight / "log.csv").read_text().strip().splitlines()
    assert rows[0].startswith("epoch,step,lr,loss") and len(rows) == 3
    ck = torch.load(straight / "last.pt", weights_only=True)  # plain data only
    assert ck["epoch"] == 2 and ck["batch"] == 0 and ck["kind"] == "train" and ck["mean_pose"].shape == (24, 3)
    best = torch.load(straight / "best.pt", weights_only=True)
    assert best["val_mpjpe"] == min(float(r.split(",")[7]) for r in rows[1:])


def test_resume_between_epochs_continues_identically(tiny, straight, tmp_path):
    out = tmp_path / "resumed"
    base = ["--data", str(tiny), "--out", str(out), "--epochs", "2", "--quiet", "--seed", "3"] + TINY
    assert train.main(base + ["--stop-after", "1"]) == 0
    assert torch.load(out / "last.pt", weights_only=True)["epoch"] == 1
    assert train.main(["--out", str(out), "--resume", "--quiet"]) == 0
    _same(_weights(out / "last.pt"), _weights(straight / "last.pt"))
    # the log too: the same rows but the wall-clock column
    assert [r.split(",")[:8] for r in (out / "log.csv").read_text().splitlines()] == \
        [r.split(",")[:8] for r in (straight / "log.csv").read_text().splitlines()]


def test_resume_inside_an_epoch_continues_identically(tiny, straight, tmp_path):
    out = tmp_path / "cut"
    base = ["--data", str(tiny), "--out", str(out), "--epochs", "2", "--quiet", "--seed", "3"] + TINY
    assert train.main(base + ["--max-minutes", "1e-9"]) == 0  # stops after the first step
    ck = torch.load(out / "last.pt", weights_only=True)
    assert (ck["epoch"], ck["batch"], ck["global_step"]) == (0, 1, 1)
    assert train.main(["--out", str(out), "--resume", "--quiet"]) == 0
    _same(_weights(out / "last.pt"), _weights(straight / "last.pt"))


def test_bad_input_is_one_line(tiny, straight, tmp_path, capsys):
    def fails(argv, match):
        capsys.readouterr()
        assert train.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, err

    fails(["--data", str(tiny), "--out", str(straight), "--quiet"], "--resume")  # a run already there
    fails(["--out", str(straight), "--resume", "--seed", "4", "--quiet"], "seed")
    fails(["--out", str(straight), "--resume", "--set", "optim.lr=1.0", "--quiet"], "optim.lr")
    fails(["--data", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "r"), "--quiet"], "nope.h5")
    fails(["--data", str(tiny), "--out", str(tmp_path / "r"), "--set", "optim.nope=1"], "optim.nope")
    # an encoder of another width, and a file that is no checkpoint
    fails(["--data", str(tiny), "--out", str(tmp_path / "r"), "--init-encoder", str(straight / "last.pt"),
           "--config", "paper", "--quiet"] + TINY, "encoder")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"nonsense")
    fails(["--data", str(tiny), "--out", str(tmp_path / "r"), "--init-encoder", str(junk), "--quiet"] + TINY, "junk.pt")
    # mismatched weights through the library: one line naming the difference
    ck = torch.load(straight / "last.pt", weights_only=True)
    from bmlicap.baselines import LiDARCap, make_config
    from bmlicap.checkpoint import load_state_strict
    with pytest.raises(ValueError, match="does not match the model: .*another shape"):
        load_state_strict(LiDARCap(make_config("lidarcap", "paper")), ck["model"], "last.pt")


def test_init_encoder_loads_the_weights(tiny, straight, tmp_path):
    out = tmp_path / "init"
    assert train.main(["--data", str(tiny), "--out", str(out), "--epochs", "1", "--quiet", "--init-encoder",
                       str(straight / "best.pt")] + TINY + ["--set", "optim.lr=1e-12", "--set", "optim.weight_decay=0"]) == 0
    a, b = _weights(out / "last.pt"), _weights(straight / "best.pt")
    conv = "encoder.levels.0.mlp.0.weight"
    torch.testing.assert_close(a[conv], b[conv], atol=1e-6, rtol=0)


def test_config_round_trip_and_helpers():
    for model in ("lidarcap", "lidarcap-transformer"):
        for size in ("small", "paper"):
            cfg = train.preset(model, size)
            assert from_dict(train.TrainConfig, to_dict(cfg)) == cfg
    cfg = override(train.preset(), ["optim.lr=0.5", "augment=null", "window.points=64"])
    assert cfg.optim.lr == 0.5 and cfg.augment is None and cfg.window.points == 64
    assert train.parse_data_spec("a/b.h5:0.3") == ("a/b.h5", 0.3) and train.parse_data_spec("x.h5") == ("x.h5", 1.0)
    with pytest.raises(ValueError, match="ratio"):
        train.parse_data_spec("x.h5:-1")


@pytest.mark.slow
def test_torchrun_two_cpu_processes(tiny, tmp_path):
    """Under torchrun with WORLD_SIZE 2 (Gloo on the CPU): each rank takes half the windows."""
    import os
    import subprocess
    import sys
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        "-m", "bmlicap.train", "--data", str(tiny), "--out", str(out), "--epochs", "1", "--quiet"] + TINY,
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((out / "config.json").read_text())["world_size"] == 2
    ck = torch.load(out / "last.pt", weights_only=True)
    n_windows = 3 * 4  # 3 training sequences of 10 frames, windows of 4 every 2 frames
    assert ck["global_step"] == -(-(n_windows // 2) // 3)  # per rank: half the windows in batches of 3


def test_windows_without_points_are_not_trained_on():
    from bmlicap import data as bdata
    pts = [np.zeros((0, 3), np.float32)] * 6 + [np.ones((5, 3), np.float32)] * 6
    seq = bdata.Sequence("s", "test", 10.0, np.zeros((12, 72)), np.zeros((12, 10)), np.zeros((12, 3)), pts,
                         np.zeros((12, 24, 3)))
    ds = bdata.WindowDataset([seq], bdata.WindowConfig(frames=4, stride=1, points=8))
    train.keep_observed(ds, 0.5)
    assert [s for _, s in ds.index] == [4, 5, 6, 7, 8]  # at least 2 of 4 frames with points
    train.keep_observed(ds, 0.0)
    assert len(ds) == 5


def test_resume_refuses_another_world_size(straight, monkeypatch, capsys):
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert train.main(["--out", str(straight), "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "WORLD_SIZE" in err, err


@pytest.mark.parametrize("model", ["lidarcap", "bmlicap"])
def test_shared_lr_moves_the_shared_parts_at_their_own_rate(model):
    """optim.shared_lr: the encoder and the IK in a group of their own, every parameter once; with
    the temporal model's rate ~0, one AdamW step moves only the shared parts."""
    from bmlicap.models import build_model

    net = build_model(train.preset(model).net)
    o = override(train.preset(model).optim, ["lr=1e-12", "shared_lr=1e-2", "weight_decay=0"])
    groups = train.parameter_groups(net, o)
    assert [len(g["params"]) for g in groups][0] > 0 and groups[1]["lr"] == 1e-2
    ids = [id(p) for g in groups for p in g["params"]]
    assert sorted(ids) == sorted(id(p) for p in net.parameters())  # every parameter, once
    shared = {id(p) for part in (net.encoder, net.ik) for p in part.parameters()}
    assert {id(p) for p in groups[1]["params"]} == shared
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    opt = torch.optim.AdamW(groups, lr=o.lr, weight_decay=0)
    for p in net.parameters():
        p.grad = torch.ones_like(p)
    opt.step()
    for n, p in net.named_parameters():
        moved = float((p.detach() - before[n]).abs().max())
        if id(p) in shared:
            assert moved == pytest.approx(1e-2, rel=1e-3), n
        else:
            assert moved < 1e-9, n
    assert len(train.parameter_groups(net, override(o, ["shared_lr=0"]))) == 1  # 0: one rate for all
