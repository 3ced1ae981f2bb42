"""FreeMotion and NoiseMotion, as LiveHPS packs them: a pickle holding a list of per-frame dicts.

Each dict: ``motion_id``, ``pc`` or ``pc_1`` / ``pc_2`` / ``pc_3`` (three views, (n, 3) each),
``T_1`` .. ``T_3`` (the body translation seen from each view, (3,)), ``gt`` (72) SMPL pose and
``shape`` (10). Consecutive frames with the same ``motion_id`` form a sequence. NoiseMotion
(SURREAL motions with ShapeNet noise objects) is packed into the same keys.

LiveHPS rotates views 2 and 3 by fixed matrices for its own multi-view training; a view's raw
points and ``T_k`` are consistent with ``gt`` as stored, so this reader applies no rotation.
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


def read_livehps_pickle(path: str | os.PathLike, view: int = 1, source: str = "freemotion") -> list[Sequence]:
    """Read a FreeMotion / NoiseMotion pickle into one :class:`Sequence` per motion.

    Parameters
    ----------
    path : the pickle (a list of per-frame dicts)
    view : which LiDAR view, 1, 2 or 3 (``pc`` stands for view 1 in single-view files)
    source : recorded in each sequence ("freemotion" or "noisemotion")
    """
    if view not in (1, 2, 3):
        raise ValueError(f"view is {view!r}, expected 1, 2 or 3")
    path = pathlib.Path(path)
    data = safe_pickle_load(path)
    if not isinstance(data, (list, tuple)) or not data:
        raise DatasetFormatError(f"{path}: top level is {type(data).__name__} of length "
                                 f"{len(data) if hasattr(data, '__len__') else '?'}, expected a non-empty list of frame dicts")
    groups: list[tuple[str, list[dict]]] = []
    for i, fr in enumerate(data):
        if not isinstance(fr, dict) or "motion_id" not in fr:
            raise DatasetFormatError(f"{path}: frame {i} is not a dict with motion_id")
        mid = str(fr["motion_id"])
        if not groups or groups[-1][0] != mid:
            groups.append((mid, []))
        groups[-1][1].append(fr)
    seen: dict[str, int] = {}
    out = []
    for mid, frames in groups:
        try:
            pose = np.stack([np.asarray(f["gt"], np.float32).reshape(72) for f in frames])
            shape = np.stack([np.asarray(f.get("shape", np.zeros(10)), np.float32).reshape(-1) for f in frames])
            trans = np.stack([np.asarray(f.get(f"T_{view}", np.zeros(3)), np.float32).reshape(3) for f in frames])
            points = [clean_points(_cloud(f, view)) for f in frames]
        except (KeyError, ValueError, TypeError) as e:
            raise DatasetFormatError(f"{path}: motion {mid!r}: malformed frame ({type(e).__name__}: {e}); "
                                     "expected gt (72), shape (10), T_k (3), pc / pc_k (n, 3)") from e
        k = seen.get(mid, 0)
        seen[mid] = k + 1
        name = mid if k == 0 else f"{mid}#{k}"
        out.append(Sequence(name, source, FPS, pose, shape, trans, points))
    return out
