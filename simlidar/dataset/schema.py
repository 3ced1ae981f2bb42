"""The dataset file's schema: its keys, shapes, dtypes, attributes and rules, the errors, the
config hash and the shard arithmetic (the package doc, ``simlidar.dataset``, shows writing and
reading).

On-disk layout (P = points per crop, default 512; S = sequences; M = all sweep points)
-------------------------------------------------------------------------------------

=============================  ============  ========  =============================================
key                            shape         dtype     meaning
=============================  ============  ========  =============================================
``pose``                       (N, 72)       float32   SMPL axis-angle, root in the sensor frame
``shape``                      (N, 10)       float32   SMPL betas
``trans``                      (N, 3)        float32   smplx translation, sensor frame, metres
``full_joints``                (N, 24, 3)    float32   sensor-frame joints minus ``trans``
``point_clouds``               (N, P, 3)     float32   subject crop resampled to P points, metres; the
                                                       first ``points_num`` rows are real (below)
``points_num``                 (N,)          int32     min(P, real crop points), LiDARCap's; 0 = hidden
``crop_points_num``            (N,)          int32     real crop points before resampling (>= points_num;
                                                       more than P: the resampler kept P of them)
``body_label``                 (N, P)        uint8     1 where the crop point lies on the subject
``boundary_label``             (N, P)        uint8     a copy of ``body_label`` (LiDARCap's loader needs it)
``body_part``                  (N, P)        int8      SMPL part (0..23) of the point, -1 off the body
``visible_share``              (N,)          float32   share of the body surface seen, [0, 1]
``joint_visibility``           (N, 24)       float32   seen share of each SMPL part's surface, [0, 1]
``sensor_rotation``            (N, 3, 3)     float32   sensor -> world rotation
``sensor_origin``              (N, 3)        float32   sensor origin in the world, metres
``timestamp``                  (N,)          float64   seconds since the sequence start (mid-sweep)
``frame_index``                (N,)          int32     frame number inside its sequence
``sequence_index``             (N,)          int32     global sequence index of the frame
``sequences/index``            (S,)          int32     global sequence index (ascending)
``sequences/start``            (S,)          int64     first frame of the sequence in the flat arrays
``sequences/length``           (S,)          int64     frames of the sequence
``sequences/fps``              (S,)          float64   frame rate, Hz
``sequences/seed``             (S,)          int64     seed of the sequence's random generator
``sequences/scene``            (S,)          str       scene name (UTF-8, variable length)
``sequences/sensor``           (S,)          str       sensor name
``sequences/motion``           (S,)          str       motion name
``scans/offsets``              (N + 1,)      int64     frame i's sweep is rows offsets[i]:offsets[i+1]
``scans/points``               (M, 3)        float32   every returned point of the sweep, sensor frame
``scans/range``                (M,)          float32   measured range, metres
``scans/intensity``            (M,)          float32   [0, 1]
``scans/ring``                 (M,)          int16     beam index
``scans/time_offset``          (M,)          float32   seconds after the sweep start
``scans/instance``             (M,)          int32     simlidar.labels instance id (subject 1)
``scans/semantic``             (M,)          int16     simlidar.labels.Semantic
``scans/part``                 (M,)          int16     SMPL part, -1 off people
=============================  ============  ========  =============================================

The ``scans`` group exists only when full sweeps were asked for. Root attributes:
``format`` ("simlidar-dataset"), ``format_version`` (1), ``generator_version``, ``config``
(the whole configuration as JSON), ``config_hash`` (sha256 of the configuration without its
``shard`` key, with seed, points, full_scans and generator version), ``seed`` (run seed),
``shard`` ("K/N"; a merge of shards K1, K2.. of N writes "K1,K2/N", of all of them "0/1"),
``points`` (P), ``full_scans`` (bool).

LiDARCap compatibility. LiDARCap's loader (``datasets/lidarcap_dataset.py``) cuts the flat
arrays into windows of 16 from row 0, asserts 512 points per frame, and reads
``boundary_label`` unconditionally. So the writer stores each sequence padded to a multiple
of ``pad_to`` rows (root attribute, 16; LiDARCap's packer pads the same way) with copies of its
last frame: no window of 16 from row 0 spans two sequences. Padding rows lie between
``start + length`` and the next sequence's ``start``; the table, ``sequence``, ``windows`` and
the bmlicap reader never return them, ``len(ds)`` does not count them (``ds.rows`` does:
``array``, ``frame`` and ``full_scan`` index flat rows), and their sweeps are empty. ``boundary_label``
is written from ``body_label`` (LiDARCap's public code does not say what its own marks; with
``use_boundary`` off it only multiplies the points into an unused ``human_boundary``). A file
with ``--points`` other than 512 fails that loader's assertion. ``full_joints`` use the
sequence's betas by default; ``DatasetWriter(full_joints_betas="zero")`` stores zero-beta
joints instead (what LiDARCap's packer and loss assume), recorded in the root attribute
``full_joints_betas`` ("file" or "zero"; absent means "file"). Files written before padding
(no ``pad_to``) read as ``pad_to`` 1.

Real points. The first ``points_num`` rows of a frame's ``point_clouds`` (with their
``body_label`` and ``body_part``) are real, distinct crop points; when ``points_num`` < P the
rows after them are copies of those rows (LiDARCap's repeat fix-up, never zeros), so
``point_clouds[i, :points_num[i]]`` is the frame's cloud. The writer refuses frames that break
this (``simlidar.crop.resample_indices`` makes it). When the crop held more than P points
(``crop_points_num`` > P) the resampler kept P and the file holds no more: generating again with
``--points`` of at least ``crop_points_num`` gives the same sweeps and keeps them all (see
``simlidar.crop``). ``crop_points_num`` is new in generator 0.2.0; files without it read it as
``points_num`` (what they can tell), and readers that do not know the key ignore it.

A wholly hidden frame (``points_num`` 0) is kept with the placeholder crop: ``point_clouds``
all zeros, ``body_label`` 0, ``body_part`` -1 (the writer checks this; ``placeholder_crop``
builds it). Floats are stored as float32 except times (float64).
"""
from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

FORMAT = "simlidar-dataset"
FORMAT_VERSION = 1
NUM_JOINTS = 24
DEFAULT_POINTS = 512

# Per-frame arrays: name -> (shape after the frame axis, "P" = points per crop; dtype).
FRAME_KEYS: dict[str, tuple[tuple, np.dtype]] = {
    "pose": ((72,), np.dtype(np.float32)),
    "shape": ((10,), np.dtype(np.float32)),
    "trans": ((3,), np.dtype(np.float32)),
    "full_joints": ((NUM_JOINTS, 3), np.dtype(np.float32)),
    "point_clouds": (("P", 3), np.dtype(np.float32)),
    "points_num": ((), np.dtype(np.int32)),
    "crop_points_num": ((), np.dtype(np.int32)),
    "body_label": (("P",), np.dtype(np.uint8)),
    "body_part": (("P",), np.dtype(np.int8)),
    "visible_share": ((), np.dtype(np.float32)),
    "joint_visibility": ((NUM_JOINTS,), np.dtype(np.float32)),
    "sensor_rotation": ((3, 3), np.dtype(np.float32)),
    "sensor_origin": ((3,), np.dtype(np.float32)),
    "timestamp": ((), np.dtype(np.float64)),
    "frame_index": ((), np.dtype(np.int32)),
    "sequence_index": ((), np.dtype(np.int32)),
}
# Keys older files may lack: name -> the key whose rows stand in for them when read.
OPTIONAL_FRAME_KEYS = {"crop_points_num": "points_num"}
# The keys LiDARCap's own loaders read.
LIDARCAP_KEYS = ("pose", "shape", "trans", "full_joints", "point_clouds", "points_num", "boundary_label")
# LiDARCap's window length: every sequence's rows are padded to a multiple of it.
LIDARCAP_SEQLEN = 16
FULL_JOINTS_BETAS = ("file", "zero")

# Per-point arrays of a full sweep: name -> (shape after the point axis, dtype).
SCAN_KEYS: dict[str, tuple[tuple, np.dtype]] = {
    "points": ((3,), np.dtype(np.float32)),
    "range": ((), np.dtype(np.float32)),
    "intensity": ((), np.dtype(np.float32)),
    "ring": ((), np.dtype(np.int16)),
    "time_offset": ((), np.dtype(np.float32)),
    "instance": ((), np.dtype(np.int32)),
    "semantic": ((), np.dtype(np.int16)),
    "part": ((), np.dtype(np.int16)),
}


class DatasetError(ValueError):
    """A dataset file or a writer argument is wrong; the message names the file or argument."""


class DiskFullError(DatasetError):
    """The disk filled up while writing; ``kept`` finished sequence parts stay for a resume."""

    def __init__(self, message: str, kept: int = 0):
        super().__init__(message)
        self.kept = kept


@dataclass(frozen=True)
class SequenceInfo:
    """One sequence's row of the ``sequences`` table.

    index : global sequence index (the one shards split on)
    scene, sensor, motion : names; fps : Hz; seed : seed of the sequence's generator
    start, length : its frames are rows start:start+length of the flat arrays (the reader
        fills them; the writer ignores them)
    """

    index: int
    scene: str
    sensor: str
    motion: str
    fps: float
    seed: int
    start: int = 0
    length: int = 0


# ----------------------------------------------------------------------------- small helpers

def parse_shard(text: str) -> tuple[int, int]:
    """"K/N" -> (K, N) with 0 <= K < N; ValueError naming the text otherwise."""
    try:
        k_text, n_text = str(text).split("/")
        k, n = int(k_text), int(n_text)
    except ValueError:
        raise ValueError(f"shard: got {text!r}, expected 'K/N' with integers 0 <= K < N") from None
    if n < 1 or not 0 <= k < n:
        raise ValueError(f"shard: got {text!r}, expected 'K/N' with integers 0 <= K < N")
    return k, n


def _check_shard(shard) -> tuple[int, int]:
    if isinstance(shard, str):
        return parse_shard(shard)
    try:
        k, n = (int(v) for v in shard)
    except (TypeError, ValueError):
        raise ValueError(f"shard: got {shard!r}, expected (K, N) or 'K/N' with 0 <= K < N") from None
    if n < 1 or not 0 <= k < n:
        raise ValueError(f"shard: got {shard!r}, expected (K, N) or 'K/N' with 0 <= K < N")
    return k, n


def shard_indices(num_sequences: int, shard: tuple[int, int] = (0, 1)) -> list[int]:
    """The sequence indices a shard (K, N) owns: those in range(num_sequences) with i % N == K."""
    k, n = _check_shard(shard)
    if int(num_sequences) < 0:
        raise ValueError(f"num_sequences: got {num_sequences}, expected >= 0")
    return list(range(k, int(num_sequences), n))


def default_path(out_dir: str | os.PathLike, shard: tuple[int, int] = (0, 1)) -> Path:
    """``out_dir/dataset.h5`` for N == 1, else ``out_dir/shard-K-of-N.h5``."""
    k, n = _check_shard(shard)
    return Path(out_dir) / ("dataset.h5" if n == 1 else f"shard-{k}-of-{n}.h5")


def _jsonable(value, where="config"):
    """Plain JSON types from dataclasses, numpy values, paths, tuples, sets and enums."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        out = {}
        for key, v in value.items():
            if not isinstance(key, str):
                raise DatasetError(f"{where}: key {key!r} is a {type(key).__name__}, expected str")
            out[key] = _jsonable(v, f"{where}.{key}")
        return out
    if isinstance(value, enum.Enum):
        return _jsonable(value.value, where)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, (set, frozenset)):
        return sorted(_jsonable(v, where) for v in value)
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), where)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise DatasetError(f"{where}: a {type(value).__name__} is not JSON-serialisable; expected "
                       "dicts, lists, numbers, strings, paths or numpy values")


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def config_hash(config: Mapping, *, seed: int, points: int, full_scans: bool,
                generator_version: str) -> str:
    """sha256 hex of everything that decides a file's content; the config's top-level
    ``shard`` key is left out so that shards of one run share the hash."""
    cfg = {k: v for k, v in _jsonable(config).items() if k != "shard"}
    blob = {"config": cfg, "seed": int(seed), "points": int(points),
            "full_scans": bool(full_scans), "generator_version": str(generator_version),
            "format_version": FORMAT_VERSION}
    return hashlib.sha256(_canonical(blob).encode()).hexdigest()


def placeholder_crop(points: int = DEFAULT_POINTS) -> dict[str, np.ndarray]:
    """The crop of a wholly hidden frame: point_clouds (P, 3) zeros, body_label (P,) 0,
    body_part (P,) -1, points_num 0."""
    return {"point_clouds": np.zeros((points, 3), np.float32),
            "body_label": np.zeros(points, np.uint8),
            "body_part": np.full(points, -1, np.int8),
            "points_num": np.int32(0)}


def stack_frames(frames: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """A list of T per-frame dicts -> one dict of (T, ...) arrays (same keys)."""
    if len(frames) == 0:
        raise ValueError("frames: got an empty list, expected at least one frame dict")
    keys = set(frames[0])
    for i, f in enumerate(frames):
        if set(f) != keys:
            raise ValueError(f"frames[{i}]: keys {sorted(set(f) ^ keys)} differ from frames[0]'s")
    return {k: np.stack([np.asarray(f[k]) for f in frames]) for k in frames[0]}


def _tail(spec: tuple, points: int) -> tuple:
    return tuple(points if d == "P" else d for d in spec)


_TABLE_KEYS = ("index", "start", "length", "fps", "seed", "scene", "sensor", "motion")
