"""Dataset windows: every format read into one window record, fixed-size and normalised.

Flow: a reader (``bmlicap.readers``) gives a :class:`Sequence` (per-frame clouds of any size,
SMPL ground truth); :func:`with_joints` fills joints by forward kinematics where the file has
none; :func:`make_windows` cuts windows of ``T`` frames, fixes every frame to ``P`` points
(:func:`fix_point_count`) and normalises (:func:`normalise`) into :class:`Window` records;
:class:`WindowDataset` serves them as tensors, and :class:`MixedSampler` mixes several datasets
by ratio.

Normalisation. By default a window is centred on the centroid of its valid points (no ground
truth needed, so inference on new data does the same). ``normalise="trans"`` is the published
LiDARCap protocol, each frame minus its ground-truth ``trans``: a parity option only. Joints,
``trans`` and points all move by the same ``center``; orientations do not change.

Validity. ``mask[t, p]`` is True for a measured point and False for padding (repeats of measured
points when a frame has fewer than ``P``) and for placeholders (a frame with no points holds
``P`` copies of the window centre, all False). A frame is observed when any of its mask is True.
"""
from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass, replace
from typing import Iterator, Sequence as Seq

import numpy as np

from bmlicap.readers import (DatasetFormatError, Sequence, read_lidarcap_hdf5, read_lidarhuman26m_raw,
                             read_livehps_pickle, read_sloper4d)
from bmlicap.readers.base import require_finite
from simlidar.skeleton import NUM_JOINTS

__all__ = [
    "Sequence", "Window", "WindowConfig", "DatasetFormatError", "read", "dataset_in_folder", "with_joints",
    "fix_point_count", "normalise", "window_starts", "make_windows", "collate", "WindowDataset", "MixedSampler",
]

NORMALISATIONS = ("centroid", "trans", "none", "frame")
SAMPLINGS = ("random", "fps")


@dataclass(frozen=True)
class WindowConfig:
    """How sequences become windows.

    frames : T, frames per window (16 default, LiDARCap's; 32 the paper's longer variant)
    stride : frames between window starts; None for ``frames`` (non-overlapping, start ``T * i``)
    points : P, points per frame (512 LiDARCap, 256 LiveHPS)
    sampling : "random" (uniform without replacement) or "fps" (farthest-point) above P
    normalise : "centroid" (default), "trans" (published protocol, uses ground truth), "none",
        or "frame" (each frame minus the mean of its own measured points, LiveHPS's; a frame
        without points takes the window's centroid)
    """
    frames: int = 16
    stride: int | None = None
    points: int = 512
    sampling: str = "random"
    normalise: str = "centroid"

    def __post_init__(self):
        if self.frames < 1:
            raise ValueError(f"frames is {self.frames}, expected >= 1")
        if self.stride is not None and self.stride < 1:
            raise ValueError(f"stride is {self.stride}, expected >= 1 or None")
        if self.points < 1:
            raise ValueError(f"points is {self.points}, expected >= 1")
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"sampling is {self.sampling!r}, expected one of {SAMPLINGS}")
        if self.normalise not in NORMALISATIONS:
            raise ValueError(f"normalise is {self.normalise!r}, expected one of {NORMALISATIONS}")


@dataclass
class Window:
    """T frames of one sequence, fixed to P points, normalised.

    points : (T, P, 3) float32 metres, minus ``center``
    mask : (T, P) bool, True for measured points (see the module docstring)
    pose : (T, 24, 3) float32 axis-angle radians
    betas : (T, 10) float32
    trans : (T, 3) float32 metres, minus ``center``
    joints : (T, 24, 3) float32 metres, minus ``center``
    center : (T, 3) float32 metres: what was subtracted (add it back for the file's frame)
    fps : frames per second
    source, sequence : where it came from; start : its first frame in the sequence
    """
    points: np.ndarray
    mask: np.ndarray
    pose: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    joints: np.ndarray
    center: np.ndarray
    fps: float
    source: str
    sequence: str
    start: int

    @property
    def observed(self) -> np.ndarray:
        """(T,) bool: frames holding at least one measured point."""
        return self.mask.any(-1)

    def copy(self) -> "Window":
        return replace(self, **{k: getattr(self, k).copy() for k in
                                ("points", "mask", "pose", "betas", "trans", "joints", "center")})


# ----------------------------------------------------------------------------- reading

def read_many(paths, **kwargs) -> list[Sequence]:
    """:func:`read` of several files or folders, in order, with names unique across them.

    Names come from file stems, and every ``simlidar.generate`` output is a ``dataset.h5``, so two
    folders' sequences would share names (and be stitched together when scored by sequence); a
    name seen in an earlier path is prefixed with its own path.
    """
    out, seen = [], set()
    for path in paths:
        for s in read(path, **kwargs):
            if s.name in seen:
                s = replace(s, name=f"{path}:{s.name}")
            seen.add(s.name)
            out.append(s)
    return out


def read(path: str | os.PathLike, **kwargs) -> list[Sequence]:
    """Read any supported dataset file or folder into sequences.

    - ``*.hdf5`` / ``*.h5`` with root attribute ``format == "simlidar-dataset"``: the simulator's
      files, one sequence per row of their sequence table (``subject_only=`` keeps only the
      points labelled on the subject; see ``bmlicap.readers.simlidar``).
    - ``*.hdf5`` / ``*.h5`` with LiDARCap's keys: LiDARHuman26M as LiDARCap packs it, cut back
      into its captures at the packer's seams (``bmlicap.readers.lidarhuman26m.split_at_seams``).
    - a folder holding ``labels/3d/pose/<seq>/``: the raw LiDARHuman26M layout, every sequence
      (or ``seq=`` one); another folder holding one ``.h5`` file (``simlidar.generate --out``):
      that file (several are refused, naming them).

    NaN or inf in any sequence's pose, betas, trans or joints is refused (DatasetFormatError
    naming the file, sequence, key and first bad frame); points holding NaN or inf are dropped
    by the readers of real data (a sensor's missing returns), refused in simlidar files.
    - ``*_labels.pkl``, or a pickle whose top level is a dict with ``second_person``: SLOPER4D.
    - another pickle whose top level is a list of frame dicts: FreeMotion / NoiseMotion
      (``view=``, ``source=``).
    """
    seqs = _read_any(path, **kwargs)
    # Every format's ground truth must be finite: a NaN pose or translation would train NaN
    # weights (or stop forward kinematics with a LinAlgError) far from its cause.
    for s in seqs:
        where = f"{path}: sequence {s.name!r}"
        for key in ("pose", "betas", "trans", "joints"):
            if getattr(s, key) is not None:
                require_finite(where, key, getattr(s, key))
    return seqs


def dataset_in_folder(p: pathlib.Path) -> pathlib.Path | None:
    """The one ``.h5`` / ``.hdf5`` file of a folder such as ``simlidar.generate --out`` writes
    (None when it holds none; DatasetFormatError naming them when it holds several)."""
    found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in (".h5", ".hdf5"))
    if len(found) > 1:
        raise DatasetFormatError(f"{p}: a folder holding {len(found)} dataset files "
                                 f"({', '.join(f.name for f in found)}); name one of them")
    return found[0] if found else None


def _read_any(path, **kwargs) -> list[Sequence]:
    p = pathlib.Path(path)
    if p.is_dir():
        pose_root = p / "labels" / "3d" / "pose"
        if not pose_root.is_dir():
            one = dataset_in_folder(p)
            if one is not None:
                return _read_any(one, **kwargs)
            raise DatasetFormatError(f"{p}: a folder with neither a dataset file (.h5, as simlidar.generate "
                                     "writes) nor labels/3d/pose/<seq>/ (the raw LiDARHuman26M layout)")
        seqs = [kwargs["seq"]] if "seq" in kwargs else sorted(d.name for d in pose_root.iterdir() if d.is_dir())
        return [read_lidarhuman26m_raw(p, s) for s in seqs]
    if not p.exists():
        raise DatasetFormatError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix in (".hdf5", ".h5"):
        import h5py
        try:
            with h5py.File(p, "r") as f:
                keys = set(f.keys())
                attrs = dict(f.attrs)
        except (OSError, ValueError) as e:
            raise DatasetFormatError(f"{p}: not a readable HDF5 file ({e})") from e
        from bmlicap.readers.lidarhuman26m import is_lidarcap_hdf5
        from bmlicap.readers.simlidar import is_simlidar_hdf5, read_simlidar_hdf5
        # The simulator's files carry LiDARCap's keys too: its format marker is checked first, so
        # its sequence table splits the flat arrays instead of reading them as one capture.
        if is_simlidar_hdf5(attrs):
            return read_simlidar_hdf5(p, subject_only=kwargs.get("subject_only", False))
        if is_lidarcap_hdf5(keys):
            from bmlicap.readers.lidarhuman26m import split_at_seams
            return split_at_seams(read_lidarcap_hdf5(p))  # one sequence per capture, padding dropped
        raise DatasetFormatError(f"{p}: an HDF5 file neither marked format='simlidar-dataset' nor holding "
                                 f"LiDARCap's keys (has {sorted(keys)})")
    if suffix in (".pkl", ".pickle"):
        from bmlicap.readers.base import safe_pickle_load
        if p.name.endswith("_labels.pkl"):
            return [read_sloper4d(p)]
        top = safe_pickle_load(p)  # read twice for pickles of unknown kind: they are small next to the clouds
        if isinstance(top, dict) and "second_person" in top:
            return [read_sloper4d(p)]
        if isinstance(top, (list, tuple)):
            return read_livehps_pickle(p, view=kwargs.get("view", 1), source=kwargs.get("source", "freemotion"))
        raise DatasetFormatError(f"{p}: a pickle that is neither SLOPER4D labels nor a FreeMotion/NoiseMotion frame list")
    raise DatasetFormatError(f"{p}: unknown dataset file type {suffix!r} (expected .hdf5/.h5, .pkl, or a folder)")


def with_joints(seq: Sequence, body=None, chunk: int = 512) -> Sequence:
    """``seq`` with joints filled by forward kinematics (pose, betas, trans) where it has none.

    Uses ``body`` (a ``simlidar.body.Body``), else the default body. With the Anny-derived
    default body these joints are *that* body's, not SMPL's: point ``SMPL_MODEL_DIR`` at the
    licensed file to score against the datasets' own joints.
    """
    if seq.joints is not None:
        return seq
    if body is None:
        from simlidar.body import load_body
        body = load_body()
    n = len(seq)
    joints = np.zeros((n, NUM_JOINTS, 3), np.float32)
    for a in range(0, n, chunk):
        _, joints[a:a + chunk] = body.forward(seq.pose[a:a + chunk], seq.betas[a:a + chunk], seq.trans[a:a + chunk])
    return replace(seq, joints=joints)


# ----------------------------------------------------------------------------- per-frame points

def fix_point_count(points: np.ndarray, P: int, rng: np.random.Generator,
                    method: str = "random") -> tuple[np.ndarray, np.ndarray]:
    """One frame's cloud to exactly ``P`` points, by ``simlidar.crop.resample_indices``.

    Parameters
    ----------
    points : (n, 3) float metres; rows with NaN/inf are dropped first
    P : points wanted
    rng : the randomness (which points are kept, which repeated, where FPS starts)
    method : "random" or "fps" when there are more than P

    Returns
    -------
    points : (P, 3) float32: all n points then random repeats of them when n < P (zeros when
        n == 0), else P of them chosen by ``method``
    mask : (P,) bool: True for the measured points, False for repeats and placeholders
    """
    if method not in SAMPLINGS:
        raise ValueError(f"method is {method!r}, expected one of {SAMPLINGS}")
    if P < 1:
        raise ValueError(f"P is {P}, expected >= 1")
    p = np.asarray(points, np.float32).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    n = len(p)
    mask = np.zeros(P, bool)
    if n == 0:
        return np.zeros((P, 3), np.float32), mask
    mask[:min(n, P)] = True
    if n == P:  # nothing to resample (a full simlidar crop arrives so): kept as it is, no draw
        return p, mask
    from simlidar.crop import resample_indices
    return p[resample_indices(n, P, p, method, rng)], mask


def normalise(points: np.ndarray, mask: np.ndarray, trans: np.ndarray, mode: str = "centroid") -> np.ndarray:
    """The centre each frame of a window is moved by.

    Parameters
    ----------
    points : (..., 3) float metres, the window's points (any layout: (T, P, 3), or all raw
        points of the window stacked (M, 3)); mask : points.shape[:-1] bool, the measured ones
    trans : (T, 3) float metres
    mode : "centroid" (mean of the measured points; zeros when there are none),
        "trans" (each frame's ground-truth translation, the published protocol), "none", or
        "frame" (LiveHPS's: each frame's own measured centroid; points must be (T, P, 3))

    Returns
    -------
    (T, 3) float32 metres, to subtract from points, joints and trans.
    """
    T = np.asarray(trans).reshape(-1, 3).shape[0]
    if mode == "centroid":
        m = np.asarray(mask, bool)
        if m.shape != np.shape(points)[:-1]:
            raise ValueError(f"mask has shape {m.shape}, expected points' {np.shape(points)[:-1]}")
        c = np.asarray(points, np.float64)[m].mean(0) if m.any() else np.zeros(3)
        return np.broadcast_to(np.asarray(c, np.float32), (T, 3)).copy()
    if mode == "frame":  # (T, P, 3) points: each frame's own measured centroid, else the window's
        m = np.asarray(mask, bool)
        pts = np.asarray(points, np.float64)
        if pts.ndim != 3 or m.shape != pts.shape[:-1] or len(pts) != T:
            raise ValueError(f"mode 'frame' needs points (T, P, 3) and mask (T, P) for {T} frames, got "
                             f"{pts.shape} and {m.shape}")
        c = np.tile(normalise(pts, m, trans, "centroid")[:1], (T, 1)).astype(np.float64)
        for t in range(T):
            if m[t].any():
                c[t] = pts[t][m[t]].mean(0)
        return c.astype(np.float32)
    if mode == "trans":
        return np.asarray(trans, np.float32).reshape(T, 3).copy()
    if mode == "none":
        return np.zeros((T, 3), np.float32)
    raise ValueError(f"mode is {mode!r}, expected one of {NORMALISATIONS}")


# ----------------------------------------------------------------------------- windows

def window_starts(n: int, frames: int, stride: int | None = None) -> np.ndarray:
    """(W,) int64 first frames of the complete windows of ``frames`` in ``n`` frames."""
    step = frames if stride is None else stride
    if n < frames:
        return np.zeros(0, np.int64)
    return np.arange(0, n - frames + 1, step, dtype=np.int64)


def make_windows(seq: Sequence, cfg: WindowConfig = WindowConfig(), rng: np.random.Generator | None = None,
                 body=None) -> Iterator[Window]:
    """Cut ``seq`` into :class:`Window` records (complete windows only, in order).

    ``rng`` drives point sampling; None means ``default_rng(0)`` (a fixed, repeatable choice,
    fit for evaluation). Joints are filled by :func:`with_joints` (``body``) when missing.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    seq = with_joints(seq, body)
    T, P = cfg.frames, cfg.points
    for s in window_starts(len(seq), T, cfg.stride):
        fixed = [fix_point_count(seq.points[t], P, rng, cfg.sampling) for t in range(s, s + T)]
        pts = np.stack([f[0] for f in fixed])  # (T, P, 3)
        mask = np.stack([f[1] for f in fixed])  # (T, P)
        trans = seq.trans[s:s + T]
        # The centroid of every measured point, before sampling thins them: steadier than the
        # centroid of the P kept per frame, and the same one a streaming reader can compute.
        raw = np.concatenate([seq.points[t] for t in range(s, s + T)] + [np.zeros((0, 3), np.float32)])
        c = normalise(raw, np.ones(len(raw), bool), trans, "centroid" if cfg.normalise == "frame" else cfg.normalise)
        if cfg.normalise == "frame":  # LiveHPS centres each frame on its own points, before sampling
            for i, t in enumerate(range(s, s + T)):
                if len(seq.points[t]):
                    c[i] = np.asarray(seq.points[t], np.float64).mean(0)
        pts = pts - c[:, None]
        pts[~mask.any(-1)] = 0.0  # placeholders sit at the centre
        yield Window(points=pts.astype(np.float32), mask=mask, pose=seq.pose[s:s + T].copy(),
                     betas=seq.betas[s:s + T].copy(), trans=(trans - c).astype(np.float32),
                     joints=(seq.joints[s:s + T] - c[:, None]).astype(np.float32), center=c,
                     fps=float(seq.fps), source=seq.source, sequence=seq.name, start=int(s))


_TENSOR_FIELDS = ("points", "mask", "pose", "betas", "trans", "joints", "center")


def collate(windows: Seq[Window]) -> dict:
    """Stack windows into a batch of torch tensors: each array field gains a leading (B,)."""
    import torch

    batch = {k: torch.from_numpy(np.stack([getattr(w, k) for w in windows])) for k in _TENSOR_FIELDS}
    batch["fps"] = torch.tensor([w.fps for w in windows])
    batch["source"] = [w.source for w in windows]
    batch["sequence"] = [w.sequence for w in windows]
    batch["start"] = torch.tensor([w.start for w in windows])
    return batch


class WindowDataset:
    """Windows of several sequences, indexable, with optional augmentation.

    Parameters
    ----------
    sequences : the sequences (joints filled on construction)
    cfg : how to cut them
    augment : a callable ``(Window, rng) -> Window`` (``bmlicap.augment.Augment``), or None
    seed : item ``i`` draws from ``default_rng((seed, epoch, i))``, so an item is repeatable
        for a given epoch (``set_epoch``) and independent of the worker that loads it
    """

    def __init__(self, sequences: Seq[Sequence], cfg: WindowConfig = WindowConfig(), augment=None,
                 seed: int = 0, body=None):
        self.cfg, self.augment, self.seed, self.epoch = cfg, augment, int(seed), 0
        self.sequences = [with_joints(s, body) for s in sequences]
        self.index = [(i, int(s)) for i, q in enumerate(self.sequences)
                      for s in window_starts(len(q), cfg.frames, cfg.stride)]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.index)

    def window(self, i: int) -> Window:
        if not 0 <= i < len(self.index):
            raise IndexError(f"window {i} out of range for {len(self.index)} windows")
        q, s = self.index[i]
        seq = self.sequences[q]
        T = self.cfg.frames
        part = replace(seq, pose=seq.pose[s:s + T], betas=seq.betas[s:s + T], trans=seq.trans[s:s + T],
                       points=seq.points[s:s + T], joints=seq.joints[s:s + T], extras={})
        rng = np.random.default_rng((self.seed, self.epoch, i))
        w = next(make_windows(part, replace(self.cfg, stride=None), rng))
        w.start = s
        return self.augment(w, rng) if self.augment is not None else w

    def __getitem__(self, i: int) -> dict:
        return collate([self.window(i)])


class MixedSampler:
    """Indices into a concatenation of datasets, drawn so each dataset supplies its ratio.

    Parameters
    ----------
    lengths : windows in each dataset
    ratios : relative weights (normalised), one per dataset
    num_samples : indices per epoch
    seed : epoch ``e`` draws from ``default_rng((seed, e))``

    Each draw picks a dataset by ratio, then one of its windows uniformly; indices are offsets
    into the datasets laid end to end (``torch.utils.data.ConcatDataset`` order).
    """

    def __init__(self, lengths: Seq[int], ratios: Seq[float], num_samples: int, seed: int = 0):
        if len(lengths) != len(ratios) or not lengths:
            raise ValueError(f"lengths ({len(lengths)}) and ratios ({len(ratios)}) must be equal and non-empty")
        r = np.asarray(ratios, float)
        if (r < 0).any() or r.sum() <= 0:
            raise ValueError(f"ratios are {list(ratios)}, expected non-negative with a positive sum")
        if any(n <= 0 for n, w in zip(lengths, r) if w > 0):
            raise ValueError(f"lengths are {list(lengths)}: a dataset with a positive ratio has no windows")
        self.lengths, self.p = list(map(int, lengths)), r / r.sum()
        self.offsets = np.concatenate(([0], np.cumsum(self.lengths)[:-1]))
        self.num_samples, self.seed, self.epoch = int(num_samples), int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self):
        rng = np.random.default_rng((self.seed, self.epoch))
        which = rng.choice(len(self.lengths), self.num_samples, p=self.p)
        sizes = np.asarray(self.lengths)[which]
        local = (rng.random(self.num_samples) * sizes).astype(np.int64)
        return iter((self.offsets[which] + local).tolist())
