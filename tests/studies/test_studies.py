"""The controlled studies: their shared machinery, each study's own pieces, and each command line
run the way a user runs it (``python studies/X.py``), at tiny sizes."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studies import common
from studies import distance_study, noise_study, occlusion_sweep, pretraining_benefit, speed_study

ROOT = Path(__file__).resolve().parents[2]


def run_script(name: str, *args: str, cwd=ROOT) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, str(ROOT / "studies" / name), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=900)


# ----------------------------------------------------------------------------- frame loss

@pytest.mark.parametrize("ratio", [0.0, 0.1, 0.3, 0.5])
def test_drop_frames_counts_and_contiguity(ratio):
    rng = np.random.default_rng(0)
    for _ in range(20):
        c = occlusion_sweep.drop_frames(16, ratio, "continuous", rng)
        r = occlusion_sweep.drop_frames(16, ratio, "random", rng)
        assert c.sum() == r.sum() == round(ratio * 16)
        idx = np.flatnonzero(c)
        if len(idx):
            assert np.all(np.diff(idx) == 1)  # one block
    with pytest.raises(ValueError, match="mode"):
        occlusion_sweep.drop_frames(16, 0.2, "bursty", rng)


def test_frame_loss_keeps_a_tenth_of_the_points_of_removed_frames():
    from bmlicap.data import Window
    T, P = 8, 100
    rng = np.random.default_rng(1)
    w = Window(points=rng.normal(size=(T, P, 3)).astype(np.float32), mask=np.ones((T, P), bool),
               pose=np.zeros((T, 24, 3), np.float32), betas=np.zeros((T, 10), np.float32),
               trans=np.zeros((T, 3), np.float32), joints=np.zeros((T, 24, 3), np.float32),
               center=np.zeros((T, 3), np.float32), fps=10.0, source="x", sequence="s", start=0)
    removed = np.zeros(T, bool)
    removed[[2, 5]] = True
    out = occlusion_sweep.apply_frame_loss(w, removed, rng)
    assert out.mask[removed].sum(1).tolist() == [10, 10]  # 90 % placeholders
    assert out.mask[~removed].all() and np.array_equal(out.points[~removed], w.points[~removed])
    assert np.all(out.points[~out.mask] == 0.0)  # placeholders at the window centre
    kept = out.mask[2]
    assert np.array_equal(out.points[2][kept], w.points[2][kept])  # the rest are the real points
    assert w.mask.all()  # the input is untouched


# ----------------------------------------------------------------------------- physical occlusion

def test_wall_scene_places_boxes_on_the_arc(tmp_path):
    from simlidar.scene import load_scene
    plain = occlusion_sweep.wall_scene(0.0, tmp_path)
    walled = occlusion_sweep.wall_scene(1.2, tmp_path)
    s0, s1 = load_scene(str(plain)), load_scene(str(walled))
    import mujoco
    names = [mujoco.mj_id2name(s1.model, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(s1.model.ngeom)]
    walls = [i for i, n in enumerate(names) if n and n.startswith("building_occluder_")]
    assert len(walls) == 20 and s1.model.ngeom == s0.model.ngeom + 20
    o = np.array([7.0, 0.0])  # lab's lidar_tripod
    for i in walls:
        pos = s1.model.geom_pos[i]
        assert abs(np.linalg.norm(pos[:2] - o) - occlusion_sweep.WALL_RADIUS) < 1e-3
        assert abs(pos[2] - 0.6) < 1e-6 and abs(s1.model.geom_size[i][2] - 0.6) < 1e-6
        assert pos[0] < o[0]  # in front of the sensor (it faces -x)


def test_crowd_lanes_cross_the_line_of_sight_and_nest(tmp_path):
    from simlidar.scene import load_scene
    s0, s6, s12 = (load_scene(str(occlusion_sweep.crowd_scene(n, tmp_path))) for n in (0, 6, 12))
    assert (len(s0.people_paths), len(s6.people_paths), len(s12.people_paths)) == (0, 6, 12)
    for a, b in zip(s6.people_paths, s12.people_paths):  # a level's people are the level below's plus more
        assert a.name == b.name and np.array_equal(a.waypoints, b.waypoints) and a.speed == b.speed
    _, sensor = s12.sensor_pose("lidar_mast")
    lo, hi = s12.subject_region
    for path in s12.people_paths:
        (x0, y0, _), (x1, y1, _) = path.waypoints
        assert x0 * x1 < 0 and min(abs(x0), abs(x1)) > 1.0  # across x = 0, the sensor-subject line
        assert sensor[1] < min(y0, y1) and max(y0, y1) < lo[1]  # between the sensor and the subject region
    with pytest.raises(ValueError, match="passers-by"):
        occlusion_sweep.crowd_scene(len(occlusion_sweep.CROWD_LANES) + 1, tmp_path)


def test_visibility_bins_worked_example():
    err = np.zeros((1, 1, 24))
    vis = np.zeros((1, 1, 24))
    err[..., 1:5], vis[..., 1:5] = 100.0, 0.0  # hidden
    err[..., 5:24], vis[..., 5:24] = 10.0, 0.5  # well seen
    err[..., 0], vis[..., 0] = 999.0, 0.0  # the root is excluded
    b = common.visibility_bins(err, vis)
    assert b["mpjpe_vis0"] == 100.0 and b["mpjpe_vis3"] == 10.0
    assert np.isnan(b["mpjpe_vis1"]) and b["share_vis1"] == 0.0
    assert b["share_vis0"] == pytest.approx(4 / 23) and b["share_vis3"] == pytest.approx(19 / 23)


def test_joint_errors_agree_with_bmlicap_mpjpe():
    from bmlicap.metrics import mpjpe
    rng = np.random.default_rng(2)
    p, g = rng.normal(size=(3, 4, 24, 3)), rng.normal(size=(3, 4, 24, 3))
    np.testing.assert_allclose(common.joint_errors(p, g).mean(-1), mpjpe(p, g), rtol=1e-10)
    parts = common.part_scores(common.joint_errors(p, g))
    assert sorted(j for js in common.BODY_PARTS.values() for j in js) == list(range(24))
    assert set(parts) == {f"mpjpe_{k}" for k in common.BODY_PARTS}


# ----------------------------------------------------------------------------- the other studies' pieces

def test_gaits_cover_their_speeds():
    from simlidar.motions.gait import GAITS
    for v in (0.8, 1.5, 2.0, 2.5, 3.2, 3.5, 4.5, 6.0):
        lo, hi = GAITS[speed_study.gait_for(v)].speeds
        assert lo <= v <= hi


def test_noise_sweeps_change_one_effect_and_share_the_clean_level():
    import dataclasses
    from simlidar import effects as fx
    clean = fx.effects_preset("clean")
    for sweep in noise_study.SWEEPS:
        assert noise_study.effects_for(sweep, 0) == {}
        (section, vals), = noise_study.effects_for(sweep, 0.5).items()
        cfg = dataclasses.replace(clean, **{section: dataclasses.replace(getattr(clean, section), **vals)})
        changed = [s for s in ("noise", "dropout", "clutter", "distortion", "divergence", "intensity")
                   if getattr(cfg, s) != getattr(clean, s)]
        assert changed == [section]
    with pytest.raises(ValueError, match="sweep"):
        noise_study.effects_for("wind", 1.0)


def test_real_split_and_subsets_are_nested():
    from bmlicap.readers.base import Sequence
    seq = Sequence("cap", "x", 10.0, np.zeros((100, 24, 3)), np.zeros((100, 10)), np.zeros((100, 3)),
                   [np.zeros((5, 3), np.float32)] * 100)
    pool, test = pretraining_benefit.split_real([seq], 16)
    assert len(pool[0].points) == 70 and len(test[0].points) == 30
    assert [len(pretraining_benefit.subset(pool, f)[0].points) for f in (0.1, 0.3, 1.0)] == [7, 21, 70]
    many = [seq] * 10
    pool, test = pretraining_benefit.split_real(many, 16)
    assert len(pool) == 7 and len(test) == 3
    with pytest.raises(ValueError, match="frames"):
        pretraining_benefit.split_real([Sequence("s", "x", 10.0, np.zeros((20, 24, 3)), np.zeros((20, 10)),
                                                 np.zeros((20, 3)), [np.zeros((1, 3))] * 20)], 16)


def test_frames_pickle_reads_back(tmp_path):
    from bmlicap import data as bdata
    from bmlicap.readers.base import Sequence
    rng = np.random.default_rng(3)
    seq = Sequence("m1", "x", 10.0, rng.normal(size=(6, 24, 3)), rng.normal(size=(6, 10)), rng.normal(size=(6, 3)),
                   [rng.normal(size=(4 + t, 3)).astype(np.float32) for t in range(6)])
    (back,) = bdata.read(pretraining_benefit.write_frames_pickle([seq], tmp_path / "f.pkl"))
    np.testing.assert_allclose(back.pose, seq.pose, rtol=1e-6)
    np.testing.assert_allclose(back.trans, seq.trans, rtol=1e-6)
    assert [len(p) for p in back.points] == [4, 5, 6, 7, 8, 9]


# ----------------------------------------------------------------------------- shared machinery

def test_summary_and_table_worked_example():
    rows = [{"model": "a", "level": 1.0, "seed": s, "metric": "mpjpe", "value": v} for s, v in enumerate((10.0, 20.0))]
    rows += [{"model": "a", "level": 2.0, "seed": 0, "metric": "mpjpe", "value": 30.0}]
    (s1, s2) = common.summarise(rows, ("model", "level"), "mpjpe")
    assert (s1["mean"], s1["min"], s1["max"], s1["std"], s1["n"]) == (15.0, 10.0, 20.0, 5.0, 2)
    assert s2["n"] == 1
    md = common.markdown_table(rows, "model", "level", "mpjpe")
    assert "| a | 15.0 ± 5.0 | 30.0 |" in md


def test_cells_resume(tmp_path):
    cells = common.Cells(tmp_path, "x")
    calls = []

    def compute():
        calls.append(1)
        return [{"v": 1}]
    assert cells.run({"k": 1}, compute) == ([{"v": 1}], False)
    assert cells.run({"k": 1}, compute) == ([{"v": 1}], True)
    assert cells.run({"k": 2}, compute)[1] is False
    assert len(calls) == 2


def test_data_spec_key_changes_with_the_factor_only():
    base = common.DataSpec({"scene": "lab", "sequences": 2, "frames": 16})
    assert base.key() == common.DataSpec({"frames": 16, "sequences": 2, "scene": "lab"}).key()
    assert base.key() != base.with_(speed=[2.0, 2.0]).key()
    assert base.key() != base.with_(effects={"noise": {"scale": 2.0}}).key()
    assert base.with_(effects={"noise": {"scale": 2.0}}).effects == {"noise": {"scale": 2.0}}


def test_parse_levels_and_models():
    assert common.parse_levels("1,2.5", (9,), "x", 0, 3) == (1.0, 2.5)
    assert common.parse_levels(None, (9,), "x", 0, 10) == (9,)
    with pytest.raises(ValueError, match="out of range"):
        common.parse_levels("4", (), "x", 0, 3)
    with pytest.raises(ValueError, match="numbers"):
        common.parse_levels("a,b", (), "x", 0, 3)
    assert common.parse_models("LiDARCap,base") == ["lidarcap", "base"]
    with pytest.raises(ValueError, match="unknown"):
        common.parse_models("pointnet")


# ----------------------------------------------------------------------------- command lines

def test_representation_error_runs_as_a_script(tmp_path):
    r = run_script("representation_error.py", "--window", "8", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert r.stderr.startswith("error: window: was 8") and not (tmp_path / "o").exists()


BAD_INPUT = [
    (occlusion_sweep, ["--models", "pointnet"], "--models: pointnet unknown"),
    (occlusion_sweep, ["--loss", "0,95"], "--loss: level 95 out of range"),
    (occlusion_sweep, ["--walls", "1,2"], "--walls: the first height is 1"),
    (occlusion_sweep, ["--crowd", "6,12"], "--crowd: the first count is 6"),
    (occlusion_sweep, ["--crowd", "0,2.5"], "--crowd 0,2.5: expected whole numbers"),
    (occlusion_sweep, ["--crowd", "0,25"], "--crowd: level 25 out of range"),
    (speed_study, ["--speeds", "9"], "--speeds: level 9 out of range"),
    (noise_study, ["--dropout", "1.5"], "--dropout: level 1.5 out of range"),
    (distance_study, ["--sensors", "sonar"], "--sensors: sonar unknown"),
    (distance_study, ["--ckpt", "nopath"], "--ckpt 'nopath': expected NAME=PATH"),
    (pretraining_benefit, ["--fractions", "0"], "--fractions: level 0 out of range"),
    (pretraining_benefit, ["--real", "/nonexistent.hdf5"], "--real /nonexistent.hdf5: no such file"),
    (speed_study, ["--seeds", "0"], "--seeds is 0"),
]


@pytest.mark.parametrize("study,args,expect", BAD_INPUT, ids=[f"{m.STUDY}-{a[0]}" for m, a, _ in BAD_INPUT])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, study, args, expect):
    out = tmp_path / "out"
    code = study.main([*args, "--out", str(out), "--cache", str(tmp_path / "cache")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], lines
    assert not out.exists() and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("script,args,expect", [
    ("occlusion_sweep.py", ["--loss", "0,95"], "--loss: level 95 out of range"),
    ("speed_study.py", ["--models", "pointnet"], "--models: pointnet unknown"),
    ("noise_study.py", ["--sigma", "-1"], "--sigma: level -1 out of range"),
    ("distance_study.py", ["--distances", "1"], "--distances: level 1 out of range"),
    ("pretraining_benefit.py", ["--ckpt", "a=b"], "--ckpt: this study trains its own pairs"),
])
def test_bad_input_through_the_command_line(tmp_path, script, args, expect):
    out = tmp_path / "out"
    r = run_script(script, *args, "--out", str(out), "--cache", str(tmp_path / "cache"))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], r.stderr
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_a_checkpoint_of_another_kind_is_refused(tmp_path):
    from bmlicap.checkpoint import save_checkpoint
    enc = save_checkpoint(tmp_path / "enc.pt", {"kind": "encoder", "encoder_config": {}, "encoder": {}})
    r = run_script("speed_study.py", "--ckpt", f"m={enc}", "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "a 'encoder' checkpoint, expected a 'train' one" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- end to end, tiny

@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One cache for the end-to-end runs: the tiny model is trained once."""
    return tmp_path_factory.mktemp("study-cache")


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def assert_outputs(out: Path, study: str, pngs):
    for name in (f"{study}.csv", "table.md", "config.json", *pngs):
        assert (out / name).stat().st_size > 0, name
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["study"] == study and cfg["seeds"] == [0] and "torch" in cfg["versions"]
    return read_csv(out / f"{study}.csv")


@pytest.mark.slow
def test_occlusion_sweep_end_to_end_and_resume(tmp_path, shared):
    out = tmp_path / "occ"
    args = ["--size", "tiny", "--models", "lidarcap", "--loss", "0,50", "--walls", "0,1.27", "--crowd", "0,6",
            "--out", str(out), "--cache", str(shared)]
    r = run_script("occlusion_sweep.py", *args)
    assert r.returncode == 0, r.stderr[-2000:]
    # the test data were made while the model trained (a first pass), then scored
    made, scored = r.stdout.index("waiting for the trainings"), r.stdout.index("frame loss seed 0")
    assert r.stdout.index("training lidarcap") < made < scored
    rows = assert_outputs(out, "occlusion_sweep", ["frame_loss.png", "physical_occlusion.png",
                                                   "physical_parts.png", "physical_visibility.png"])
    fl = [x for x in rows if x["part"] == "frame_loss" and x["metric"] == "mpjpe"]
    # 2 methods x (continuous 0, 50; random 0 (copied), 50)
    assert sorted({(x["model"], x["mode"], float(x["level"])) for x in fl}) == sorted(
        (m, mode, lv) for m in ("lidarcap", "trivial") for mode in ("continuous", "random") for lv in (0.0, 50.0))
    ph = [x for x in rows if x["part"] == "physical" and x["mode"] == "wall" and x["metric"] == "visible_share"
          and x["model"] == "lidarcap"]
    share = {float(x["wall_height_m"]): float(x["value"]) for x in ph}
    assert share[1.27] < 0.8 * share[0.0]  # the wall hides a good part of the body
    levels = {float(x["wall_height_m"]): float(x["level"]) for x in ph}
    assert levels[0.0] == 100.0
    crowd = [x for x in rows if x["part"] == "physical" and x["mode"] == "crowd" and x["metric"] == "visible_share"]
    assert {int(x["crowd_people"]) for x in crowd} == {0, 6}
    again = run_script("occlusion_sweep.py", *args)
    assert again.returncode == 0 and "(cached)" in again.stdout and "training lidarcap" not in again.stdout
    assert read_csv(out / "occlusion_sweep.csv") == rows


@pytest.mark.slow
def test_speed_noise_distance_end_to_end(tmp_path, shared):
    common_args = ["--size", "tiny", "--models", "lidarcap", "--cache", str(shared)]
    r = run_script("speed_study.py", *common_args, "--speeds", "5", "--out", str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = assert_outputs(tmp_path / "s", "speed_study", ["speed.png"])
    assert {x["mode"] for x in rows} == {"distortion on", "distortion off"}
    r = run_script("noise_study.py", *common_args, "--sigma", "0,10", "--dropout", "0.5", "--clutter", "1",
                   "--out", str(tmp_path / "n"))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = assert_outputs(tmp_path / "n", "noise_study", ["noise.png"])
    pts = {(x["mode"], float(x["level"])): float(x["value"]) for x in rows
           if x["metric"] == "points" and x["model"] == "trivial"}
    assert pts[("dropout", 0.5)] < pts[("sigma", 0.0)]  # half the returns dropped
    r = run_script("distance_study.py", *common_args, "--distances", "5,30", "--sensors", "velodyne-vlp16",
                   "--out", str(tmp_path / "d"))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = assert_outputs(tmp_path / "d", "distance_study", ["distance.png"])
    pts = {float(x["level"]): float(x["value"]) for x in rows if x["metric"] == "points" and x["model"] == "trivial"}
    assert pts[30.0] < pts[5.0]  # fewer points far away


@pytest.mark.slow
def test_pretraining_benefit_end_to_end(tmp_path, shared):
    r = run_script("pretraining_benefit.py", "--size", "tiny", "--models", "lidarcap", "--fractions", "50,100",
                   "--cache", str(shared), "--out", str(tmp_path / "p"))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = assert_outputs(tmp_path / "p", "pretraining_benefit", ["pretraining.png", "gain.png"])
    assert {x["model"] for x in rows} == {"pretrained", "scratch", "trivial", "gain (scratch - pretrained)"}
    # one trivial row per fraction and metric (scored with the scratch arm only)
    assert sorted(float(x["level"]) for x in rows if x["model"] == "trivial" and x["metric"] == "mpjpe") == [50.0, 100.0]
    assert "no gain" in (tmp_path / "p" / "table.md").read_text()  # one seed: never a gain


def test_folder_lock_takes_over_a_dead_holder_and_waits_for_a_live_one(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / ".lock").write_text(dead.stdout.strip())  # its process is gone
    with common.folder_lock(tmp_path, lambda: False, log=lambda *a: None) as todo:
        assert todo is True and (tmp_path / ".lock").read_text() == str(os.getpid())
    assert not (tmp_path / ".lock").exists()
    (tmp_path / ".lock").write_text(str(os.getppid()))  # a live holder that finishes the work
    with common.folder_lock(tmp_path, lambda: True, log=lambda *a: None) as todo:
        assert todo is False
    assert (tmp_path / ".lock").exists()  # not ours to remove


def test_quick_budget_is_a_number_of_steps_unless_minutes_are_given():
    from bmlicap.configs import override
    from bmlicap.train import preset

    q = common.SIZES["quick"]
    assert q.steps == q.epochs * -(-q.samples_per_epoch // q.batch_size) == 320
    cfg = override(preset("lidarcap", "small"), list(q.overrides("lidarcap")))
    assert (cfg.optim.batch_size, cfg.window.points, cfg.optim.schedule, cfg.optim.lr) == (4, 64, "cosine", 1e-3)
    # BMLiCap's own peak rate (its validation curve at 1e-3 rose after epoch 2); the rest shared
    bm = override(preset("bmlicap", "small"), list(q.overrides("bmlicap")))
    assert (bm.optim.batch_size, bm.window.points, bm.optim.warmup_steps, bm.optim.lr) == (4, 64, 20, 3e-4)
    assert q.overrides("base") == q.overrides("lidarcap-transformer") == q.overrides("lidarcap")
    ctx = common.context_from_args(occlusion_sweep.parser().parse_args(["--quick"]), "x")
    assert ctx.sizes.epochs == 10
    ctx = common.context_from_args(occlusion_sweep.parser().parse_args(["--quick", "--minutes", "3"]), "x")
    assert (ctx.sizes.epochs, ctx.sizes.minutes) == (0, 3.0)  # a minute budget replaces the epochs
