"""``DatasetWriter``: one dataset file written atomically and resumably, one sequence part at a
time (see ``simlidar.dataset`` for the walk-through and ``simlidar.dataset.schema`` for the layout).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from simlidar.atomic import atomic_path, sweep_temporaries
from simlidar.dataset.reader import open_dataset
from simlidar.dataset.schema import (DEFAULT_POINTS, FORMAT, FORMAT_VERSION, FRAME_KEYS, FULL_JOINTS_BETAS,
                                     NUM_JOINTS, SCAN_KEYS, DatasetError, SequenceInfo, _canonical,
                                     _check_shard, _jsonable, _tail, config_hash)
from simlidar.dataset.storage import (_check_free_space, _FileSource, _is_disk_full, _MemorySource,
                                      _write_error, _write_file)


def _package_version() -> str:
    try:
        from importlib.metadata import version
        return version("simlidar-bmlicap")
    except Exception:  # not installed: still write a file, say so
        return "unknown"


def _cast(name: str, value, tail: tuple, dtype: np.dtype, rows: int | None, where: str
          ) -> np.ndarray:
    """Check shape (rows, *tail) and convert to dtype without silent wrapping or NaNs. An
    array already of dtype is returned as it is, not copied (the writer only reads what it
    returns: a sweep's fields are joined into new arrays, a crop's frames padded into new ones)."""
    a = np.asarray(value)
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail or (rows is not None and len(a) != rows):
        want = ("T" if rows is None else str(rows),) + tuple(str(d) for d in tail)
        raise DatasetError(f"{where}: {name} has shape {a.shape}, expected ({', '.join(want)})")
    if a.dtype.kind not in "biuf":
        raise DatasetError(f"{where}: {name} has dtype {a.dtype}, expected numbers ({dtype})")
    if dtype.kind == "f":
        out = a.astype(dtype, copy=False)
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
    return a.astype(dtype, copy=False)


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
        """Every row after a frame's first ``num`` (< P) is a copy of one of them (point and labels).

        One membership test for the whole sequence on a key a row: (frame, point, body_label,
        body_part) as bytes. Adding 0.0 folds -0.0 into 0.0, so the bytes are equal exactly where
        the float32s compare equal (``_cast`` refused NaN). ``_copies_of_the_first_rows`` is the
        row-by-row twin the tests hold it to.
        """
        P = self.points
        frames = np.flatnonzero((num > 0) & (num < P))
        if not frames.size:
            return
        key = np.empty((len(frames), P), dtype=[("t", "<i4"), ("p", "<f4", (3,)), ("l", "u1"), ("b", "i1")])
        key["t"] = frames[:, None]
        key["p"] = a["point_clouds"][frames] + np.float32(0.0)
        key["l"], key["b"] = a["body_label"][frames], a["body_part"][frames]
        key = key.view(np.dtype((np.void, key.dtype.itemsize)))  # (F, P) byte strings
        real = np.arange(P) < num[frames][:, None]  # (F, P)
        copied = np.isin(key[~real], key[real])
        if not copied.all():
            f, row = np.argwhere(~real)[np.flatnonzero(~copied)[0]]  # row-major: the first frame, then row
            raise DatasetError(
                f"{where}: frame {int(frames[f])}: crop row {int(row)} is not a copy of one of the first "
                f"points_num = {int(num[frames[f]])} rows, expected the real points first and repeats of them "
                "after (simlidar.crop.resample_indices makes such crops)")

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
