"""Region of interest: the rays of a sensor's fixed direction set that point into boxes.

:func:`angular_box` gives the azimuth/elevation interval of a box seen from an origin;
:class:`RoiSelector` picks the rays inside such intervals (people's boxes plus a margin), which
is how a capture casts only the rays that can reach a person.
"""
from __future__ import annotations

import numpy as np


def _azimuth_elevation(directions):
    d = np.asarray(directions, dtype=np.float64)
    return (np.arctan2(d[:, 1], d[:, 0]),
            np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def angular_box(origin, box, margin: float = 0.0):
    """The azimuth/elevation interval that holds every direction from origin into box.

    Parameters
    ----------
    origin : (3,) float, metres, world
    box : (2, 3) float, metres, world AABB (min corner, max corner)
    margin : float, radians, added on every side

    Returns
    -------
    (az_centre, az_half, el_lo, el_hi) : floats, radians; az_half >= pi means every azimuth
    (the origin is above or below the box, or inside it).
    """
    o = np.asarray(origin, dtype=np.float64)
    lo, hi = np.asarray(box, dtype=np.float64) - o
    # Horizontal distances from the origin to the box's footprint: nearest and farthest.
    near = np.hypot(np.clip(0.0, lo[0], hi[0]), np.clip(0.0, lo[1], hi[1]))
    far = np.hypot(max(abs(lo[0]), abs(hi[0])), max(abs(lo[1]), abs(hi[1])))
    el_hi = np.arctan2(hi[2], near if hi[2] > 0 else far)
    el_lo = np.arctan2(lo[2], near if lo[2] < 0 else far)
    if near == 0.0:
        return 0.0, np.pi, el_lo - margin, el_hi + margin
    # The footprint is a rectangle off the origin: its azimuths span those of its corners.
    cx = np.array([lo[0], hi[0], lo[0], hi[0]])
    cy = np.array([lo[1], lo[1], hi[1], hi[1]])
    centre = np.arctan2(0.5 * (lo[1] + hi[1]), 0.5 * (lo[0] + hi[0]))
    rel = _wrap(np.arctan2(cy, cx) - centre)
    az_lo, az_hi = rel.min(), rel.max()
    mid = centre + 0.5 * (az_lo + az_hi)
    return float(_wrap(mid)), float(0.5 * (az_hi - az_lo) + margin), float(el_lo - margin), \
        float(el_hi + margin)


# A box's 8 corners as (min or max) choices per axis: row k of (2, 3) box[_CORNERS[k], [0, 1, 2]].
_CORNERS = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(-1, 3)


class RoiSelector:
    """Picks the rays of a fixed direction set that point into target boxes.

    The directions' azimuths are sorted once, so a selection is two binary searches and an
    elevation test on the few rays in the azimuth interval.

    Parameters
    ----------
    directions : (R, 3) float, world (the sensor's rotation applied), any length
    """

    def __init__(self, directions):
        d = np.asarray(directions, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"directions must be (R, 3), got {d.shape}")
        az, el = _azimuth_elevation(d)
        self.order = np.argsort(az, kind="stable")
        self.az_sorted = az[self.order]
        self.el = el
        self.count = len(d)

    def select(self, origin, boxes, margin: float = np.radians(1.0), rotation=None) -> np.ndarray:
        """Indices (K,) int64, ascending, of the rays pointing into any box (plus margin).

        Parameters
        ----------
        origin : (3,) float, metres, world: the sensor's origin for these rays
        boxes : (B, 2, 3) or (2, 3) float, metres, world AABBs (min, max)
        margin : float, radians
        rotation : (3, 3) float or None, the selector directions' frame -> world (a sensor
            rotation); the boxes are then taken into that frame (the box around their
            rotated corners, which holds them)
        """
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, 3)
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        origin = np.asarray(origin, dtype=np.float64)
        if rotation is not None:
            r = np.asarray(rotation, dtype=np.float64)
            local = (boxes[:, _CORNERS, [0, 1, 2]] - origin) @ r  # (B, 8, 3) in the sensor frame
            boxes = np.stack([local.min(1), local.max(1)], axis=1)
            origin = np.zeros(3)
        picked = []
        for box in boxes:
            c, half, el_lo, el_hi = angular_box(origin, box, margin)
            if half >= np.pi:
                cand = self.order
            else:
                a, b = c - half, c + half
                spans = [(a, b)]
                if a < -np.pi:
                    spans = [(-np.pi, b), (a + 2 * np.pi, np.pi)]
                elif b > np.pi:
                    spans = [(a, np.pi), (-np.pi, b - 2 * np.pi)]
                cand = np.concatenate([
                    self.order[np.searchsorted(self.az_sorted, s, "left"):
                               np.searchsorted(self.az_sorted, e, "right")] for s, e in spans])
            el = self.el[cand]
            picked.append(cand[(el >= el_lo) & (el <= el_hi)])
        if not picked:
            return np.zeros(0, np.int64)
        if len(picked) == 1:  # one box: its rays are distinct already (a slice of a permutation)
            return np.sort(picked[0]).astype(np.int64)
        return np.unique(np.concatenate(picked)).astype(np.int64)


# Slack (radians) on a cone's half-angle: the sub-rays' float32 rounding (about 1e-7 rad)
# and the float64 test's own, with room to spare.
_CONE_SLACK = 1e-6


def cones_near_boxes(origin, directions, half_angle: float, boxes, unit: bool = False) -> np.ndarray:
    """Which beams (cones of ``half_angle`` around each direction) may meet any box.

    A beam is flagged when its cone meets both a box's circumscribed sphere and its angular
    box (:func:`angular_box`), each of which holds every direction into the box: a ray from
    the origin meets a sphere of radius rho at distance D > rho exactly when its angle to the
    centre is at most asin(rho / D); a cone of half-angle a around an axis at elevation e
    spans e +- a in elevation and +- asin(sin a / cos e) in azimuth. So an unflagged beam has
    no ray that can enter any box (a superset test, never a miss).

    origin : (3,) float, metres, world; directions : (K, 3) float, world, the beams' axes
    (unit to float32 rounding; ``unit``: already unit in float64, not normalised again);
    half_angle : radians >= 0; boxes : (B, 2, 3) or list of (2, 3) world AABBs.
    returns (K,) bool
    """
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must be (K, 3), got {d.shape}")
    if not half_angle >= 0:
        raise ValueError(f"half_angle must be >= 0, got {half_angle}")
    out = np.zeros(len(d), bool)
    o = np.asarray(origin, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 2, 3)
    if not len(d) or not len(boxes):
        return out
    if not unit:
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
    for lo, hi in boxes:
        if not np.all(lo <= hi):
            continue  # an empty mesh's box (inf, -inf): nothing to meet
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return np.ones(len(d), bool)
        v = 0.5 * (lo + hi) - o
        dist = float(np.linalg.norm(v))
        rho = 0.5 * float(np.linalg.norm(hi - lo))
        if dist <= rho * (1.0 + 1e-9) + 1e-9:
            return np.ones(len(d), bool)  # the origin is inside a sphere: every beam may
        limit = np.arcsin(rho / dist) + half_angle + _CONE_SLACK
        if limit >= np.pi:
            return np.ones(len(d), bool)
        cand = np.flatnonzero(~out & (d @ (v / dist) >= np.cos(limit)))
        if len(cand):
            out[cand[_cone_meets_angular_box(o, d[cand], half_angle, np.stack([lo, hi]))]] = True
    return out


def _cone_meets_angular_box(origin, d, half_angle: float, box) -> np.ndarray:
    """(K,) bool: whether the cone of half_angle around each unit axis d (K, 3) may meet the
    directions into box, judged by its azimuth and elevation intervals (padded by _CONE_SLACK)."""
    c, half, el_lo, el_hi = angular_box(origin, box)
    az, el = _azimuth_elevation(d)
    a = half_angle + _CONE_SLACK
    ok = (el >= el_lo - a) & (el <= el_hi + a)
    if half < np.pi:
        # A cap reaching a pole spans every azimuth; otherwise asin(sin a / cos e).
        reach = np.abs(el) + a
        span = np.where(reach < np.pi / 2,
                        np.arcsin(np.minimum(np.sin(a) / np.maximum(np.cos(el), 1e-300), 1.0)), np.pi)
        ok &= np.abs(_wrap(az - c)) <= half + span + _CONE_SLACK
    return ok
