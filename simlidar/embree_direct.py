"""Moved to :mod:`simlidar.raycast.embree_direct`; the old import path keeps working."""
from simlidar.raycast.embree_direct import DirectScene, available  # noqa: F401
