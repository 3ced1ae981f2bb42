"""The generator command: files that read back, determinism, shards, resume after a kill, bad input."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from simlidar.dataset import LIDARCAP_KEYS, open_dataset
from simlidar.generate import main
from procs import alive, children

REPO = Path(__file__).resolve().parents[2]
SMALL = ["--sequences", "2", "--frames", "4", "--quiet", "--motions", "walk,idle", "--points", "128"]


def _run(tmp_path, name, *extra):
    out = tmp_path / name
    assert main(SMALL + ["--out", str(out), *extra]) == 0
    return out / "dataset.h5"


def _arrays(path):
    with h5py.File(path, "r") as f:
        out = {}
        f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
        return out


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("gen"), "a")


def test_lidarcap_keys_and_alignment(small):
    with h5py.File(small, "r") as f:  # plain h5py, as LiDARCap's loaders read it
        for k in LIDARCAP_KEYS:
            assert k in f
        pose, trans, joints, pts, num = (f[k][()] for k in ("pose", "trans", "full_joints", "point_clouds", "points_num"))
        label = f["body_label"][()]
    n = len(pose)
    assert pose.shape == (n, 72) and joints.shape == (n, 24, 3) and pts.shape == (n, 128, 3)
    assert pose.dtype == np.float32 and pts.dtype == np.float32
    assert np.all(num > 0)
    # point_clouds - trans lines up with full_joints: subject points lie near the skeleton.
    for i in range(n):
        body_pts = pts[i][label[i] > 0] - trans[i]
        d = np.linalg.norm(body_pts[:, None] - joints[i][None], axis=2).min(1)
        assert np.median(d) < 0.15 and d.max() < 0.45


def test_metadata_and_determinism(small, tmp_path):
    with open_dataset(small) as ds:
        assert ds.config["scene"] == "street" and ds.config["seed"] == 0
        assert [s.motion for s in ds.sequences] and all(s.motion in ("walk", "idle") for s in ds.sequences)
        vis = ds.array("visible_share")
        assert np.all((vis > 0.05) & (vis < 0.8))
    again = _run(tmp_path, "b")
    a, b = _arrays(small), _arrays(again)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    other = _run(tmp_path, "c", "--seed", "1")
    assert not np.array_equal(_arrays(other)["pose"], a["pose"])


def test_shards_merge_to_the_whole_run(small, tmp_path):
    from simlidar.dataset import merge
    out = tmp_path / "shards"
    for k in (0, 1):
        assert main(SMALL + ["--out", str(out), "--shard", f"{k}/2"]) == 0
    merged = merge([out / "shard-0-of-2.h5", out / "shard-1-of-2.h5"], tmp_path / "merged.h5")
    a, b = _arrays(small), _arrays(merged)
    for k in ("pose", "point_clouds", "full_joints", "visible_share", "sequences/seed"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_hidden_subject_is_kept_with_the_placeholder(tmp_path):
    import yaml
    spec = yaml.safe_load((REPO / "examples" / "custom_sensor.yaml").read_text())
    spec["max_range"] = 3.0  # the subject stands 6-15 m away: never seen
    sensor = tmp_path / "short.yaml"
    sensor.write_text(yaml.safe_dump(spec))
    path = _run(tmp_path, "hidden", "--sensor", str(sensor), "--noise", "clean")
    with open_dataset(path) as ds:
        assert np.all(ds.array("points_num") == 0)
        assert np.all(ds.array("point_clouds") == 0) and np.all(ds.array("body_part") == -1)
        assert len(ds) == 8


@pytest.mark.slow
def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    args = [sys.executable, "-m", "simlidar.generate", "--sequences", "4", "--frames", "3", "--points", "64",
            "--motions", "walk", "--quiet", "--noise", "clean"]
    whole = tmp_path / "whole"
    subprocess.run(args + ["--out", str(whole)], check=True, cwd=REPO, capture_output=True)
    cut = tmp_path / "cut"
    proc = subprocess.Popen(args + ["--out", str(cut)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = cut / ".dataset.h5.parts"
    deadline = time.time() + 240
    while time.time() < deadline and not (parts.exists() and any(parts.glob("seq-*.h5"))):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (cut / "dataset.h5").exists(), "nothing finished may carry the final name"
    done = subprocess.run(args + ["--out", str(cut), "--resume"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "resumed" in done.stdout
    a, b = _arrays(whole / "dataset.h5"), _arrays(cut / "dataset.h5")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not parts.exists()


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the workers' parent-death signal is Linux's")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL, signal.SIGINT])
def test_a_stopped_run_leaves_no_worker_and_prints_no_traceback(tmp_path, sig):
    """SIGTERM and SIGKILL to the parent alone (a scheduler, the OOM killer); SIGINT to the
    whole process group, as Ctrl-C in a terminal sends it."""
    out = tmp_path / "cut"
    args = [sys.executable, "-m", "simlidar.generate", "--sequences", "8", "--frames", "12", "--points", "64",
            "--motions", "walk", "--quiet", "--noise", "clean", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    parts = out / ".dataset.h5.parts"
    deadline = time.time() + 240
    while time.time() < deadline and not (parts.exists() and any(parts.glob("seq-*.h5"))):
        time.sleep(0.05)
    workers = children(proc.pid)
    assert len(workers) >= 2, "the run should be making sequences in its two workers"
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=120)  # returns once every holder of the pipes is gone
    deadline = time.time() + 10
    while time.time() < deadline and any(alive(w) for w in workers):
        time.sleep(0.05)
    assert not any(alive(w) for w in workers), "a worker outlived its parent"
    assert "Traceback" not in err, err
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + 15
        assert err.strip().splitlines()[-1] == (
            "simlidar.generate: terminated (SIGTERM); run again with --resume to continue")
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert err.strip().splitlines() == [
            "simlidar.generate: interrupted; run again with --resume to continue"]
    assert not (out / "dataset.h5").exists()


@pytest.mark.parametrize("extra,needle", [
    (["--scene", "moon"], "street"),
    (["--speed", "3,1"], "speed"),
    (["--motions", "moonwalk"], "moonwalk"),
    (["--shard", "2/2"], "shard"),
    (["--occluders", "1.5"], "occluders"),
    (["--noise", "loud"], None),  # argparse's own one-line refusal
])
def test_bad_input_is_one_line(tmp_path, capsys, extra, needle):
    try:
        code = main(SMALL + ["--out", str(tmp_path / "x"), *extra])
    except SystemExit as exc:  # argparse's choices
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "Traceback" not in "\n".join(err)
    if needle is not None:
        assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "x" / "dataset.h5").exists()


def test_existing_output_and_unwritable_folder(small, tmp_path, capsys):
    out = small.parent
    before = small.read_bytes()
    assert main(SMALL + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "overwrite" in err[0]
    assert small.read_bytes() == before
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(SMALL + ["--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a_file" in err[0]


def test_config_file_and_unknown_keys(tmp_path, capsys):
    cfg = tmp_path / "job.yaml"
    cfg.write_text("sequences: 1\nframes: 2\nmotions: {idle: 1}\npoints: 32\nnoise: clean\n")
    out = tmp_path / "cfg"
    assert main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    with open_dataset(out / "dataset.h5") as ds:
        assert len(ds) == 2 and ds.points == 32 and ds.config["noise"] == "clean"
    cfg.write_text("sequences: 1\nflavour: mint\n")
    assert main(["--config", str(cfg), "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "flavour" in err[0]


@pytest.mark.parametrize("text,needle", [
    ("fps: fast\n", "fps"), ("occluders: lots\n", "occluders"), ("motions: [[walk]]\n", "motions"),
    ("motions: 5\n", "motions"), ("motions: {walk: abc}\n", "motions"), ("frames: 2.5\n", "frames"),
    ("speed: [1]\n", "speed"), ("full_scans: maybe\n", "full_scans"),
])
def test_config_values_of_the_wrong_type_are_one_line(tmp_path, capsys, text, needle):
    cfg = tmp_path / "job.yaml"
    cfg.write_text(text)
    assert main(["--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]


def test_timestamps_are_mid_sweep(small):
    with open_dataset(small) as ds:
        t = ds.sequence(0)["timestamp"]
    np.testing.assert_allclose(t, 0.05 + 0.1 * np.arange(len(t)), atol=1e-9)


# ----------------------------------------------------------------------------- reliability (issue 9)

TINY = ["--sequences", "3", "--frames", "2", "--points", "32", "--motions", "walk", "--noise", "clean", "--quiet"]


def _disk_full_at(monkeypatch, when):
    """Make the dataset writer's HDF5 writes fail as h5py does on a full disk, at the write
    ``when(tmp_path, count)`` picks."""
    import simlidar.dataset.writer as W
    real, count = W._write_file, [0]

    def write(tmp, *args, **kw):
        count[0] += 1
        if when(Path(tmp), count[0]):
            raise OSError("Can't write data (file write failed: time = now, filename = '%s', errno = 28, "
                          "error message = 'No space left on device')" % tmp)
        return real(tmp, *args, **kw)
    monkeypatch.setattr(W, "_write_file", write)


@pytest.mark.slow
def test_full_disk_is_one_line_keeps_the_parts_and_resume_finishes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "full"
    args = TINY + ["--out", str(out)]
    _disk_full_at(monkeypatch, lambda tmp, n: n == 3)  # the third sequence's part
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"simlidar.generate: {out / 'dataset.h5'}: no space left on device, 2 parts kept, "
                   "rerun with --resume"]
    parts = out / ".dataset.h5.parts"
    assert sorted(p.name for p in parts.iterdir()) == ["seq-00000000.h5", "seq-00000001.h5"]
    assert sorted(p.name for p in out.iterdir()) == [".dataset.h5.parts"]  # no temporary, no lock
    # a resume with other options would throw those parts away: refused, naming the options
    changed = subprocess.run([sys.executable, "-m", "simlidar.generate", *args, "--resume", "--noise", "heavy",
                              "--seed", "5"], cwd=REPO, capture_output=True, text=True)
    line = changed.stderr.strip().splitlines()
    assert changed.returncode == 2 and len(line) == 1, changed.stderr
    assert 'noise: "clean" -> "heavy"' in line[0] and "seed: 0 -> 5" in line[0]
    assert len(list(parts.iterdir())) == 2
    # the disk fills again while the final file is assembled; then a resume has nothing to make
    _disk_full_at(monkeypatch, lambda tmp, n: tmp.name.startswith(".dataset.h5.tmp-"))
    assert main(args + ["--resume"]) == 2
    assert "no space left on device, 3 parts kept, rerun with --resume" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(args + ["--resume"]) == 0
    printed = capsys.readouterr().out
    assert "nothing was left to generate: all 3 sequences" in printed and "nan" not in printed
    with open_dataset(out / "dataset.h5") as ds:
        assert [s.index for s in ds.sequences] == [0, 1, 2]
    assert sorted(p.name for p in out.iterdir()) == ["dataset.h5"]


@pytest.mark.slow
def test_a_second_run_on_the_same_output_refuses_and_a_dead_owners_lock_is_taken_over(tmp_path):
    out = tmp_path / "same"
    cmd = [sys.executable, "-m", "simlidar.generate", "--frames", "2", "--points", "32", "--motions", "walk",
           "--noise", "clean", "--quiet", "--out", str(out)]
    lock = out / ".dataset.h5.lock"
    first = subprocess.Popen(cmd + ["--sequences", "400", "--seed", "11"], cwd=REPO, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not lock.exists():
            time.sleep(0.02)
        second = subprocess.run(cmd + ["--sequences", "2", "--seed", "12"], cwd=REPO, capture_output=True,
                                text=True)
        assert first.poll() is None, "the first run must still be writing"
        err = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(err) == 1, second.stderr
        assert f"process {first.pid} is writing it now" in err[0]
    finally:
        first.kill()  # SIGKILL: its lock file stays behind, naming a dead process
        first.wait()
    assert lock.read_text().strip() == str(first.pid)
    third = subprocess.run(cmd + ["--sequences", "2", "--seed", "13", "--overwrite"], cwd=REPO,
                           capture_output=True, text=True)
    assert third.returncode == 0, third.stderr
    assert f"taking over the stale lock {lock} of process {first.pid}" in third.stderr
    with open_dataset(out / "dataset.h5") as ds:  # wholly the third run's
        assert ds.seed == 13 and [s.index for s in ds.sequences] == [0, 1]
    assert sorted(p.name for p in out.iterdir()) == ["dataset.h5"]


def test_run_options_in_the_config_file(tmp_path, capsys):
    cfg = tmp_path / "job.yaml"
    out = tmp_path / "from_yaml"
    cfg.write_text(f"sequences: 3\nframes: 2\npoints: 32\nmotions: walk\nnoise: clean\n"
                   f"out: {out}\nshard: 1/2\nworkers: 1\nquiet: true\n")
    assert main(["--config", str(cfg)]) == 0
    with open_dataset(out / "shard-1-of-2.h5") as ds:
        assert [s.index for s in ds.sequences] == [1] and ds.shard == "1/2"
    assert main(["--config", str(cfg)]) == 2  # exists: overwrite not given
    cfg.write_text(cfg.read_text() + "overwrite: true\n")
    assert main(["--config", str(cfg)]) == 0
    assert main(["--config", str(cfg), "--shard", "0/2"]) == 0  # a flag wins over the file
    assert (out / "shard-0-of-2.h5").is_file()
    capsys.readouterr()
    cfg.write_text("workers: many\n")
    assert main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "workers" in err[0]


def test_a_worker_run_in_process_leaves_torch_threads_alone(tmp_path):
    import torch

    from simlidar.generate import GenerateConfig, _worker
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        index, frames, *_ = _worker((GenerateConfig(sequences=1, frames=1, points=16, motions=(("idle", 1.0),),
                                                    noise="clean"), 0, 1))
        assert index == 0 and frames["point_clouds"].shape == (1, 16, 3)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_docstring_examples_are_shell_lines():
    # a bare backslash at a line's end once joined two example lines into one in the rendered doc
    import simlidar.generate as G
    lines = G.__doc__.splitlines()
    i = next(k for k, line in enumerate(lines) if "--noise heavy" in line)
    assert lines[i].endswith(" \\") and lines[i + 1].strip().startswith("--motions")


def test_a_sequence_does_not_depend_on_the_callers_torch_threads():
    # torch's reductions round by thread count: a cluster worker (one thread) and a local run (the
    # machine's threads) once made sequences differing in the last bit of the pose
    import torch

    from simlidar.generate import GenerateConfig, Generator
    gen = Generator(GenerateConfig(sequences=1, frames=3, points=32, motions=(("walk", 1.0),), noise="realistic"))
    before = torch.get_num_threads()
    made = []
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            frames, _, _ = gen.sequence(0)
            made.append(frames)
            assert torch.get_num_threads() == n
    finally:
        torch.set_num_threads(before)
    for key in made[0]:
        np.testing.assert_array_equal(made[0][key], made[1][key], err_msg=key)


def test_workers_fork_only_without_other_python_threads():
    import threading

    from simlidar.generate import _start_method
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert _start_method() == "spawn"  # a thread of ours might hold a lock at the fork
    finally:
        stop.set()
        t.join()


_FORK_AFTER_POOLS = """
import sys, threading
import numpy as np, torch
from pathlib import Path
from simlidar.generate import GenerateConfig, _start_method, run
from simlidar.raycast import EmbreeMesh, Mesh
from simlidar.raycast.casting import _pool
# The parent wakes the pools a forked child inherits dead: torch's OpenMP threads (2),
# Embree's TBB workers (a build) and the caster's Python threads.
torch.set_num_threads(2)
(torch.randn(512, 512) @ torch.randn(512, 512)).sum()
v = np.random.default_rng(0).random((3000, 3)).astype(np.float32)
EmbreeMesh(Mesh(v, np.arange(3000, dtype=np.int32).reshape(-1, 3), 0, 0, 0, 0, 0))
list(_pool(2).map(abs, range(8)))
cfg = GenerateConfig(sequences=3, frames=2, points=32, motions=(("walk", 1.0),), noise="realistic")
assert _start_method() == "fork"
run(cfg, Path(sys.argv[1]) / "fork", workers=2, quiet=True)
stop = threading.Event()
t = threading.Thread(target=stop.wait)
t.start()
assert _start_method() == "spawn"
run(cfg, Path(sys.argv[1]) / "spawn", workers=2, quiet=True)
stop.set()
t.join()
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers fork on Linux only")
def test_forked_workers_after_the_parents_thread_pools_equal_spawned_ones(tmp_path):
    # libgomp hangs a forked child that enters an OpenMP region with 2 threads; the workers run
    # with one, so a parent that used both pools still gets its sequences, bit for bit
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    done = subprocess.run([sys.executable, "-c", _FORK_AFTER_POOLS, str(tmp_path)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    a, b = _arrays(tmp_path / "fork" / "dataset.h5"), _arrays(tmp_path / "spawn" / "dataset.h5")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
