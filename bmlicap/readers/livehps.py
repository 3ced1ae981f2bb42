"""FreeMotion and NoiseMotion, as LiveHPS packs them: a pickle holding a list of per-frame dicts.

Each dict: ``motion_id``, ``pc`` or ``pc_1`` / ``pc_2`` / ``pc_3`` (three views, (n, 3) each),
``T_1`` .. ``T_3`` (3,), ``gt`` (72) SMPL pose and ``shape`` (10). Consecutive frames with the
same ``motion_id`` form a sequence. NoiseMotion's only published packer writes no
``motion_id`` (the whole list is then one sequence, named after the file) and a ``gt`` of
shape (3, 72), one pose per view (row ``k - 1`` for view ``k``).

``T_k`` is the pelvis position in view k, not SMPL's translation: LiveHPS's test
(``test.py``) compares the points minus the predicted T with a mesh whose root joint was
subtracted, and places joints as root-aligned joints plus T. This reader keeps that: the
pelvis (joint 0) of ``Sequence.joints`` is ``T_k``, ``Sequence.trans`` is the SMPL translation
that puts it there for the body used (``T_k`` minus the body's posed pelvis without
translation), and ``extras["pelvis"]`` holds ``T_k``. Reading ``T_k`` as SMPL's translation
would put every joint off by the pelvis offset (8 cm for the default body).

LiveHPS rotates views 2 and 3 by fixed matrices (points, ``T_k`` and the global orientation
together) for its own multi-view training; that is one rigid motion of all three, so a
view's raw points and ``T_k`` stay consistent with ``gt`` and this reader applies none.
Frame rate: 10 Hz (*unverified*).
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

from bmlicap.readers.base import DatasetFormatError, Sequence, clean_points, safe_pickle_load

__all__ = ["read_livehps_pickle", "FPS"]

FPS = 10.0  # unverified


def _cloud(frame: dict, view: int):
    for k in (f"pc_{view}", "pc") if view == 1 else (f"pc_{view}",):
        if k in frame:
            return frame[k]
    raise KeyError(f"pc_{view}" + (" or pc" if view == 1 else ""))


def _pose(frame: dict, view: int) -> np.ndarray:
    g = np.asarray(frame["gt"], np.float32)
    if g.size == 3 * 72:  # NoiseMotion's packer: one pose per view
        return g.reshape(3, 72)[view - 1]
    return g.reshape(72)


def read_livehps_pickle(path: str | os.PathLike, view: int = 1, source: str = "freemotion",
                        body=None) -> list[Sequence]:
    """Read a FreeMotion / NoiseMotion pickle into one :class:`Sequence` per motion.

    Parameters
    ----------
    path : the pickle (a list of per-frame dicts)
    view : which LiDAR view, 1, 2 or 3 (``pc`` stands for view 1 in single-view files)
    source : recorded in each sequence ("freemotion" or "noisemotion")
    body : a ``simlidar.body.Body`` placing the joints (default ``load_body()``)
    """
    if view not in (1, 2, 3):
        raise ValueError(f"view is {view!r}, expected 1, 2 or 3")
    path = pathlib.Path(path)
    data = safe_pickle_load(path)
    if not isinstance(data, (list, tuple)) or not data:
        raise DatasetFormatError(f"{path}: top level is {type(data).__name__} of length "
                                 f"{len(data) if hasattr(data, '__len__') else '?'}, expected a non-empty list of frame dicts")
    if any(not isinstance(fr, dict) for fr in data):
        raise DatasetFormatError(f"{path}: frame {next(i for i, fr in enumerate(data) if not isinstance(fr, dict))} "
                                 "is not a dict")
    with_id = [("motion_id" in fr) for fr in data]
    if any(with_id) and not all(with_id):
        raise DatasetFormatError(f"{path}: frame {with_id.index(False)} has no motion_id but others do")
    groups: list[tuple[str, list[dict]]] = []
    for fr in data:
        mid = str(fr["motion_id"]) if with_id[0] else path.stem
        if not groups or groups[-1][0] != mid:
            groups.append((mid, []))
        groups[-1][1].append(fr)
    if body is None:
        from simlidar.body import load_body
        body = load_body()
    seen: dict[str, int] = {}
    out = []
    for mid, frames in groups:
        try:
            pose = np.stack([_pose(f, view) for f in frames])
            shape = np.stack([np.asarray(f.get("shape", np.zeros(10)), np.float32).reshape(-1) for f in frames])
            pelvis = np.stack([np.asarray(f.get(f"T_{view}", np.zeros(3)), np.float32).reshape(3) for f in frames])
            points = [clean_points(_cloud(f, view)) for f in frames]
        except (KeyError, ValueError, TypeError) as e:
            raise DatasetFormatError(f"{path}: motion {mid!r}: malformed frame ({type(e).__name__}: {e}); "
                                     "expected gt (72) or (3, 72), shape (10), T_k (3), pc / pc_k (n, 3)") from e
        k = seen.get(mid, 0)
        seen[mid] = k + 1
        name = mid if k == 0 else f"{mid}#{k}"
        seq = Sequence(name, source, FPS, pose, shape, pelvis, points)
        # T is the pelvis: the SMPL translation is T minus where the body puts its pelvis untranslated
        _, j0 = body.forward(seq.pose, seq.betas)
        j0 = np.asarray(j0, np.float32)
        trans = pelvis - j0[:, 0]
        out.append(Sequence(name, source, FPS, seq.pose, seq.betas, trans, points, j0 + trans[:, None],
                            {"pelvis": pelvis}))
    return out
