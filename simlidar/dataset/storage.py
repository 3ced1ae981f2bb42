"""The one HDF5 image of ordered sequence sources (what the writer's parts, its final file and
``merge`` all write), and turning a full disk into one line. Layout: ``simlidar.dataset.schema``.
"""
from __future__ import annotations

import collections
import errno
import os
import shutil
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np

from simlidar.dataset.schema import (FRAME_KEYS, LIDARCAP_SEQLEN, SCAN_KEYS, DatasetError, DiskFullError,
                                     SequenceInfo, _tail)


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


# Threads that deflate the sweeps' chunks. HDF5 runs its own gzip filter in the calling thread
# under h5py's lock, 44 ms a frame of one core for an OS1-128 sweep; zlib releases the GIL, so
# the chunks are shuffled and deflated here in parallel and handed over as stored chunks.
_DEFLATE_THREADS = min(4, os.cpu_count() or 1)
_GZIP_LEVEL = 1  # level 1: most of the gain, little of the time (as _create asks of HDF5)

# The deflate coder. ISA-L's writes the same zlib streams (RFC 1950, read by HDF5's gzip filter
# and by any zlib) about 9x faster than zlib's level 1 on this CPU, 1-4 % larger (24 MB of
# shuffled sweep points: 441 ms against 50 ms). Where its wheel is missing, zlib serves, and the
# stored chunks are then byte for byte HDF5's own.
try:
    from isal import isal_zlib as _deflate_coder
except ImportError:  # pragma: no cover - the wheel is a dependency; this is the fallback
    _deflate_coder = zlib


def _deflate_here() -> bool:
    """Whether the sweeps are deflated by ``_write_deflated`` rather than HDF5's filter: with
    threads to spread zlib over, or with the faster coder even on one core."""
    return _DEFLATE_THREADS > 1 or _deflate_coder is not zlib


def _shuffle_deflate(block: np.ndarray) -> bytes:
    """One full chunk as HDF5's shuffle then deflate filters read it: the bytes of each
    element regrouped by significance (byte 0 of every element, then byte 1, ...), then a zlib
    stream (``_deflate_coder``)."""
    size = block.dtype.itemsize
    raw = np.ascontiguousarray(block).view(np.uint8).reshape(-1, size).T.tobytes()
    return _deflate_coder.compress(raw, _GZIP_LEVEL)


def _write_deflated(dset, arrays) -> None:
    """Fill the chunked, shuffled, gzip dataset ``dset`` (created by ``_create``) with the
    concatenation of ``arrays`` (an iterable of (n_i, *tail), in order), chunk by chunk.

    The same stored data as ``dset[...] = ...`` through HDF5's filters: a chunk is its rows'
    bytes shuffled and deflated; the last one is padded to the chunk's shape with zeros, which
    HDF5 keeps outside the dataset's extent and never returns."""
    rows = dset.chunks[0]
    zeros = (0,) * (len(dset.shape) - 1)
    pending: collections.deque = collections.deque()
    with ThreadPoolExecutor(_DEFLATE_THREADS) as pool:
        def write_ready(keep: int) -> None:
            while len(pending) > keep:
                start, job = pending.popleft()
                dset.id.write_direct_chunk((start,) + zeros, job.result())

        def submit(block: np.ndarray, start: int) -> None:
            if len(block) < rows:
                block = np.concatenate([block, np.zeros((rows - len(block),) + block.shape[1:], block.dtype)])
            pending.append((start, pool.submit(_shuffle_deflate, block)))
            write_ready(2 * _DEFLATE_THREADS)  # bounded: a few chunks in flight, not the whole array

        carry, start = None, 0
        for a in arrays:
            a = np.asarray(a, dset.dtype)
            if carry is not None:
                a = np.concatenate([carry, a])
            full = len(a) // rows * rows
            for i in range(0, full, rows):
                submit(a[i:i + rows], start)
                start += rows
            carry = a[full:] if full < len(a) else None
        if carry is not None:
            submit(carry, start)
        write_ready(0)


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
            if compression == "gzip" and dset.chunks is not None and _deflate_here():
                _write_deflated(dset, (s.scan_array(name) for s, c in zip(sources, s_counts) if c))
                continue
            base = 0
            for s, c in zip(sources, s_counts):
                if c:
                    dset[base:base + c] = s.scan_array(name)
                base += c
