"""Point clouds to PLY and PCD files, labels as extra per-point fields.

For CloudCompare (scalar fields) and Open3D (``o3d.t.io.read_point_cloud`` keeps the extra
fields as attributes; the legacy reader keeps x, y, z). Files are written atomically (temp file
in the same folder, then ``os.replace``).

PLY: ``format binary_little_endian 1.0`` (or ``ascii 1.0``), one ``element vertex M`` with
``property float x/y/z`` then one property per field, typed from the array's dtype
(float32 -> float, float64 -> double, int8 -> char, uint8 -> uchar, int16 -> short,
uint16 -> ushort, int32 -> int, uint32 -> uint; bool is written as uchar).

PCD: version 0.7, ``FIELDS x y z <fields>``, ``SIZE``/``TYPE`` from the dtype (F, I, U),
``COUNT 1``, ``WIDTH M``, ``HEIGHT 1``, ``VIEWPOINT 0 0 0 1 0 0 0``, ``POINTS M``,
``DATA binary`` (little-endian, packed rows) or ``DATA ascii``.

``export_sequence`` writes one file per frame of a dataset sequence: the crop
(``point_clouds`` with ``body_label``, ``body_part``; a hidden frame gives an empty cloud) or the
full sweep (``scans/*``: intensity, ring, time_offset, instance, semantic, part, range).
Names: ``<out>/seq<index:06d>_frame<frame:06d>.<ply|pcd>``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np


def write_ply(path: str | os.PathLike, points: np.ndarray,
              fields: Mapping[str, np.ndarray] | None = None, *, binary: bool = True) -> Path:
    """Write points (M, 3) metres and per-point fields {name: (M,)} as PLY; returns the path."""
    raise NotImplementedError


def write_pcd(path: str | os.PathLike, points: np.ndarray,
              fields: Mapping[str, np.ndarray] | None = None, *, binary: bool = True) -> Path:
    """Write points (M, 3) metres and per-point fields {name: (M,)} as PCD v0.7; returns the path."""
    raise NotImplementedError


def export_sequence(dataset, k: int, out_dir: str | os.PathLike, *, fmt: str = "ply",
                    source: str = "crop", binary: bool = True) -> list[Path]:
    """Write every frame of sequence k (file order, as ``Dataset.sequence``) of an open
    ``simlidar.dataset.Dataset`` (or a path) to ``out_dir``; returns the files in frame order.

    fmt : "ply" or "pcd"; source : "crop" or "scan" (needs full sweeps in the file).
    """
    raise NotImplementedError
