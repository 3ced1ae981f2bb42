"""simlidar.dataset: layout, round trips, atomic and resumable writing, shards, validation."""
import json
import re
import os
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

from simlidar import dataset as D
from simlidar.dataset import schema, writer
from simlidar.dataset import DatasetError, DatasetWriter, SequenceInfo, open_dataset

P = 32  # crop points: small so the tests stay fast
CONFIG = {"scene": "street", "sequences": 5, "frames": 6, "fps": 10.0, "points": P,
          "shard": "0/1", "noise": "realistic", "speed": (0.5, 1.5)}
SEED = 7


def synthetic_sequence(seed: int, k: int, frames: int = 6, points: int = P, scans: bool = False):
    """Deterministic fake frames of sequence k, from a generator seeded by (run seed, k)."""
    rng = np.random.default_rng([seed, k])
    t = frames + int(rng.integers(0, 3))  # sequences of different lengths
    pts_num = rng.integers(1, 3 * points, t).astype(np.int32)
    pts_num[1] = 0  # one hidden frame in every sequence
    cloud = rng.normal(size=(t, points, 3)).astype(np.float32)
    label = rng.integers(0, 2, (t, points)).astype(bool)
    part = np.where(label, rng.integers(0, 24, (t, points)), -1)
    repeats = np.random.default_rng([seed, k, 1])  # the rule: after the real rows, copies of them
    for j in np.flatnonzero((pts_num > 0) & (pts_num < points)):
        idx = np.r_[np.arange(pts_num[j]), repeats.integers(0, pts_num[j], points - pts_num[j])]
        cloud[j], label[j], part[j] = cloud[j][idx], label[j][idx], part[j][idx]
    hidden = D.placeholder_crop(points)
    cloud[1], label[1], part[1] = hidden["point_clouds"], hidden["body_label"], hidden["body_part"]
    frames_ = {
        "pose": rng.normal(size=(t, 72)), "shape": rng.normal(size=(t, 10)),
        "trans": rng.normal(size=(t, 3)), "full_joints": rng.normal(size=(t, 24, 3)),
        "point_clouds": cloud, "points_num": pts_num, "body_label": label, "body_part": part,
        "visible_share": rng.uniform(size=t), "joint_visibility": rng.uniform(size=(t, 24)),
        "sensor_rotation": np.broadcast_to(np.eye(3), (t, 3, 3)),
        "sensor_origin": rng.normal(size=(t, 3)), "timestamp": np.arange(t) / 10.0 + 0.05,
    }
    info = SequenceInfo(k, "street", "vlp16", ["walk", "run"][k % 2], 10.0, int(rng.integers(2**32)))
    sweeps = None
    if scans:
        sweeps = []
        for _ in range(t):
            m = int(rng.integers(0, 50))
            sweeps.append({"points": rng.normal(size=(m, 3)), "range": rng.uniform(0, 9, m),
                           "intensity": rng.uniform(size=m), "ring": rng.integers(0, 16, m),
                           "time_offset": rng.uniform(0, 0.1, m),
                           "instance": rng.integers(0, 1005, m), "semantic": rng.integers(0, 9, m),
                           "part": rng.integers(-1, 24, m), "column": np.zeros(m)})
    return info, frames_, sweeps


def write_run(path, indices=range(5), scans=False, shard=(0, 1), **kw):
    config = dict(CONFIG, shard="%d/%d" % shard)
    w = DatasetWriter(path, config=config, seed=SEED, points=P, shard=shard, full_scans=scans,
                      generator_version="test", **kw)
    for k in indices:
        if k not in w.done:
            w.write_sequence(*synthetic_sequence(SEED, k, scans=scans))
    return w.finalize(expected=indices)


def assert_same_content(a, b):
    with open_dataset(a) as x, open_dataset(b) as y:
        assert x.sequences == y.sequences
        for name in D.FRAME_KEYS:
            np.testing.assert_array_equal(x.array(name), y.array(name), err_msg=name)
            assert x.array(name).dtype == y.array(name).dtype
        assert x.config == y.config and x.seed == y.seed and x.has_full_scans == y.has_full_scans
        if x.has_full_scans:
            for i in range(len(x)):
                sx, sy = x.full_scan(i), y.full_scan(i)
                for name in D.SCAN_KEYS:
                    np.testing.assert_array_equal(sx[name], sy[name], err_msg=name)


# ----------------------------------------------------------------------------- layout

def test_layout_matches_the_documented_keys_shapes_and_dtypes(tmp_path):
    out = write_run(tmp_path / "d.h5", scans=True)
    with h5py.File(out, "r") as f:
        n = f["pose"].shape[0]
        for name, (spec, dtype) in D.FRAME_KEYS.items():
            assert f[name].shape == (n,) + tuple(P if d == "P" else d for d in spec), name
            assert f[name].dtype == dtype, name
        m = f["scans/points"].shape[0]
        assert f["scans/offsets"].shape == (n + 1,)
        for name, (spec, dtype) in D.SCAN_KEYS.items():
            assert f[f"scans/{name}"].shape == (m,) + spec and f[f"scans/{name}"].dtype == dtype
        assert f.attrs["format"] == D.FORMAT and json.loads(f.attrs["config"])["scene"] == "street"
        assert f.attrs["seed"] == SEED and f.attrs["shard"] == "0/1"
    # every key of the layout table in the schema doc exists, and nothing undocumented
    documented = {m.group(1) for m in re.finditer(r"^``([a-z_/]+)``\s+\([NSM]\b", schema.__doc__, re.M)}
    with h5py.File(out, "r") as f:
        stored = set()
        f.visititems(lambda name, obj: stored.add(name) if isinstance(obj, h5py.Dataset) else None)
    assert stored == documented


def test_lidarcap_style_reader_uses_only_the_standard_keys(tmp_path):
    out = write_run(tmp_path / "d.h5")
    # what LiDARCap's dataset class does: flat arrays, 16-frame windows from index * 16 ...
    with h5py.File(out, "r") as f:
        pose, shape, trans = f["pose"][:], f["shape"][:], f["trans"][:]
        joints, pc, num = f["full_joints"][:], f["point_clouds"][:], f["points_num"][:]
    assert pose.shape[1:] == (72,) and shape.shape[1:] == (10,) and trans.shape[1:] == (3,)
    assert joints.shape[1:] == (24, 3) and pc.shape[1:] == (P, 3) and num.ndim == 1
    assert pc.dtype == np.float32 and pose.dtype == np.float32
    # ... and its normalisation lines the crop up with the translation-free joints
    centred = pc - trans[:, None, :]
    assert centred.shape == pc.shape


def test_round_trip_of_every_array_and_metadata(tmp_path):
    out = write_run(tmp_path / "d.h5", scans=True)
    with open_dataset(out) as ds:
        assert [s.index for s in ds.sequences] == list(range(5))
        assert len(ds) == sum(s.length for s in ds.sequences)
        assert ds.config == json.loads(json.dumps(schema._jsonable(CONFIG)))
        for pos, s in enumerate(ds.sequences):
            info, frames, sweeps = synthetic_sequence(SEED, s.index, scans=True)
            assert (s.scene, s.sensor, s.motion, s.fps, s.seed) == \
                (info.scene, info.sensor, info.motion, info.fps, info.seed)
            got = ds.sequence(pos)
            for name, value in frames.items():
                if name == "points_num":  # stored as LiDARCap defines it, min(P, n)
                    value = np.minimum(value, P)
                np.testing.assert_array_equal(got[name], np.asarray(value).astype(got[name].dtype))
            np.testing.assert_array_equal(got["frame_index"], np.arange(s.length))
            assert (got["sequence_index"] == s.index).all()
            one = ds.frame(s.start + 2)
            np.testing.assert_array_equal(one["pose"], got["pose"][2])
            for j in range(s.length):
                sweep = ds.full_scan(s.start + j)
                for name in D.SCAN_KEYS:
                    np.testing.assert_array_equal(
                        sweep[name], np.asarray(sweeps[j][name]).astype(D.SCAN_KEYS[name][1]))


def test_hidden_frames_keep_the_placeholder_and_bad_placeholders_are_refused(tmp_path):
    out = write_run(tmp_path / "d.h5", indices=[0])
    with open_dataset(out) as ds:
        f = ds.frame(1)
        assert f["points_num"] == 0 and not f["point_clouds"].any() and (f["body_part"] == -1).all()
        assert ds.summary()["hidden_frames"] == 1
    w = DatasetWriter(tmp_path / "e.h5", config=CONFIG, seed=SEED, points=P)
    info, frames, _ = synthetic_sequence(SEED, 0)
    frames["point_clouds"][1, 0] = 1.0
    with pytest.raises(DatasetError, match="placeholder"):
        w.write_sequence(info, frames)


def test_windows_stay_inside_sequences(tmp_path):
    out = write_run(tmp_path / "d.h5")
    with open_dataset(out) as ds:
        seq_of = ds.array("sequence_index")
        wins = list(ds.windows(T=4, stride=2))
        assert wins
        for a, b in wins:
            assert b - a == 4 and len(set(seq_of[a:b])) == 1
        expected = sum(len(range(0, s.length - 4 + 1, 2)) for s in ds.sequences)
        assert len(wins) == expected
        first = next(ds.windows(T=4, stride=2, arrays=True))
        assert first["point_clouds"].shape == (4, P, 3)


# ----------------------------------------------------------------------------- atomic, resumable

def test_existing_file_needs_overwrite_and_is_replaced_only_when_complete(tmp_path):
    out = write_run(tmp_path / "d.h5", indices=[0, 1])
    before = out.read_bytes()
    with pytest.raises(DatasetError, match="already exists.*overwrite"):
        DatasetWriter(out, config=CONFIG, seed=SEED, points=P)
    w = DatasetWriter(out, config=CONFIG, seed=SEED, points=P, overwrite=True,
                      generator_version="test")
    w.write_sequence(*synthetic_sequence(SEED, 0)[:2])
    assert out.read_bytes() == before  # the old file stays until the new one is whole
    with pytest.raises(DatasetError, match="not written"):
        w.finalize(expected=[0, 1])
    assert out.read_bytes() == before
    w.write_sequence(*synthetic_sequence(SEED, 1)[:2])
    w.finalize(expected=[0, 1])
    assert not w.parts_dir.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]


def test_leftover_parts_need_resume_or_overwrite(tmp_path):
    w = DatasetWriter(tmp_path / "d.h5", config=CONFIG, seed=SEED, points=P, generator_version="t")
    w.write_sequence(*synthetic_sequence(SEED, 0)[:2])
    with pytest.raises(DatasetError, match="resume"):
        DatasetWriter(tmp_path / "d.h5", config=CONFIG, seed=SEED, points=P, generator_version="t")
    again = DatasetWriter(tmp_path / "d.h5", config=CONFIG, seed=SEED, points=P,
                          generator_version="t", resume=True)
    assert again.done == {0}
    # another configuration's finished parts are not thrown away: the resume is refused,
    # naming what differs
    with pytest.raises(DatasetError, match=r"cannot resume.*noise: \"realistic\" -> \"heavy\".*seed: 7 -> 8"):
        DatasetWriter(tmp_path / "d.h5", config=dict(CONFIG, noise="heavy"), seed=SEED + 1,
                      points=P, generator_version="t", resume=True)
    assert (tmp_path / ".d.h5.parts" / "seq-00000000.h5").exists()


def test_temp_of_a_killed_finalize_is_removed_by_the_next_writer(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".d.h5.tmp-{dead.pid}"
    stale.write_bytes(b"half a file")
    write_run(tmp_path / "d.h5", indices=[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]


def _child_main(path: str, block_at: int) -> None:
    """Run in a subprocess: write sequences 0..4 and block inside the commit of block_at."""
    real_write = writer._write_file

    def write_file(tmp, *args, **kw):
        real_write(tmp, *args, **kw)
        if f"seq-{block_at:08d}" in str(tmp):
            print("blocking", flush=True)
            import time
            time.sleep(600)  # the parent SIGKILLs us here, the part still under its temp name
        print("wrote", tmp, flush=True)

    writer._write_file = write_file
    write_run(path, scans=True)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    killed = tmp_path / "killed" / "d.h5"
    code = ("import importlib.util as u; "
            f"s = u.spec_from_file_location('_simlidar_test_dataset', {__file__!r}); "
            "t = u.module_from_spec(s); s.loader.exec_module(t); "
            f"t._child_main({str(killed)!r}, 3)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if line.startswith("blocking"):
                break
        else:
            pytest.fail(f"the writer child ended early with status {proc.wait()}")
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    parts = killed.parent / ".d.h5.parts"
    assert not killed.exists()
    assert sorted(p.name for p in parts.iterdir() if p.name.startswith("seq-")) == \
        [f"seq-{k:08d}.h5" for k in range(3)]
    assert any(".tmp-" in p.name for p in parts.iterdir())  # the interrupted part

    w = DatasetWriter(killed, config=CONFIG, seed=SEED, points=P, full_scans=True,
                      generator_version="test", resume=True)
    assert w.done == {0, 1, 2} and any(".tmp-" in p.name for p in w.discarded)
    for k in range(5):
        if k not in w.done:
            w.write_sequence(*synthetic_sequence(SEED, k, scans=True))
    w.finalize(expected=range(5))

    whole = write_run(tmp_path / "whole" / "d.h5", scans=True)
    assert_same_content(killed, whole)
    assert sorted(p.name for p in killed.parent.iterdir()) == ["d.h5"]


# ----------------------------------------------------------------------------- shards and merge

def test_shards_merge_into_the_unsharded_file(tmp_path):
    assert D.shard_indices(7, (1, 3)) == [1, 4] and D.parse_shard("2/3") == (2, 3)
    assert D.default_path(tmp_path, (1, 3)).name == "shard-1-of-3.h5"
    shards = [write_run(D.default_path(tmp_path, (k, 3)), D.shard_indices(5, (k, 3)),
                        scans=True, shard=(k, 3)) for k in range(3)]
    merged = D.merge(shards[::-1], tmp_path / "merged.h5")
    whole = write_run(tmp_path / "whole.h5", scans=True)
    with open_dataset(merged) as m:
        assert m.shard == "0/1" and m.config["shard"] == "0/1"
    assert_same_content(merged, whole)
    partial = D.merge(shards[:2], tmp_path / "partial.h5")
    with open_dataset(partial) as m:
        assert m.shard == "0,1/3" and [s.index for s in m.sequences] == [0, 1, 3, 4]


def test_merge_refuses_other_configs_overlaps_and_existing_outputs(tmp_path):
    a = write_run(tmp_path / "a.h5", [0, 2], shard=(0, 2))
    b = write_run(tmp_path / "b.h5", [0, 2], shard=(0, 2))
    with pytest.raises(DatasetError, match="overlaps"):
        D.merge([a, b], tmp_path / "m.h5")
    w = DatasetWriter(tmp_path / "c.h5", config=dict(CONFIG, fps=20.0), seed=SEED, points=P,
                      shard=(1, 2), generator_version="test")
    w.write_sequence(*synthetic_sequence(SEED, 1)[:2])
    c = w.finalize()
    with pytest.raises(DatasetError, match="c.h5.*configuration"):
        D.merge([a, c], tmp_path / "m.h5")
    with pytest.raises(DatasetError, match="already exists"):
        D.merge([a], b)
    assert not (tmp_path / "m.h5").exists()


def test_command_line_info_and_merge(tmp_path, capsys):
    a = write_run(tmp_path / "a.h5", [0, 2], shard=(0, 2))
    b = write_run(tmp_path / "b.h5", [1], shard=(1, 2))
    assert D.main(["merge", str(tmp_path / "m.h5"), str(a), str(b)]) == 0
    assert D.main(["info", str(tmp_path / "m.h5"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert summary["sequences"] == 3 and summary["shard"] == "0/1"
    assert D.main(["info", str(tmp_path / "m.h5")]) == 0
    text = capsys.readouterr().out
    assert "sequences 3" in text and "visible share" in text and "config" in text
    assert D.main(["info", str(tmp_path / "nope.h5")]) == 2
    assert "nope.h5" in capsys.readouterr().err
    # the module runs as a command
    r = subprocess.run([sys.executable, "-m", "simlidar.dataset", "info", str(a)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "sequences 2" in r.stdout


# ----------------------------------------------------------------------------- bad files, bad input

def test_damaged_files_give_one_clear_error_naming_the_file(tmp_path):
    good = write_run(tmp_path / "good.h5", [0, 1])
    data = good.read_bytes()
    cases = {"text.h5": b"not an hdf5 file at all\n" * 10, "cut.h5": data[: len(data) // 2],
             "empty.h5": b""}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    for name in cases:
        with pytest.raises(DatasetError, match=name):
            open_dataset(tmp_path / name)
    with pytest.raises(DatasetError, match="missing.h5.*no such file"):
        open_dataset(tmp_path / "missing.h5")

    def edited(name, edit):
        p = tmp_path / name
        p.write_bytes(data)
        with h5py.File(p, "r+") as f:
            edit(f)
        return p

    no_key = edited("nokey.h5", lambda f: f.__delitem__("points_num"))
    with pytest.raises(DatasetError, match=r"nokey.h5.*points_num"):
        open_dataset(no_key)

    def shorten(f):
        pose = f["pose"][:-1]
        del f["pose"]
        f["pose"] = pose
    with pytest.raises(DatasetError, match=r"short.h5.*'pose'.*inconsistent"):
        open_dataset(edited("short.h5", shorten))

    def bad_table(f):
        f["sequences/length"][0] += 1
    with pytest.raises(DatasetError, match=r"table.h5.*tile"):
        open_dataset(edited("table.h5", bad_table))
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:  # a LiDARCap file is HDF5 but not ours
        f["pose"] = np.zeros((2, 72), np.float32)
    with pytest.raises(DatasetError, match="foreign.h5.*not a simlidar dataset"):
        open_dataset(foreign)


def test_bad_writer_input_names_the_argument(tmp_path):
    w = DatasetWriter(tmp_path / "d.h5", config=CONFIG, seed=SEED, points=P)
    info, frames, _ = synthetic_sequence(SEED, 0)
    for edit, pattern in [
        (lambda f: f.pop("pose"), r"lack \['pose'\]"),
        (lambda f: f.update(posee=f["pose"]), "unknown frame keys"),
        (lambda f: f.update(pose=f["pose"][:, :70]), r"pose has shape .*expected \(\d+, 72\)"),
        (lambda f: f.update(trans=np.full_like(f["trans"], np.nan)), "trans holds NaN"),
        (lambda f: f.update(body_part=f["body_part"] + 100), r"body_part outside \[-1, 23\]"),
        (lambda f: f.update(body_part=f["body_part"] + 300), r"body_part spans .*int8"),
        (lambda f: f.update(timestamp=f["timestamp"][::-1].copy()), "strictly increasing"),
    ]:
        bad = {k: np.array(v) for k, v in frames.items()}
        edit(bad)
        with pytest.raises(DatasetError, match=pattern):
            w.write_sequence(info, bad)
    with pytest.raises(DatasetError, match="shard 1/2"):
        DatasetWriter(tmp_path / "s.h5", config=CONFIG, seed=SEED, points=P,
                      shard=(1, 2)).write_sequence(info, frames)
    with pytest.raises(DatasetError, match="full_scans=True needs one sweep per frame"):
        DatasetWriter(tmp_path / "f.h5", config=CONFIG, seed=SEED, points=P,
                      full_scans=True).write_sequence(info, frames)
    with pytest.raises(ValueError, match="'3/2'"):
        D.parse_shard("3/2")
    with pytest.raises(DatasetError, match="config.when: a object"):
        DatasetWriter(tmp_path / "c.h5", config={"when": object()}, seed=SEED)
    assert not any(p.name.endswith(".h5") for p in tmp_path.iterdir())


def test_output_folder_that_cannot_be_made_is_one_clear_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="file.*cannot create the output folder"):
        DatasetWriter(tmp_path / "file" / "d.h5", config=CONFIG, seed=SEED)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_folder_is_one_clear_error(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(DatasetError, match="locked.*not writable"):
            DatasetWriter(locked / "d.h5", config=CONFIG, seed=SEED)
        with pytest.raises(DatasetError, match="cannot create"):
            DatasetWriter(locked / "sub" / "d.h5", config=CONFIG, seed=SEED)
    finally:
        locked.chmod(0o700)


def test_frames_as_a_list_and_sweeps_as_scan_objects(tmp_path):
    from simlidar.capture import Scan
    info, frames, sweeps = synthetic_sequence(SEED, 0, scans=True)
    t = len(frames["timestamp"])
    per_frame = [{k: np.asarray(v)[j] for k, v in frames.items()} for j in range(t)]
    stacked = D.stack_frames(per_frame)
    objects = []
    for s in sweeps:  # what simlidar.capture hands over: extra attributes are ignored
        m = len(s["range"])
        objects.append(Scan(column=np.zeros(m), mixed=np.zeros(m, bool), triangle=np.zeros(m),
                            timestamp=0.0, sensor_rotation=np.eye(3), sensor_origin=np.zeros(3),
                            **{k: v for k, v in s.items() if k != "column"}))
    w = DatasetWriter(tmp_path / "d.h5", config=CONFIG, seed=SEED, points=P, full_scans=True,
                      generator_version="test")
    w.write_sequence(info, stacked, objects)
    w.finalize()
    with open_dataset(tmp_path / "d.h5") as ds:
        np.testing.assert_array_equal(ds.full_scan(2)["ring"], sweeps[2]["ring"])
        np.testing.assert_array_equal(ds.sequence(0)["visible_share"],
                                      frames["visible_share"].astype(np.float32))
        s = ds.summary()
        assert s["frames"] == t and s["sequences"] == 1 and s["hidden_frames"] == 1
        assert s["points_num_mean"] == pytest.approx(np.minimum(frames["points_num"], P).mean())  # min(P, n)
        assert s["sweep_points_mean"] == pytest.approx(sum(len(x["range"]) for x in sweeps) / t)


def test_an_empty_run_finalizes_to_a_readable_file(tmp_path):
    out = write_run(tmp_path / "d.h5", indices=[])
    with open_dataset(out) as ds:
        assert len(ds) == 0 and ds.sequences == [] and list(ds.windows()) == []
        assert ds.array("point_clouds").shape == (0, P, 3)


def _first_row_not_copied(pc, bl, bp, num, P):
    """The writer's former check, row by row: (frame, row) of the first row after a frame's
    first num (< P) that copies none of them, or None."""
    for t in np.flatnonzero((num > 0) & (num < P)):
        n = int(num[t])
        same = ((pc[t, n:, None] == pc[t, None, :n]).all(-1) & (bl[t, n:, None] == bl[t, None, :n])
                & (bp[t, n:, None] == bp[t, None, :n]))
        bad = np.flatnonzero(~same.any(1))
        if bad.size:
            return int(t), n + int(bad[0])
    return None


def test_the_copied_rows_check_equals_its_row_by_row_twin():
    rng = np.random.default_rng(3)
    w = DatasetWriter.__new__(DatasetWriter)
    w.points = P
    for case in range(300):
        T = 5
        num = rng.integers(0, P + 3, T)
        pc = rng.integers(-2, 3, (T, P, 3)).astype(np.float32) * 0.5  # coarse values: ties between rows
        bl = rng.integers(0, 2, (T, P)).astype(np.uint8)
        bp = rng.integers(-1, 3, (T, P)).astype(np.int8)
        for t in range(T):  # the rows after num repeat earlier ones, as resample_indices makes them
            n = min(int(num[t]), P)
            if 0 < n < P:
                src = rng.integers(0, n, P - n)
                pc[t, n:], bl[t, n:], bp[t, n:] = pc[t, src], bl[t, src], bp[t, src]
        t, r, what = int(rng.integers(T)), int(rng.integers(P)), case % 5
        if what == 1:
            pc[t, r, rng.integers(3)] += 0.25
        elif what == 2:
            bl[t, r] ^= 1
        elif what == 3:
            bp[t, r] = 5
        elif what == 4:  # -0.0 equals 0.0, as float comparison has it
            pc[t, r] = np.where(pc[t, r] == 0, np.float32(-0.0), pc[t, r])
        want = _first_row_not_copied(pc, bl, bp, np.minimum(num, P), P)
        a = {"point_clouds": pc, "body_label": bl, "body_part": bp}
        if want is None:
            w._check_real_rows(a, np.minimum(num, P), "here")
        else:
            with pytest.raises(DatasetError, match=rf"here: frame {want[0]}: crop row {want[1]} is not a copy"):
                w._check_real_rows(a, np.minimum(num, P), "here")


@pytest.mark.parametrize("coder", ["default", "zlib"])
def test_sweeps_deflated_in_threads_equal_hdf5s_own_filter(tmp_path, monkeypatch, coder):
    """Chunks deflated by _write_deflated against HDF5's own shuffle and gzip filters: the same
    layout and filter settings, every stored chunk inflating (with plain zlib, as HDF5 does) to
    the same bytes, the same arrays read back; with zlib as the coder, the same stored bytes."""
    import zlib
    from simlidar.dataset import storage
    if coder == "zlib":
        monkeypatch.setattr(storage, "_deflate_coder", zlib)
    rng = np.random.default_rng(5)
    # three sources whose rows cross the 65536-row chunks of a float32 column mid-source, and a
    # last chunk cut short; smooth values, so deflate has something to find
    parts = [np.cumsum(rng.normal(size=(n, 3)), 0).astype(np.float32) for n in (70_000, 1, 90_001)]
    ints = [rng.integers(-1, 24, len(p)).astype(np.int16) for p in parts]
    made = {}
    for threads in (1, 2):
        monkeypatch.setattr(storage, "_DEFLATE_THREADS", threads)
        path = tmp_path / f"t{threads}.h5"
        with h5py.File(path, "w") as f:
            for name, arrays in (("points", parts), ("part", ints)):
                full = np.concatenate(arrays)
                dset = storage._create(f, name, full.shape, full.dtype, "gzip")
                if threads > 1:
                    storage._write_deflated(dset, arrays)
                else:
                    dset[...] = full  # HDF5's own shuffle and gzip filters
        made[threads] = path
    with h5py.File(made[1], "r") as a, h5py.File(made[2], "r") as b:
        for name, arrays in (("points", parts), ("part", ints)):
            x, y = a[name], b[name]
            assert (x.chunks, x.compression, x.compression_opts, x.shuffle) == \
                   (y.chunks, y.compression, y.compression_opts, y.shuffle)
            assert y.id.get_num_chunks() == x.id.get_num_chunks() >= 2
            for k in range(x.id.get_num_chunks()):
                offset = x.id.get_chunk_info(k).chunk_offset
                mask_x, stored_x = x.id.read_direct_chunk(offset)
                mask_y, stored_y = y.id.read_direct_chunk(offset)
                assert mask_x == mask_y == 0
                assert zlib.decompress(stored_y) == zlib.decompress(stored_x)
                if coder == "zlib":
                    assert stored_y == stored_x
            np.testing.assert_array_equal(y[()], np.concatenate(arrays))
            np.testing.assert_array_equal(y[70_000:70_002], x[70_000:70_002])  # a read across sources
            if coder == "zlib":
                assert y.id.get_storage_size() == x.id.get_storage_size()


def test_a_full_scan_run_reads_back_the_same_with_and_without_deflate_threads(tmp_path, monkeypatch):
    from simlidar.dataset import storage
    made = []
    for threads in (1, 2):
        monkeypatch.setattr(storage, "_DEFLATE_THREADS", threads)
        made.append(write_run(tmp_path / f"t{threads}" / "d.h5", scans=True))
    assert_same_content(*made)


def test_cast_hands_back_an_array_of_the_stored_dtype_uncopied_and_still_checks():
    """writer._cast returns an array already of the stored dtype as it is (a sweep's fields are
    joined into new arrays after it, so none is copied twice), converts the others, and still
    refuses NaN and values out of the dtype's range."""
    from simlidar.dataset.schema import DatasetError as Refused
    from simlidar.dataset.writer import _cast
    f32 = np.arange(6, dtype=np.float32).reshape(2, 3)
    assert _cast("points", f32, (3,), np.dtype(np.float32), 2, "w") is f32
    f64 = _cast("points", f32.astype(np.float64), (3,), np.dtype(np.float32), 2, "w")
    assert f64.dtype == np.float32 and np.array_equal(f64, f32)
    i16 = np.array([1, -1, 3], np.int16)
    assert _cast("part", i16, (), np.dtype(np.int16), 3, "w") is i16
    with pytest.raises(Refused, match="NaN"):
        _cast("points", np.full((1, 3), np.nan, np.float32), (3,), np.dtype(np.float32), 1, "w")
    with pytest.raises(Refused, match="spans"):
        _cast("part", np.array([40000], np.int64), (), np.dtype(np.int16), 1, "w")
