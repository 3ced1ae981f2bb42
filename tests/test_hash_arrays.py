"""tools/hash_arrays.py: equal arrays hash equal whatever their storage, one changed value does not."""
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


def _write(path, order, compression=None, change=False):
    data = {"a/points": np.arange(12, dtype=np.float32).reshape(4, 3), "b": np.array([1, 2, 3], np.int16),
            "names": np.array(["x", "y"], dtype=object)}
    if change:
        data["a/points"][2, 1] += 1e-6
    with h5py.File(path, "w") as f:
        for name in order:
            dtype = h5py.string_dtype() if data[name].dtype == object else data[name].dtype
            f.create_dataset(name, data=data[name], dtype=dtype,
                             compression=compression if data[name].dtype != object else None)


def test_storage_order_and_filters_do_not_change_the_hash(tmp_path):
    _write(tmp_path / "1.h5", ["a/points", "b", "names"])
    _write(tmp_path / "2.h5", ["names", "b", "a/points"], compression="gzip")
    _write(tmp_path / "3.h5", ["a/points", "b", "names"], change=True)
    h1, each1 = HA.file_hashes(tmp_path / "1.h5")
    h2, _ = HA.file_hashes(tmp_path / "2.h5")
    h3, each3 = HA.file_hashes(tmp_path / "3.h5")
    assert h1 == h2 != h3 and sorted(each1) == ["a/points", "b", "names"]
    assert [n for n in each1 if each1[n] != each3[n]] == ["a/points"]


def test_command_line(tmp_path):
    _write(tmp_path / "1.h5", ["a/points", "b", "names"])
    r = subprocess.run([sys.executable, str(REPO / "tools" / "hash_arrays.py"), str(tmp_path / "1.h5")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.split()[1:3] == ["3", "arrays"]
    r = subprocess.run([sys.executable, str(REPO / "tools" / "hash_arrays.py"), str(tmp_path / "nope.h5")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "nope.h5" in r.stderr
