"""bmlicap's commands under bad input and faults (issue 9): NaN data refused where it is read,
a diverging run stopped in one line with its last good checkpoint, Ctrl-C saving an exact place,
stale temporaries swept, unwritable folders and nonsense options refused in one line, exit 2."""
import csv
import math
import os
import shutil
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

from bmlicap import data as bdata
from bmlicap import evaluate, infer, pretrain, train
from bmlicap.checkpoint import save_checkpoint
from bmlicap.cli import check_out_dir, sweep_temporaries
from studies import representation_error as study
from tiny_data import TINY, write_tiny_dataset

ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def damaged(src, dst, key, rows, value):
    """A copy of the simlidar file ``src`` with ``key[rows] = value``."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        a = f[key][()]
        a[rows] = value
        f[key][...] = a
    return dst


def one_line(capsys, rc, want_rc=2):
    err = capsys.readouterr().err.strip()
    assert rc == want_rc and err.startswith("error: ") and len(err.splitlines()) == 1, (rc, err)
    return err


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def _rows(path):
    return [r[:8] for r in csv.reader(open(path))]


# ----------------------------------------------------------------------------- non-finite data

def test_nan_ground_truth_and_points_are_refused_when_read(tiny, straight, tmp_path, capsys):
    # sequence 1 frame 3 (its row from the sequence table: sequences may be padded apart)
    with h5py.File(tiny, "r") as f:
        row = int(f["sequences/start"][1]) + 3
    bad = damaged(tiny, tmp_path / "nan.h5", "trans", row, np.nan)
    with pytest.raises(bdata.DatasetFormatError, match=r"nan\.h5: sequence 1: trans holds NaN or inf at frame 3"):
        bdata.read(bad)
    # one NaN pose row was a LinAlgError deep in training; now one line naming it
    pose = damaged(tiny, tmp_path / "pose.h5", "pose", 2, np.nan)
    err = one_line(capsys, train.main(["--data", str(pose), "--out", str(tmp_path / "r"), "--quiet"] + TINY))
    assert "pose.h5: sequence 0: pose holds NaN or inf at frame 2" in err
    assert not (tmp_path / "r").exists()
    # evaluate said only "SVD did not converge" on NaN data
    ev = one_line(capsys, evaluate.main(["--ckpt", str(straight / "best.pt"), "--data", str(bad), "--out",
                                         str(tmp_path / "e"), "--quiet"]))
    assert "nan.h5: sequence 1: trans holds NaN or inf at frame 3" in ev and not (tmp_path / "e").exists()
    # all-inf points of a simlidar file: refused naming the key, not "sequences too short"
    inf = damaged(tiny, tmp_path / "inf.h5", "point_clouds", slice(None), np.inf)
    err = one_line(capsys, pretrain.main(["--data", str(inf), "--out", str(tmp_path / "p"), "--quiet"]))
    assert "point_clouds (measured rows) holds NaN or inf at frame 0" in err and "too short" not in err


def write_lidarcap_h5(path, clouds, frames=12, seed=0):
    """LiDARCap's packed layout (pose, trans, point_clouds, points_num), random ground truth."""
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        f["pose"] = (0.1 * rng.normal(size=(frames, 72))).astype(np.float32)
        f["trans"] = np.tile([8.0, 0.0, 0.0], (frames, 1)).astype(np.float32)
        f["shape"] = np.zeros((frames, 10), np.float32)
        f["point_clouds"] = clouds
        f["points_num"] = np.full(frames, clouds.shape[1], np.int32)
    return path


def test_real_data_nan_pose_refused_and_all_inf_points_named(tmp_path, capsys):
    rng = np.random.default_rng(0)
    clouds = (np.array([8.0, 0.0, 0.0]) + 0.3 * rng.normal(size=(12, 32, 3))).astype(np.float32)
    p = write_lidarcap_h5(tmp_path / "lc.h5", clouds)
    with h5py.File(p, "r+") as f:
        f["pose"][5, 7] = np.nan
    with pytest.raises(bdata.DatasetFormatError, match=r"sequence 'lc': pose holds NaN or inf at frame 5"):
        bdata.read(p)
    # all-inf points in real data are dropped as missing returns; the run then says so
    q = write_lidarcap_h5(tmp_path / "inf.h5", np.full((12, 32, 3), np.inf, np.float32))
    err = one_line(capsys, train.main(["--data", str(q), "--out", str(tmp_path / "r"), "--quiet",
                                       "--set", "val_fraction=0"] + TINY))
    assert "finite point" in err and "12 of 12 frames hold none" in err and "too short" not in err


# ----------------------------------------------------------------------------- diverging runs

def test_non_finite_loss_stops_keeping_the_last_good_checkpoint(tiny, tmp_path, capsys, monkeypatch):
    real = train.lidarcap_loss
    calls = []

    def loss_nan_in_epoch_2(out, gt, cfg, body=None):
        loss, terms = real(out, gt, cfg, body=body)
        calls.append(1)
        return (loss * float("nan"), terms) if len(calls) > 4 else (loss, terms)  # 4 steps per epoch

    monkeypatch.setattr(train, "lidarcap_loss", loss_nan_in_epoch_2)
    out = tmp_path / "nan"
    rc = train.main(["--data", str(tiny), "--out", str(out), "--epochs", "3", "--quiet", "--seed", "3"] + TINY)
    err = one_line(capsys, rc)
    assert "epoch 2 batch 1 (step 5): the loss is nan" in err and "last.pt (epoch 1) kept" in err
    for name in ("last.pt", "best.pt"):
        ck = torch.load(out / name, weights_only=True)
        assert ck["epoch"] == 1 and math.isfinite(ck["val_mpjpe"])
        assert all(torch.isfinite(v).all() for v in ck["model"].values() if v.is_floating_point())
    assert len(_rows(out / "log.csv")) == 2  # header and epoch 1


def test_non_finite_validation_never_becomes_best(tiny, tmp_path, capsys, monkeypatch):
    real = train.validate
    vals = iter([100.0, float("nan")])
    monkeypatch.setattr(train, "validate", lambda *a, **k: (real(*a, **k), next(vals))[1])
    out = tmp_path / "v"
    err = one_line(capsys, train.main(["--data", str(tiny), "--out", str(out), "--epochs", "2", "--quiet"] + TINY))
    assert "epoch 2: the validation MPJPE is nan" in err
    assert torch.load(out / "best.pt", weights_only=True)["val_mpjpe"] == 100.0


@pytest.mark.slow
def test_diverging_train_and_pretrain_write_nothing_non_finite(tiny, tmp_path):
    """A learning rate of 1e30 through the real command lines: one line, exit 2, no NaN file."""
    procs = {
        "train": subprocess.Popen([sys.executable, "-m", "bmlicap.train", "--data", str(tiny), "--out",
                                   str(tmp_path / "t"), "--epochs", "2", "--quiet"] + TINY + ["--set", "optim.lr=1e30"],
                                  env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
        "pretrain": subprocess.Popen([sys.executable, "-m", "bmlicap.pretrain", "--data", str(tiny), "--out",
                                      str(tmp_path / "p"), "--epochs", "2", "--batch-size", "8", "--points", "32",
                                      "--lr", "1e30", "--quiet"], env=ENV, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)}
    for name, p in procs.items():
        _, err = p.communicate(timeout=300)
        err = err.strip()
        assert p.returncode == 2 and len(err.splitlines()) == 1 and ("not finite" in err or "is nan" in err), \
            (name, err)
    assert not (tmp_path / "p" / "encoder.pt").exists()
    for f in (tmp_path / "t").glob("*.pt"):
        ck = torch.load(f, weights_only=True)
        assert all(torch.isfinite(v).all() for v in ck["model"].values() if v.is_floating_point()), f


def test_evaluate_and_infer_refuse_a_nan_checkpoint(straight, tiny, tmp_path, capsys):
    ck = torch.load(straight / "last.pt", weights_only=True)
    k = next(iter(ck["model"]))
    ck["model"][k] = torch.full_like(ck["model"][k], float("nan"))
    save_checkpoint(tmp_path / "nan.pt", {key: v for key, v in ck.items() if key not in ("format", "version")})
    err = one_line(capsys, infer.main(["--ckpt", str(tmp_path / "nan.pt"), "--input", str(tiny), "--out",
                                       str(tmp_path / "o"), "--quiet"]))
    assert "NaN or inf" in err and not (tmp_path / "o").exists()
    err = one_line(capsys, evaluate.main(["--ckpt", str(tmp_path / "nan.pt"), "--data", str(tiny), "--out",
                                          str(tmp_path / "e"), "--quiet"]))
    assert "NaN or inf" in err


def test_checkpoint_without_its_model_is_one_line(straight, tiny, tmp_path, capsys):
    ck = torch.load(straight / "last.pt", weights_only=True)
    run = tmp_path / "run"
    save_checkpoint(run / "last.pt", {k: v for k, v in ck.items() if k not in ("format", "version", "model")})
    err = one_line(capsys, evaluate.main(["--ckpt", str(run / "last.pt"), "--data", str(tiny), "--quiet"]))
    assert "without 'model'" in err
    err = one_line(capsys, train.main(["--out", str(run), "--resume", "--quiet"]))
    assert "without 'model'" in err


# ----------------------------------------------------------------------------- pretrain schedule

def test_one_cycle_is_defined_for_every_small_step_count():
    for total in range(1, 21):
        f = pretrain.one_cycle(total, pct_start=0.1)
        lrs = np.array([f(k) for k in range(total)])
        assert np.isfinite(lrs).all() and (lrs > 0).all() and lrs.max() <= 1.0 + 1e-12, total
        if total <= 2:  # no room for a warm-up: the peak, then the end
            np.testing.assert_allclose(lrs, [1.0, 1 / 25e4][:total])
        else:
            k = int(np.argmax(lrs))
            assert lrs[k] == pytest.approx(1.0) and lrs[0] == pytest.approx(1 / 25)
            assert np.all(np.diff(lrs[:k + 1]) > 0) and np.all(np.diff(lrs[k:]) < 0)  # up, then down
            assert lrs[-1] == pytest.approx(1 / 25e4)
    # torch's OneCycleLR where that one works
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0)
    ref = torch.optim.lr_scheduler.OneCycleLR(opt, 1.0, total_steps=100, pct_start=0.1, cycle_momentum=False)
    theirs = []
    for _ in range(100):
        theirs.append(opt.param_groups[0]["lr"])
        opt.step()
        ref.step()
    mine = [pretrain.one_cycle(100)(k) for k in range(100)]
    np.testing.assert_allclose(mine, theirs, rtol=1e-6, atol=1e-9)


def test_pretrain_runs_ten_steps(tmp_path):
    """24 frames in batches of 12 for 5 epochs: the 10 steps OneCycleLR divided by zero on."""
    data = write_tiny_dataset(tmp_path / "d.h5", sequences=3, frames=8)
    out = tmp_path / "p"
    assert pretrain.main(["--data", str(data), "--out", str(out), "--epochs", "5", "--batch-size", "12",
                          "--points", "32", "--quiet"]) == 0
    assert torch.load(out / "encoder.pt", weights_only=True)["epochs_done"] == 5


# ----------------------------------------------------------------------------- Ctrl-C, kills, resume

@pytest.mark.slow
@pytest.mark.parametrize("sig,code,why", [(signal.SIGINT, 130, "interrupted (Ctrl-C)"),
                                          (signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_ctrl_c_saves_the_place_and_resume_is_identical(tiny, tmp_path, sig, code, why):
    """Ctrl-C, and SIGTERM as a batch scheduler sends it before a preemption."""
    out, ref = tmp_path / "c", tmp_path / "ref"
    args = [sys.executable, "-m", "bmlicap.train", "--data", str(tiny), "--epochs", "2", "--quiet",
            "--seed", "3"] + TINY
    # the uninterrupted reference runs as a subprocess too, so both see the same thread settings
    reference = subprocess.Popen(args + ["--out", str(ref)], env=ENV, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
    p = subprocess.Popen(args + ["--out", str(out)], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in p.stdout:  # training has begun: its first step is under way
        if line.startswith("training:"):
            break
    p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    assert p.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "--resume continues" in err, err
    assert err.startswith(why), err
    ck = torch.load(out / "last.pt", weights_only=True)
    assert (ck["epoch"], ck["batch"]) != (2, 0)  # stopped before the end
    r = subprocess.run([sys.executable, "-m", "bmlicap.train", "--out", str(out), "--resume", "--quiet"], env=ENV,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert reference.wait(timeout=300) == 0, reference.stderr.read()
    _same(torch.load(out / "last.pt", weights_only=True)["model"],
          torch.load(ref / "last.pt", weights_only=True)["model"])
    assert _rows(out / "log.csv") == _rows(ref / "log.csv")


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.mark.slow
def test_a_killed_run_leaves_no_temporaries_and_no_duplicate_rows(tiny, straight, tmp_path):
    out = tmp_path / "k"
    base = ["--data", str(tiny), "--out", str(out), "--epochs", "2", "--quiet", "--seed", "3"] + TINY
    assert train.main(base + ["--stop-after", "1"]) == 0
    # as a kill during epoch 2's saves leaves it: its log row written, a 0-byte best.pt temporary
    rows = list(csv.reader(open(out / "log.csv")))
    with open(out / "log.csv", "a", newline="") as f:
        csv.writer(f).writerow(["2"] + rows[1][1:])
    stale = out / f".best.pt.tmp-{_dead_pid()}"
    stale.write_bytes(b"")
    assert train.main(["--out", str(out), "--resume", "--quiet"]) == 0
    assert not stale.exists()
    assert _rows(out / "log.csv") == _rows(straight / "log.csv")
    # a kill in epoch 1, before any last.pt: the rerun starts its log afresh
    fresh = tmp_path / "f"
    fresh.mkdir()
    (fresh / "log.csv").write_text("epoch,step\n1,4\n")
    assert train.main(["--data", str(tiny), "--out", str(fresh), "--epochs", "2", "--quiet", "--seed", "3",
                       "--stop-after", "1"] + TINY) == 0
    assert _rows(fresh / "log.csv") == _rows(straight / "log.csv")[:2]


def test_sweep_keeps_temporaries_of_live_writers(tmp_path):
    live = tmp_path / f".last.pt.tmp-{os.getppid()}"
    dead = tmp_path / f".x.npz.tmp-{_dead_pid()}"
    keep = tmp_path / "last.pt"
    for f in (live, dead, keep):
        f.write_bytes(b"")
    sweep_temporaries(tmp_path)
    assert live.exists() and keep.exists() and not dead.exists()


# ----------------------------------------------------------------------------- bad options and folders

def test_nonsense_options_are_one_line_and_create_nothing(tiny, tmp_path, capsys):
    out = tmp_path / "o"
    for argv, word in ((["--max-minutes", "-1"], "--max-minutes"), (["--max-minutes", "0"], "--max-minutes"),
                       (["--stop-after", "0"], "--stop-after"), (["--stop-after", "-2"], "--stop-after"),
                       (["--set", "samples_per_epoch=0"], "samples_per_epoch"), (["--seed", "-1"], "--seed")):
        err = one_line(capsys, train.main(["--data", str(tiny), "--out", str(out), "--quiet"] + TINY + argv))
        assert word in err
    for argv, word in ((["--seg-weight", "-1"], "--seg-weight"), (["--seg-weight", "nan"], "--seg-weight"),
                       (["--max-minutes", "0"], "--max-minutes"), (["--batch-size", "1"], "--batch-size"),
                       (["--seed", "-1"], "--seed")):
        err = one_line(capsys, pretrain.main(["--data", str(tiny), "--out", str(out), "--quiet"] + argv))
        assert word in err
    err = one_line(capsys, study.main(["--amass-limit", "-1", "--out", str(out)]))
    assert "--amass-limit" in err
    err = one_line(capsys, infer.main(["--ckpt", "c.pt", "--input", str(tiny), "--out", str(out), "--seed", "-1"]))
    assert "--seed" in err
    assert not out.exists()


def test_unwritable_output_folders_are_one_line(straight, tiny, tmp_path, capsys):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    ckpt = str(straight / "best.pt")
    outs = [afile / "sub", afile]
    if os.path.isdir("/sys"):
        outs.append("/sys/bmlicap-test-out")  # refused even to root (a pseudo file system)
    for o in outs:
        for command in (lambda: train.main(["--data", str(tiny), "--out", str(o), "--quiet"] + TINY),
                        lambda: pretrain.main(["--data", str(tiny), "--out", str(o), "--quiet"]),
                        lambda: evaluate.main(["--ckpt", ckpt, "--data", str(tiny), "--out", str(o), "--quiet"]),
                        lambda: infer.main(["--ckpt", ckpt, "--input", str(tiny), "--out", str(o), "--quiet"]),
                        lambda: study.main(["--out", str(o), "--quick"])):
            assert "--out" in one_line(capsys, command())
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.geteuid() != 0:  # root writes anyway
            with pytest.raises(ValueError, match="cannot write"):
                check_out_dir(ro / "x")
    finally:
        ro.chmod(0o700)


def test_evaluate_accepts_a_generate_output_folder(straight, tiny, tmp_path, capsys):
    folder = tmp_path / "gen"
    folder.mkdir()
    shutil.copy(tiny, folder / "dataset.h5")
    assert evaluate.main(["--ckpt", str(straight / "best.pt"), "--data", str(folder), "--out", str(tmp_path / "e"),
                          "--quiet", "--no-pve"]) == 0
    assert (tmp_path / "e" / "metrics.csv").exists()
    assert len(bdata.read(folder)) == len(bdata.read(tiny))
    shutil.copy(tiny, folder / "shard-1-of-2.h5")
    capsys.readouterr()
    err = one_line(capsys, evaluate.main(["--ckpt", str(straight / "best.pt"), "--data", str(folder), "--quiet"]))
    assert "dataset.h5" in err and "shard-1-of-2.h5" in err


# ----------------------------------------------------------------------------- every command line

@pytest.mark.slow
def test_every_command_line_help_and_one_bad_input(tmp_path):
    """Through real subprocesses, as a user runs them (all at once, to keep the wall time down)."""
    py = sys.executable
    afile = tmp_path / "f"
    afile.write_text("x")
    cases = {  # name: (argv, exit code, what stdout / stderr must hold)
        "train --help": ([py, "-m", "bmlicap.train", "--help"], 0, "--max-minutes"),
        "train bad": ([py, "-m", "bmlicap.train", "--data", "x.h5", "--out", str(tmp_path / "t"), "--stop-after",
                       "0"], 2, "--stop-after"),
        "evaluate --help": ([py, "-m", "bmlicap.evaluate", "--help"], 0, "--ckpt"),
        "evaluate bad": ([py, "-m", "bmlicap.evaluate", "--ckpt", str(afile), "--data", "x.h5", "--out",
                          str(tmp_path / "e")], 2, "not a readable checkpoint"),
        "infer --help": ([py, "-m", "bmlicap.infer", "--help"], 0, "--stream"),
        "infer bad": ([py, "-m", "bmlicap.infer", "--ckpt", "c.pt", "--input", "x", "--out", str(afile / "o")], 2,
                      "--out"),
        "pretrain --help": ([py, "-m", "bmlicap.pretrain", "--help"], 0, "--seg-weight"),
        "pretrain bad": ([py, "-m", "bmlicap.pretrain", "--data", "x.h5", "--out", str(tmp_path / "p"),
                          "--seg-weight", "-1"], 2, "--seg-weight"),
        "study -m --help": ([py, "-m", "studies.representation_error", "--help"], 0, "--amass-limit"),
        "study script --help": ([py, "studies/representation_error.py", "--help"], 0, "--amass-limit"),
        "study bad": ([py, "studies/representation_error.py", "--amass-limit", "-1", "--out", str(tmp_path / "s")], 2,
                      "--amass-limit"),
    }
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(ENV, PYTHONPATH=os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    procs = {k: subprocess.Popen(argv, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k, (argv, _, _) in cases.items()}
    for k, p in procs.items():
        out, err = p.communicate(timeout=300)
        _, rc, word = cases[k]
        assert p.returncode == rc, (k, err)
        if rc == 0:
            assert out.startswith("usage:") and word in out, k
        else:
            assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and word in err, (k, err)
    assert not any((tmp_path / d).exists() for d in "teps")
