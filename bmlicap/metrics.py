"""Pose metrics as the LiDAR mocap field computes them (REFERENCE.md section 2).

Inputs are metres (numpy arrays, or torch tensors which are detached and moved to the CPU);
outputs are in the units named by :data:`UNITS`: millimetres for position errors, millimetres
per frame squared for the acceleration error (LiDARCap's definition, no fps scaling), and a
fraction in [0, 1] for PCK.

- :func:`mpjpe`: mean joint error after subtracting the root (joint 0) from both.
- :func:`pa_mpjpe`: mean joint error after a similarity Procrustes alignment (scale, rotation,
  translation) of the prediction onto the ground truth.
- :func:`pve`: :func:`mpjpe` on mesh vertices, root-aligned by the *joints'* root when given,
  else by the vertices' mean.
- :func:`accel_error`: per frame and joint, the norm of the difference of second differences
  ``x[t-1] - 2 x[t] + x[t+1]`` of root-aligned prediction and ground truth; mean over joints.
  LiDARCap applies it to a whole test sequence, its windows' predictions laid end to end in
  frame order (``metric.output_metric`` on the flattened predictions), so the jumps where one
  window meets the next count: :func:`stitch_windows` builds those sequences, and
  ``bmlicap.evaluate`` reports that figure as ``accel`` and the one computed inside each window
  (no seams) as ``accel_window``.
- :func:`pck`: fraction of root-aligned joints within ``threshold * TORSO_LENGTH``.

Every per-frame function returns one value per frame (``(...,)``, or ``(..., T-2)`` for the
acceleration error); :func:`evaluate` averages them into the table the paper reports.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

__all__ = [
    "TORSO_LENGTH", "M_TO_MM", "UNITS", "procrustes_align", "mpjpe", "pa_mpjpe", "pve",
    "accel_error", "pck", "evaluate", "stitch_windows",
]

# LiDARCap's torso length in metres; PCK thresholds are fractions of it.
TORSO_LENGTH = 0.5127
M_TO_MM = 1000.0

UNITS: Mapping[str, str] = {
    "mpjpe": "mm", "pa_mpjpe": "mm", "pve": "mm", "accel": "mm/frame^2", "accel_si": "m/s^2",
    "accel_window": "mm/frame^2", "pck30": "fraction", "pck50": "fraction",
}


def _np(x, name: str, ndim_min: int) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < ndim_min or a.shape[-1] != 3:
        raise ValueError(f"{name} has shape {a.shape}, expected (..., K, 3) with at least {ndim_min} dims")
    return a


def _pair(pred, gt, ndim_min: int = 2) -> tuple[np.ndarray, np.ndarray]:
    p, g = _np(pred, "pred", ndim_min), _np(gt, "gt", ndim_min)
    if p.shape != g.shape:
        raise ValueError(f"pred has shape {p.shape} but gt has {g.shape}; expected equal shapes")
    return p, g


def _root_align(p: np.ndarray, g: np.ndarray, root: int | None) -> tuple[np.ndarray, np.ndarray]:
    if root is None:
        return p, g
    return p - p[..., root:root + 1, :], g - g[..., root:root + 1, :]


def procrustes_align(pred, gt) -> np.ndarray:
    """Similarity-align ``pred`` onto ``gt`` (least squares over scale, rotation, translation).

    Parameters
    ----------
    pred, gt : (..., K, 3) float, metres

    Returns
    -------
    (..., K, 3) float64: ``s R pred + t`` with the minimising proper rotation ``R`` (det +1).
    """
    p, g = _pair(pred, gt)
    mu_p, mu_g = p.mean(-2, keepdims=True), g.mean(-2, keepdims=True)
    x, y = p - mu_p, g - mu_g
    # H[..., i, j] = sum_k x[k, i] y[k, j]; R = V diag(1, 1, d) U^T maximises tr(R H)
    H = np.einsum("...ki,...kj->...ij", x, y)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)  # rank-deficient sets: any sign is a minimiser
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    var = (x * x).sum((-1, -2))
    scale = (S[..., 0] + S[..., 1] + d * S[..., 2]) / np.where(var > 0, var, 1.0)
    return scale[..., None, None] * np.einsum("...ij,...kj->...ki", R, x) + mu_g


def mpjpe(pred, gt, root: int | None = 0) -> np.ndarray:
    """Mean per-joint position error, root-aligned.

    Parameters
    ----------
    pred, gt : (..., K, 3) float, metres
    root : joint subtracted from both before comparing (0, the pelvis); None to skip alignment

    Returns
    -------
    (...,) float64 millimetres, one value per frame.
    """
    p, g = _root_align(*_pair(pred, gt), root)
    return np.linalg.norm(p - g, axis=-1).mean(-1) * M_TO_MM


def pa_mpjpe(pred, gt) -> np.ndarray:
    """(..., K, 3) metres -> (...,) millimetres: MPJPE after similarity Procrustes alignment."""
    p, g = _pair(pred, gt)
    return np.linalg.norm(procrustes_align(p, g) - g, axis=-1).mean(-1) * M_TO_MM


def pve(pred_verts, gt_verts, pred_joints=None, gt_joints=None, root: int = 0) -> np.ndarray:
    """Mean per-vertex position error (PVE / MPVPE), root-aligned.

    Parameters
    ----------
    pred_verts, gt_verts : (..., V, 3) float, metres
    pred_joints, gt_joints : (..., 24, 3) float metres, optional: when given, each mesh is
        aligned by its own root joint (the field's protocol); otherwise by its vertex mean.

    Returns
    -------
    (...,) float64 millimetres.
    """
    p, g = _pair(pred_verts, gt_verts)
    if (pred_joints is None) != (gt_joints is None):
        raise ValueError("pred_joints and gt_joints must be given together (or neither)")
    if pred_joints is not None:
        pj, gj = _pair(pred_joints, gt_joints)
        if pj.shape[:-2] != p.shape[:-2]:
            raise ValueError(f"pred_joints has leading shape {pj.shape[:-2]}, expected {p.shape[:-2]}")
        p = p - pj[..., root:root + 1, :]
        g = g - gj[..., root:root + 1, :]
    else:
        p = p - p.mean(-2, keepdims=True)
        g = g - g.mean(-2, keepdims=True)
    return np.linalg.norm(p - g, axis=-1).mean(-1) * M_TO_MM


def accel_error(pred, gt, valid=None, root: int | None = 0) -> np.ndarray:
    """Acceleration error (LiDARCap's): second differences per frame, in mm per frame squared.

    Parameters
    ----------
    pred, gt : (..., T, K, 3) float, metres, frames along axis -3 (T >= 3)
    valid : (..., T) bool, optional: frames to trust; a second difference that touches an
        invalid frame is NaN in the output (and skipped by :func:`evaluate`).
    root : joint subtracted per frame before differencing; None to skip

    Returns
    -------
    (..., T-2) float64 millimetres / frame^2; multiply by ``fps**2 / 1000`` for m/s^2.
    """
    p, g = _root_align(*_pair(pred, gt, 3), root)
    T = p.shape[-3]
    if T < 3:
        raise ValueError(f"pred has {T} frames along axis -3, expected at least 3 for an acceleration")
    acc = lambda x: x[..., :-2, :, :] - 2 * x[..., 1:-1, :, :] + x[..., 2:, :, :]  # noqa: E731
    err = np.linalg.norm(acc(p) - acc(g), axis=-1).mean(-1) * M_TO_MM  # (..., T-2)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != p.shape[:-2]:
            raise ValueError(f"valid has shape {v.shape}, expected {p.shape[:-2]}")
        ok = v[..., :-2] & v[..., 1:-1] & v[..., 2:]
        err = np.where(ok, err, np.nan)
    return err


def pck(pred, gt, threshold: float, root: int | None = 0) -> np.ndarray:
    """Percentage of correct keypoints as a fraction.

    Parameters
    ----------
    pred, gt : (..., K, 3) float, metres
    threshold : fraction of :data:`TORSO_LENGTH` (0.3 and 0.5 in the field's tables)

    Returns
    -------
    (...,) float64 in [0, 1]: per frame, the fraction of joints nearer than the threshold.
    """
    if not threshold > 0:
        raise ValueError(f"threshold is {threshold}, expected a positive fraction of the torso length")
    p, g = _root_align(*_pair(pred, gt), root)
    return (np.linalg.norm(p - g, axis=-1) < threshold * TORSO_LENGTH).mean(-1)


def evaluate(pred_joints, gt_joints, pred_verts=None, gt_verts=None, fps: float | None = None,
             valid=None) -> dict[str, float]:
    """The paper's metric table for a batch of windows or sequences.

    Parameters
    ----------
    pred_joints, gt_joints : (..., T, 24, 3) float, metres (T >= 3 for the acceleration error)
    pred_verts, gt_verts : (..., T, V, 3) float metres, optional (adds ``pve``)
    fps : frames per second, optional (adds ``accel_si``, the acceleration error in m/s^2)
    valid : (..., T) bool, optional: frames to score (positions) and to difference (accel)

    Returns
    -------
    dict of floats, keyed as :data:`UNITS` (which gives each one's unit).
    """
    pj, gj = _pair(pred_joints, gt_joints, 3)
    v = None if valid is None else np.asarray(valid, dtype=bool)
    if v is not None and v.shape != pj.shape[:-2]:
        raise ValueError(f"valid has shape {v.shape}, expected {pj.shape[:-2]}")

    def mean(x, mask):
        x = x if mask is None else x[mask]
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else float("nan")

    out = {
        "mpjpe": mean(mpjpe(pj, gj), v),
        "pa_mpjpe": mean(pa_mpjpe(pj, gj), v),
        "accel": mean(accel_error(pj, gj, valid=v), None),
        "pck30": mean(pck(pj, gj, 0.3), v),
        "pck50": mean(pck(pj, gj, 0.5), v),
    }
    if (pred_verts is None) != (gt_verts is None):
        raise ValueError("pred_verts and gt_verts must be given together (or neither)")
    if pred_verts is not None:
        out["pve"] = mean(pve(pred_verts, gt_verts, pj, gj), v)
    if fps is not None:
        if not fps > 0:
            raise ValueError(f"fps is {fps}, expected a positive frame rate")
        out["accel_si"] = out["accel"] / M_TO_MM * fps ** 2
    return out


def stitch_windows(x, sequence, start) -> dict[str, np.ndarray]:
    """Lay each sequence's windows end to end in frame order, as LiDARCap's evaluation does.

    Parameters
    ----------
    x : (W, T, ...) per-window arrays (e.g. joints in metres)
    sequence : (W,) the sequence each window belongs to
    start : (W,) int, each window's first frame in its sequence

    Returns
    -------
    dict sequence name -> (n_w * T, ...) array, that sequence's windows ordered by start.
    The windows of a sequence must tile its frames from their first start without gaps or
    overlaps (non-overlapping evaluation windows), else ValueError: a second difference across
    a gap or an overlap would not be an acceleration.
    """
    a = np.asarray(x.detach().cpu().numpy() if hasattr(x, "detach") else x)
    seq = np.asarray(sequence)
    st = np.asarray(start, np.int64).reshape(-1)
    if a.ndim < 2 or len(seq) != len(a) or len(st) != len(a):
        raise ValueError(f"x has shape {a.shape}, sequence {seq.shape}, start {st.shape}; expected (W, T, ...), "
                         "(W,), (W,)")
    T = a.shape[1]
    out = {}
    for name in dict.fromkeys(seq.tolist()):
        sel = np.flatnonzero(seq == name)
        sel = sel[np.argsort(st[sel], kind="stable")]
        if np.any(np.diff(st[sel]) != T):
            raise ValueError(f"sequence {name!r}: window starts {st[sel][:6].tolist()}... are not every {T} "
                             "frames; stitching needs non-overlapping, gap-free windows")
        out[name] = a[sel].reshape((-1,) + a.shape[2:])
    return out
