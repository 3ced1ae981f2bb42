"""Read per-frame point clouds from PLY and PCD files: x, y, z only (metres).

``plyfile`` reads PLY (``ascii``, ``binary_little_endian``, ``binary_big_endian``; any element
layout, list properties included: only the ``vertex`` element's x, y, z are kept) and
``pypcd4`` reads PCD (v0.5-0.7, ``DATA ascii``, ``binary`` and ``binary_compressed``). A file
either library cannot read raises :class:`PointCloudFormatError` (a ``ValueError``), one line
naming the file and the library's reason. :func:`read_points` picks the reader by suffix;
:func:`list_frames` lists a folder's frames sorted by name.

The libraries parse each header layout once (cached, with the point counts set to 0) and give
the rows' structured dtype; numpy then reads the rows of the common layouts (binary: one
``frombuffer``; ASCII: ``loadtxt`` with that dtype). A frame is a few hundred points, and the
libraries' own full reads cost 0.2-0.9 ms more per file in header parsing (plyfile reads the
header one character at a time) where the rows take microseconds; plyfile's text reader goes
row by row in Python (measured once: 13 ms against 0.8 for a 256-point crop, 11 s against 0.6
for a 131k sweep). Layouts numpy cannot read in one go (list
properties in or before the vertices, compressed PCD) go through the libraries' own readers.
``tests/bmlicap/test_pointcloud_io.py`` checks both paths give the same arrays.
"""
from __future__ import annotations

import functools
import io
import os
import pathlib
import re

import numpy as np

__all__ = ["PointCloudFormatError", "read_ply", "read_pcd", "read_points", "list_frames", "SUFFIXES"]

SUFFIXES = (".ply", ".pcd")


class PointCloudFormatError(ValueError):
    """A point-cloud file this reader cannot read."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _xyz(path, names, column) -> np.ndarray:
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise PointCloudFormatError(f"{path}: no {'/'.join(missing)} field (has {sorted(names)})")
    return np.stack([np.asarray(column(c), np.float32).reshape(-1) for c in "xyz"], -1).reshape(-1, 3)


def _rows_xyz(path, rows: np.ndarray) -> np.ndarray:
    """(M, 3) float32 from structured rows: one strided copy where x, y, z are adjacent native
    float32 fields (what every writer here and most tools make; 2x faster than stacking three
    columns on a 131k sweep), else column by column."""
    d = rows.dtype
    if len(rows) and all(c in d.names for c in "xyz") and rows.flags.c_contiguous:
        (tx, ox), (ty, oy), (tz, oz) = (d.fields[c][:2] for c in "xyz")
        if tx == ty == tz == np.dtype(np.float32) and oy == ox + 4 and oz == ox + 8:
            return np.ndarray((len(rows), 3), np.float32, rows, ox, (d.itemsize, 4)).copy()
    return _xyz(path, d.names, lambda c: rows[c])


def _loadtxt(text: bytes, dtype: np.dtype, skip: int, count: int) -> np.ndarray:
    """``count`` rows of whitespace-separated values after ``skip`` lines, as (count,) dtype."""
    if count == 0:
        return np.empty(0, dtype)
    return np.loadtxt(io.BytesIO(text), dtype, comments=None, skiprows=skip, max_rows=count, ndmin=1)


# --------------------------------------------------------------------------------------- PLY

# "element <name> <count>" in a header whose lines end in LF or CRLF
_PLY_ELEMENT = re.compile(rb"^(element[ \t]+\S+[ \t]+)(\d+)", re.M)


@functools.lru_cache(maxsize=64)
def _ply_layout(header: bytes) -> tuple[bool, tuple[tuple[str, np.dtype | None], ...]]:
    """(ascii?, ((element, rows dtype, or None when it has a list property), ...)) as plyfile
    reads a header whose element counts are all 0; plyfile's errors pass through."""
    from plyfile import PlyData, PlyListProperty
    ply = PlyData.read(io.BytesIO(header))
    return ply.text, tuple((e.name, None if any(isinstance(p, PlyListProperty) for p in e.properties)
                            else np.dtype(e.dtype(ply.byte_order))) for e in ply.elements)


def _read_ply_library(path: pathlib.Path) -> np.ndarray:
    """plyfile's own full read, for the layouts the numpy path leaves to it."""
    from plyfile import PlyData
    with open(path, "rb") as fh:
        try:
            ply = PlyData.read(fh)
        except Exception as exc:  # plyfile raises its own, ValueError and struct errors alike
            raise PointCloudFormatError(f"{path}: truncated or malformed PLY ({_one_line(exc)})") from None
    if "vertex" not in ply:
        raise PointCloudFormatError(f"{path}: no 'vertex' element")
    v = ply["vertex"].data
    return _xyz(path, v.dtype.names, lambda c: v[c])


def read_ply(path: str | os.PathLike) -> np.ndarray:
    """A PLY file's vertices as (M, 3) float32 metres."""
    path = pathlib.Path(path)
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise PointCloudFormatError(f"{path}: not a PLY file (no 'ply' magic)")
    nl = b"\r\n" if data[3:5] == b"\r\n" else data[3:4]
    end = data.find(b"\nend_header" + nl) if nl in (b"\n", b"\r\n") else -1
    if end < 0:
        return _read_ply_library(path)  # CR-only lines, no header end: plyfile reads or says why
    body = end + len(b"\nend_header") + len(nl)
    header = data[:body]
    counts = [int(c) for _, c in _PLY_ELEMENT.findall(header)]
    try:
        text, elements = _ply_layout(_PLY_ELEMENT.sub(rb"\g<1>0", header))
    except Exception as exc:
        raise PointCloudFormatError(f"{path}: malformed PLY header ({_one_line(exc)})") from None
    names = [name for name, _ in elements]
    if "vertex" not in names:
        raise PointCloudFormatError(f"{path}: no 'vertex' element")
    k = names.index("vertex")
    if len(counts) != len(elements) or any(dt is None for _, dt in elements[:k + 1]):
        return _read_ply_library(path)
    dtype, count = elements[k][1], counts[k]
    if text:
        try:
            rows = _loadtxt(data[body:], dtype, sum(counts[:k]), count)
        except ValueError as exc:
            raise PointCloudFormatError(f"{path}: malformed PLY ({_one_line(exc)})") from None
        if len(rows) < count:
            raise PointCloudFormatError(f"{path}: truncated ({len(rows)} vertex rows, the header says {count})")
    else:
        start = body + sum(n * dt.itemsize for n, (_, dt) in zip(counts[:k], elements[:k]))
        if len(data) - start < count * dtype.itemsize:
            raise PointCloudFormatError(f"{path}: truncated ({max(len(data) - start, 0)} bytes of vertices, "
                                        f"expected {count * dtype.itemsize})")
        rows = np.frombuffer(data, dtype, count, start)
    return _rows_xyz(path, rows)


# --------------------------------------------------------------------------------------- PCD

_PCD_COUNTS = ("WIDTH", "POINTS")


@functools.lru_cache(maxsize=64)
def _pcd_layout(lines: tuple[str, ...]):
    """(encoding, rows dtype) as pypcd4 reads header lines whose WIDTH and POINTS are 0;
    pypcd4's errors pass through."""
    from pypcd4 import MetaData
    meta = MetaData.parse_header(list(lines))
    return meta.data.value, meta.build_dtype()


def _read_pcd_library(path: pathlib.Path) -> np.ndarray:
    """pypcd4's own full read, for the layouts the numpy path leaves to it."""
    from pypcd4 import PointCloud
    try:
        cloud = PointCloud.from_path(path)
        names = tuple(cloud.fields)
        return _xyz(path, names, lambda c: cloud.numpy((c,)))
    except PointCloudFormatError:
        raise
    except Exception as exc:  # pypcd4 raises pydantic, ValueError and numpy errors alike
        raise PointCloudFormatError(f"{path}: truncated or malformed PCD ({_one_line(exc)})") from None


def read_pcd(path: str | os.PathLike) -> np.ndarray:
    """A PCD file's points as (M, 3) float32 metres."""
    path = pathlib.Path(path)
    data = path.read_bytes()
    # the header as pypcd4 takes it: stripped lines, comments and blanks skipped, up to DATA
    # or the 10th line
    lines, pos, points = [], 0, None
    while len(lines) < 10:
        nl = data.find(b"\n", pos)
        if nl < 0:
            break
        line = data[pos:nl].decode("utf-8", "replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key = line.split(maxsplit=1)[0].upper()
        if key in _PCD_COUNTS:
            if key == "POINTS":
                points = line.split()[1:2]
            line = f"{key} 0"
        lines.append(line)
        if key == "DATA":
            break
    try:
        encoding, dtype = _pcd_layout(tuple(lines))
        count = int(points[0])
    except Exception:
        return _read_pcd_library(path)  # pypcd4 says what is wrong
    if encoding == "binary" and lines[-1].upper().startswith("DATA"):
        if len(data) - pos < count * dtype.itemsize:
            raise PointCloudFormatError(f"{path}: truncated ({len(data) - pos} bytes of points, "
                                        f"expected {count * dtype.itemsize})")
        rows = np.frombuffer(data, dtype, count, pos)
    elif encoding == "ascii" and lines[-1].upper().startswith("DATA"):
        try:
            rows = _loadtxt(data[pos:], dtype, 0, count)
        except ValueError as exc:
            raise PointCloudFormatError(f"{path}: malformed PCD ({_one_line(exc)})") from None
        if len(rows) < count:
            raise PointCloudFormatError(f"{path}: truncated ({len(rows)} rows, POINTS says {count})")
    else:
        return _read_pcd_library(path)
    return _rows_xyz(path, rows)


def read_points(path: str | os.PathLike) -> np.ndarray:
    """(M, 3) float32 metres from a .ply or .pcd file (by suffix)."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise PointCloudFormatError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".ply":
        return read_ply(p)
    if suffix == ".pcd":
        return read_pcd(p)
    raise PointCloudFormatError(f"{p}: unknown point-cloud type {suffix!r} (expected .ply or .pcd)")


def list_frames(folder: str | os.PathLike) -> list[pathlib.Path]:
    """The .ply / .pcd files of ``folder``, sorted by name; error if there are none."""
    folder = pathlib.Path(folder)
    files = sorted((f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in SUFFIXES and
                    not f.name.startswith(".")), key=lambda f: f.name)
    if not files:
        raise PointCloudFormatError(f"{folder}: a folder without .ply or .pcd frames")
    return files
