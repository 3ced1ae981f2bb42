"""Clutter: spurious points near people (noise balls and points in their boxes)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from simlidar.effects.config import ClutterConfig
from simlidar.labels import Semantic

# Semantic class of clutter points: simlidar.labels owns the numbering (there 6 is PERSON, so a
# hand-copied 6 labelled clutter as people); the capture may pass its own id.
CLUTTER_CLASS_ID = int(Semantic.CLUTTER)
CLUTTER_BALL, CLUTTER_BOX = 0, 1


class ClutterPoints(NamedTuple):
    """points : (N, 3) float32 metres, in the frame of the boxes; label : (N,) int16, the
    clutter class; box_index : (N,) int32, the person box it belongs to; kind : (N,) int8,
    CLUTTER_BALL or CLUTTER_BOX."""

    points: np.ndarray
    label: np.ndarray
    box_index: np.ndarray
    kind: np.ndarray


def points_in_ball(center: np.ndarray, radius: float, n: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(3,) metres -> (n, 3) float64 points uniform in the ball's volume."""
    g = rng.standard_normal((n, 3))
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    rad = radius * np.cbrt(rng.random((n, 1)))  # cube root: uniform in volume
    return np.asarray(center, dtype=np.float64) + rad * g


def points_in_box(lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(3,), (3,) corners in metres -> (n, 3) float64 points uniform in the box."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return lo + (hi - lo) * rng.random((n, 3))


def clutter_points(boxes: np.ndarray, config: ClutterConfig, rng: np.random.Generator, *,
                   label: int = CLUTTER_CLASS_ID) -> ClutterPoints:
    """Spurious points near people.

    boxes : (P, 2, 3) metres, each person's axis-aligned box as (min corner, max corner)
    For each box: with probability ball_probability a noise ball of ball_radius whose centre is
    uniform in the box grown by ball_offset, holding U{1..ball_max_points} points; with
    probability box_probability U{1..box_max_points} points uniform in the box grown by
    box_margin. Off: no points.
    returns : ClutterPoints (balls first, then boxes, each in box order)
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, 3) if np.size(boxes) else np.zeros((0, 2, 3))
    if np.ndim(boxes) not in (2, 3) and np.size(boxes):
        raise ValueError(f"boxes has shape {np.shape(boxes)}: expected (P, 2, 3)")
    if np.any(b[:, 0] > b[:, 1]):
        raise ValueError("boxes: expected each min corner <= its max corner")
    pieces: list[tuple[np.ndarray, int, int]] = []
    if config.enabled and b.shape[0]:
        n_boxes = b.shape[0]
        has_ball = rng.random(n_boxes) < config.ball_probability
        has_box = rng.random(n_boxes) < config.box_probability
        for i in np.flatnonzero(has_ball):
            c = points_in_box(b[i, 0] - config.ball_offset, b[i, 1] + config.ball_offset, 1, rng)[0]
            n = int(rng.integers(1, config.ball_max_points + 1))
            pieces.append((points_in_ball(c, config.ball_radius, n, rng), int(i), CLUTTER_BALL))
        for i in np.flatnonzero(has_box):
            n = int(rng.integers(1, config.box_max_points + 1))
            pts = points_in_box(b[i, 0] - config.box_margin, b[i, 1] + config.box_margin, n, rng)
            pieces.append((pts, int(i), CLUTTER_BOX))
    if not pieces:
        return ClutterPoints(np.zeros((0, 3), np.float32), np.zeros(0, np.int16),
                             np.zeros(0, np.int32), np.zeros(0, np.int8))
    pts = np.concatenate([p for p, _, _ in pieces]).astype(np.float32)
    counts = [len(p) for p, _, _ in pieces]
    return ClutterPoints(
        pts,
        np.full(pts.shape[0], label, dtype=np.int16),
        np.repeat([i for _, i, _ in pieces], counts).astype(np.int32),
        np.repeat([k for _, _, k in pieces], counts).astype(np.int8),
    )
