"""Every simlidar command line run as a user runs it (a real ``python -m`` subprocess): the happy
paths, and bad input refused in one line (exit 2, no traceback) before anything is created."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TINY = ["--sequences", "2", "--frames", "2", "--points", "32", "--motions", "walk", "--noise", "clean", "--quiet"]


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def cli(*args, cwd=None, check=True):
    """Run ``python -m <args>``; returns the CompletedProcess (text)."""
    done = subprocess.run([sys.executable, "-m", *map(str, args)], cwd=cwd or REPO, env=_env(),
                          capture_output=True, text=True, timeout=300)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def one_line_refusal(done, needle):
    err = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(err) == 1 and "Traceback" not in done.stderr, done.stderr
    assert needle in err[0], err[0]
    return err[0]


@pytest.mark.slow
def test_every_command_line_as_a_user_runs_it(tmp_path):
    # generate, two shards into one folder
    for k in (0, 1):
        cli("simlidar.generate", *TINY, "--shard", f"{k}/2", "--out", tmp_path / "g")
    shards = [tmp_path / "g" / f"shard-{k}-of-2.h5" for k in (0, 1)]
    assert all(p.is_file() for p in shards)
    # dataset merge, info (text and JSON), export: export crashed under -m (__main__.Dataset)
    merged = tmp_path / "all.h5"
    out = cli("simlidar.dataset", "merge", merged, *shards).stdout
    assert "2 sequences" in out and "shard 0/1" in out
    info = json.loads(cli("simlidar.dataset", "info", merged, "--json").stdout)
    assert info["sequences"] == 2 and info["frames"] == 4
    assert "sequences 2, frames 4" in cli("simlidar.dataset", "info", merged).stdout
    cli("simlidar.dataset", "export", merged, "--sequence", "1", "--out", tmp_path / "ply")
    assert sorted(p.name for p in (tmp_path / "ply").iterdir()) == \
        ["seq000001_frame000000.ply", "seq000001_frame000001.ply"]
    # preview of a file; a folder of several files is refused, naming them
    cli("simlidar.preview", merged, "--out", tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 0
    line = one_line_refusal(cli("simlidar.preview", tmp_path / "g", "--out", tmp_path / "q.png", check=False),
                            "shard-0-of-2.h5")
    assert "shard-1-of-2.h5" in line and not (tmp_path / "q.png").exists()
    # motion preview
    cli("simlidar.motion", "preview", "idle", "--out", tmp_path / "m.png", "--duration", "0.5", "--frames", "2")
    assert (tmp_path / "m.png").stat().st_size > 0
    # every file has the mode a plain open() gives under the umask (they were 0600 before)
    umask = os.umask(0)
    os.umask(umask)
    for p in [*shards, merged, tmp_path / "p.png", tmp_path / "m.png", *(tmp_path / "ply").iterdir()]:
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, p


NO_LIDAR_SCENE = """<mujoco model="nolidar"><worldbody>
  <geom name="floor" type="plane" size="20 20 0.1"/>
  <site name="subject_region" pos="5 0 0" size="2 2 0.01" type="box"/>
</worldbody></mujoco>
"""

GENERATE_REFUSALS = [
    (["--sensor", "{bad_yaml}"], "not valid YAML"),
    (["--scene", "{no_lidar}"], "no lidar_* site"),
    (["--sensor-mode", "99x99"], "99x99"),
    (["--mount", "lidar_nosuch"], "lidar_nosuch"),
    (["--distance", "1000,2000"], "distance"),
    (["--smpl", "{missing}"], "SMPL"),
    (["--seed", "-1"], "seed"),
    (["--speed", "1e9,1e9"], "speed"),
    (["--sensor", "{good_yaml}", "--sensor-mode", "2048x10"], "sensor_mode"),
    (["--motions", "walk:inf"], "walk:inf"),
    (["--motions", "walk:"], "walk:"),
    (["--motions", "walk,idle,walk"], "each action once"),
    (["--resume", "--overwrite"], "not both"),
    (["--sequences", "1000000000"], "1,000,000"),
    (["--fps", "1e9"], "fps"),
    (["--distortion", "65536"], "360"),
    (["--frames", "90000", "--points", "60000"], "GiB"),
]


@pytest.mark.slow
def test_bad_generate_input_is_one_line_and_creates_nothing(tmp_path):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("name: x\nmode: [1\n")
    good_yaml = tmp_path / "good.yaml"
    from simlidar.sensors import get_sensor, save_sensor
    save_sensor(get_sensor("velodyne-vlp16"), good_yaml)
    no_lidar = tmp_path / "nolidar.xml"
    no_lidar.write_text(NO_LIDAR_SCENE)
    subs = dict(bad_yaml=bad_yaml, good_yaml=good_yaml, no_lidar=no_lidar, missing=tmp_path / "nope.pkl")
    cases = [(tmp_path / f"out{i}" / "deeper", [a.format(**subs) for a in extra], needle)
             for i, (extra, needle) in enumerate(GENERATE_REFUSALS)]
    # four at a time: each costs an interpreter start (and torch's memory), not a generation
    for start in range(0, len(cases), 4):
        procs = [(subprocess.Popen([sys.executable, "-m", "simlidar.generate", *TINY, "--out", str(out), *args],
                                   cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
                  out, needle) for out, args, needle in cases[start:start + 4]]
        for proc, out, needle in procs:
            stdout, stderr = proc.communicate(timeout=300)
            one_line_refusal(subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), needle)
            assert not out.parent.exists(), f"{proc.args}: left {out.parent}"


@pytest.mark.parametrize("extra,needle", [
    (["--duration", "1e6"], "20,000"), (["--fps", "1e9"], "fps"), (["--frames", "1000000000"], "frames"),
    (["--seed", "-1"], "seed"), (["--out", "{blocked}"], "not a folder"),
])
def test_bad_motion_preview_input_is_one_line(tmp_path, extra, needle):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    extra = [a.format(blocked=blocker / "sub" / "m.png") for a in extra]
    args = ["--out", tmp_path / "m.png", *extra] if "--out" not in extra else extra
    one_line_refusal(cli("simlidar.motion", "preview", "walk", *args, check=False), needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.slow
def test_dataset_info_refuses_impossible_point_counts(tmp_path):
    import h5py
    cli("simlidar.generate", *TINY, "--sensor", "velodyne-vlp16", "--out", tmp_path / "g")
    path = tmp_path / "g" / "dataset.h5"
    for value, needle in ((-7, "points_num is -7 at frame 1"), (100000, "points_num is 100000 at frame 1")):
        with h5py.File(path, "r+") as f:
            num = f["points_num"][()]
            num[1] = value
            f["points_num"][...] = num
        line = one_line_refusal(cli("simlidar.dataset", "info", path, check=False), needle)
        assert "mean" not in line and "average" not in line


@pytest.mark.slow
def test_workers_run_under_python_m_and_do_not_change_the_output(tmp_path):
    import h5py
    import numpy as np

    def arrays(path):
        out = {}
        with h5py.File(path, "r") as f:
            f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
        return out

    for w in (1, 2):
        cli("simlidar.generate", *TINY, "--workers", w, "--out", tmp_path / f"w{w}")
    a, b = arrays(tmp_path / "w1" / "dataset.h5"), arrays(tmp_path / "w2" / "dataset.h5")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
