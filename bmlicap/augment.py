"""Window augmentations: rotation about the vertical, scale, jitter, point dropout, frame drop.

Each function takes a :class:`bmlicap.data.Window` (already normalised, so the origin is the
window's centre) and a ``numpy.random.Generator``, and returns a new window; the input is never
changed. :class:`Augment` chains them from a frozen :class:`AugmentConfig`.

What each one keeps consistent:

- :func:`rotate_vertical` turns the whole scene about the vertical axis (z, up) through the
  centre: points, joints, ``trans`` and the global orientation together, so the SMPL labels
  still produce the rotated joints exactly.
- :func:`scale` scales the whole scene about the centre: points, joints and the root together
  (``trans`` follows the root), rotations unchanged. The body is then ``factor`` times its size,
  which betas cannot say (they are not a scale), so betas are left as they are: the rotation and
  forward-kinematics losses (no translation) are scale-free, the joint loss follows the points.
  Off by default (:class:`AugmentConfig`): the generator already draws every subject's shape, and
  scaling the points alone, as before, moved every point off its labelled body by several cm.
- :func:`jitter`, :func:`point_dropout`, :func:`frame_drop` corrupt the *points only*, labels
  untouched (LiDARCap's recipe: range noise, sparse returns and lost frames without changing the
  body).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bmlicap.data import Window
from simlidar.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rot_z

__all__ = ["rotate_vertical", "scale", "jitter", "point_dropout", "frame_drop", "AugmentConfig", "Augment"]


def rotate_vertical(w: Window, angle: float) -> Window:
    """Rotate by ``angle`` radians (counter-clockwise seen from above) about z through the origin.

    SMPL's root joint is ``r + trans`` with ``r`` the rest pelvis offset (fixed by betas), so a
    rotation ``R`` of the posed body needs global orientation ``R G`` and translation
    ``R (r + trans) - r``; ``r`` is read off the window as ``joints[:, 0] - trans``.
    """
    R = rot_z(float(angle)).astype(np.float64)  # (3, 3)
    out = w.copy()
    out.points = (w.points.astype(np.float64) @ R.T).astype(np.float32)
    out.points[~w.mask.any(-1)] = 0.0  # placeholders stay at the centre
    out.joints = (w.joints.astype(np.float64) @ R.T).astype(np.float32)
    r = w.joints[:, 0].astype(np.float64) - w.trans  # (T, 3) rest pelvis offset
    out.trans = (out.joints[:, 0] - r).astype(np.float32)
    G = axis_angle_to_matrix(w.pose[:, 0].astype(np.float64))  # (T, 3, 3)
    out.pose[:, 0] = matrix_to_axis_angle(R @ G).astype(np.float32)
    return out


def scale(w: Window, factor: float) -> Window:
    """Points and joints times ``factor`` about the centre (the origin).

    The root moves to ``factor`` times where it was and ``trans`` with it (the rest pelvis offset
    ``r = joints[:, 0] - trans`` kept, as :func:`rotate_vertical` keeps it); pose and betas are
    unchanged, so the labelled body is SMPL(pose, betas) scaled by ``factor`` about its root.
    """
    if not factor > 0:
        raise ValueError(f"factor is {factor}, expected > 0")
    f = np.float32(factor)
    out = w.copy()
    out.points *= f
    out.joints *= f
    r = w.joints[:, 0] - w.trans  # (T, 3) rest pelvis offset
    out.trans = (out.joints[:, 0] - r).astype(np.float32)
    return out


def jitter(w: Window, rng: np.random.Generator, sigma: float = 0.01, clip: float = 0.05) -> Window:
    """Gaussian noise of ``sigma`` metres per coordinate, clipped to +-``clip``, on measured points."""
    if sigma < 0 or clip < 0:
        raise ValueError(f"sigma {sigma} and clip {clip} must be >= 0 metres")
    out = w.copy()
    noise = np.clip(rng.normal(0.0, sigma, w.points.shape), -clip, clip).astype(np.float32)
    observed = w.mask.any(-1)
    out.points[observed] += noise[observed]
    return out


def point_dropout(w: Window, rng: np.random.Generator, ratio: float, min_keep: int = 50) -> Window:
    """Drop a ``ratio`` of each frame's measured points (keeping at least ``min_keep``).

    Dropped slots take copies of kept points of the same frame and are marked False in the
    mask, so P stays fixed and the mask still counts measured points.
    """
    if not 0 <= ratio < 1:
        raise ValueError(f"ratio is {ratio}, expected 0 <= ratio < 1")
    out = w.copy()
    T, P, _ = w.points.shape
    for t in range(T):
        real = np.flatnonzero(w.mask[t])
        n_drop = min(int(round(ratio * len(real))), max(0, len(real) - min_keep))
        if n_drop <= 0:
            continue
        drop = rng.choice(real, n_drop, replace=False)
        keep = np.setdiff1d(real, drop)
        out.points[t, drop] = w.points[t, rng.choice(keep, n_drop)]
        out.mask[t, drop] = False
        # repeats of dropped points from the padding would still echo them: refill those too
        pad = np.flatnonzero(~w.mask[t])
        if len(pad):
            out.points[t, pad] = w.points[t, rng.choice(keep, len(pad))]
    return out


def frame_drop(w: Window, rng: np.random.Generator, prob: float) -> Window:
    """Lose whole frames, each with probability ``prob``: their points become placeholders at the
    centre with an all-False mask (the paper's missing-frame robustness test)."""
    if not 0 <= prob <= 1:
        raise ValueError(f"prob is {prob}, expected 0 <= prob <= 1")
    out = w.copy()
    lost = rng.random(w.points.shape[0]) < prob
    out.points[lost] = 0.0
    out.mask[lost] = False
    return out


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations run and how strongly; 0 / None switches one off."""
    rotate: bool = True                     # uniform angle in [0, 2 pi) about z
    scale: tuple[float, float] | None = None  # e.g. (0.9, 1.1): a uniform factor, labels scaled too
    jitter_sigma: float = 0.01              # metres
    jitter_clip: float = 0.05               # metres
    dropout_max: float = 0.5                # ratio drawn uniformly in [0, dropout_max)
    frame_drop: float = 0.0                 # per-frame probability


class Augment:
    """``Augment(cfg)(window, rng) -> window``: the configured chain, in a fixed order."""

    def __init__(self, cfg: AugmentConfig = AugmentConfig()):
        self.cfg = cfg

    def __call__(self, w: Window, rng: np.random.Generator) -> Window:
        c = self.cfg
        if c.rotate:
            w = rotate_vertical(w, rng.uniform(0.0, 2 * np.pi))
        if c.scale is not None:
            w = scale(w, rng.uniform(*c.scale))
        if c.dropout_max > 0:
            w = point_dropout(w, rng, rng.uniform(0.0, c.dropout_max))
        if c.jitter_sigma > 0:
            w = jitter(w, rng, c.jitter_sigma, c.jitter_clip)
        if c.frame_drop > 0:
            w = frame_drop(w, rng, c.frame_drop)
        return w
