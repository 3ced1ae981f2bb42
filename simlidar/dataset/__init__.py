"""The dataset file: simulated LiDAR scan sequences in LiDARCap's HDF5 layout, plus extras.

One HDF5 file holds the frames of many sequences, stored flat as LiDARCap does (N = all frames
of all sequences, in sequence order), so code written for LiDARHuman26M reads the standard keys
unchanged. Everything is in the sensor frame (x forward, y left, z up), metres, seconds,
radians. ``full_joints`` are the SMPL joints of pose and shape *without* the translation, so
``point_clouds - trans`` lines up with them; the sensor-frame joints are ``full_joints + trans``.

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

Writing (atomic, resumable, sharded)
------------------------------------
>>> w = DatasetWriter("data/street/dataset.h5", config=cfg_dict, seed=7, points=512,
...                   shard=(0, 1), full_scans=False, resume=True)
>>> for k in shard_indices(num_sequences, w.shard):
...     if k in w.done:                       # already written by an interrupted run
...         continue
...     w.write_sequence(SequenceInfo(k, "street", "vlp16", "walk", 10.0, seed_k), frames)
>>> final_path = w.finalize(expected=shard_indices(num_sequences, w.shard))

Each finished sequence is written atomically as its own part, ``<dir>/.<name>.parts/
seq-<index>.h5`` (through ``simlidar.atomic.atomic_path``), carrying the config hash. ``finalize``
copies the parts in sequence order into the temporary ``<dir>/.<name>.tmp-<pid>.h5``, renames it
onto the final name and removes the parts folder. Nothing half-written ever has the final name,
and an existing final file (``overwrite=True``) is replaced only by the complete new one. A
resume refuses parts of another configuration, naming the options that differ, rather than
throwing finished work away.

``frames`` maps every name of ``FRAME_KEYS`` to an array with T leading rows (``stack_frames``
turns a list of per-frame dicts into that); ``frame_index`` defaults to ``arange(T)`` and
``sequence_index`` to ``info.index``. ``scans`` (with ``full_scans=True`` only) is a list of T
mappings (or objects with those attributes, e.g. ``simlidar.capture.Scan``) holding the
``SCAN_KEYS`` arrays of one sweep each (M_i rows).

Shards: ``--shard K/N`` means the sequences with ``index % N == K`` (``shard_indices``); each
shard writes its own file (``default_path(out_dir, (K, N))`` -> ``shard-K-of-N.h5``, or
``dataset.h5`` when N == 1); ``merge(paths, out)`` joins them ordered by sequence index.

Reading
-------
>>> ds = open_dataset("data/street/dataset.h5")   # DatasetError naming the file if bad
>>> len(ds), ds.sequences[0].motion, ds.config["fps"]
>>> ds.frame(0)["point_clouds"].shape              # (P, 3)
>>> ds.sequence(0)["pose"].shape                   # (T, 72)
>>> for start, stop in ds.windows(16, 16): ...     # windows never straddle two sequences

Command line::

    python -m simlidar.dataset info FILE [--json]
    python -m simlidar.dataset merge OUT IN [IN ...] [--overwrite]
    python -m simlidar.dataset export FILE --sequence K --out DIR [--format ply|pcd]
                                      [--source crop|scan] [--ascii]
"""
from __future__ import annotations

import argparse
import errno
import hashlib
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from simlidar.atomic import atomic_path, sweep_temporaries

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


def _is_disk_full(e: Exception) -> bool:
    # h5py reports a failed write as OSError whose errno is often unset but whose text holds
    # the C library's message
    return getattr(e, "errno", None) in (errno.ENOSPC, errno.EDQUOT) or "No space left on device" in str(e) \
        or "Disk quota exceeded" in str(e)


def _check_free_space(path: Path, need: int, kept: int | None = None) -> None:
    """Refuse to start a big HDF5 write that cannot fit: HDF5 meeting a full disk mid-file
    floods stderr and can crash the interpreter, so it is better never to let it."""
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return
    if free < need + (1 << 20):
        tail = f", {kept} parts kept, rerun with --resume" if kept is not None else ""
        raise DiskFullError(f"{path}: no space left on device (needs about {need / 2**20:.1f} MiB, "
                            f"{free / 2**20:.1f} MiB free){tail}", kept or 0)


def _write_error(path: Path, what: str, e: OSError, kept: int | None = None,
                 dataset: Path | None = None) -> DatasetError:
    """The one-line error of a failed write of ``path``; a full disk names the ``dataset`` being
    made and how many finished parts are kept for a resume."""
    if _is_disk_full(e):
        tail = f", {kept} parts kept, rerun with --resume" if kept is not None else ""
        return DiskFullError(f"{dataset or path}: no space left on device{tail}", kept or 0)
    return DatasetError(f"{path}: {what} ({e})")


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
    import dataclasses
    import enum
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


def _package_version() -> str:
    try:
        from importlib.metadata import version
        return version("simlidar-bmlicap")
    except Exception:  # not installed: still write a file, say so
        return "unknown"


def _tail(spec: tuple, points: int) -> tuple:
    return tuple(points if d == "P" else d for d in spec)


def _cast(name: str, value, tail: tuple, dtype: np.dtype, rows: int | None, where: str
          ) -> np.ndarray:
    """Check shape (rows, *tail) and convert to dtype without silent wrapping or NaNs."""
    a = np.asarray(value)
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail or (rows is not None and len(a) != rows):
        want = ("T" if rows is None else str(rows),) + tuple(str(d) for d in tail)
        raise DatasetError(f"{where}: {name} has shape {a.shape}, expected ({', '.join(want)})")
    if a.dtype.kind not in "biuf":
        raise DatasetError(f"{where}: {name} has dtype {a.dtype}, expected numbers ({dtype})")
    if dtype.kind == "f":
        out = a.astype(dtype)
        if a.dtype.kind == "f" and not np.isfinite(out).all():
            raise DatasetError(f"{where}: {name} holds NaN or inf values, expected finite numbers")
        return out
    if a.dtype.kind == "f":
        if not np.array_equal(a, np.round(a)):
            raise DatasetError(f"{where}: {name} holds non-integer values, expected {dtype}")
    if a.size:
        info = np.iinfo(dtype)
        lo, hi = a.min(), a.max()
        if lo < info.min or hi > info.max:
            raise DatasetError(f"{where}: {name} spans [{lo}, {hi}], expected values in "
                               f"[{info.min}, {info.max}] ({dtype})")
    return a.astype(dtype)


# ----------------------------------------------------------------------------- writing

class _MemorySource:
    """One sequence held in memory, as write_sequence validated it."""

    def __init__(self, info: SequenceInfo, frames: dict, scans: dict | None, offsets):
        self.info, self.frames, self.scans, self.offsets = info, frames, scans, offsets

    def __len__(self):
        return len(self.frames["timestamp"])

    def frame_array(self, name):
        return self.frames[name]

    def scan_array(self, name):
        return self.scans[name]


class _FileSource:
    """Sequence ``pos`` of an open Dataset, read slice by slice."""

    def __init__(self, ds: "Dataset", pos: int):
        self.ds, self.info = ds, ds.sequences[pos]
        a, b = self.info.start, self.info.start + self.info.length
        self._rows = slice(a, b)
        if ds.has_full_scans:
            off = ds._read("scans/offsets", slice(a, b + 1)).astype(np.int64)
            self._points = slice(int(off[0]), int(off[-1]))
            self.offsets = off - off[0]
        else:
            self.offsets = None

    def __len__(self):
        return self.info.length

    def frame_array(self, name):
        return self.ds._read(name, self._rows)

    def scan_array(self, name):
        return self.ds._read(f"scans/{name}", self._points)


def _create(group, name: str, shape: tuple, dtype, compression: str | None):
    kw = {}
    if compression and all(shape):
        # ~256 KiB chunks along the row axis so one frame or one sweep reads few chunks
        row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * np.dtype(dtype).itemsize
        rows = int(min(shape[0], max(1, (1 << 18) // max(row_bytes, 1))))
        kw = {"chunks": (rows,) + tuple(shape[1:]), "compression": compression, "shuffle": True}
        if compression == "gzip":
            kw["compression_opts"] = 1  # level 1: most of the gain, little of the time
    return group.create_dataset(name, shape=shape, dtype=dtype, **kw)


def _padded(length: int, multiple: int) -> int:
    """Rows a sequence of ``length`` frames takes in the flat arrays (a multiple of ``multiple``)."""
    return -(-int(length) // int(multiple)) * int(multiple)


def _write_file(tmp: Path, attrs: dict, sources: list, points: int, full_scans: bool,
                compression: str | None, in_memory: bool = False) -> None:
    """Write sources (ordered) into a new file tmp: flat arrays, table, sweeps, attributes.

    ``in_memory`` builds the HDF5 image in memory and writes it with one plain write, so a full
    disk is a clean OSError: HDF5 meeting ENOSPC itself floods stderr from its destructors and
    can crash the interpreter at exit (seen on a full tmpfs).
    """
    import h5py
    if in_memory:
        with h5py.File(str(tmp), "w", libver="earliest", driver="core", backing_store=False) as f:
            _fill_file(f, attrs, sources, points, full_scans, compression)
            f.flush()
            image = f.id.get_file_image()
        with open(tmp, "wb") as fh:
            fh.write(image)
        return
    with h5py.File(tmp, "w", libver="earliest") as f:
        _fill_file(f, attrs, sources, points, full_scans, compression)


def _fill_file(f, attrs: dict, sources: list, points: int, full_scans: bool, compression: str | None) -> None:
    """Flat arrays (each sequence padded to a multiple of ``LIDARCAP_SEQLEN`` rows with copies of
    its last frame, so no LiDARCap window spans two sequences), table, sweeps, attributes."""
    import h5py
    lengths = [len(s) for s in sources]
    rows = [_padded(k, LIDARCAP_SEQLEN) for k in lengths]
    n = int(sum(rows))
    starts = np.concatenate([[0], np.cumsum(rows, dtype=np.int64)])[:-1].astype(np.int64)
    for key, value in attrs.items():
        f.attrs[key] = value
    f.attrs["pad_to"] = LIDARCAP_SEQLEN
    for name, (spec, dtype) in FRAME_KEYS.items():
        dset = _create(f, name, (n,) + _tail(spec, points), dtype, compression)
        boundary = (_create(f, "boundary_label", (n,) + _tail(spec, points), dtype, compression)
                    if name == "body_label" else None)
        for s, a, r in zip(sources, starts, rows):
            if len(s):
                v = s.frame_array(name)
                v = np.concatenate([v, np.repeat(v[-1:], r - len(v), 0)])
                dset[a:a + r] = v
                if boundary is not None:
                    boundary[a:a + r] = v
    g = f.create_group("sequences")
    infos = [s.info for s in sources]
    g.create_dataset("index", data=np.array([i.index for i in infos], np.int32).reshape(-1))
    g.create_dataset("start", data=starts.reshape(-1))
    g.create_dataset("length", data=np.array(lengths, np.int64).reshape(-1))
    g.create_dataset("fps", data=np.array([i.fps for i in infos], np.float64).reshape(-1))
    g.create_dataset("seed", data=np.array([i.seed for i in infos], np.int64).reshape(-1))
    for field in ("scene", "sensor", "motion"):
        g.create_dataset(field, data=np.array([getattr(i, field) for i in infos], dtype=object),
                         dtype=h5py.string_dtype())
    if full_scans:
        s_counts = [int(s.offsets[-1]) for s in sources]
        m = int(sum(s_counts))
        sg = f.create_group("scans")
        offsets = [np.zeros(1, np.int64)]
        base = 0
        for s, c, r in zip(sources, s_counts, rows):
            offsets.append(s.offsets[1:] + base)
            offsets.append(np.full(r - len(s), base + c, np.int64))  # padding rows: empty sweeps
            base += c
        sg.create_dataset("offsets", data=np.concatenate(offsets))
        for name, (spec, dtype) in SCAN_KEYS.items():
            dset = _create(sg, name, (m,) + spec, dtype, compression)
            base = 0
            for s, c in zip(sources, s_counts):
                if c:
                    dset[base:base + c] = s.scan_array(name)
                base += c


class DatasetWriter:
    """Writes one dataset file atomically, one sequence part at a time (see the module doc).

    Parameters
    ----------
    path : the final file
    config : the whole configuration (a dict or dataclass; JSON-serialisable after
        numpy/Path/tuple/enum conversion)
    seed : the run seed
    points : P, points per crop
    shard : (K, N) or "K/N", this file's shard
    full_scans : whether ``write_sequence`` receives and stores full sweeps
    generator_version : recorded in the file; defaults to the installed package's version
    overwrite : replace an existing final file (only once the new one is complete), and
        discard an unfinished run's parts unless ``resume``
    resume : keep the parts of an unfinished run; ``done`` says which sequence indices they
        hold. Parts of another configuration are refused (DatasetError naming the options
        that differ), damaged ones are dropped and made again
    compression : h5py filter of the final file ("gzip", "lzf" or None); parts are raw

    One writer per final file at a time: the parts folder is its own.

    Attributes
    ----------
    path, parts_dir : Path; config : dict (as stored); config_hash : str; shard : (K, N)
    done : set[int], sequence indices already written as parts
    discarded : list[Path], parts dropped on resume (other config or shard, unreadable)
    """

    def __init__(self, path, *, config: Mapping, seed: int, points: int = DEFAULT_POINTS,
                 shard: tuple[int, int] = (0, 1), full_scans: bool = False,
                 generator_version: str | None = None, overwrite: bool = False,
                 resume: bool = False, compression: str | None = "gzip", full_joints_betas: str = "file"):
        self.path = Path(path)
        if full_joints_betas not in FULL_JOINTS_BETAS:
            raise DatasetError(f"full_joints_betas: got {full_joints_betas!r}, expected one of {FULL_JOINTS_BETAS}")
        self.full_joints_betas = full_joints_betas
        self.parts_dir = self.path.parent / f".{self.path.name}.parts"
        if int(points) < 1:
            raise DatasetError(f"points: got {points}, expected a positive number of crop points")
        if not 0 <= int(seed) < 2 ** 63:
            raise DatasetError(f"seed: got {seed}, expected an integer in [0, 2**63)")
        if compression not in (None, "gzip", "lzf"):
            raise DatasetError(f"compression: got {compression!r}, expected 'gzip', 'lzf' or None")
        self.points, self.seed, self.full_scans = int(points), int(seed), bool(full_scans)
        self.shard = _check_shard(shard)
        self.compression = compression
        self.config = _jsonable(config)
        self.generator_version = generator_version or _package_version()
        # zero-beta joints make other files than the same config with real ones: hash them apart
        hashed = self.config if full_joints_betas == "file" else {"config": self.config, "full_joints_betas": "zero"}
        self.config_hash = config_hash(hashed, seed=self.seed, points=self.points,
                                       full_scans=self.full_scans,
                                       generator_version=self.generator_version)
        self.overwrite = bool(overwrite)
        self.done: set[int] = set()
        self.discarded: list[Path] = []
        self._finalized = False

        if self.path.is_dir():
            raise DatasetError(f"{self.path}: is a folder, expected the path of a .h5 file")
        if self.path.exists() and not overwrite:
            raise DatasetError(f"{self.path}: already exists; pass overwrite=True (--overwrite) "
                               "to replace it")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise DatasetError(f"{self.path.parent}: cannot create the output folder ({e.strerror})"
                               ) from None
        if not os.access(self.path.parent, os.W_OK | os.X_OK):
            raise DatasetError(f"{self.path.parent}: the output folder is not writable")
        self._remove_stale_temps()
        if self.parts_dir.exists():
            if resume:
                self._scan_parts()
            elif overwrite:
                shutil.rmtree(self.parts_dir)
            else:
                raise DatasetError(f"{self.path}: an unfinished run left parts in {self.parts_dir}; "
                                   "pass resume=True (--resume) to continue it or overwrite=True "
                                   "(--overwrite) to start again")

    def _remove_stale_temps(self) -> None:
        """Delete final-file temps of killed finalize() calls (their process is gone)."""
        sweep_temporaries(self.path.parent, self.path.name)

    # attributes every file (part or final) of this writer carries
    def _attrs(self, shard_text: str | None = None) -> dict:
        k, n = self.shard
        return {"format": FORMAT, "format_version": FORMAT_VERSION,
                "generator_version": self.generator_version,
                "config": _canonical(self.config), "config_hash": self.config_hash,
                "seed": self.seed, "shard": shard_text or f"{k}/{n}", "points": self.points,
                "full_scans": self.full_scans, "full_joints_betas": self.full_joints_betas}

    def _part_path(self, index: int) -> Path:
        return self.parts_dir / f"seq-{index:08d}.h5"

    def _scan_parts(self) -> None:
        for p in sorted(self.parts_dir.iterdir()):
            if p.name.endswith(".h5") and p.name.startswith("seq-"):
                differs = None
                try:
                    with open_dataset(p) as ds:
                        if ds.attrs.get("config_hash") != self.config_hash:
                            differs = self._differences(ds)
                        ok = (differs is None and ds.shard == "%d/%d" % self.shard
                              and len(ds.sequences) == 1 and p == self._part_path(ds.sequences[0].index))
                        index = ds.sequences[0].index if ok else None
                except DatasetError:
                    ok = False  # a damaged part: made again
                if differs is not None:
                    raise DatasetError(
                        f"{self.path}: cannot resume, the unfinished run in {self.parts_dir} used other "
                        f"options ({differs}); rerun with those options, or --overwrite to start again")
                if ok:
                    self.done.add(index)
                    continue
            # a temp file of a killed write, or a part of another configuration
            self.discarded.append(p)
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink()

    def _differences(self, ds: "Dataset") -> str:
        """"noise: realistic -> heavy, seed: 1 -> 2": the options where part ``ds`` differs."""
        theirs = dict(ds.config, seed=ds.seed, points=ds.points, full_scans=ds.has_full_scans,
                      generator_version=ds.generator_version)
        ours = dict(self.config, seed=self.seed, points=self.points, full_scans=self.full_scans,
                    generator_version=self.generator_version)
        keys = sorted(k for k in set(theirs) | set(ours)
                      if k != "shard" and _canonical(theirs.get(k)) != _canonical(ours.get(k)))
        return ", ".join(f"{k}: {_canonical(theirs.get(k))} -> {_canonical(ours.get(k))}"
                         for k in keys) or "the format version"

    def _check_open(self):
        if self._finalized:
            raise DatasetError(f"{self.path}: the writer was finalized; make a new one")

    def write_sequence(self, info: SequenceInfo, frames: Mapping[str, Any],
                       scans: Sequence[Any] | None = None) -> Path:
        """Validate one sequence's T frames and write them atomically as a part; returns it.

        frames : {name: (T, ...) array} for every ``FRAME_KEYS`` name (``frame_index``,
            ``sequence_index`` and ``crop_points_num`` optional; the last defaults to the given
            ``points_num``, which may exceed P); values are cast to the stored dtypes, and
            out-of-range integers, NaNs, wrong shapes or crops whose rows after the first
            ``points_num`` are not repeats of those (module doc, "Real points") raise DatasetError
        scans : with ``full_scans`` only, T sweeps (mappings or objects) with ``SCAN_KEYS``
            arrays of M_i rows each; other keys/attributes are ignored
        """
        self._check_open()
        where = f"{self.path}: sequence {getattr(info, 'index', info)!r}"
        info = self._check_info(info, where)
        if info.index in self.done:
            raise DatasetError(f"{where}: already written (it is in writer.done)")
        k, n = self.shard
        if info.index % n != k:
            raise DatasetError(f"{where}: index {info.index} is not in shard {k}/{n} "
                               f"(expected index % {n} == {k})")
        if not isinstance(frames, Mapping):
            raise DatasetError(f"{where}: frames is a {type(frames).__name__}, expected a dict of "
                               "(T, ...) arrays (stack_frames turns a list of dicts into one)")
        unknown = sorted(set(frames) - set(FRAME_KEYS))
        if unknown:
            raise DatasetError(f"{where}: unknown frame keys {unknown}, expected among "
                               f"{list(FRAME_KEYS)}")
        optional = {"frame_index", "sequence_index", "crop_points_num"}
        missing = [key for key in FRAME_KEYS if key not in frames and key not in optional]
        if missing:
            raise DatasetError(f"{where}: frames lack {missing}")
        t = len(np.asarray(frames["timestamp"]).reshape(-1))
        if t < 1:
            raise DatasetError(f"{where}: has no frames, expected at least one")
        arrays = {}
        for name, (spec, dtype) in FRAME_KEYS.items():
            if name == "frame_index" and name not in frames:
                value = np.arange(t)
            elif name == "sequence_index" and name not in frames:
                value = np.full(t, info.index)
            elif name == "crop_points_num" and name not in frames:
                value = frames["points_num"]
            else:
                value = frames[name]
            arrays[name] = _cast(name, value, _tail(spec, self.points), dtype, t, where)
        self._check_frames(arrays, info, where)
        # LiDARCap's points_num is min(512, n): the real points among the P stored rows
        arrays["points_num"] = np.minimum(arrays["points_num"], self.points).astype(np.int32)
        if self.full_joints_betas == "zero":
            from simlidar.body import load_body
            _, joints = load_body().forward(arrays["pose"].reshape(t, NUM_JOINTS, 3), np.zeros((t, 10), np.float32))
            arrays["full_joints"] = np.asarray(joints, np.float32)
        scan_arrays, offsets = self._check_scans(scans, t, where)
        part = self._part_path(info.index)
        try:
            with atomic_path(part, sweep=False) as tmp:
                _write_file(tmp, self._attrs(), [_MemorySource(info, arrays, scan_arrays, offsets)],
                            self.points, self.full_scans, compression=None, in_memory=True)
        except OSError as e:
            raise _write_error(part, "cannot write the sequence part", e, kept=len(self.done),
                               dataset=self.path) from None
        self.done.add(info.index)
        return part

    @staticmethod
    def _check_info(info, where) -> SequenceInfo:
        if not isinstance(info, SequenceInfo):
            raise DatasetError(f"{where}: info is a {type(info).__name__}, expected SequenceInfo")
        if int(info.index) < 0 or int(info.index) >= 2 ** 31:
            raise DatasetError(f"{where}: index must be in [0, 2**31)")
        if not (np.isfinite(info.fps) and info.fps > 0):
            raise DatasetError(f"{where}: fps is {info.fps}, expected a positive frame rate (Hz)")
        if not 0 <= int(info.seed) < 2 ** 63:
            raise DatasetError(f"{where}: seed is {info.seed}, expected an integer in [0, 2**63)")
        for field in ("scene", "sensor", "motion"):
            if not isinstance(getattr(info, field), str):
                raise DatasetError(f"{where}: {field} is {getattr(info, field)!r}, expected a str")
        return SequenceInfo(int(info.index), info.scene, info.sensor, info.motion,
                            float(info.fps), int(info.seed))

    def _check_frames(self, a: dict, info: SequenceInfo, where: str) -> None:
        if (a["sequence_index"] != info.index).any():
            raise DatasetError(f"{where}: sequence_index differs from info.index {info.index}")
        if (a["points_num"] < 0).any():
            raise DatasetError(f"{where}: points_num has negative values, expected >= 0")
        if ((a["body_part"] < -1) | (a["body_part"] >= NUM_JOINTS)).any():
            raise DatasetError(f"{where}: body_part outside [-1, {NUM_JOINTS - 1}]")
        if (a["body_label"] > 1).any():
            raise DatasetError(f"{where}: body_label holds values other than 0 and 1")
        for name in ("visible_share", "joint_visibility"):
            if ((a[name] < 0) | (a[name] > 1)).any():
                raise DatasetError(f"{where}: {name} outside [0, 1]")
        if np.any(np.diff(a["timestamp"]) <= 0):
            raise DatasetError(f"{where}: timestamp is not strictly increasing")
        num = np.minimum(a["points_num"], self.points)
        if (a["crop_points_num"] < num).any() or ((num < self.points) & (a["crop_points_num"] != num)).any():
            t = int(np.flatnonzero((a["crop_points_num"] < num) | ((num < self.points)
                                                                  & (a["crop_points_num"] != num)))[0])
            raise DatasetError(f"{where}: frame {t}: crop_points_num is {int(a['crop_points_num'][t])} with "
                               f"points_num {int(a['points_num'][t])}, expected the crop's real points before "
                               f"resampling: equal to points_num below P = {self.points}, at least P otherwise")
        self._check_real_rows(a, num, where)
        hidden = a["points_num"] == 0
        if hidden.any() and (a["point_clouds"][hidden].any() or a["body_label"][hidden].any()
                             or (a["body_part"][hidden] != -1).any()):
            raise DatasetError(f"{where}: frames with points_num 0 must hold the placeholder crop "
                               "(point_clouds zeros, body_label 0, body_part -1; placeholder_crop)")

    def _check_real_rows(self, a: dict, num: np.ndarray, where: str) -> None:
        """Every row after a frame's first ``num`` (< P) is a copy of one of them (point and labels)."""
        P = self.points
        for t in np.flatnonzero((num > 0) & (num < P)):
            n = int(num[t])
            pc, bl, bp = a["point_clouds"][t], a["body_label"][t], a["body_part"][t]
            same = ((pc[n:, None] == pc[None, :n]).all(-1) & (bl[n:, None] == bl[None, :n])
                    & (bp[n:, None] == bp[None, :n]))  # (P - n, n)
            bad = np.flatnonzero(~same.any(1))
            if bad.size:
                raise DatasetError(
                    f"{where}: frame {int(t)}: crop row {n + int(bad[0])} is not a copy of one of the first "
                    f"points_num = {n} rows, expected the real points first and repeats of them after "
                    "(simlidar.crop.resample_indices makes such crops)")

    def _check_scans(self, scans, t: int, where: str):
        if not self.full_scans:
            if scans is not None:
                raise DatasetError(f"{where}: scans given but the writer has full_scans=False")
            return None, None
        if scans is None or len(scans) != t:
            got = "none" if scans is None else len(scans)
            raise DatasetError(f"{where}: full_scans=True needs one sweep per frame: got {got}, "
                               f"expected {t}")
        per_key = {name: [] for name in SCAN_KEYS}
        counts = np.zeros(t + 1, np.int64)
        for i, sweep in enumerate(scans):
            m = None
            for name, (spec, dtype) in SCAN_KEYS.items():
                if isinstance(sweep, Mapping):
                    if name not in sweep:
                        raise DatasetError(f"{where}: scans[{i}] lacks {name!r}")
                    value = sweep[name]
                elif hasattr(sweep, name):
                    value = getattr(sweep, name)
                else:
                    raise DatasetError(f"{where}: scans[{i}] has no attribute {name!r}")
                arr = _cast(name, value, spec, dtype, m, f"{where}: scans[{i}]")
                m = len(arr)
                per_key[name].append(arr)
            counts[i + 1] = m
        arrays = {name: np.concatenate(v) for name, v in per_key.items()}
        return arrays, np.cumsum(counts)

    def finalize(self, expected: Iterable[int] | None = None) -> Path:
        """Assemble the parts (ascending sequence index) into the final file, atomically, and
        remove the parts folder. ``expected``: the indices that must be present (and the only
        ones). Returns the final path."""
        self._check_open()
        if expected is not None:
            expected = {int(i) for i in expected}
            missing, extra = sorted(expected - self.done), sorted(self.done - expected)
            if missing:
                raise DatasetError(f"{self.path}: cannot finalize, sequences {_few(missing)} are "
                                   "not written")
            if extra:
                raise DatasetError(f"{self.path}: cannot finalize, parts hold sequences "
                                   f"{_few(extra)} that were not expected")
        if self.path.exists() and not self.overwrite:
            raise DatasetError(f"{self.path}: appeared while writing; pass overwrite=True to "
                               "replace it")
        opened = []
        try:
            for index in sorted(self.done):
                opened.append(open_dataset(self._part_path(index)))
            # the parts are uncompressed: their size bounds the final file's
            _check_free_space(self.path, sum(ds.path.stat().st_size for ds in opened), kept=len(self.done))
            with atomic_path(self.path) as tmp:
                _write_file(tmp, self._attrs(), [_FileSource(ds, 0) for ds in opened],
                            self.points, self.full_scans, self.compression)
        except (OSError, RuntimeError) as e:
            if isinstance(e, RuntimeError) and not _is_disk_full(e):
                raise
            raise _write_error(self.path, "cannot write the dataset", e, kept=len(self.done)) from None
        finally:
            for ds in opened:
                ds.close()
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self._finalized = True
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False  # parts stay for --resume; finalize is explicit


def _few(items, k=8) -> str:
    items = list(items)
    return ", ".join(map(str, items[:k])) + (f" and {len(items) - k} more" if len(items) > k else "")


# ----------------------------------------------------------------------------- merging

def _parse_shard_attr(text: str, path) -> tuple[set[int], int]:
    """"K/N" or "K1,K2/N" -> ({K..}, N); "0/1" of a complete merge is ({0}, 1)."""
    try:
        ks, n = str(text).split("/")
        n = int(n)
        ks = {int(k) for k in ks.split(",")}
        if n < 1 or not all(0 <= k < n for k in ks):
            raise ValueError
    except ValueError:
        raise DatasetError(f"{path}: shard attribute {text!r}, expected 'K/N' or 'K1,K2/N'"
                           ) from None
    return ks, n


def merge(paths: Sequence[str | os.PathLike], out: str | os.PathLike, *,
          overwrite: bool = False, compression: str | None = "gzip") -> Path:
    """Join shard files into ``out`` ordered by sequence index. The inputs must share the
    config hash and shard count and hold disjoint shards and sequences; DatasetError otherwise.
    The result's shard is "0/1" when all N shards are joined, else "K1,K2,../N"; its config's
    ``shard`` key (when there is one) is set to that too."""
    out = Path(out)
    paths = [Path(p) for p in paths]
    if not paths:
        raise DatasetError("merge: no input files given, expected at least one")
    if any(out.resolve() == p.resolve() for p in paths):
        raise DatasetError(f"{out}: is also an input; expected a new output path")
    if out.exists() and not overwrite:
        raise DatasetError(f"{out}: already exists; pass overwrite=True (--overwrite) to replace it")
    if compression not in (None, "gzip", "lzf"):
        raise DatasetError(f"compression: got {compression!r}, expected 'gzip', 'lzf' or None")
    opened = []
    try:
        for p in paths:
            opened.append(open_dataset(p))
        first = opened[0]
        shards, count = set(), None
        owner: dict[int, Path] = {}
        for ds in opened:
            if ds.attrs["config_hash"] != first.attrs["config_hash"]:
                raise DatasetError(f"{ds.path}: its configuration (hash {ds.attrs['config_hash'][:12]}) "
                                   f"differs from {first.path}'s ({first.attrs['config_hash'][:12]}); "
                                   "expected shards of one run")
            ks, n = _parse_shard_attr(ds.shard, ds.path)
            if count is not None and n != count:
                raise DatasetError(f"{ds.path}: shard {ds.shard} is of {n} shards, {first.path} "
                                   f"of {count}; expected one shard count")
            count = n
            if shards & ks:
                raise DatasetError(f"{ds.path}: shard {ds.shard} overlaps another input's shards")
            shards |= ks
            for s in ds.sequences:
                if s.index in owner:
                    raise DatasetError(f"{ds.path}: sequence {s.index} is also in {owner[s.index]}; "
                                       "expected disjoint sequences")
                owner[s.index] = ds.path
        shard_text = "0/1" if len(shards) == count else f"{','.join(map(str, sorted(shards)))}/{count}"
        sources = sorted((_FileSource(ds, pos) for ds in opened for pos in range(len(ds.sequences))),
                         key=lambda s: s.info.index)
        config = dict(first.config)
        if "shard" in config:
            config["shard"] = shard_text
        attrs = {key: first.attrs[key] for key in
                 ("format", "format_version", "generator_version", "config_hash", "seed",
                  "points", "full_scans")}
        attrs["full_joints_betas"] = first.full_joints_betas
        attrs.update(config=_canonical(config), shard=shard_text)
        _check_free_space(out, sum(ds.path.stat().st_size for ds in opened))
        with atomic_path(out) as tmp:
            _write_file(tmp, attrs, sources, first.points, first.has_full_scans, compression)
    except (OSError, RuntimeError) as e:
        if isinstance(e, RuntimeError) and not _is_disk_full(e):
            raise
        raise _write_error(out, "cannot write the merged dataset", e) from None
    finally:
        for ds in opened:
            ds.close()
    return out


# ----------------------------------------------------------------------------- reading

class Dataset:
    """A dataset file open for reading (``open_dataset``). See the module doc for the keys.

    len(ds) : N frames; ``sequences`` : list[SequenceInfo] in file order (ascending index);
    ``config`` : dict; ``seed`` : int; ``shard`` : str; ``points`` : P;
    ``generator_version`` : str; ``has_full_scans`` : bool; ``attrs`` : all root attributes.
    Use as a context manager, or ``close()``.
    """

    def __init__(self, path: Path, h5file):
        self.path, self._f = path, h5file
        self.attrs = {k: (v.item() if isinstance(v, np.generic) else v)
                      for k, v in h5file.attrs.items()}
        for k, v in list(self.attrs.items()):
            if isinstance(v, bytes):
                self.attrs[k] = v.decode()
        self._validate()
        self.config = json.loads(self.attrs["config"])
        self.seed = int(self.attrs["seed"])
        self.shard = str(self.attrs["shard"])
        self.points = int(self.attrs["points"])
        self.generator_version = str(self.attrs["generator_version"])
        self.has_full_scans = bool(self.attrs["full_scans"])
        self.full_joints_betas = str(self.attrs.get("full_joints_betas", "file"))
        self.pad_to = int(self.attrs.get("pad_to", 1))

    def _fail(self, what: str):
        raise DatasetError(f"{self.path}: {what}")

    def _read(self, name: str, rows=slice(None)) -> np.ndarray:
        if name in OPTIONAL_FRAME_KEYS and name not in self._f:
            return self._read(OPTIONAL_FRAME_KEYS[name], rows)
        try:
            return self._f[name][rows]
        except (OSError, KeyError, ValueError) as e:
            raise DatasetError(f"{self.path}: cannot read {name!r} ({e}); the file is damaged"
                               ) from None

    def _validate(self) -> None:
        f, a = self._f, self.attrs
        if a.get("format") != FORMAT:
            self._fail(f"not a simlidar dataset (attribute 'format' is {a.get('format')!r}, "
                       f"expected {FORMAT!r})")
        if int(a.get("format_version", -1)) != FORMAT_VERSION:
            self._fail(f"format_version {a.get('format_version')!r}, this reader reads "
                       f"{FORMAT_VERSION}")
        for key in ("generator_version", "config", "config_hash", "seed", "shard", "points",
                    "full_scans"):
            if key not in a:
                self._fail(f"lacks the attribute {key!r}")
        try:
            json.loads(a["config"])
        except (TypeError, ValueError):
            self._fail("attribute 'config' is not valid JSON")
        p = int(a["points"])
        missing = [k for k in FRAME_KEYS if k not in f and k not in OPTIONAL_FRAME_KEYS]
        missing += [f"sequences/{k}" for k in _TABLE_KEYS if f"sequences/{k}" not in f]
        if a["full_scans"]:
            missing += [f"scans/{k}" for k in ("offsets", *SCAN_KEYS) if f"scans/{k}" not in f]
        if missing:
            self._fail(f"lacks the keys {missing}")
        n = f["timestamp"].shape[0] if f["timestamp"].ndim else -1
        for name, (spec, _) in FRAME_KEYS.items():
            want = (n,) + _tail(spec, p)
            if name in f and f[name].shape != want:
                self._fail(f"{name!r} has shape {f[name].shape}, expected {want} "
                           "(inconsistent lengths)")
        s = f["sequences/index"].shape
        for k in _TABLE_KEYS:
            if f[f"sequences/{k}"].shape != s or len(s) != 1:
                self._fail(f"'sequences/{k}' has shape {f[f'sequences/{k}'].shape}, expected {s}")
        index = self._read("sequences/index").astype(np.int64)
        start = self._read("sequences/start").astype(np.int64)
        length = self._read("sequences/length").astype(np.int64)
        pad = int(a.get("pad_to", 1))
        if pad < 1:
            self._fail(f"attribute 'pad_to' is {pad}, expected >= 1")
        rows = -(-length // pad) * pad  # each sequence's rows, padding included
        if (length < 0).any() or not np.array_equal(start, np.cumsum(rows) - rows) \
                or int(rows.sum()) != n:
            self._fail(f"sequence table (start, length, padded to {pad}) does not tile the {n} frames")
        if np.any(np.diff(index) <= 0):
            self._fail("sequences/index is not strictly increasing")
        if not np.array_equal(self._read("sequence_index"), np.repeat(index, rows)):
            self._fail("sequence_index does not match the sequence table")
        if "boundary_label" in f and f["boundary_label"].shape != (n, p):
            self._fail(f"'boundary_label' has shape {f['boundary_label'].shape}, expected {(n, p)}")
        self._real = np.zeros(n, bool)  # rows holding a sequence's frames (not padding)
        stamps = self._read("timestamp") if pad > 1 else None
        for s0, l0, r0 in zip(start, length, rows):
            self._real[s0:s0 + l0] = True
            # the writer checks real timestamps increase and pads with copies of the last frame:
            # a length that reaches into the padding, or stops short of it, breaks one of the two
            if stamps is not None and l0 and (np.any(np.diff(stamps[s0:s0 + l0]) <= 0)
                                             or np.any(stamps[s0 + l0:s0 + r0] != stamps[s0 + l0 - 1])):
                self._fail(f"sequence table (start, length, padded to {pad}) does not tile the {n} frames "
                           "(a length disagrees with the padding rows)")
        if a["full_scans"]:
            off = self._read("scans/offsets").astype(np.int64)
            m = f["scans/points"].shape[0]
            if off.shape != (n + 1,) or off[0] != 0 or np.any(np.diff(off) < 0) or off[-1] != m:
                self._fail(f"scans/offsets (shape {off.shape}) does not index the {m} sweep points")
            for name, (spec, _) in SCAN_KEYS.items():
                if f[f"scans/{name}"].shape != (m,) + spec:
                    self._fail(f"'scans/{name}' has shape {f[f'scans/{name}'].shape}, expected "
                               f"{(m,) + spec} (inconsistent lengths)")
            self._offsets = off
        fps, seed = self._read("sequences/fps"), self._read("sequences/seed")
        names = {k: [x.decode() if isinstance(x, bytes) else str(x)
                     for x in self._read(f"sequences/{k}")] for k in ("scene", "sensor", "motion")}
        self.sequences = [SequenceInfo(int(index[j]), names["scene"][j], names["sensor"][j],
                                       names["motion"][j], float(fps[j]), int(seed[j]),
                                       int(start[j]), int(length[j])) for j in range(len(index))]
        self._n = n

    def __len__(self) -> int:
        """Frames of all sequences (padding rows not counted; ``rows`` counts them)."""
        return int(self._real.sum())

    @property
    def rows(self) -> int:
        """Rows of the flat arrays, padding included: what ``array``, ``frame`` and ``full_scan``
        index (sequence ``k``'s frames are rows ``start:start + length``)."""
        return self._n

    def keys(self) -> list[str]:
        """Names of the per-frame arrays."""
        return list(FRAME_KEYS)

    def array(self, name: str) -> np.ndarray:
        """The whole flat array ``name`` (N, ...)."""
        if name not in FRAME_KEYS:
            raise DatasetError(f"{self.path}: no per-frame array {name!r}; expected one of "
                               f"{list(FRAME_KEYS)}")
        return self._read(name)

    def _frame_slice(self, rows) -> dict[str, np.ndarray]:
        return {name: self._read(name, rows) for name in FRAME_KEYS}

    def _check_frame(self, i: int) -> int:
        if not -self._n <= int(i) < self._n:
            raise IndexError(f"{self.path}: frame {i} out of range for {self._n} frames")
        return int(i) % self._n

    def frame(self, i: int) -> dict[str, np.ndarray]:
        """Frame i's per-frame arrays (``FRAME_KEYS`` shapes without the N axis)."""
        return self._frame_slice(self._check_frame(i))

    def sequence(self, k: int) -> dict[str, np.ndarray]:
        """The k-th sequence *in file order* (``sequences[k]``, global index
        ``sequences[k].index``): per-frame arrays (T, ...)."""
        s = self.sequences[k]
        return self._frame_slice(slice(s.start, s.start + s.length))

    def position(self, index: int) -> int:
        """File position of the sequence with global index ``index`` (KeyError if absent)."""
        for pos, s in enumerate(self.sequences):
            if s.index == index:
                return pos
        raise KeyError(f"{self.path}: no sequence with index {index}")

    def windows(self, T: int = 16, stride: int = 16, arrays: bool = False
                ) -> Iterator[tuple[int, int]] | Iterator[dict[str, np.ndarray]]:
        """Windows of T frames inside single sequences, starts every ``stride`` frames from
        each sequence's start; a sequence's tail shorter than T is dropped. Yields flat
        (start, stop) rows, or with ``arrays`` the dict of (T, ...) arrays."""
        if int(T) < 1 or int(stride) < 1:
            raise ValueError(f"windows: T={T}, stride={stride}, expected both >= 1")
        for s in self.sequences:
            for a in range(s.start, s.start + s.length - T + 1, stride):
                yield self._frame_slice(slice(a, a + T)) if arrays else (a, a + T)

    def full_scan(self, i: int) -> dict[str, np.ndarray]:
        """Frame i's whole labelled sweep (``SCAN_KEYS``, (M_i, ...)); DatasetError if the file
        has no sweeps."""
        if not self.has_full_scans:
            self._fail("holds no full sweeps (written without full_scans / --full-scans)")
        i = self._check_frame(i)
        rows = slice(int(self._offsets[i]), int(self._offsets[i + 1]))
        return {name: self._read(f"scans/{name}", rows) for name in SCAN_KEYS}

    def summary(self) -> dict:
        """Sequences, frames, mean crop points per frame, hidden frames, mean visible share,
        shard, seed, config: what ``info`` prints."""
        num = self.array("points_num")[self._real] if self._n else np.zeros(0)
        self._check_points_num(num)
        crop = self.array("crop_points_num")[self._real] if self._n else np.zeros(0, np.int64)
        vis = self.array("visible_share")[self._real] if self._n else np.zeros(0)
        out = {"path": str(self.path), "sequences": len(self.sequences), "frames": int(len(num)),
               "points": self.points,
               "points_num_mean": float(num.mean()) if len(num) else 0.0,
               "hidden_frames": int((num == 0).sum()),
               # frames whose crop held more than P points: the resampler dropped the rest
               "resampled_frames": int((crop > self.points).sum()),
               "crop_points_num_max": int(crop.max()) if len(crop) else 0,
               "visible_share_mean": float(vis.mean()) if len(num) else 0.0,
               "full_scans": self.has_full_scans, "shard": self.shard, "seed": self.seed,
               "generator_version": self.generator_version,
               "scenes": sorted({s.scene for s in self.sequences}),
               "sensors": sorted({s.sensor for s in self.sequences}),
               "motions": sorted({s.motion for s in self.sequences}),
               "config": self.config}
        if self.has_full_scans:
            out["sweep_points_mean"] = float(self._offsets[-1] / len(num)) if len(num) else 0.0
        return out

    def _check_points_num(self, num: np.ndarray) -> None:
        """Refuse counts no scan can have: negative ones, and more real points than twice the
        rays of one sweep of the config's catalog sensor (twice: room for clutter points)."""
        bad = np.flatnonzero(num < 0)
        if bad.size:
            self._fail(f"points_num is {int(num[bad[0]])} at frame {int(bad[0])}, expected a count of "
                       "real crop points >= 0; the file is damaged")
        limit = self._sweep_rays()
        if limit is None:
            return
        bad = np.flatnonzero(num > limit)
        if bad.size:
            i = int(bad[0])
            self._fail(f"points_num is {int(num[i])} at frame {i}, more than the {limit} points a sweep of "
                       f"{self.config.get('sensor')} can hold; the file is damaged")

    def _sweep_rays(self) -> int | None:
        """Twice the rays of one sweep of the config's catalog sensor; None for other sensors."""
        from simlidar.sensors import SENSOR_NAMES, get_sensor
        name = self.config.get("sensor")
        if name not in SENSOR_NAMES:
            return None
        try:
            sensor = get_sensor(name, self.config.get("sensor_mode"))
        except ValueError:
            return None
        if sensor.scan == "spinning":
            rays = len(sensor.elevations) * sensor.columns
        else:
            rays = int(np.ceil(sensor.points_per_second / sensor.frame_rate))
        return 2 * rays

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, sequences={len(self.sequences)}, frames={len(self)})"


_TABLE_KEYS = ("index", "start", "length", "fps", "seed", "scene", "sensor", "motion")


def open_dataset(path: str | os.PathLike) -> Dataset:
    """Open and validate a dataset file; DatasetError naming it when it is missing, not HDF5,
    truncated, lacks keys or has inconsistent lengths."""
    import h5py
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file, or truncated ({e})") from None
    try:
        return Dataset(path, f)
    except DatasetError:
        f.close()
        raise
    except (OSError, KeyError, ValueError, TypeError, AttributeError) as e:
        f.close()
        raise DatasetError(f"{path}: damaged or not a simlidar dataset ({type(e).__name__}: {e})"
                           ) from None


# ----------------------------------------------------------------------------- command line

def _print_summary(s: dict) -> None:
    print(f"{s['path']}")
    print(f"  sequences {s['sequences']}, frames {s['frames']}, shard {s['shard']}, "
          f"seed {s['seed']}, generator {s['generator_version']}")
    print(f"  crop points {s['points']}: real points per frame {s['points_num_mean']:.1f} on "
          f"average, {s['hidden_frames']} frames with the subject hidden")
    if s.get("resampled_frames"):
        print(f"  {s['resampled_frames']} frames held more than {s['points']} crop points (at most "
              f"{s['crop_points_num_max']}): resampled to {s['points']}; --points {s['crop_points_num_max']} keeps all")
    print(f"  visible share of the body {s['visible_share_mean']:.3f} on average")
    if s["full_scans"]:
        print(f"  full sweeps: {s['sweep_points_mean']:.0f} points per frame on average")
    print(f"  scenes {s['scenes']}, sensors {s['sensors']}, motions {s['motions']}")
    print("  config " + json.dumps(s["config"], sort_keys=True))


def main(argv: Sequence[str] | None = None) -> int:
    """``info``, ``merge`` and ``export`` (see the module doc). Returns the exit status; bad
    input prints one line on stderr and returns 2."""
    parser = argparse.ArgumentParser(prog="python -m simlidar.dataset",
                                     description="Inspect, merge and export simlidar datasets.")
    sub = parser.add_subparsers(dest="command", required=True)
    p_info = sub.add_parser("info", help="print a summary of a dataset file")
    p_info.add_argument("file")
    p_info.add_argument("--json", action="store_true", help="print the summary as JSON")
    p_merge = sub.add_parser("merge", help="join shard files into one")
    p_merge.add_argument("out")
    p_merge.add_argument("inputs", nargs="+")
    p_merge.add_argument("--overwrite", action="store_true")
    p_exp = sub.add_parser("export", help="write a sequence's frames as PLY or PCD files")
    p_exp.add_argument("file")
    p_exp.add_argument("--sequence", type=int, default=0, help="position in the file (default 0)")
    p_exp.add_argument("--out", required=True, help="output folder")
    p_exp.add_argument("--format", choices=("ply", "pcd"), default="ply")
    p_exp.add_argument("--source", choices=("crop", "scan"), default="crop")
    p_exp.add_argument("--ascii", action="store_true", help="ASCII instead of binary")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            with open_dataset(args.file) as ds:
                s = ds.summary()
            print(json.dumps(s, indent=2, sort_keys=True)) if args.json else _print_summary(s)
        elif args.command == "merge":
            out = merge(args.inputs, args.out, overwrite=args.overwrite)
            with open_dataset(out) as ds:
                print(f"merged {len(args.inputs)} files into {out}: {len(ds.sequences)} sequences, "
                      f"{len(ds)} frames, shard {ds.shard}")
        else:
            from simlidar.export import export_sequence
            with open_dataset(args.file) as ds:
                files = export_sequence(ds, args.sequence, args.out, fmt=args.format,
                                        source=args.source, binary=not args.ascii)
            print(f"wrote {len(files)} {args.format.upper()} files to {args.out}")
    except (DatasetError, ValueError, IndexError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0

