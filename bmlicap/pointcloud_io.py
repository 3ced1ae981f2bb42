"""Read per-frame point clouds from PLY and PCD files: x, y, z only (metres).

Supported, as ``simlidar.export`` writes them and as most tools do:

- PLY ``format ascii 1.0`` or ``binary_little_endian 1.0`` / ``binary_big_endian 1.0``, a
  ``vertex`` element with scalar properties including x, y, z (any of char/uchar/short/ushort/
  int/uint/float/double and their int8..float64 aliases); elements after ``vertex`` are ignored,
  elements before it may only be scalar (no list properties).
- PCD v0.5-0.7 ``DATA ascii`` or ``DATA binary`` (``binary_compressed`` is refused), fields
  with ``SIZE``/``TYPE``/``COUNT``, x, y, z among them.

Anything else raises :class:`PointCloudFormatError` (a ``ValueError``) with one line naming the
file. :func:`read_points` picks the reader by suffix; :func:`list_frames` lists a folder's frames
sorted by name.
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

__all__ = ["PointCloudFormatError", "read_ply", "read_pcd", "read_points", "list_frames", "SUFFIXES"]

SUFFIXES = (".ply", ".pcd")

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


class PointCloudFormatError(ValueError):
    """A point-cloud file this reader cannot read."""


def _header_lines(path: pathlib.Path, data: bytes, end: bytes, limit: int = 65536) -> tuple[list[str], int]:
    """The header's lines up to and including the line starting with ``end``, and the body offset."""
    lines, pos = [], 0
    while pos < min(len(data), limit):
        nl = data.find(b"\n", pos)
        if nl < 0:
            break
        line = data[pos:nl].rstrip(b"\r")
        pos = nl + 1
        try:
            text = line.decode("ascii").strip()
        except UnicodeDecodeError:
            raise PointCloudFormatError(f"{path}: a header line is not ASCII") from None
        lines.append(text)
        if text.split(" ")[0] == end.decode():
            return lines, pos
    raise PointCloudFormatError(f"{path}: no {end.decode()!r} line ending the header")


def _xyz(path, table: dict[str, np.ndarray]) -> np.ndarray:
    missing = [c for c in "xyz" if c not in table]
    if missing:
        raise PointCloudFormatError(f"{path}: no {'/'.join(missing)} field (has {sorted(table)})")
    return np.stack([np.asarray(table[c], np.float32) for c in "xyz"], -1).reshape(-1, 3)


def read_ply(path: str | os.PathLike) -> np.ndarray:
    """A PLY file's vertices as (M, 3) float32 metres."""
    path = pathlib.Path(path)
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise PointCloudFormatError(f"{path}: not a PLY file (no 'ply' magic)")
    lines, pos = _header_lines(path, data, b"end_header")
    fmt, elements = None, []  # [(name, count, [(prop, dtype) | (prop, None) for a list])]
    for line in lines[1:]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info", "end_header"):
            continue
        if w[0] == "format" and len(w) >= 2:
            fmt = w[1]
        elif w[0] == "element" and len(w) == 3:
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property" and elements:
            if w[1] == "list":
                elements[-1][2].append((w[-1], None))
            elif len(w) == 3 and w[1] in _PLY_TYPES:
                elements[-1][2].append((w[2], _PLY_TYPES[w[1]]))
            else:
                raise PointCloudFormatError(f"{path}: unsupported PLY property line {line!r}")
        else:
            raise PointCloudFormatError(f"{path}: unsupported PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PointCloudFormatError(f"{path}: PLY format {fmt!r}, expected ascii or binary_little/big_endian")
    skip_rows, skip_bytes, vertex = 0, 0, None
    for name, count, props in elements:
        if name == "vertex":
            vertex = (count, props)
            break
        if any(t is None for _, t in props):
            raise PointCloudFormatError(f"{path}: element {name!r} with a list property precedes the vertices")
        skip_rows += count
        skip_bytes += count * sum(np.dtype(t).itemsize for _, t in props)
    if vertex is None:
        raise PointCloudFormatError(f"{path}: no 'vertex' element")
    count, props = vertex
    if any(t is None for _, t in props):
        raise PointCloudFormatError(f"{path}: the vertex element has a list property")
    if fmt == "ascii":
        rows = data[pos:].decode("ascii", "replace").splitlines()[skip_rows:skip_rows + count]
        if len(rows) < count:
            raise PointCloudFormatError(f"{path}: {len(rows)} vertex rows, the header says {count}")
        try:
            arr = np.array([r.split()[:len(props)] for r in rows], np.float64).reshape(count, len(props))
        except ValueError:
            raise PointCloudFormatError(f"{path}: a vertex row is not {len(props)} numbers") from None
        table = {n: arr[:, i] for i, (n, _) in enumerate(props)}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, endian + t) for n, t in props])
        start = pos + skip_bytes
        if len(data) - start < count * dt.itemsize:
            raise PointCloudFormatError(f"{path}: truncated ({len(data) - start} bytes of vertices, "
                                        f"expected {count * dt.itemsize})")
        rec = np.frombuffer(data, dt, count, start)
        table = {n: rec[n] for n in dt.names}
    return _xyz(path, table)


def read_pcd(path: str | os.PathLike) -> np.ndarray:
    """A PCD file's points as (M, 3) float32 metres."""
    path = pathlib.Path(path)
    data = path.read_bytes()
    lines, pos = _header_lines(path, data, b"DATA")
    head = {}
    for line in lines:
        if not line or line.startswith("#"):
            continue
        w = line.split()
        head[w[0].upper()] = w[1:]
    if "FIELDS" not in head:
        raise PointCloudFormatError(f"{path}: not a PCD file (no FIELDS line)")
    fields = head["FIELDS"]
    n = len(fields)
    sizes = [int(s) for s in head.get("SIZE", ["4"] * n)]
    types = head.get("TYPE", ["F"] * n)
    counts = [int(c) for c in head.get("COUNT", ["1"] * n)]
    if not (len(sizes) == len(types) == len(counts) == n):
        raise PointCloudFormatError(f"{path}: FIELDS, SIZE, TYPE and COUNT differ in length")
    try:
        points = int(head["POINTS"][0]) if "POINTS" in head else int(head["WIDTH"][0]) * int(head.get("HEIGHT", ["1"])[0])
    except (KeyError, ValueError, IndexError):
        raise PointCloudFormatError(f"{path}: no readable POINTS or WIDTH/HEIGHT") from None
    mode = head["DATA"][0].lower() if head["DATA"] else ""
    if mode == "ascii":
        cols = sum(counts)
        rows = [r.split() for r in data[pos:].decode("ascii", "replace").splitlines() if r.strip()][:points]
        if len(rows) < points:
            raise PointCloudFormatError(f"{path}: {len(rows)} rows, the header says {points}")
        try:
            arr = np.array([r[:cols] for r in rows], np.float64).reshape(points, cols)
        except ValueError:
            raise PointCloudFormatError(f"{path}: a row is not {cols} numbers") from None
        offs = np.cumsum([0] + counts)
        table = {f: arr[:, offs[i]] for i, f in enumerate(fields)}
    elif mode == "binary":
        kinds = {"F": "f", "I": "i", "U": "u"}
        try:
            dt = np.dtype([(f if f != "_" else f"_pad{i}", "<" + kinds[t.upper()] + str(s), (c,) if c > 1 else ())
                           for i, (f, s, t, c) in enumerate(zip(fields, sizes, types, counts))])
        except (KeyError, TypeError):
            raise PointCloudFormatError(f"{path}: unsupported PCD TYPE/SIZE {types}/{sizes}") from None
        if len(data) - pos < points * dt.itemsize:
            raise PointCloudFormatError(f"{path}: truncated ({len(data) - pos} bytes, expected {points * dt.itemsize})")
        rec = np.frombuffer(data, dt, points, pos)
        table = {f: rec[f] for f in fields if f in dt.names}
    else:
        raise PointCloudFormatError(f"{path}: PCD DATA {mode!r}, expected ascii or binary")
    return _xyz(path, table)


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
