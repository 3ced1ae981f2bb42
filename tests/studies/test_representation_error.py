"""The representation-error study end to end on small inputs, its metrics and its command line."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from studies import representation_error as study


def small_config(tmp_path, **kw):
    base = dict(fps=(10.0, 20.0), window=16, duration=3.2, repeats=1, actions=("walk", "idle"),
                out=str(tmp_path / "out"), quick=True)
    base.update(kw)
    return study.Config(**base)


def read_rows(path):
    with open(path) as f:
        first = f.readline()
        assert first.startswith("# config:")
        return list(csv.DictReader(f))


def test_errors_worked_example():
    J = np.random.default_rng(0).normal(size=(2, 8, 24, 3))
    e = study.errors(J, J + np.array([0.003, 0.0, 0.004]), fps=10.0)  # 5 mm constant offset
    np.testing.assert_allclose(e["pos_rmse_mm"], 5.0)
    np.testing.assert_allclose(e["vel_err_mm_s"], 0.0, atol=1e-9)
    np.testing.assert_allclose(e["acc_err_mm_f2"], 0.0, atol=1e-9)
    R = J.copy()
    R[:, 4, :, 0] += 0.001  # a 1 mm spike in one frame
    e = study.errors(J, R, fps=20.0)
    # Second difference of the spike: -1, 2, -1 mm at frames 3, 4, 5 of 6 interior ones.
    np.testing.assert_allclose(e["acc_err_mm_f2"], 4.0 / 6.0)
    np.testing.assert_allclose(e["vel_err_mm_s"], 2.0 / 7.0 * 20.0)


def test_control_points():
    assert [study.control_points(r, 32) for r in study.RATIOS] == [32, 16, 8, 4, 2]
    assert [study.control_points(r, 16) for r in study.RATIOS] == [16, 8, 4, 2, 2]


def test_study_end_to_end(tmp_path):
    res = study.run(small_config(tmp_path))
    out = tmp_path / "out"
    for name in ("representation_error.csv", "table.md", "config.json",
                 "example_trajectory.png", "boxplot.png"):
        assert (out / name).stat().st_size > 0
    assert not list(out.glob(".*tmp"))  # temp files renamed away
    rows = read_rows(out / "representation_error.csv")
    n_reps = len(study.REPRESENTATIONS)
    assert len(rows) == 2 * len(study.RATIOS) * 2 * n_reps
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["seed"] == 0 and cfg["source"] == "procedural"
    assert cfg["config"]["actions"] == ["walk", "idle"] and "procedural" in (out / "table.md").read_text()

    def get(fps, ratio, budget, rep):
        (r,) = [r for r in rows if float(r["fps"]) == fps and r["ratio"] == ratio
                and r["budget"] == budget and r["representation"] == rep]
        return float(r["pos_rmse_mm_mean"])

    for fps in (10.0, 20.0):
        for rep in study.REPRESENTATIONS:
            assert get(fps, "1", "points", rep) < 1e-6  # every frame kept: exact
        # TAD minimises exactly this squared error with the uniform lengths feasible.
        for ratio in study.RATIO_LABELS[1:]:
            assert get(fps, ratio, "points", "bezier_tad") <= get(fps, ratio, "points", "bezier_uniform") + 1e-9
        # Fewer control points, larger error (T=16: ratios 1/8 and 1/16 both give M=2).
        errs = [get(fps, r, "points", "bezier_tad") for r in study.RATIO_LABELS]
        assert all(a <= b + 1e-9 for a, b in zip(errs, errs[1:]))
    assert res["counts"] == {10.0: 2 * 2, 20.0: 2 * 4}  # 2 procedural motions of 3.2 s


def test_cli_bad_input_one_line_exit_2(tmp_path, capsys):
    code = study.main(["--window", "8", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: window: was 8")
    code = study.main(["--amass", str(tmp_path / "missing")])
    assert code == 2 and "amass" in capsys.readouterr().err


@pytest.mark.slow  # needs the default body (built once per machine, then cached)
def test_study_reads_amass_folders_in_both_key_layouts(tmp_path):
    rng = np.random.default_rng(3)
    T, fps = 241, 60.0  # 4 s
    folder = tmp_path / "amass" / "sub"
    folder.mkdir(parents=True)
    pose = np.zeros((T, 156))
    pose[:, 0] = np.pi / 2  # upright in the z-up world
    pose[:, 3:66] = 0.2 * np.sin(np.linspace(0, 6, T))[:, None] * rng.uniform(-1, 1, 63)
    trans = np.stack([np.linspace(0, 4, T), np.zeros(T), np.full(T, 0.9)], 1)
    np.savez(folder / "a_poses.npz", poses=pose, trans=trans, betas=np.zeros(16),
             mocap_framerate=fps, gender="neutral")
    np.savez(folder / "b_split.npz", root_orient=pose[:, :3], pose_body=pose[:, 3:66],
             pose_hand=np.zeros((T, 90)), trans=trans, betas=np.zeros(16), mocap_frame_rate=fps)
    np.savez(folder / "shape.npz", betas=np.zeros(16))  # not a motion: skipped
    res = study.run(small_config(tmp_path, fps=(10.0,), actions=("walk",), amass=str(tmp_path / "amass")))
    assert res["source"] == "procedural+amass"
    # 1 procedural motion of 3.2 s (2 windows) plus 2 AMASS files of 4 s (2 windows each).
    assert res["counts"][10.0] == 1 * 2 + 2 * 2
