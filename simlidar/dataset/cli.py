"""The command line of ``python -m simlidar.dataset`` (``info``, ``merge``, ``export``); the entry
point is ``simlidar/dataset/__main__.py``. Bad input: one line on stderr, exit status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from simlidar.dataset.export import export_sequence
from simlidar.dataset.merge import merge
from simlidar.dataset.reader import open_dataset
from simlidar.dataset.schema import DatasetError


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
            with open_dataset(args.file) as ds:
                files = export_sequence(ds, args.sequence, args.out, fmt=args.format,
                                        source=args.source, binary=not args.ascii)
            print(f"wrote {len(files)} {args.format.upper()} files to {args.out}")
    except (DatasetError, ValueError, IndexError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
