"""Parity with LiDARCap's own code (github jingyi-zhang/LiDARCap), each point tested on a file
written in its layout and against an independent restatement of its definitions.

Restated from LiDARCap (never copied):
- packer (datasets/preprocess/lidarcap.py): a frame of n < 512 points becomes every point
  repeated 512 // n times in a row, then the first 512 % n rows of that; n >= 512 becomes 512
  draws with replacement; ``points_num = min(512, n)``; sequences are padded with copies of
  their last frame to a multiple of ``seqlen`` and stored (S, seqlen, ...) in float64;
  ``full_joints`` come from SMPL with zero betas.
- metrics (metric.py): joints root-aligned by joint 0; MPJPE the mean joint distance; PA-MPJPE
  after a per-frame similarity Procrustes; PVE the mean vertex distance of zero-beta meshes
  without translation; PCK per joint over frames then over joints, at 0.3 / 0.5 of a
  0.5127067 m torso; the acceleration error the mean over frames of the mean over joints of
  |(x[t-1] - 2 x[t] + x[t+1]) pred - gt|, over a whole test sequence's predictions flattened
  in frame order (eval.py stitches them per sequence).
"""
import h5py
import numpy as np
import pytest

from bmlicap import data, metrics
from bmlicap.readers.lidarhuman26m import distinct_points


# ----------------------------------------------------------------------------- the packer, restated

def lidarcap_pad(points, rng, num_points=512):
    points = points[~np.isnan(points).any(-1)]
    n = len(points)
    if n >= num_points:
        return points[rng.choice(n, num_points)]  # with replacement, as the packer draws
    rep = points.repeat(num_points // n, axis=0)
    return np.vstack((rep, rep[:num_points % n]))


def tile_pad(points, num_points=512):
    k = -(-num_points // len(points))
    return np.tile(points, (k, 1))[:num_points]


def fill_pad(points, rng, num_points=512):
    return np.vstack((points, points[rng.integers(0, len(points), num_points - len(points))]))


SIZES = (1, 5, 37, 69, 255, 256, 300, 511, 512, 900)


def write_lidarcap_packed(path, rng, sizes=SIZES, seqlen=5):
    """A file as LiDARCap's packer writes it: (S, seqlen, ...) float64, repeat padding."""
    clouds = [rng.normal(size=(n, 3)) + [10.0, 0, 0] for n in sizes]
    n = len(clouds)
    packed = np.stack([lidarcap_pad(c, rng) for c in clouds])
    num = np.array([min(512, len(c)) for c in clouds], np.float64)  # the packer stores it as float
    S = n // seqlen
    arrays = {"pose": np.zeros((n, 72)), "shape": np.zeros((n, 10)), "trans": np.tile([10.0, 0, 0], (n, 1)),
              "full_joints": np.zeros((n, 24, 3)), "point_clouds": packed, "points_num": num}
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f[k] = v.reshape((S, seqlen) + v.shape[1:])
    return clouds, packed


def test_reader_recovers_every_distinct_point_of_lidarcap_padding(tmp_path, rng):
    clouds, packed = write_lidarcap_packed(tmp_path / "lidarcap_test.hdf5", rng)
    (seq,) = data.read(tmp_path / "lidarcap_test.hdf5")
    assert seq.betas_convention == "zero"
    for c, got, slots in zip(clouds, seq.points, packed):
        if len(c) < 512:
            # every measured point once, in their stored order
            np.testing.assert_allclose(got, c.astype(np.float32), rtol=1e-6)
        else:
            drawn = np.unique(slots, axis=0)
            assert len(got) == len(drawn) and len(np.unique(got, axis=0)) == len(got)
            assert np.isin(got.view([("", got.dtype)] * 3), c.astype(np.float32).view([("", np.float32)] * 3)).all()
    # what taking the first points_num rows kept: points_num / k distinct points
    before = [len(np.unique(s[:min(512, len(c))], axis=0)) for c, s in zip(clouds, packed)]
    assert before[3] == 69 // (512 // 69) + (1 if 69 % (512 // 69) else 0) < 69 == len(seq.points[3])


@pytest.mark.parametrize("scheme", ["tile", "fill"])
def test_distinct_points_whatever_the_padding(rng, scheme):
    c = rng.normal(size=(37, 3)).astype(np.float32)
    slots = tile_pad(c) if scheme == "tile" else fill_pad(c, rng)
    np.testing.assert_array_equal(distinct_points(slots, 37), c)
    assert len(distinct_points(slots, 10)) == 10  # never more than points_num
    assert len(distinct_points(np.zeros((512, 3)), 0)) == 0  # a hidden frame


# ----------------------------------------------------------------------------- the metrics, restated

def _lidarcap_procrustes(S1, S2):
    """LiDARCap's per-frame similarity transform (3 x K layout), restated."""
    X1, X2 = S1 - S1.mean(1, keepdims=True), S2 - S2.mean(1, keepdims=True)
    K = X1 @ X2.T
    U, _, Vh = np.linalg.svd(K)
    V = Vh.T
    Z = np.eye(3)
    Z[-1, -1] *= np.sign(np.linalg.det(U @ V.T))
    R = V @ Z @ U.T
    s = np.trace(R @ K) / np.sum(X1 ** 2)
    t = S2.mean(1, keepdims=True) - s * R @ S1.mean(1, keepdims=True)
    return s * R @ S1 + t


def lidarcap_metrics(pred_j, gt_j, pred_v, gt_v):
    """LiDARCap's numbers for one test sequence (N frames in order), metres in, mm out."""
    pj, gj = pred_j - pred_j[:, :1], gt_j - gt_j[:, :1]
    acc_p = pj[:-2] - 2 * pj[1:-1] + pj[2:]
    acc_g = gj[:-2] - 2 * gj[1:-1] + gj[2:]
    accel = np.linalg.norm(acc_p - acc_g, axis=2).mean(1).mean() * 1000
    mpjpe = np.sqrt(((pj - gj) ** 2).sum(-1)).mean(-1).mean() * 1000
    pa = np.stack([_lidarcap_procrustes(p.T, g.T).T for p, g in zip(pj, gj)])
    pa_mpjpe = np.sqrt(((pa - gj) ** 2).sum(-1)).mean(-1).mean() * 1000
    pve = np.sqrt(((gt_v - pred_v) ** 2).sum(2)).mean(1).mean() * 1000
    dist = np.sqrt(((pj - gj) ** 2).sum(-1))
    pck = {t: ((dist < t * 0.5127067).sum(0) / len(pj)).mean() for t in (0.3, 0.5)}
    return {"mpjpe": mpjpe, "pa_mpjpe": pa_mpjpe, "pve": pve, "accel": accel, "pck30": pck[0.3], "pck50": pck[0.5]}


def _predictions(rng, body, n=48, T=16):
    """Ground truth and a prediction with a per-window rotation bias, posed with zero betas."""
    import torch

    t = np.arange(n)[:, None]
    gt_pose = (0.3 * np.sin(0.2 * t + rng.uniform(0, 6, 72))).astype(np.float32)
    bias = np.repeat(rng.uniform(0.05, 0.10, (n // T, 72)) * rng.choice([-1, 1], (n // T, 72)), T, 0)
    pred_pose = (gt_pose + bias + 0.02 * rng.normal(size=(n, 72))).astype(np.float32)
    zero = np.zeros((n, 10), np.float32)
    with torch.no_grad():
        gv, gj = body.forward(gt_pose.reshape(n, 24, 3), zero)
        pv, pj = body.forward(pred_pose.reshape(n, 24, 3), zero)
    return [np.asarray(a, np.float64) for a in (pj, gj, pv, gv)]


def test_metrics_equal_lidarcaps_definitions(body, rng):
    T = 16
    pj, gj, pv, gv = _predictions(rng, body, T=T)
    ref = lidarcap_metrics(pj, gj, pv, gv)
    ours = metrics.evaluate(pj, gj)
    assert ours["mpjpe"] == pytest.approx(ref["mpjpe"], rel=1e-9)
    assert ours["pa_mpjpe"] == pytest.approx(ref["pa_mpjpe"], rel=1e-7)
    assert ours["pck30"] == pytest.approx(ref["pck30"], rel=1e-12)
    assert ours["pck50"] == pytest.approx(ref["pck50"], rel=1e-12)
    assert metrics.pve(pv, gv, pj, gj).mean() == pytest.approx(ref["pve"], rel=1e-7)
    # Accel: LiDARCap's over the stitched sequence; windows cut into (W, T) stitch back to it
    W = len(pj) // T
    seq, start = np.array(["s"] * W), np.arange(W) * T
    stitched_p = metrics.stitch_windows(pj.reshape(W, T, 24, 3), seq, start)["s"]
    stitched_g = metrics.stitch_windows(gj.reshape(W, T, 24, 3), seq, start)["s"]
    assert metrics.accel_error(stitched_p, stitched_g).mean() == pytest.approx(ref["accel"], rel=1e-9)
    # inside windows only the seams are missing: with a per-window bias it is lower
    within = metrics.evaluate(pj.reshape(W, T, 24, 3), gj.reshape(W, T, 24, 3))["accel"]
    assert within < 0.9 * ref["accel"]


def test_stitch_windows_orders_by_start_and_refuses_gaps():
    x = np.arange(3 * 4).reshape(3, 4)
    got = metrics.stitch_windows(x[[2, 0, 1]], ["a", "a", "a"], [8, 0, 4])["a"]
    np.testing.assert_array_equal(got, np.arange(12))
    with pytest.raises(ValueError, match="every 4 frames"):
        metrics.stitch_windows(x, ["a"] * 3, [0, 4, 12])


# ----------------------------------------------------------------------------- the evaluation table

def test_table_accel_is_lidarcaps_and_in_window_is_separate(body, rng):
    from bmlicap import evaluate

    T = 16
    pj, gj, _, _ = _predictions(rng, body, T=T)
    W = len(pj) // T
    order = [2, 0, 1]  # windows in any order: the table stitches them by start
    res = {"sequence": np.array(["s"] * W), "start": (np.arange(W) * T)[order],
           "gt": gj.reshape(W, T, 24, 3)[order],
           "m": {"joints": pj.reshape(W, T, 24, 3)[order], "pve": np.full((W, T), 7.0)}, "pve_vertices": 6890}
    (row, _) = evaluate.metric_rows(res, fps=10.0)
    ref = lidarcap_metrics(pj, gj, pj, gj)
    assert row["accel"] == pytest.approx(ref["accel"], rel=1e-9)
    assert row["accel_si"] == pytest.approx(ref["accel"] / 1000 * 100, rel=1e-9)  # mm/frame^2 -> m/s^2 at 10 Hz
    assert row["accel_window"] == pytest.approx(
        metrics.accel_error(pj.reshape(W, T, 24, 3), gj.reshape(W, T, 24, 3)).mean(), rel=1e-9)
    assert row["pve"] == 7.0 and row["pve_vertices"] == 6890
    md = evaluate.to_markdown([row])
    assert "Accel (mm/frame^2)" in md and "Accel in-window (mm/frame^2)" in md and "| 6890 |" in md


def test_scoring_convention_and_default_body_warning(tmp_path, rng, body):
    from bmlicap import evaluate

    write_lidarcap_packed(tmp_path / "lidarcap_test.hdf5", rng)
    seqs = data.read(tmp_path / "lidarcap_test.hdf5")
    seqs[0].betas[:] = 0.7
    (auto,) = evaluate.scoring_sequences(seqs)
    assert auto.betas_convention == "zero" and not auto.betas.any() and auto.joints is None
    (forced,) = evaluate.scoring_sequences(seqs, "file")
    assert forced.betas_convention == "file" and (forced.betas == 0.7).all()
    line = evaluate.default_body_warning(seqs, body)
    if body.source.kind == "default":
        assert line.startswith("warning:") and "lidarhuman26m" in line and "\n" not in line
    else:
        assert line is None
    sim = [data.Sequence("x", "simlidar", 10.0, np.zeros((1, 72)), np.zeros(10), np.zeros((1, 3)),
                         [np.zeros((0, 3))])]
    assert evaluate.default_body_warning(sim, body) is None  # the simulator's own data: no warning


@pytest.mark.slow
def test_evaluate_command_on_a_lidarcap_file(tmp_path, rng, body):
    """The command on a file in LiDARCap's layout: zero betas by the authors' convention, the
    one-line default-body warning, the stitched and in-window Accel, the PVE vertex count."""
    import csv
    import json
    import subprocess
    import sys

    from bmlicap import train
    from tiny_data import TINY, write_tiny_dataset

    tiny = write_tiny_dataset(tmp_path / "tiny.h5", sequences=2, frames=8)
    assert train.main(["--data", str(tiny), "--out", str(tmp_path / "run"), "--epochs", "1", "--quiet"] + TINY) == 0
    n = 32  # two captures of 16 frames, a person walking 5 cm a frame, 4 m apart
    trans = np.concatenate([[5.0, 0, 0] + 0.05 * np.arange(16)[:, None] * [1, 0, 0],
                            [9.0, 0, 0] + 0.05 * np.arange(16)[:, None] * [1, 0, 0]])
    pts = np.stack([lidarcap_pad(rng.normal(scale=0.3, size=(60, 3)) + t, rng) for t in trans])
    with h5py.File(tmp_path / "lidarcap_test.hdf5", "w") as f:
        f["pose"], f["shape"], f["trans"] = 0.1 * rng.normal(size=(n, 72)), np.full((n, 10), 0.8), trans
        f["full_joints"], f["point_clouds"], f["points_num"] = np.zeros((n, 24, 3)), pts, np.full(n, 60.0)
    out = tmp_path / "ev"
    r = subprocess.run([sys.executable, "-m", "bmlicap.evaluate", "--ckpt", str(tmp_path / "run" / "best.pt"),
                        "--data", str(tmp_path / "lidarcap_test.hdf5"), "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == (1 if body.source.kind == "default" else 0)
    rec = json.loads((out / "eval.json").read_text())
    assert rec["betas"] == {"lidarcap_test/0": "zero", "lidarcap_test/1": "zero"}
    assert rec["pve_vertices"] == body.num_vertices
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    row = [x for x in rows if x["method"] == "lidarcap" and x["sequence"] == "all"][0]
    assert int(row["PVE vertices"]) == body.num_vertices and float(row["Accel (mm/frame^2)"]) > 0
    assert float(row["Accel (m/s^2)"]) == pytest.approx(float(row["Accel (mm/frame^2)"]) / 1000 * 100, rel=1e-6)
    assert float(row["Accel in-window (mm/frame^2)"]) > 0
