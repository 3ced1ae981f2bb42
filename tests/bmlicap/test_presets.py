"""The lidarcap / livehps protocol presets against the peers' code restated, and a run under
the lidarcap protocol: ReduceLROnPlateau on the training loss, best.pt by training loss."""
import csv
import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from bmlicap import data, train
from bmlicap.baselines import make_config
from bmlicap.configs import to_dict
from tiny_data import write_tiny_dataset


def test_lidarcap_preset_is_lidarcaps_protocol():
    c = train.preset("lidarcap", "lidarcap")
    assert c.size == "lidarcap"
    assert (c.window.frames, c.window.stride, c.window.points, c.window.normalise) == (16, None, 512, "trans")
    assert c.augment is None and c.net.dropout == 0.5 and c.select == "train_loss" and c.min_observed == 0
    o = c.optim
    assert (o.optimizer, o.lr, o.weight_decay, o.batch_size, o.epochs, o.amp, o.clip_grad) == \
        ("adam", 1e-4, 1e-4, 8, 200, False, 0.0)
    assert (o.schedule, o.plateau_factor, o.plateau_patience, o.plateau_threshold, o.min_lr) == \
        ("plateau", 0.9, 1, 0.01, 3e-8)
    for part in (c.net.encoder, c.net.ik):  # LiDARCap's PointNet++ and ST-GCN use BatchNorm
        if "norm" in {f.name for f in dataclasses.fields(part)}:
            assert part.norm == "batch"
    assert train.preset("lidarcap", "paper").optim.optimizer == "adamw"  # our own protocol is unchanged


def test_norm_request_follows_the_network_switch():
    from dataclasses import dataclass, field

    from bmlicap.configs.presets import protocol

    @dataclass
    class Enc:
        norm: str = "group"

    @dataclass
    class WithSwitch:
        dropout: float = 0.2
        encoder: Enc = field(default_factory=Enc)

    @dataclass
    class Without:
        dropout: float = 0.2

    assert protocol("lidarcap", WithSwitch)[1]["net"] == {"dropout": 0.5, "encoder": {"norm": "batch"}}
    assert protocol("lidarcap", Without)[1]["net"] == {"dropout": 0.5}


def test_livehps_preset_is_livehps_protocol():
    c = train.preset("lidarcap", "livehps")
    assert (c.window.frames, c.window.points, c.window.sampling, c.window.normalise) == (32, 256, "fps", "frame")
    assert c.eval_views == (1, 2, 3) and c.optim.lr == 1e-4


def test_frame_normalisation_centres_each_frame_on_its_points(rng):
    n = 4
    seq = data.Sequence("m", "freemotion", 10.0, np.zeros((n, 72)), np.zeros(10), np.zeros((n, 3)),
                        [rng.normal(size=(30, 3)) + [t, 2 * t, 0] for t in range(n - 1)] + [np.zeros((0, 3))],
                        joints=np.zeros((n, 24, 3)))
    cfg = data.WindowConfig(frames=n, points=16, normalise="frame")
    w = next(data.make_windows(seq, cfg, np.random.default_rng(0)))
    for t in range(n - 1):  # LiveHPS: loc = pc.mean(0), before sampling
        np.testing.assert_allclose(w.center[t], seq.points[t].mean(0), atol=1e-5)
    allpts = np.concatenate(seq.points[:n - 1])
    np.testing.assert_allclose(w.center[n - 1], allpts.mean(0), atol=1e-5)  # an empty frame: the window's


def _plateau_lrs(losses, lr, factor=0.9, patience=1, threshold=0.01, min_lr=3e-8):
    """torch's ReduceLROnPlateau (mode min, relative threshold) as LiDARCap configures it, restated."""
    best, bad, out = float("inf"), 0, []
    for x in losses:
        if x < best * (1 - threshold):
            best, bad = x, 0
        else:
            bad += 1
        if bad > patience:
            lr, bad = max(lr * factor, min_lr), 0
        out.append(lr)
    return out


@pytest.mark.slow
def test_a_run_under_the_lidarcap_protocol(tmp_path):
    path = write_tiny_dataset(tmp_path / "tiny.h5", sequences=3, frames=8)
    small = to_dict(make_config("lidarcap", "small"))
    small["dropout"] = 0.5
    cfg = {"size": "lidarcap", "net": small, "window": {"frames": 4, "points": 32},
           "optim": {"batch_size": 3, "lr": 3e-3, "plateau_factor": 0.5, "plateau_threshold": 0.5}}
    (tmp_path / "lc.yaml").write_text(yaml.safe_dump(cfg))
    run = subprocess.run([sys.executable, "-m", "bmlicap.train", "--config", str(tmp_path / "lc.yaml"), "--data",
                          str(path), "--out", str(tmp_path / "run"), "--epochs", "5", "--quiet", "--seed", "1"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    losses, lrs = [float(r["loss"]) for r in rows], [float(r["lr"]) for r in rows]
    np.testing.assert_allclose(lrs, _plateau_lrs(losses, 3e-3, factor=0.5, threshold=0.5), rtol=1e-6)
    assert lrs[-1] < lrs[0]  # the rate was lowered at least once
    best = torch.load(tmp_path / "run" / "best.pt", weights_only=True)
    assert best["epoch"] == int(np.argmin(losses)) + 1  # the lowest training loss, not validation MPJPE
    assert best["config"]["optim"]["optimizer"] == "adam" and best["config"]["window"]["normalise"] == "trans"


def test_views_are_averaged_as_livehps_test_does(tmp_path, rng):
    import pickle

    from bmlicap import evaluate

    rows = [[{"method": "m", "sequence": "all", "windows": 2, "mpjpe": x, "pck30": y}] for x, y in ((10.0, 0.5),
                                                                                                   (20.0, 0.7),
                                                                                                   (60.0, 0.9))]
    (avg,) = evaluate.average_rows(rows)
    assert avg == {"method": "m", "sequence": "all", "windows": 2, "mpjpe": 30.0, "pck30": pytest.approx(0.7)}
    frames = [{"motion_id": "a", "gt": np.zeros(72), "pc_1": rng.normal(size=(9, 3)), "pc_2": rng.normal(size=(9, 3))}
              for _ in range(3)]
    path = tmp_path / "two_views.pkl"
    path.write_bytes(pickle.dumps(frames))
    assert evaluate._has_view([str(path)], 2) and not evaluate._has_view([str(path)], 3)
