"""``open_dataset`` and ``Dataset``: a dataset file opened, validated and read (layout:
``simlidar.dataset.schema``).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from simlidar.dataset.schema import (_TABLE_KEYS, FORMAT, FORMAT_VERSION, FRAME_KEYS, OPTIONAL_FRAME_KEYS,
                                     SCAN_KEYS, DatasetError, SequenceInfo, _tail)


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


def open_dataset(path: str | os.PathLike) -> Dataset:
    """Open and validate a dataset file; DatasetError naming it when it is missing, not HDF5,
    truncated, lacks keys or has inconsistent lengths."""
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
