"""bmlicap.evaluate on a tiny trained run: the table's rows, units and files; the trivial baseline."""
import csv

import numpy as np
import pytest
import torch

from bmlicap import evaluate, metrics, train
from bmlicap.baselines import mean_pose, trivial_joints
from tiny_data import TINY, write_tiny_dataset


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    data = write_tiny_dataset(root / "tiny.h5", sequences=3, frames=8)
    assert train.main(["--data", str(data), "--out", str(root / "run"), "--epochs", "1", "--quiet"] + TINY) == 0
    return root, data


def test_table_rows_units_and_files(run, capsys):
    root, data = run
    out = root / "ev"
    assert evaluate.main(["--ckpt", str(root / "run" / "best.pt"), "--data", str(data), "--out", str(out), "--quiet"]) == 0
    md = capsys.readouterr().out
    header = md.splitlines()[0]
    for unit in ("MPJPE (mm)", "PA-MPJPE (mm)", "PVE (mm)", "Accel (mm/frame^2)", "PCK@0.3 (fraction)", "PCK@0.5 (fraction)"):
        assert unit in header
    assert (out / "metrics.md").read_text() == md and (out / "eval.json").exists()
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    methods = {r["method"] for r in rows}
    assert methods == {"lidarcap", "lidarcap (regressed joints)", "trivial (mean pose at centroid)"}
    seqs = {r["sequence"] for r in rows}
    assert seqs == {"all", "tiny/0000", "tiny/0001", "tiny/0002"} and len(rows) == 3 * 4
    for r in rows:
        assert float(r["MPJPE (mm)"]) > 0 and 0 <= float(r["PCK@0.5 (fraction)"]) <= 1
        assert np.isnan(float(r["PVE (mm)"])) == (r["method"] == "lidarcap (regressed joints)")
    overall = [r for r in rows if r["sequence"] == "all" and r["method"] == "lidarcap"][0]
    assert int(overall["windows"]) == 6 and int(overall["frames"]) == 24  # 3 x 8 frames in windows of 4


def test_predict_matches_direct_scores(run, body):
    root, data = run
    net, cfg, ckpt = evaluate.load_model(root / "run" / "best.pt")
    from dataclasses import replace
    from bmlicap import data as bdata
    ws = bdata.WindowDataset(bdata.read(data), replace(cfg.window, stride=None), seed=int(ckpt["seed"]))
    res = evaluate.predict(net, cfg, ckpt, ws, batch_size=4, body=body, with_pve=False)
    b = bdata.collate([ws.window(i) for i in range(len(ws))])
    triv = trivial_joints(ckpt["mean_pose"], b["betas"], b["points"], b["mask"], body=body).numpy()
    np.testing.assert_allclose(res[evaluate.TRIVIAL]["joints"], triv, atol=1e-5)
    rows = evaluate.metric_rows(res)
    got = [r for r in rows if r["method"] == evaluate.TRIVIAL and r["sequence"] == "all"][0]["mpjpe"]
    assert got == pytest.approx(float(metrics.mpjpe(triv, b["joints"].numpy()).mean()), rel=1e-5)


def test_trivial_baseline_pieces(body):
    g = torch.Generator().manual_seed(0)
    pose = 0.3 * torch.randn(24, 3, generator=g)
    torch.testing.assert_close(mean_pose(pose.expand(5, 24, 3)), pose, atol=1e-5, rtol=0)  # the mean of one pose is it
    pts = torch.randn(2, 3, 10, 3, generator=g)
    mask = torch.ones(2, 3, 10, dtype=torch.bool)
    mask[0, 0, 5:] = False
    J = trivial_joints(pose, torch.zeros(2, 3, 10), pts, mask, body=body)
    torch.testing.assert_close(J[0, 0, 0], pts[0, 0, :5].mean(0))  # pelvis at the measured points' centroid
    torch.testing.assert_close(J[1, 2, 0], pts[1, 2].mean(0))
    with pytest.raises(ValueError, match="pose"):
        mean_pose(torch.zeros(0, 24, 3))


def test_bad_input_is_one_line(run, tmp_path, capsys):
    root, data = run
    for argv, match in ((["--ckpt", str(tmp_path / "none.pt"), "--data", str(data)], "none.pt"),
                        (["--ckpt", str(root / "run" / "best.pt"), "--data", str(tmp_path / "x.h5")], "x.h5")):
        capsys.readouterr()
        assert evaluate.main(argv + ["--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, err
    # a checkpoint whose weights do not fit its configuration
    ck = torch.load(root / "run" / "best.pt", weights_only=True)
    ck["config"]["net"]["hidden"] = 64
    torch.save(ck, tmp_path / "bad.pt")
    capsys.readouterr()
    assert evaluate.main(["--ckpt", str(tmp_path / "bad.pt"), "--data", str(data), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not match the model" in err, err
