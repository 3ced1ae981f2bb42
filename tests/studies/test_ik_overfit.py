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
