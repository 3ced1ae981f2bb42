"""``merge``: shard files of one run joined into one file, ordered by sequence index."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

from simlidar.atomic import atomic_path
from simlidar.dataset.reader import open_dataset
from simlidar.dataset.schema import DatasetError, _canonical
from simlidar.dataset.storage import _check_free_space, _FileSource, _is_disk_full, _write_error, _write_file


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
