"""tools/hash_arrays.py: a dataset's arrays hashed by value, not by storage."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("hash_arrays", REPO / "tools" / "hash_arrays.py")
HA = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(HA)


def _write(path, points, **kwargs):
    with h5py.File(path, "w") as h:
        h.create_dataset("points", data=points, **kwargs)
        h.create_dataset("seq/name", data=np.array(["street", "lab"], dtype=object), dtype=h5py.string_dtype())
        h.attrs["note"] = kwargs.get("compression") or "none"


def test_same_values_hash_alike_whatever_the_storage(tmp_path):
    pts = np.arange(24, dtype=np.float32).reshape(4, 2, 3)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    _write(tmp_path / "a" / "d.h5", pts)
    _write(tmp_path / "b" / "d.h5", pts, compression="gzip", chunks=(1, 2, 3))
    total_a, rows_a = HA.hash_files([tmp_path / "a" / "d.h5"])
    total_b, rows_b = HA.hash_files([tmp_path / "b" / "d.h5"])
    assert [r[1] for r in rows_a] == ["points", "seq/name"]
    assert total_a == total_b and rows_a == rows_b


def test_one_changed_bit_or_shape_changes_the_hash(tmp_path):
    pts = np.zeros((4, 2, 3), np.float32)
    base = HA.array_hash(pts)
    flipped = pts.copy()
    flipped[2, 1, 0] = -0.0  # equal by ==, not by bits
    assert HA.array_hash(flipped) != base
    assert HA.array_hash(pts.reshape(8, 3)) != base
    assert HA.array_hash(pts.astype(np.float64)) != base
    assert HA.array_hash(pts.copy()) == base


def test_command_line(tmp_path):
    _write(tmp_path / "d.h5", np.ones((2, 3), np.float32))
    tool = str(REPO / "tools" / "hash_arrays.py")
    r = subprocess.run([sys.executable, tool, str(tmp_path), "--each"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("d.h5 points ") and lines[-1].startswith("2 arrays in 1 files, all: ")
    r = subprocess.run([sys.executable, tool, str(tmp_path / "missing")], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_the_order_arrays_were_stored_in_does_not_count(tmp_path):
    data = {"a/points": np.arange(12, dtype=np.float32).reshape(4, 3), "b": np.array([1, 2, 3], np.int16)}
    for name, order in (("1.h5", ["a/points", "b"]), ("2.h5", ["b", "a/points"])):
        with h5py.File(tmp_path / name, "w") as h:
            for key in order:
                h.create_dataset(key, data=data[key])
    (tmp_path / "x").mkdir(), (tmp_path / "y").mkdir()
    (tmp_path / "1.h5").rename(tmp_path / "x" / "d.h5")
    (tmp_path / "2.h5").rename(tmp_path / "y" / "d.h5")
    assert HA.hash_files([tmp_path / "x" / "d.h5"]) == HA.hash_files([tmp_path / "y" / "d.h5"])


def test_a_file_that_is_not_hdf5_is_one_line(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    r = subprocess.run([sys.executable, str(REPO / "tools" / "hash_arrays.py"), str(bad)], capture_output=True,
                       text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "HDF5" in r.stderr
