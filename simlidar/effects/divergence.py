"""Beam divergence: sub-rays over a beam's footprint, and the echoes they make combined into
the one return a pulsed receiver reports (with its loop-over-echoes reference twin)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from simlidar.effects.config import RETURN_MODES, SUBRAY_PATTERNS, check_choice, check_number


def subray_directions(directions: np.ndarray, divergence, n_sub: int,
                      pattern: str = "ring", rng: np.random.Generator | None = None) -> np.ndarray:
    """Sub-rays spread over each beam's footprint, an ellipse oriented per beam.

    directions : (R, 3) unit vectors
    divergence : radians, the full beam angle: a number (a circular beam) or (horizontal,
        vertical), the full angles along the beam's horizontal axis u (d x z: the azimuth
        direction) and its vertical axis v (d x u: toward elevation); sub-rays lie within
        the half-angles. Near the vertical (|d_z| >= 0.9) u is d x x instead.
    n_sub : sub-rays per beam, S
    pattern : "ring": sub-ray 0 on the axis, the other S - 1 evenly around the ellipse at the
        half-angles; "jitter": all S uniform over the ellipse (needs ``rng``)
    returns : (R, S, 3) float32 unit vectors; with S = 1 and "ring", the input directions
    """
    check_choice("subray_directions", "pattern", pattern, SUBRAY_PATTERNS)
    check_number("subray_directions", "n_sub", n_sub, 1, integer=True)
    axes = (divergence, divergence) if np.ndim(divergence) == 0 else tuple(divergence)
    if len(axes) != 2:
        raise ValueError(f"subray_directions.divergence = {divergence!r}: expected a number or "
                         "(horizontal, vertical)")
    for a in axes:
        check_number("subray_directions", "divergence", a, 0.0, 0.5)
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions has shape {d.shape}: expected (R, 3)")
    n_rays = d.shape[0]
    half_u, half_v = 0.5 * float(axes[0]), 0.5 * float(axes[1])
    if (half_u == 0.0 and half_v == 0.0) or (pattern == "ring" and n_sub == 1):
        # Off: the central ray itself, bit for bit.
        return np.repeat(np.asarray(directions, dtype=np.float32)[:, None, :], n_sub, axis=1)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)  # float32 inputs are unit to ~1e-7 only
    # An orthonormal frame (d, u, v) per beam: u = d x z, or d x x where d is near vertical.
    near_z = np.abs(d[:, 2]) >= 0.9
    u = np.where(near_z[:, None], np.stack([np.zeros(n_rays), d[:, 2], -d[:, 1]], axis=1),
                 np.stack([d[:, 1], -d[:, 0], np.zeros(n_rays)], axis=1))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(d, u)
    basis = np.stack([d, u, v], axis=1)  # (R, 3 axes, 3 xyz)
    if pattern == "ring":
        k = np.zeros(n_sub)
        k[1:] = 1.0
        phi = 2.0 * np.pi * np.arange(n_sub) / max(n_sub - 1, 1)
        a_u, a_v = half_u * k * np.cos(phi), half_v * k * np.sin(phi)  # (S,) angles
        coef = _angles_to_coef(a_u, a_v)  # (S, 3 axes)
        out = np.matmul(coef, basis)  # (S, 3) @ (R, 3, 3) -> (R, S, 3)
    else:
        if rng is None:
            raise ValueError("subray_directions: pattern 'jitter' needs rng, a numpy Generator")
        # sqrt: uniform over the ellipse's area, not crowded at its centre
        rad = np.sqrt(rng.random((n_rays, n_sub)))
        phi = 2.0 * np.pi * rng.random((n_rays, n_sub))
        coef = _angles_to_coef(half_u * rad * np.cos(phi), half_v * rad * np.sin(phi))
        out = np.matmul(coef, basis)  # (R, S, 3) @ (R, 3, 3) -> (R, S, 3)
    return out.astype(np.float32)  # (R, S, 3)


def _angles_to_coef(a_u: np.ndarray, a_v: np.ndarray) -> np.ndarray:
    """Angular offsets (...) along u and v -> (..., 3) unit coefficients on (d, u, v).

    The offset's angle from the axis is |(a_u, a_v)| and its direction (a_u, a_v) / |.|,
    so a circle of radius alpha is the cone of half-angle alpha exactly.
    """
    alpha = np.hypot(a_u, a_v)
    k = np.sinc(alpha / np.pi)  # sin(alpha) / alpha, finite at 0
    return np.stack([np.cos(alpha), k * a_u, k * a_v], axis=-1)


class CombinedReturns(NamedTuple):
    """One return per beam (R beams).

    range : (R,) float64 metres, inf where no sub-ray hit
    intensity : (R,) float64, the echo's energy: sum of weight * intensity over its sub-rays
    coverage : (R,) float64, the echo's share of the beam (sum of its sub-rays' weights)
    subray : (R,) int64, the echo's strongest sub-ray (its ids are the beam's), -1 if none
    mixed : (R,) bool, the echo blends depths spread over more than edge_threshold
    n_echoes : (R,) int64, separable echoes in the beam
    ids : tuple of (R, ...) arrays, each input id array at ``subray`` (-1 / nan / False if none)
    """

    range: np.ndarray
    intensity: np.ndarray
    coverage: np.ndarray
    subray: np.ndarray
    mixed: np.ndarray
    n_echoes: np.ndarray
    ids: tuple


def take_subray(values: np.ndarray, subray: np.ndarray) -> np.ndarray:
    """values : (R, S, ...) at subray : (R,) -> (R, ...); where subray < 0, -1 for integers,
    nan for floats, False for booleans."""
    values = np.asarray(values)
    idx = np.clip(subray, 0, None)
    out = values[np.arange(values.shape[0]), idx]
    missing = np.asarray(subray) < 0
    if missing.any():
        fill = (False if values.dtype == bool else
                np.nan if np.issubdtype(values.dtype, np.floating) else -1)
        out = out.copy()
        out[missing] = fill
    return out


def combine_returns(ranges: np.ndarray, intensities: np.ndarray, *ids: np.ndarray,
                    mode: str = "strongest", mixed_pixel: bool = True,
                    range_resolution: float = 0.5, edge_threshold: float = 0.02,
                    weights: np.ndarray | None = None) -> CombinedReturns:
    """One return per beam from its sub-rays, as a pulsed receiver would report it.

    The beam's sub-returns, sorted by range, split into echoes wherever consecutive ranges
    differ by more than ``range_resolution``. An echo's energy is the sum of its sub-rays'
    ``weight * intensity`` (if all are zero, the weights alone rank it). Its range is the
    energy-weighted mean range when ``mixed_pixel`` (the mixed pixel of a silhouette edge:
    between the depths, weighted by their energy shares), otherwise the range of its
    strongest sub-ray. ``mode`` picks the beam's echo: "first" (nearest), "last" (farthest),
    "strongest" (most energy; ties go to the nearer). A flat surface's sub-rays stay one echo
    and barely move; only an edge (depth spread > edge_threshold) is flagged ``mixed``.

    ranges : (R, S) metres, non-finite or <= 0 where a sub-ray missed
    intensities : (R, S) >= 0 (from compute_intensity)
    ids : any (R, S, ...) arrays to carry (geom, instance, part, normal, incidence...)
    weights : (S,) energy share of each sub-ray (normalised here); None = equal
    returns : CombinedReturns
    """
    r, inten, w = _combine_inputs(ranges, intensities, ids, weights, mode)
    n_beams, n_sub = r.shape
    e_raw = np.clip(inten, 0.0, None)
    if not (np.isfinite(e_raw.sum()) and np.isfinite(w).all()):
        # Outside the contract (intensities >= 0, finite): the reference's nan propagation.
        return _combine_returns_reference(ranges, intensities, *ids, mode=mode,
                                          mixed_pixel=mixed_pixel,
                                          range_resolution=range_resolution,
                                          edge_threshold=edge_threshold, weights=weights)
    if n_sub == 1:
        return _combine_single(r[:, 0], e_raw[:, 0], ids, float(w[0]), mixed_pixel,
                               edge_threshold)
    # Whole-array work in (S, R) layout, so that reductions over a beam's few sub-rays are
    # adds of whole rows, and a fixed number of numpy calls whatever R and S: no loop over
    # sub-rays or echoes, no per-beam reduction call (argmax or cumsum along a short axis
    # costs one per beam). Every floating-point sum adds an echo's members one after another,
    # nearest first, as _combine_returns_reference's numpy sums do for S < 8: the same
    # numbers, not merely close ones (from S = 8 numpy adds the reference's pairwise, which
    # moves last bits; the slow loop in the tests adds in this order too).
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r > 0)
    r_inf = np.where(valid, r, np.inf)
    order = np.argsort(r_inf, axis=1, kind="stable")  # (R, S): nearest first, misses last
    cols = np.arange(n_beams)
    src = (order + (cols * n_sub)[:, None]).ravel()  # flat (R, S) index, sorted
    # (S, R) sorted ranges, inf for the misses (last)
    r_s = np.ascontiguousarray(r_inf.ravel().take(src).reshape(n_beams, n_sub).T)
    valid_s = r_s < np.inf
    uniform = bool(np.all(w == w[0]))  # equal weights (the default): no gather
    w_s = w[0] if uniform else w.take(order.T)
    e_s = np.ascontiguousarray(e_raw.ravel().take(src).reshape(n_beams, n_sub).T) * w_s
    start = np.empty((n_sub, n_beams), dtype=bool)  # an echo starts here
    start[0] = True
    with np.errstate(invalid="ignore"):
        np.greater(r_s[1:] - r_s[:-1], range_resolution, out=start[1:])
    # Echo label of each sorted sub-return, 0 = nearest: the cumulative sum of the starts as
    # a small lower-triangular product. The misses (after the last valid sub-return, where
    # inf - finite > resolution) run as one extra label, n_echoes, which is < S.
    small = np.int8 if n_sub < 127 else np.intp
    label = np.einsum("ij,jr->ir", np.tri(n_sub, dtype=small), start.astype(small, copy=False)
                      if small is not np.int8 else start.view(np.int8))
    label -= 1
    n_echoes = np.count_nonzero(start & valid_s, axis=0)
    has = n_echoes > 0
    rev = np.arange(n_sub, 0, -1, dtype=small)[:, None]  # S - slot

    def first(hit):  # (S, R) bool -> (R,) the first True slot, S where none
        return n_sub - np.multiply(hit, rev, dtype=small).max(axis=0, initial=0).astype(np.intp)

    if mode == "first":
        pick = 0
    elif mode == "last":
        pick = n_echoes - 1
    else:
        # Energy of every echo, one bincount over (echo, beam) ids: it adds each echo's
        # members nearest first, like the reference's masked sums.
        flat = np.multiply(label, n_beams, dtype=np.intp)
        flat += cols
        flat = flat.ravel()
        is_echo = np.arange(n_sub)[:, None] < n_echoes  # (S, R) echo slots
        key = np.bincount(flat, e_s.ravel(), n_sub * n_beams).reshape(n_sub, n_beams)
        key *= is_echo  # drops the misses' run (all finite: exact)
        lit = key.sum(axis=0) > 0
        if not lit[n_echoes > 1].all():
            # With no intensities at all, the widest footprint; only matters with 2+ echoes.
            w_all = np.broadcast_to(w_s, (n_sub, n_beams)).ravel()
            cover = np.bincount(flat, w_all, n_sub * n_beams).reshape(n_sub, n_beams)
            key = np.where(lit, key, cover * is_echo)
        # Most energy, ties to the nearer echo (keys are >= 0, non-echo slots 0).
        pick = first((key == key.max(axis=0, initial=0.0)) & is_echo)

    # Everything else only for the picked echo of each beam.
    m = (label == pick) & valid_s  # (S, R) its sub-returns
    e_m = e_s * m
    energy = e_m.sum(axis=0)  # 0 where the beam has no echo
    if uniform:  # k equal weights, added one after another as the reference does
        cover = np.zeros(n_sub + 1)
        np.cumsum(np.full(n_sub, w[0]), out=cover[1:])
        cover = cover.take(np.count_nonzero(m, axis=0))
    else:
        w_m = w_s * m
        cover = w_m.sum(axis=0)
    # Where an echo's intensities are all zero (intensity off), its footprint weighs.
    lit = energy > 0
    if np.array_equal(lit, has):  # every echo lit (beams without one have m all False)
        wt = e_m  # >= 0, 0 off the echo
    else:
        wt = np.where(lit, e_m, w_m if not uniform else w_s * m)
    # Its strongest sub-return; the first maximum, the nearest sub-ray, on ties. Flat
    # indices are taken with mode="clip": out of range (slot S) only where the beam has none.
    dom = first((wt == wt.max(axis=0, initial=0.0)) & m)
    if mixed_pixel:
        tot = np.where(lit, energy, cover)
        r_fin = np.minimum(r_s, np.finfo(np.float64).max)  # finite: 0 * r_fin = 0 at misses
        value = (wt * r_fin).sum(axis=0) / np.where(tot > 0, tot, 1.0)
        near = r_s.ravel().take(first(m) * n_beams + cols, mode="clip")
        far = r_s.ravel().take(((n_sub - 1) - first(m[::-1])) * n_beams + cols, mode="clip")
        with np.errstate(invalid="ignore"):
            out_mixed = has & (far - near > edge_threshold)
    else:
        value = r_s.ravel().take(dom * n_beams + cols, mode="clip")
        out_mixed = np.zeros(n_beams, dtype=bool)
    out_sub = np.where(has, order.ravel().take(cols * n_sub + dom, mode="clip"), -1)
    return CombinedReturns(np.where(has, value, np.inf), energy, cover, out_sub, out_mixed,
                           n_echoes.astype(np.int64), _take_subrays(ids, out_sub, has))


def _combine_single(r: np.ndarray, inten: np.ndarray, ids: tuple, w: float, mixed_pixel: bool,
                    edge_threshold: float) -> CombinedReturns:
    """combine_returns for one sub-ray per beam (S = 1): each hit is its own echo."""
    with np.errstate(invalid="ignore"):
        has = np.isfinite(r) & (r > 0)
    energy = np.clip(inten, 0.0, None) * w
    if mixed_pixel:  # the same arithmetic as the mean of a one-member echo, to the bit
        wt = np.where(energy > 0, energy, w)
        with np.errstate(invalid="ignore", over="ignore"):
            value = (wt * np.where(has, r, 0.0)) / np.where(wt > 0, wt, 1.0)
    else:
        value = r
    n_echoes = has.astype(np.int64)
    sub = n_echoes - 1  # 0 where hit, -1 where not
    return CombinedReturns(np.where(has, value, np.inf), np.where(has, energy, 0.0),
                           np.where(has, w, 0.0), sub, has & mixed_pixel & (0.0 > edge_threshold),
                           n_echoes, _take_subrays(ids, sub, has))


def _take_subrays(ids: tuple, subray: np.ndarray, has: np.ndarray) -> tuple:
    """take_subray for each id array, with one flat index shared by all of them."""
    if not ids:
        return ()
    n_beams, n_sub = np.shape(ids[0])[:2]
    flat = np.arange(n_beams) * n_sub + np.maximum(subray, 0)
    missing = np.flatnonzero(~has)
    out = []
    for a in ids:
        a = np.asarray(a)
        got = a.reshape((n_beams * n_sub,) + a.shape[2:]).take(flat, axis=0)
        if len(missing):
            kind = a.dtype.kind
            got[missing] = False if kind == "b" else np.nan if kind == "f" else -1
        out.append(got)
    return tuple(out)


def _combine_inputs(ranges, intensities, ids, weights, mode):
    """Checked inputs of combine_returns: ranges and intensities (R, S) float64, weights (S,)
    normalised; ValueError naming the argument otherwise."""
    check_choice("combine_returns", "mode", mode, RETURN_MODES)
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"ranges has shape {r.shape}: expected (R, S)")
    n_beams, n_sub = r.shape
    inten = np.asarray(intensities, dtype=np.float64)
    if inten.shape != r.shape:
        raise ValueError(f"intensities has shape {inten.shape}: expected {r.shape} like ranges")
    for i, a in enumerate(ids):
        if np.shape(a)[:2] != r.shape:
            raise ValueError(f"ids[{i}] has shape {np.shape(a)}: expected ({n_beams}, {n_sub}, ...)")
    w = np.full(n_sub, 1.0 / n_sub) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (n_sub,) or not np.all(w >= 0) or w.sum() <= 0:
        raise ValueError(f"weights = {weights!r}: expected ({n_sub},) non-negative, not all zero")
    return r, inten, w / w.sum()


def _combine_returns_reference(ranges: np.ndarray, intensities: np.ndarray, *ids: np.ndarray,
                               mode: str = "strongest", mixed_pixel: bool = True,
                               range_resolution: float = 0.5, edge_threshold: float = 0.02,
                               weights: np.ndarray | None = None) -> CombinedReturns:
    """The earlier implementation of ``combine_returns``, a loop over echoes, kept as the
    reference twin that tests and benchmarks/effects_bench.py compare the fast one with."""
    r, inten, w = _combine_inputs(ranges, intensities, ids, weights, mode)
    n_beams, n_sub = r.shape

    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r > 0)
    order = np.argsort(np.where(valid, r, np.inf), axis=1, kind="stable")  # (R, S)
    # Work in (S, R) layout: reductions over the few sub-rays become whole-row adds.
    order_t = np.ascontiguousarray(order.T)  # (S, R)
    r_s = np.take_along_axis(np.where(valid, r, np.inf), order, axis=1).T  # nearest first
    valid_s = np.take_along_axis(valid, order, axis=1).T  # valid ones first in each beam
    w_s = w[order_t]
    e_s = np.take_along_axis(np.clip(inten, 0.0, None), order, axis=1).T * w_s
    with np.errstate(invalid="ignore"):
        gap = np.diff(r_s, axis=0) > range_resolution
    # Echo label of each sorted sub-return, 0 = nearest echo; S marks a miss.
    label = np.cumsum(np.concatenate([np.ones((1, n_beams), bool), gap], axis=0), axis=0) - 1
    label = np.where(valid_s, label, n_sub)
    n_echoes = np.max(np.where(valid_s, label, -1), axis=0) + 1  # labels run 0..n-1
    r_fin = np.where(valid_s, r_s, 0.0)

    # Per echo k (at most S of them): energy, coverage, range, depth spread, strongest sub-ray.
    energy = np.zeros((n_sub, n_beams))
    cover = np.zeros((n_sub, n_beams))
    e_range = np.full((n_sub, n_beams), np.inf)
    spread = np.zeros((n_sub, n_beams))
    dom = np.zeros((n_sub, n_beams), dtype=np.int64)  # sorted position of the strongest
    cols = np.arange(n_beams)
    for k in range(int(n_echoes.max(initial=0))):
        # Most beams hold one echo: later echoes only visit the beams that have them.
        c = slice(None) if k == 0 else np.flatnonzero(n_echoes > k)
        m = label[:, c] == k  # (S, C)
        e_k, w_k, r_k = e_s[:, c] * m, w_s[:, c] * m, r_fin[:, c]
        energy[k, c] = e_k.sum(axis=0)
        cover[k, c] = w_k.sum(axis=0)
        # Where an echo's intensities are all zero (intensity off), its footprint weighs.
        wt = np.where(energy[k, c] > 0, e_k, w_k)
        # argmax takes the first maximum, the nearest sub-ray, on ties.
        dom[k, c] = np.argmax(np.where(m, wt, -1.0), axis=0)
        if mixed_pixel:
            tot = wt.sum(axis=0)
            value = (wt * r_k).sum(axis=0) / np.where(tot > 0, tot, 1.0)
        else:
            value = np.take_along_axis(r_k, dom[k, c][None], axis=0)[0]
        any_k = k < n_echoes[c]
        e_range[k, c] = np.where(any_k, value, np.inf)
        near = np.min(np.where(m, r_k, np.inf), axis=0)
        far = np.max(np.where(m, r_k, -np.inf), axis=0)
        spread[k, c] = np.where(any_k, far - near, 0.0)

    has = n_echoes > 0
    if mode == "first":
        pick = np.zeros(n_beams, dtype=np.int64)
    elif mode == "last":
        pick = np.maximum(n_echoes - 1, 0)
    else:
        # Most energy; with no intensities at all, the widest footprint. Ties: the nearer.
        key = np.where(energy.sum(axis=0) > 0, energy, cover)
        pick = np.argmax(np.where(np.arange(n_sub)[:, None] < n_echoes, key, -1.0), axis=0)
    out_r = np.where(has, e_range[pick, cols], np.inf)
    out_i = np.where(has, energy[pick, cols], 0.0)
    out_c = np.where(has, cover[pick, cols], 0.0)
    out_sub = np.where(has, order_t[dom[pick, cols], cols], -1)
    out_mixed = has & mixed_pixel & (spread[pick, cols] > edge_threshold)
    return CombinedReturns(out_r, out_i, out_c, out_sub.astype(np.int64), out_mixed,
                           n_echoes.astype(np.int64),
                           tuple(take_subray(a, out_sub) for a in ids))

