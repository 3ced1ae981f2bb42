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
``point_clouds``               (N, P, 3)     float32   subject crop resampled to P points, metres
``points_num``                 (N,)          int32     real crop points before resampling; 0 = hidden
``body_label``                 (N, P)        uint8     1 where the crop point lies on the subject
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
seq-<index>.h5`` (temp file + ``os.replace``), carrying the config hash. ``finalize`` copies the
parts in sequence order into ``<dir>/.<name>.tmp-<pid>``, renames it onto the final name and
removes the parts folder. Nothing half-written ever has the final name, and an existing final
file (``overwrite=True``) is replaced only by the complete new one.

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
import hashlib
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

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
# The keys LiDARCap's own loaders read.
LIDARCAP_KEYS = ("pose", "shape", "trans", "full_joints", "point_clouds", "points_num")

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


def parse_shard(text: str) -> tuple[int, int]:
    """"K/N" -> (K, N) with 0 <= K < N; ValueError naming the text otherwise."""
    raise NotImplementedError


def shard_indices(num_sequences: int, shard: tuple[int, int] = (0, 1)) -> list[int]:
    """The sequence indices a shard (K, N) owns: those in range(num_sequences) with i % N == K."""
    raise NotImplementedError


def default_path(out_dir: str | os.PathLike, shard: tuple[int, int] = (0, 1)) -> Path:
    """``out_dir/dataset.h5`` for N == 1, else ``out_dir/shard-K-of-N.h5``."""
    raise NotImplementedError


def config_hash(config: Mapping, *, seed: int, points: int, full_scans: bool,
                generator_version: str) -> str:
    """sha256 hex of everything that decides a file's content; the config's top-level
    ``shard`` key is left out so that shards of one run share the hash."""
    raise NotImplementedError


def placeholder_crop(points: int = DEFAULT_POINTS) -> dict[str, np.ndarray]:
    """The crop of a wholly hidden frame: point_clouds (P, 3) zeros, body_label (P,) 0,
    body_part (P,) -1, points_num 0."""
    raise NotImplementedError


def stack_frames(frames: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """A list of T per-frame dicts -> one dict of (T, ...) arrays (same keys)."""
    raise NotImplementedError


class DatasetWriter:
    """Writes one dataset file atomically, one sequence part at a time (see the module doc).

    Parameters
    ----------
    path : the final file
    config : the whole configuration (JSON-serialisable after numpy/Path/tuple conversion)
    seed : the run seed
    points : P, points per crop
    shard : (K, N) this file's shard
    full_scans : whether ``write_sequence`` receives and stores full sweeps
    generator_version : recorded in the file; defaults to the installed package's version
    overwrite : replace an existing final file (only once the new one is complete), and
        discard an unfinished run's parts unless ``resume``
    resume : keep the parts of an unfinished run with the same config hash; ``done`` says
        which sequence indices they hold
    compression : h5py filter of the final file ("gzip", "lzf" or None)

    Attributes
    ----------
    done : set[int], sequence indices already written as parts
    discarded : list[Path], parts dropped on resume (other config, unreadable)
    """

    def __init__(self, path, *, config: Mapping, seed: int, points: int = DEFAULT_POINTS,
                 shard: tuple[int, int] = (0, 1), full_scans: bool = False,
                 generator_version: str | None = None, overwrite: bool = False,
                 resume: bool = False, compression: str | None = "gzip"):
        raise NotImplementedError

    def write_sequence(self, info: SequenceInfo, frames: Mapping[str, Any],
                       scans: Sequence[Any] | None = None) -> Path:
        """Validate one sequence's T frames and write them atomically as a part; returns it."""
        raise NotImplementedError

    def finalize(self, expected: Iterable[int] | None = None) -> Path:
        """Assemble the parts (ascending sequence index) into the final file, atomically, and
        remove the parts folder. ``expected``: the indices that must be present."""
        raise NotImplementedError


def merge(paths: Sequence[str | os.PathLike], out: str | os.PathLike, *,
          overwrite: bool = False, compression: str | None = "gzip") -> Path:
    """Join shard files into ``out`` ordered by sequence index. The inputs must share the
    config hash and shard count and hold disjoint sequences; DatasetError otherwise."""
    raise NotImplementedError


class Dataset:
    """A dataset file open for reading (``open_dataset``). See the module doc for the keys.

    len(ds) : N frames; ``sequences`` : list[SequenceInfo] in file order; ``config`` : dict;
    ``seed``, ``shard``, ``points``, ``generator_version``, ``has_full_scans``, ``attrs``.
    """

    def __len__(self) -> int:
        raise NotImplementedError

    def array(self, name: str) -> np.ndarray:
        """The whole flat array ``name`` (N, ...)."""
        raise NotImplementedError

    def frame(self, i: int) -> dict[str, np.ndarray]:
        """Frame i's per-frame arrays (``FRAME_KEYS`` shapes without the N axis)."""
        raise NotImplementedError

    def sequence(self, k: int) -> dict[str, np.ndarray]:
        """The k-th sequence *in file order* (``sequences[k]``, global index
        ``sequences[k].index``): per-frame arrays (T, ...)."""
        raise NotImplementedError

    def windows(self, T: int = 16, stride: int = 16, arrays: bool = False
                ) -> Iterator[tuple[int, int]] | Iterator[dict[str, np.ndarray]]:
        """Windows of T frames inside single sequences, starts every ``stride`` frames from
        each sequence's start; a sequence's tail shorter than T is dropped. Yields flat
        (start, stop) rows, or with ``arrays`` the dict of (T, ...) arrays."""
        raise NotImplementedError

    def full_scan(self, i: int) -> dict[str, np.ndarray]:
        """Frame i's whole labelled sweep (``SCAN_KEYS``, (M_i, ...)); DatasetError if the file
        has no sweeps."""
        raise NotImplementedError

    def summary(self) -> dict:
        """Sequences, frames, mean crop points per frame, hidden frames, mean visible share,
        shard, seed, config: what ``info`` prints."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


def open_dataset(path: str | os.PathLike) -> Dataset:
    """Open and validate a dataset file; DatasetError naming it when it is not HDF5, is
    truncated, lacks keys or has inconsistent lengths."""
    raise NotImplementedError


def main(argv: Sequence[str] | None = None) -> int:
    """``info``, ``merge`` and ``export`` (see the module doc)."""
    raise NotImplementedError


if __name__ == "__main__":
    sys.exit(main())
