"""PLY / PCD reading and writing: the package against the former hand-written code.

Side A ("before") is the hand-written writer and reader the project had until commit ea759a7
(``simlidar/export.py`` and ``bmlicap/pointcloud_io.py`` at ea759a7^), kept below verbatim in
``_handwritten_*`` as the yardstick; side B ("after") is what the package does now
(``simlidar.export.write_ply/write_pcd``, ``bmlicap.pointcloud_io.read_ply/read_pcd``).
Files: one crop (256 points, body_label uint8 + body_part int8, what ``export_sequence`` writes
per frame and ``bmlicap.infer`` reads per frame) and one full sweep (128 x 1024 = 131072 points,
seven fields), binary and ASCII, PLY and PCD; both readers read the file the package wrote.
Writes go through ``atomic_path`` on both sides (file and folder fsynced), in ``--dir``.
Sides alternate (A B, B A, A B, ...); the median of the per-round B/A ratios comes last: above
1.05 is a slowdown beyond the 5 % the issue allows.

    python benchmarks/pointcloud_io_bench.py [--rounds 7] [--dir DIR] [--only ply-read]
"""
from __future__ import annotations

import argparse
import gc
import os
import pathlib
import tempfile
import time

import numpy as np

from bmlicap import pointcloud_io as pio
from simlidar import export as E
from simlidar.atomic import atomic_path

# ----------------------------------------------------------------------------- the yardstick
# The former hand-written code (ea759a7^), for timing only; the package no longer holds it.

_TYPES = {
    np.dtype(np.float32): ("float", "F"), np.dtype(np.float64): ("double", "F"),
    np.dtype(np.int8): ("char", "I"), np.dtype(np.uint8): ("uchar", "U"),
    np.dtype(np.int16): ("short", "I"), np.dtype(np.uint16): ("ushort", "U"),
    np.dtype(np.int32): ("int", "I"), np.dtype(np.uint32): ("uint", "U"),
}


def _handwritten_columns(path, points, fields):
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
        if a.dtype.newbyteorder("=") not in _TYPES:
            raise ValueError(f"{path}: field {name!r} has dtype {a.dtype}, expected one of "
                             f"{sorted(str(t) for t in _TYPES)}")
        cols.append((name, a))
    return [(n, np.ascontiguousarray(c, dtype=c.dtype.newbyteorder("<"))) for n, c in cols]


def _handwritten_records(cols):
    rec = np.empty(len(cols[0][1]), dtype=[(n, c.dtype) for n, c in cols])
    for n, c in cols:
        rec[n] = c
    return rec


def _handwritten_ascii_rows(cols):
    parts = []
    for _, c in cols:
        if c.dtype.kind == "f":
            parts.append(np.char.mod("%.9g" if c.dtype.itemsize == 4 else "%.17g", c))
        else:
            parts.append(c.astype(np.int64).astype(str))
    if not parts or len(parts[0]) == 0:
        return b""
    lines = parts[0]
    for p in parts[1:]:
        lines = np.char.add(np.char.add(lines, " "), p)
    return ("\n".join(lines.tolist()) + "\n").encode()


def _handwritten_atomic_write(path, header, body):
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(body)
    return path


def _handwritten_write_ply(path, points, fields=None, *, binary=True):
    path = pathlib.Path(path)
    cols = _handwritten_columns(path, points, fields)
    fmt = "binary_little_endian" if binary else "ascii"
    lines = ["ply", f"format {fmt} 1.0", "comment simlidar export", f"element vertex {len(cols[0][1])}"]
    lines += [f"property {_TYPES[c.dtype.newbyteorder('=')][0]} {n}" for n, c in cols]
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")
    body = _handwritten_records(cols).tobytes() if binary else _handwritten_ascii_rows(cols)
    return _handwritten_atomic_write(path, header, body)


def _handwritten_write_pcd(path, points, fields=None, *, binary=True):
    path = pathlib.Path(path)
    cols = _handwritten_columns(path, points, fields)
    m = len(cols[0][1])
    header = "\n".join([
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(n for n, _ in cols),
        "SIZE " + " ".join(str(c.dtype.itemsize) for _, c in cols),
        "TYPE " + " ".join(_TYPES[c.dtype.newbyteorder("=")][1] for _, c in cols),
        "COUNT " + " ".join("1" for _ in cols),
        f"WIDTH {m}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {m}",
        f"DATA {'binary' if binary else 'ascii'}",
    ]) + "\n"
    body = _handwritten_records(cols).tobytes() if binary else _handwritten_ascii_rows(cols)
    return _handwritten_atomic_write(path, header.encode("ascii"), body)


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_Error = pio.PointCloudFormatError


def _handwritten_header_lines(path, data, end, limit=65536):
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
            raise _Error(f"{path}: a header line is not ASCII") from None
        lines.append(text)
        if text.split(" ")[0] == end.decode():
            return lines, pos
    raise _Error(f"{path}: no {end.decode()!r} line ending the header")


def _handwritten_xyz(path, table):
    missing = [c for c in "xyz" if c not in table]
    if missing:
        raise _Error(f"{path}: no {'/'.join(missing)} field (has {sorted(table)})")
    return np.stack([np.asarray(table[c], np.float32) for c in "xyz"], -1).reshape(-1, 3)


def _handwritten_read_ply(path):
    path = pathlib.Path(path)
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise _Error(f"{path}: not a PLY file (no 'ply' magic)")
    lines, pos = _handwritten_header_lines(path, data, b"end_header")
    fmt, elements = None, []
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
                raise _Error(f"{path}: unsupported PLY property line {line!r}")
        else:
            raise _Error(f"{path}: unsupported PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _Error(f"{path}: PLY format {fmt!r}, expected ascii or binary_little/big_endian")
    skip_rows, skip_bytes, vertex = 0, 0, None
    for name, count, props in elements:
        if name == "vertex":
            vertex = (count, props)
            break
        if any(t is None for _, t in props):
            raise _Error(f"{path}: element {name!r} with a list property precedes the vertices")
        skip_rows += count
        skip_bytes += count * sum(np.dtype(t).itemsize for _, t in props)
    if vertex is None:
        raise _Error(f"{path}: no 'vertex' element")
    count, props = vertex
    if any(t is None for _, t in props):
        raise _Error(f"{path}: the vertex element has a list property")
    if fmt == "ascii":
        rows = data[pos:].decode("ascii", "replace").splitlines()[skip_rows:skip_rows + count]
        if len(rows) < count:
            raise _Error(f"{path}: {len(rows)} vertex rows, the header says {count}")
        try:
            arr = np.array([r.split()[:len(props)] for r in rows], np.float64).reshape(count, len(props))
        except ValueError:
            raise _Error(f"{path}: a vertex row is not {len(props)} numbers") from None
        table = {n: arr[:, i] for i, (n, _) in enumerate(props)}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, endian + t) for n, t in props])
        start = pos + skip_bytes
        if len(data) - start < count * dt.itemsize:
            raise _Error(f"{path}: truncated ({len(data) - start} bytes of vertices, "
                         f"expected {count * dt.itemsize})")
        rec = np.frombuffer(data, dt, count, start)
        table = {n: rec[n] for n in dt.names}
    return _handwritten_xyz(path, table)


def _handwritten_read_pcd(path):
    path = pathlib.Path(path)
    data = path.read_bytes()
    lines, pos = _handwritten_header_lines(path, data, b"DATA")
    head = {}
    for line in lines:
        if not line or line.startswith("#"):
            continue
        w = line.split()
        head[w[0].upper()] = w[1:]
    if "FIELDS" not in head:
        raise _Error(f"{path}: not a PCD file (no FIELDS line)")
    fields = head["FIELDS"]
    n = len(fields)
    sizes = [int(s) for s in head.get("SIZE", ["4"] * n)]
    types = head.get("TYPE", ["F"] * n)
    counts = [int(c) for c in head.get("COUNT", ["1"] * n)]
    if not (len(sizes) == len(types) == len(counts) == n):
        raise _Error(f"{path}: FIELDS, SIZE, TYPE and COUNT differ in length")
    try:
        points = int(head["POINTS"][0]) if "POINTS" in head else \
            int(head["WIDTH"][0]) * int(head.get("HEIGHT", ["1"])[0])
    except (KeyError, ValueError, IndexError):
        raise _Error(f"{path}: no readable POINTS or WIDTH/HEIGHT") from None
    mode = head["DATA"][0].lower() if head["DATA"] else ""
    if mode == "ascii":
        cols = sum(counts)
        rows = [r.split() for r in data[pos:].decode("ascii", "replace").splitlines() if r.strip()][:points]
        if len(rows) < points:
            raise _Error(f"{path}: {len(rows)} rows, the header says {points}")
        try:
            arr = np.array([r[:cols] for r in rows], np.float64).reshape(points, cols)
        except ValueError:
            raise _Error(f"{path}: a row is not {cols} numbers") from None
        offs = np.cumsum([0] + counts)
        table = {f: arr[:, offs[i]] for i, f in enumerate(fields)}
    elif mode == "binary":
        kinds = {"F": "f", "I": "i", "U": "u"}
        try:
            dt = np.dtype([(f if f != "_" else f"_pad{i}", "<" + kinds[t.upper()] + str(s), (c,) if c > 1 else ())
                           for i, (f, s, t, c) in enumerate(zip(fields, sizes, types, counts))])
        except (KeyError, TypeError):
            raise _Error(f"{path}: unsupported PCD TYPE/SIZE {types}/{sizes}") from None
        if len(data) - pos < points * dt.itemsize:
            raise _Error(f"{path}: truncated ({len(data) - pos} bytes, expected {points * dt.itemsize})")
        rec = np.frombuffer(data, dt, points, pos)
        table = {f: rec[f] for f in fields if f in dt.names}
    else:
        raise _Error(f"{path}: PCD DATA {mode!r}, expected ascii or binary")
    return _handwritten_xyz(path, table)


# ----------------------------------------------------------------------------- the clouds

def crop(rng, m=256):
    """One subject crop as export_sequence writes it: (M, 3) float32 and the two label fields."""
    pts = (np.array([8.0, 1.0, 0.9]) + 0.4 * rng.normal(size=(m, 3))).astype(np.float32)
    return pts, {"body_label": rng.integers(0, 2, m).astype(np.uint8),
                 "body_part": rng.integers(-1, 24, m).astype(np.int8)}


def sweep(rng, rings=128, cols=1024):
    """One full sweep as export_sequence writes it: (M, 3) float32 and the seven sweep fields."""
    m = rings * cols
    pts = rng.uniform(-60, 60, size=(m, 3)).astype(np.float32)
    return pts, {"intensity": rng.uniform(size=m).astype(np.float32),
                 "ring": np.repeat(np.arange(rings, dtype=np.int16), cols),
                 "instance": rng.integers(-1, 40, m).astype(np.int32),
                 "semantic": rng.integers(0, 9, m).astype(np.int16),
                 "part": rng.integers(-1, 24, m).astype(np.int16),
                 "range": rng.uniform(0.5, 120, m).astype(np.float32),
                 "time_offset": rng.uniform(0, 0.1, m).astype(np.float32)}


def case_name(what, size, fmt, encoding) -> str:
    return f"{fmt}-{what} {size} {encoding}"


def cases(folder: pathlib.Path, rng, only: str | None = None):
    """{name: (before, after, calls per timing)} for the cases whose name holds ``only``."""
    writers = {"ply": (_handwritten_write_ply, E.write_ply), "pcd": (_handwritten_write_pcd, E.write_pcd)}
    readers = {"ply": (_handwritten_read_ply, pio.read_ply), "pcd": (_handwritten_read_pcd, pio.read_pcd)}
    out = {}
    for size, (pts, fields) in (("crop 256", crop(rng)), ("sweep 131k", sweep(rng))):
        small = size.startswith("crop")
        for fmt in ("ply", "pcd"):
            for binary in (True, False):
                enc = "binary" if binary else "ascii"
                n = 100 if small else (5 if binary else 1)
                name = case_name("write", size, fmt, enc)
                if not only or only in name:
                    target = folder / f"{size.split()[0]}-{enc}.{fmt}"
                    wa, wb = writers[fmt]
                    out[name] = (lambda wa=wa, t=target, p=pts, f=fields, b=binary: wa(t, p, f, binary=b),
                                 lambda wb=wb, t=target, p=pts, f=fields, b=binary: wb(t, p, f, binary=b), n)
                name = case_name("read", size, fmt, enc)
                if not only or only in name:
                    source = E.write_ply if fmt == "ply" else E.write_pcd
                    readme = source(folder / f"read-{size.split()[0]}-{enc}.{fmt}", pts, fields, binary=binary)
                    ra, rb = readers[fmt]
                    np.testing.assert_array_equal(ra(readme), rb(readme))  # the same points, or no timing
                    out[name] = (lambda ra=ra, p=readme: ra(p), lambda rb=rb, p=readme: rb(p),
                                 4 * n if small else n)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--dir", default=None, help="folder for the files (default: a temporary one)")
    ap.add_argument("--only", default=None, help="e.g. 'ply-read' or 'crop': the cases whose name holds it")
    args = ap.parse_args(argv)
    if args.rounds < 5:
        ap.error(f"--rounds must be at least 5 (A B alternations), got {args.rounds}")
    if args.dir is not None and not os.path.isdir(args.dir):
        ap.error(f"--dir: {args.dir!r} is not a folder")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        todo = cases(pathlib.Path(tmp), rng, args.only)
        if not todo:
            ap.error(f"--only: no case name holds {args.only!r}")
        results = []
        print(f"{'case':34s} {'before ms':>10s} {'after ms':>10s} {'after/before':>13s}")
        for name, (a, b, n) in todo.items():
            a(), b()  # warm: imports, caches, page cache
            gc.collect()  # not the garbage of making the files, or of the case before
            ta, tb, ratios = [], [], []
            for r in range(args.rounds):
                # A B, then B A: neither side always runs right after the other's file I/O
                for side, f in (("a", a), ("b", b))[::1 if r % 2 == 0 else -1]:
                    t = time.perf_counter()
                    for _ in range(n):
                        f()
                    (ta if side == "a" else tb).append((time.perf_counter() - t) / n)
                ratios.append(tb[-1] / ta[-1])
            results.append((name, np.median(ta), np.median(tb), np.median(ratios)))
            print(f"{name:34s} {1e3 * results[-1][1]:10.3f} {1e3 * results[-1][2]:10.3f} "
                  f"{results[-1][3]:13.2f}", flush=True)
        print(f"\nmedian after/before over {args.rounds} alternating rounds, in {tmp} "
              f"(load {os.getloadavg()[0]:.2f}):")
        for name, _, _, r in results:
            print(f"  {name:34s} {r:6.2f}{'  SLOWER than 1.05' if r > 1.05 else ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
