"""Read per-frame point clouds from PLY and PCD files: x, y, z only (metres).

``plyfile`` reads PLY (``ascii``, ``binary_little_endian``, ``binary_big_endian``; any element
layout, list properties included: only the ``vertex`` element's x, y, z are kept) and
``pypcd4`` reads PCD (v0.5-0.7, ``DATA ascii``, ``binary`` and ``binary_compressed``). A file
either library cannot read raises :class:`PointCloudFormatError` (a ``ValueError``), one line
naming the file and the library's reason. :func:`read_points` picks the reader by suffix;
:func:`list_frames` lists a folder's frames sorted by name.
"""
from __future__ import annotations

import os
import pathlib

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


def read_ply(path: str | os.PathLike) -> np.ndarray:
    """A PLY file's vertices as (M, 3) float32 metres."""
    from plyfile import PlyData
    path = pathlib.Path(path)
    with open(path, "rb") as fh:
        if fh.read(3) != b"ply":
            raise PointCloudFormatError(f"{path}: not a PLY file (no 'ply' magic)")
        fh.seek(0)
        try:
            ply = PlyData.read(fh)
        except Exception as exc:  # plyfile raises its own, ValueError and struct errors alike
            raise PointCloudFormatError(f"{path}: truncated or malformed PLY ({_one_line(exc)})") from None
    if "vertex" not in ply:
        raise PointCloudFormatError(f"{path}: no 'vertex' element")
    v = ply["vertex"].data
    return _xyz(path, v.dtype.names, lambda c: v[c])


def read_pcd(path: str | os.PathLike) -> np.ndarray:
    """A PCD file's points as (M, 3) float32 metres."""
    from pypcd4 import PointCloud
    path = pathlib.Path(path)
    try:
        cloud = PointCloud.from_path(path)
        names = tuple(cloud.fields)
        return _xyz(path, names, lambda c: cloud.numpy((c,)))
    except PointCloudFormatError:
        raise
    except Exception as exc:  # pypcd4 raises pydantic, ValueError and numpy errors alike
        raise PointCloudFormatError(f"{path}: truncated or malformed PCD ({_one_line(exc)})") from None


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
