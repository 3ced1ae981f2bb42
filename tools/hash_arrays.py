"""One sha256 over every array of an HDF5 file, to tell two runs' outputs equal bit for bit.

    python tools/hash_arrays.py out/dataset.h5            # the file's hash and its array count
    python tools/hash_arrays.py -v a.h5 b.h5               # and each array's own hash

Each dataset's hash covers its path, dtype, shape and bytes (strings and other object arrays
by their values); the file's hash is over the datasets' hashes in sorted path order, so it does
not depend on the order HDF5 stores them in, nor on compression or chunking.
"""
from __future__ import annotations

import argparse
import hashlib
import sys

import h5py
import numpy as np


def array_hash(name: str, a: np.ndarray) -> str:
    """sha256 (hex) of one array: its path ``name``, dtype, shape and contents."""
    body = repr(a.tolist()).encode() if a.dtype == object else np.ascontiguousarray(a).tobytes()
    return hashlib.sha256(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + body).hexdigest()


def file_hashes(path) -> tuple[str, dict]:
    """(the file's sha256, {dataset path: its sha256}) of an HDF5 file."""
    names = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        each = {n: array_hash(n, np.asarray(f[n][()])) for n in sorted(names)}
    total = hashlib.sha256()
    for h in each.values():
        total.update(h.encode())
    return total.hexdigest(), each


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="HDF5 files")
    ap.add_argument("-v", "--verbose", action="store_true", help="each array's hash too")
    args = ap.parse_args(argv)
    for path in args.files:
        try:
            total, each = file_hashes(path)
        except OSError as e:
            print(f"hash_arrays: {path}: cannot read it as HDF5 ({e})", file=sys.stderr)
            return 2
        if args.verbose:
            for name, h in each.items():
                print(f"  {h[:16]} {name}")
        print(f"{total} {len(each)} arrays {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
