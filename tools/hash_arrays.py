"""A sha256 of every array in HDF5 files, and one over them all: did a change alter a dataset?

    python tools/hash_arrays.py data/street              # every *.h5 below the folder
    python tools/hash_arrays.py a.h5 b.h5 --each          # one line per array as well

An array's hash covers its dtype, shape and values (strings and other objects by their repr), not
how it is stored: chunks, filters and attributes do not count, so a file rewritten with another
compressor hashes the same. The total hashes each file's name, each array's path and its hash,
in sorted order.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path


def array_hash(a) -> str:
    """sha256 of an array's dtype, shape and values."""
    import numpy as np
    a = np.asarray(a)
    head = repr((a.dtype.str, a.shape)).encode()
    body = repr(a.tolist()).encode() if a.dtype == object else np.ascontiguousarray(a).tobytes()
    return hashlib.sha256(head + body).hexdigest()


def file_hashes(path: Path) -> dict[str, str]:
    """{array path: hash} of every dataset in one HDF5 file."""
    import h5py
    names = []
    with h5py.File(path, "r") as h:
        h.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
        return {name: array_hash(h[name][()]) for name in sorted(names)}


def hash_files(paths: list[Path]) -> tuple[str, list[tuple[str, str, str]]]:
    """The total over the files and (file name, array path, hash) rows."""
    total, rows = hashlib.sha256(), []
    for f in paths:
        for name, digest in file_hashes(f).items():
            total.update(f"{f.name}:{name}:{digest}".encode())
            rows.append((f.name, name, digest))
    return total.hexdigest(), rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", type=Path, help="HDF5 files, or folders searched for *.h5")
    ap.add_argument("--each", action="store_true", help="print every array's hash too")
    args = ap.parse_args(argv)
    files = []
    for p in args.paths:
        if p.is_dir():
            files += sorted(p.rglob("*.h5"))
        elif p.is_file():
            files.append(p)
        else:
            print(f"hash_arrays: {p} is neither a file nor a folder", file=sys.stderr)
            return 2
    if not files:
        print(f"hash_arrays: no .h5 files under {', '.join(map(str, args.paths))}", file=sys.stderr)
        return 2
    try:
        total, rows = hash_files(files)
    except OSError as e:
        print(f"hash_arrays: cannot read a file as HDF5 ({e})", file=sys.stderr)
        return 2
    if args.each:
        for name, path, digest in rows:
            print(f"{name} {path} {digest[:16]}")
    print(f"{len(rows)} arrays in {len(files)} files, all: {total}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
