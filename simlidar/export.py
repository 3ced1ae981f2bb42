"""Kept import path: the PLY / PCD export lives in ``simlidar.dataset.export``."""
from simlidar.dataset.export import export_sequence, write_pcd, write_ply

__all__ = ["export_sequence", "write_pcd", "write_ply"]
