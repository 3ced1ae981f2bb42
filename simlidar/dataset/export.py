"""Point clouds to PLY and PCD files, labels as extra per-point fields (``simlidar.export``
re-exports this module).

For CloudCompare (scalar fields) and Open3D (``o3d.t.io.read_point_cloud`` keeps the extra
fields as attributes; the legacy reader keeps x, y, z). Files are written atomically (temp file
in the same folder, then ``os.replace``). ``plyfile`` composes the PLY header and ``pypcd4`` the
PCD header, once per field layout (cached; the point count is put in per file); the body is the
packed rows (binary: the bytes both libraries write) or one line per point (ASCII: floats in the
shortest form that reads back exactly, ``%.9g`` for float32, where the libraries' own text
writers format row by row, measured once 5-35x slower, and pypcd4's ``%.10f`` drops digits
below 1e-10).
``tests/simlidar/test_export.py`` checks the files against both libraries' own output and
readers. This module checks the arrays, picks the types and names the files.

PLY: ``format binary_little_endian 1.0`` (or ``ascii 1.0``), one ``element vertex M`` with
``property float x/y/z`` then one property per field, typed from the array's dtype
(float32 -> float, float64 -> double, int8 -> char, uint8 -> uchar, int16 -> short,
uint16 -> ushort, int32 -> int, uint32 -> uint; bool is written as uchar).

PCD: version 0.7, ``FIELDS x y z <fields>``, ``SIZE``/``TYPE`` from the dtype (F, I, U),
``COUNT 1``, ``WIDTH M``, ``HEIGHT 1``, ``VIEWPOINT 0.0 0.0 0.0 1.0 0.0 0.0 0.0``, ``POINTS M``,
``DATA binary`` (little-endian, packed rows) or ``DATA ascii``.

``export_sequence`` writes one file per frame of a dataset sequence: the crop
(``point_clouds`` with ``body_label``, ``body_part``; a hidden frame gives an empty cloud) or the
full sweep (``scans/*``: intensity, ring, time_offset, instance, semantic, part, range).
Names: ``<out>/seq<index:06d>_frame<frame:06d>.<ply|pcd>``.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Mapping

import numpy as np

from simlidar.atomic import atomic_path
from simlidar.dataset.reader import Dataset, open_dataset


# the field types both formats hold (the libraries name them: float/F 4, char/I 1, ...);
# bool is stored as one unsigned byte
_DTYPES = frozenset(np.dtype(t) for t in (np.float32, np.float64, np.int8, np.uint8, np.int16,
                                            np.uint16, np.int32, np.uint32))


def _records(path, points, fields) -> np.ndarray:
    """The rows (M,) of a packed little-endian structured dtype: x, y, z then the fields, checked."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{path}: points have shape {pts.shape}, expected (M, 3)")
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float32)
    cols = [("x", pts[:, 0]), ("y", pts[:, 1]), ("z", pts[:, 2])]
    for name, value in (fields or {}).items():
        a = np.asarray(value)
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
        if not name.isidentifier() or name in ("x", "y", "z"):
            raise ValueError(f"{path}: field name {name!r}, expected an identifier other than x/y/z")
        if a.shape != (len(pts),):
            raise ValueError(f"{path}: field {name!r} has shape {a.shape}, expected ({len(pts)},)")
        if a.dtype.newbyteorder("=") not in _DTYPES:
            raise ValueError(f"{path}: field {name!r} has dtype {a.dtype}, expected one of "
                             f"{sorted(str(t) for t in _DTYPES)}")
        cols.append((name, a))
    # one copy per column, straight into the rows (the assignment swaps any big-endian input)
    rec = np.empty(len(pts), dtype=[(n, c.dtype.newbyteorder("<")) for n, c in cols])
    for n, c in cols:
        rec[n] = c
    return rec


def _ascii_rows(rec: np.ndarray) -> bytes:
    """One line per row, values separated by one space: floats in their shortest exact form
    (%.9g float32, %.17g float64), integers as integers."""
    if len(rec) == 0:
        return b""
    fmt = " ".join("%.9g" if rec.dtype[n] == np.float32 else "%.17g" if rec.dtype[n].kind == "f" else "%d"
                   for n in rec.dtype.names) + "\n"
    # one C-level % per row over python scalars: ~5x faster than numpy's char.mod column by column
    return "".join(map(fmt.__mod__, zip(*(rec[n].tolist() for n in rec.dtype.names)))).encode("ascii")


def _split_at(header: str, line: str) -> tuple[str, str]:
    """(before, after) of the one header line ``line`` (written with count 0), around its 0."""
    before, sep, after = header.partition(f"\n{line} 0\n")
    if not sep or f"\n{line} 0\n" in after:
        raise RuntimeError(f"the library's header has no single {line!r} line: {header!r}")
    return f"{before}\n{line} ", f"\n{after}"


@functools.lru_cache(maxsize=64)
def _ply_header(dtype: np.dtype, text: bool) -> tuple[str, str]:
    """plyfile's header for one ``vertex`` element of this layout, split around its count."""
    from plyfile import PlyData, PlyElement
    ply = PlyData([PlyElement.describe(np.empty(0, dtype), "vertex")], text=text, byte_order="<",
                  comments=["simlidar export"])
    return _split_at(ply.header + "\n", "element vertex")


@functools.lru_cache(maxsize=64)
def _pcd_header(dtype: np.dtype, binary: bool) -> tuple[str, str, str]:
    """pypcd4's header for this layout, split around WIDTH's and POINTS's counts."""
    from pypcd4 import Encoding, PointCloud
    names = list(dtype.names)
    cloud = PointCloud.from_points([np.empty(0, dtype[n]) for n in names], names, [dtype[n] for n in names])
    header = cloud.metadata.compose_header(data=Encoding.BINARY if binary else Encoding.ASCII)
    a, rest = _split_at("\n" + header, "WIDTH")
    b, c = _split_at(rest, "POINTS")
    return a[1:], b, c


def _write(path: Path, header: str, rec: np.ndarray, binary: bool) -> Path:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(rec.data if binary else _ascii_rows(rec))
    return path


def write_ply(path: str | os.PathLike, points: np.ndarray,
              fields: Mapping[str, np.ndarray] | None = None, *, binary: bool = True) -> Path:
    """Write points (M, 3) metres and per-point fields {name: (M,)} as PLY; returns the path."""
    path = Path(path)
    rec = _records(path, points, fields)
    before, after = _ply_header(rec.dtype, not binary)
    return _write(path, f"{before}{len(rec)}{after}", rec, binary)


def write_pcd(path: str | os.PathLike, points: np.ndarray,
              fields: Mapping[str, np.ndarray] | None = None, *, binary: bool = True) -> Path:
    """Write points (M, 3) metres and per-point fields {name: (M,)} as PCD v0.7; returns the path."""
    path = Path(path)
    rec = _records(path, points, fields)
    a, b, c = _pcd_header(rec.dtype, binary)
    return _write(path, f"{a}{len(rec)}{b}{len(rec)}{c}", rec, binary)


def export_sequence(dataset, k: int, out_dir: str | os.PathLike, *, fmt: str = "ply",
                    source: str = "crop", binary: bool = True) -> list[Path]:
    """Write every frame of sequence k (file order, as ``Dataset.sequence``) of an open
    ``simlidar.dataset.Dataset`` (or a path) to ``out_dir``; returns the files in frame order.

    fmt : "ply" or "pcd"; source : "crop" or "scan" (needs full sweeps in the file).
    Crop fields: body_label (uint8), body_part (int8); a hidden frame (points_num 0) gives an
    empty cloud, not the placeholder. Sweep fields: intensity, range, time_offset (float32),
    ring, semantic, part (int16), instance (int32).
    """
    if fmt not in ("ply", "pcd"):
        raise ValueError(f"fmt: got {fmt!r}, expected 'ply' or 'pcd'")
    if source not in ("crop", "scan"):
        raise ValueError(f"source: got {source!r}, expected 'crop' or 'scan'")
    if not isinstance(dataset, Dataset):
        with open_dataset(dataset) as ds:
            return export_sequence(ds, k, out_dir, fmt=fmt, source=source, binary=binary)
    if not -len(dataset.sequences) <= int(k) < len(dataset.sequences):
        raise IndexError(f"{dataset.path}: sequence {k} out of range for "
                         f"{len(dataset.sequences)} sequences")
    info = dataset.sequences[k]
    writer = write_ply if fmt == "ply" else write_pcd
    seq = dataset.sequence(k) if source == "crop" else None
    out = []
    for j in range(info.length):
        i = info.start + j
        name = Path(out_dir) / f"seq{info.index:06d}_frame{j:06d}.{fmt}"
        if source == "crop":
            keep = slice(None) if seq["points_num"][j] > 0 else slice(0, 0)
            points = seq["point_clouds"][j][keep]
            fields = {"body_label": seq["body_label"][j][keep], "body_part": seq["body_part"][j][keep]}
        else:
            sweep = dataset.full_scan(i)
            points = sweep.pop("points")
            fields = {key: sweep[key] for key in
                      ("intensity", "ring", "instance", "semantic", "part", "range", "time_offset")}
        out.append(writer(name, points, fields, binary=binary))
    return out
