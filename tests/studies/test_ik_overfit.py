"""The overfit check: the small LiDARCap, trained on a tiny clean simlidar file, must learn
articulation there (beat the trivial baseline's PA-MPJPE by a wide margin, and give left and right
limbs rotations as different as the truth's). LiDARCap's own IK input fails it."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# A fraction of the small preset's work per step (8-frame windows of 64 points, batches of 4), so
# the check runs in well under a minute on one thread; the network is the small model unchanged.
SETTINGS = ["--set", "window.frames=8", "--set", "window.stride=2", "--set", "window.points=64",
            "--set", "optim.batch_size=4"]
STEPS = 150
# Bounds from seeds 0-3 of this run (README, "the training ground"): the fixed IK reached PA-MPJPE
# ratios (model / trivial) of 0.56-0.61 and left/right gap shares of 0.37 and above (hips; elbows
# about 1); LiDARCap's input a ratio of 1.58 and shares of 0.07 (hips) and 0.10 (elbows).
PA_RATIO = 0.67          # model PA-MPJPE a third below the trivial baseline's, as issue 11 asks
LR_GAP_SHARE = 0.25      # predicted |R_left - R_right| of hips and elbows at least this share of the truth's


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab")
    subprocess.run([sys.executable, "-m", "simlidar.generate", "--scene", "lab", "--sequences", "2", "--frames", "32",
                    "--noise", "clean", "--seed", "0", "--out", str(out), "--quiet"],
                   check=True, env=_env(), capture_output=True)
    return out / "dataset.h5"


def overfit(lab, tmp_path, *extra):
    out = tmp_path / "overfit.json"
    r = subprocess.run([sys.executable, "-m", "studies.ik_overfit", "--data", str(lab), "--steps", str(STEPS),
                        "--every", str(STEPS), "--seed", "0", *SETTINGS, *extra, "--out", str(out)],
                       env=_env(), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(out.read_text())


def learned_articulation(res) -> list[str]:
    """What the run failed to learn (empty when it passes), scored as training validates: BatchNorm
    statistics recalibrated on the training windows."""
    last = res["curve"][-1]["recalibrated"]
    fails = []
    if not last["model_pa"] < PA_RATIO * last["trivial_pa"]:
        fails.append(f"PA-MPJPE {last['model_pa']:.1f} mm, trivial {last['trivial_pa']:.1f} mm")
    for k in ("hips", "elbows"):
        if not last["lr_gap_pred"][k] > LR_GAP_SHARE * last["lr_gap_true"][k]:
            fails.append(f"|R_left - R_right| {k} {last['lr_gap_pred'][k]:.2f}, truth {last['lr_gap_true'][k]:.2f}")
    return fails


@pytest.mark.slow
def test_the_small_model_learns_articulation_on_a_tiny_clean_set(lab, tmp_path):
    res = overfit(lab, tmp_path)
    assert res["curve"][-1]["step"] == STEPS and res["seed"] == 0 and "config" in res
    assert learned_articulation(res) == []


def test_bad_input_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "studies.ik_overfit", "--data", str(tmp_path / "none.h5"), "--steps", "1"],
                       env=_env(), capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error:") and len(r.stderr.strip().splitlines()) == 1
    assert "none.h5" in r.stderr and not (tmp_path / "overfit.json").exists()


def test_ckpt_mode_scores_a_trained_checkpoint_as_bmlicap_evaluate_does(tmp_path):
    """``--ckpt``: no training; its PA-MPJPE of the model and of the trivial baseline are
    bmlicap.evaluate's on the same windows, and the true left/right gaps are those of the file's poses."""
    import numpy as np

    from bmlicap import data as bdata, metrics, train
    from bmlicap.evaluate import TRIVIAL, load_model, predict
    from bmlicap.rotation6d import axis_angle_to_matrix
    from studies.ik_overfit import PAIRS
    from tiny_data import TINY, write_tiny_dataset
    import torch

    data = write_tiny_dataset(tmp_path / "tiny.h5", sequences=3, frames=8)
    assert train.main(["--data", str(data), "--out", str(tmp_path / "run"), "--epochs", "1", "--quiet"] + TINY) == 0
    ckpt = tmp_path / "run" / "last.pt"
    out = tmp_path / "score.json"
    r = subprocess.run([sys.executable, "-m", "studies.ik_overfit", "--ckpt", str(ckpt), "--data", str(data),
                        "--out", str(out)], env=_env(), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "PA model" in r.stdout and "steps" not in json.loads(out.read_text())  # nothing trained
    got = json.loads(out.read_text())

    net, cfg, ck = load_model(ckpt)
    from dataclasses import replace
    ws = bdata.WindowDataset(bdata.read(data), replace(cfg.window, stride=None), augment=None, seed=0)
    res = predict(net, cfg, ck, ws, with_pve=False)
    assert got["windows"] == len(ws)
    assert got["model_pa"] == pytest.approx(metrics.evaluate(res[cfg.model]["joints"], res["gt"])["pa_mpjpe"], rel=1e-4)
    assert got["trivial_pa"] == pytest.approx(metrics.evaluate(res[TRIVIAL]["joints"], res["gt"])["pa_mpjpe"], rel=1e-4)
    pose = np.stack([ws.window(i).pose for i in range(len(ws))])
    R = axis_angle_to_matrix(torch.from_numpy(pose))
    for k, (a, b) in PAIRS.items():
        gap = np.linalg.norm((R[..., a, :, :] - R[..., b, :, :]).reshape(*R.shape[:-3], 9).numpy(), axis=-1).mean()
        assert got["lr_gap_true"][k] == pytest.approx(float(gap), rel=1e-5)
