"""The subject crop: what a real segmentation would hand a LiDAR mocap model.

The subject's returns plus whatever else falls inside its box (ground under the feet, a
passer-by's arm, clutter), resampled to a fixed P points, as LiDARCap's data are.

``resample_indices`` is the project's one resampler: the crop, bmlicap's windows
(``bmlicap.data.fix_point_count``) and its pretraining all go through it. Its rule, which the
dataset writer checks and the readers rely on: of the k rows it picks from n points, the first
``min(n, k)`` are real points (all n in order when n <= k, else a k-subset), and any rows after
them repeat those (LiDARCap's fix-up for short frames; never zeros).

When n > P the crop keeps P of the n points and the others are gone from the stored file; the
file records n per frame as ``crop_points_num`` (``points_num`` is LiDARCap's min(P, n)). The
points a user needs back are recovered by generating again with ``--points`` of at least the
largest ``crop_points_num``: the per-frame draws of the sweep come before the crop's, so the
sweeps are the same and the crop then keeps every point (or by ``--full-scans``, which stores
the whole sweep).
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
    """points (P, 3) float32; body_label (P,) uint8; body_part (P,) int8; points_num: the real
    points inside the box before resampling (may exceed P; the first min(points_num, P) rows
    are real, the rest repeat them)."""

    points: np.ndarray
    body_label: np.ndarray
    body_part: np.ndarray
    points_num: int


def farthest_point_indices(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k,) distinct indices of k points picked by farthest-point sampling from a random start.

    points : (N, 3) with N >= k. Each pick is the point farthest from all picked so far (ties:
    the lowest index; a picked point is never picked again, even among exact duplicates).
    """
    n = len(points)
    if k > n:
        raise ValueError(f"k = {k} is more than the {n} points to pick from")
    picked = np.empty(k, np.int64)
    picked[0] = rng.integers(n)
    dist = np.full(n, np.inf)
    for i in range(1, k):
        dist = np.minimum(dist, np.sum((points - points[picked[i - 1]]) ** 2, axis=1))
        dist[picked[i - 1]] = -np.inf
        picked[i] = int(np.argmax(dist))
    return picked


def resample_indices(n: int, k: int, points: np.ndarray, method: str, rng: np.random.Generator) -> np.ndarray:
    """(k,) int64 indices into n >= 1 points: a k-subset when n >= k, else every point and random repeats.

    points : (n, 3), metres (read only by "fps"); method : "fps" (farthest point, from a random
    start) or "random" (uniform without replacement, in index order) when n >= k.
    The first min(n, k) indices are distinct: the real points come first (see the module doc).
    Repeating points (rather than padding with zeros) is LiDARCap's fix-up for short frames.
    """
    if method not in SAMPLING:
        raise ValueError(f"sampling is {method!r}, expected one of {', '.join(SAMPLING)}")
    if n < 1 or k < 1:
        raise ValueError(f"resampling {n} points to {k}: expected at least one of each")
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
