"""The dataset file: simulated LiDAR scan sequences in LiDARCap's HDF5 layout, plus extras.

One HDF5 file holds the frames of many sequences, stored flat as LiDARCap does (N = all frames
of all sequences, in sequence order), so code written for LiDARHuman26M reads the standard keys
unchanged. Everything is in the sensor frame (x forward, y left, z up), metres, seconds,
radians. ``full_joints`` are the SMPL joints of pose and shape *without* the translation, so
``point_clouds - trans`` lines up with them; the sensor-frame joints are ``full_joints + trans``.

The package: ``schema`` (the on-disk layout, its constants, errors and the config hash),
``storage`` (the HDF5 image every write makes), ``writer`` (``DatasetWriter``), ``merge``,
``reader`` (``open_dataset``, ``Dataset``), ``export`` (PLY / PCD files), ``cli`` and
``__main__`` (the command line). Every public name is re-exported here.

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
from simlidar.dataset.schema import (DEFAULT_POINTS, FORMAT, FORMAT_VERSION, FRAME_KEYS, FULL_JOINTS_BETAS,
                                     LIDARCAP_KEYS, LIDARCAP_SEQLEN, NUM_JOINTS, OPTIONAL_FRAME_KEYS,
                                     SCAN_KEYS, DatasetError, DiskFullError, SequenceInfo, config_hash,
                                     default_path, parse_shard, placeholder_crop, shard_indices, stack_frames)
from simlidar.dataset.reader import Dataset, open_dataset
from simlidar.dataset.writer import DatasetWriter
from simlidar.dataset.merge import merge
from simlidar.dataset.export import export_sequence, write_pcd, write_ply
from simlidar.dataset.cli import main

__all__ = ["DEFAULT_POINTS", "FORMAT", "FORMAT_VERSION", "FRAME_KEYS", "FULL_JOINTS_BETAS", "LIDARCAP_KEYS",
           "LIDARCAP_SEQLEN", "NUM_JOINTS", "OPTIONAL_FRAME_KEYS", "SCAN_KEYS", "Dataset", "DatasetError",
           "DatasetWriter", "DiskFullError", "SequenceInfo", "config_hash", "default_path", "export_sequence",
           "main", "merge", "open_dataset", "parse_shard", "placeholder_crop", "shard_indices", "stack_frames",
           "write_pcd", "write_ply"]
