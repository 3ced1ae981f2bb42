"""The subject crop: what a real segmentation would hand a LiDAR mocap model.

The subject's returns plus whatever else falls inside its box (ground under the feet, a
passer-by's arm, clutter), resampled to a fixed P points, as LiDARCap's data are.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

SAMPLING = ("fps", "random")
# The box is grown by this much: a segmentation keeps the ground a few centimetres around
# the feet and the points of loose clothing.
CROP_MARGIN = 0.05
# LiDARCap's body_label: a point within 0.1 m of the body's mesh (REFERENCE.md, section 1).
BODY_LABEL_DISTANCE = 0.1


class Crop(NamedTuple):
    """points (P, 3) float32; body_label (P,) uint8; body_part (P,) int8; points_num: real points."""

    points: np.ndarray
    body_label: np.ndarray
    body_part: np.ndarray
    points_num: int


def farthest_point_indices(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k,) indices of k points picked by farthest-point sampling from a random start.

    points : (N, 3) with N >= k. Each pick is the point farthest from all picked so far.
    """
    n = len(points)
    if k > n:
        raise ValueError(f"k = {k} is more than the {n} points to pick from")
    picked = np.empty(k, np.int64)
    picked[0] = rng.integers(n)
    dist = np.full(n, np.inf)
    for i in range(1, k):
        dist = np.minimum(dist, np.sum((points - points[picked[i - 1]]) ** 2, axis=1))
        picked[i] = int(np.argmax(dist))
    return picked


def resample_indices(n: int, k: int, points: np.ndarray, method: str, rng: np.random.Generator) -> np.ndarray:
    """(k,) indices into n points: a k-subset when n >= k, else every point and random repeats.

    Repeating points (rather than padding with zeros) is LiDARCap's fix-up for short frames.
    """
    if method not in SAMPLING:
        raise ValueError(f"sampling is {method!r}, expected one of {', '.join(SAMPLING)}")
    if n >= k:
        if method == "fps":
            return farthest_point_indices(points, k, rng)
        return np.sort(rng.choice(n, k, replace=False))
    return np.concatenate([np.arange(n), rng.integers(0, n, k - n)])


def subject_crop(points, instance, part, box, subject_instance: int, size: int, method: str,
                 rng: np.random.Generator, margin: float = CROP_MARGIN, label_offset=None) -> Crop:
    """Crop a scan to the subject's box and resample it.

    Parameters
    ----------
    points : (N, 3) metres, sensor frame; instance, part : (N,) labels of those points
    box : (2, 3) the subject's box in the same frame (min, max)
    subject_instance : the subject's instance id
    size : P, points in the crop
    method : "fps" or "random"
    label_offset : (N,) metres between each return and the surface it is labelled with, or None;
        a subject return farther than ``BODY_LABEL_DISTANCE`` from the body (a mixed pixel
        blending it with the background) is not labelled as the body, as in LiDARCap's files

    Returns
    -------
    Crop; a wholly hidden subject gives zeros, labels 0 / -1 and points_num 0 (the dataset's
    placeholder).
    """
    pts = np.asarray(points, np.float32)
    box = np.asarray(box, np.float32)
    lo, hi = box[0] - margin, box[1] + margin
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    on_subject = inside & (np.asarray(instance) == subject_instance)
    if not on_subject.any():
        return Crop(np.zeros((size, 3), np.float32), np.zeros(size, np.uint8), np.full(size, -1, np.int8), 0)
    idx = np.flatnonzero(inside)
    pick = idx[resample_indices(len(idx), size, pts[idx], method, rng)]
    on_body = on_subject if label_offset is None else on_subject & (np.asarray(label_offset) <= BODY_LABEL_DISTANCE)
    label = on_body[pick].astype(np.uint8)
    body_part = np.where(label > 0, np.asarray(part)[pick], -1).astype(np.int8)
    return Crop(pts[pick], label, body_part, int(len(idx)))
