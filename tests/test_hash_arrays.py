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
