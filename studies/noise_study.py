"""Noise study: each model's error against range noise, point dropout and clutter, each swept alone.

    python studies/noise_study.py --quick
    python studies/noise_study.py --sigma 0,1,3,10,20,40 --dropout 0,0.15,0.5,0.85,0.9 --clutter 0,0.5,1

Three sweeps over the same test sequences, each from the clean sensor (every effect off, as
``simlidar.effects.effects_preset("clean")``) with one effect turned up, past the ``heavy`` preset:

- ``sigma``: range noise at this multiple of the sensor's datasheet sigma (``heavy`` is 3x);
- ``dropout``: a base rate of lost returns (the energy model off, so only the rate moves;
  ``heavy`` is 0.15);
- ``clutter``: the probability of a noise ball (up to 150 points, 0.3 m) and of random points in
  the subject's box (up to 50) per frame (``heavy`` is 0.5 each).

Writes results/noise_study/: noise_study.csv, table.md, config.json, noise.png (a column per sweep).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: put the repository root first on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402

from studies import common  # noqa: E402

STUDY = "noise_study"
SWEEPS = {
    # name: (default levels, quick levels, (lo, hi), x label, heavy preset's level)
    # Past the heavy preset far enough to hurt: a window samples 64 of a crop's points (quick), so
    # dropout must leave fewer than that (0.85-0.9 of about 380) before the models see fewer
    # points, and the range noise must reach tens of cm (30x the datasheet's) to smear the silhouette.
    "sigma": ((0, 1, 3, 10, 20, 40), (0, 3, 10, 30), (0, 50), "range noise (x datasheet sigma)", 3.0),
    "dropout": ((0, 0.05, 0.15, 0.3, 0.5, 0.7, 0.85, 0.9), (0, 0.15, 0.5, 0.75, 0.9), (0, 0.95),
                "dropout rate (share of returns lost)", 0.15),
    "clutter": ((0, 0.25, 0.5, 1.0), (0, 0.5, 1.0), (0, 1), "clutter probability per frame", 0.5),
}


def effects_for(sweep: str, level: float) -> dict:
    """Effects overrides (over the clean preset) for one level of one sweep; level 0 is the clean
    sensor itself (one data set shared by the three sweeps)."""
    if sweep not in SWEEPS:
        raise ValueError(f"sweep {sweep!r} unknown, expected one of {', '.join(SWEEPS)}")
    if level == 0:
        return {}
    if sweep == "sigma":
        return {"noise": {"enabled": True, "scale": float(level)}}
    if sweep == "dropout":
        return {"dropout": {"enabled": True, "base_rate": float(level), "detection": False}}
    if sweep == "clutter":
        return {"clutter": {"enabled": True, "ball_probability": float(level), "ball_max_points": 150,
                            "ball_radius": 0.3, "box_probability": float(level), "box_max_points": 50}}


def run(args) -> dict:
    ctx = common.context_from_args(args, STUDY)
    quick = ctx.args["size"] != "full"
    levels = {}
    for name, (full, q, (lo, hi), _, _) in SWEEPS.items():
        levels[name] = common.parse_levels(getattr(args, name), q if quick else full, name, lo, hi)
    cells = common.Cells(ctx.cache, STUDY)
    ctx.log(f"{STUDY}: size {ctx.args['size']}, seeds {list(ctx.seeds)}, levels {levels}")
    from simlidar.body import load_body
    body = load_body()
    rows: list = []
    for seed in ctx.seeds:
        for sweep, lv in levels.items():
            for level in lv:
                spec = ctx.test_spec(seed, noise="clean").with_(effects=effects_for(sweep, level))
                rows += common.evaluate_level(ctx, cells, spec, seed, {"mode": sweep, "level": float(level)},
                                              body=body)
    common.stop_if_data_only(ctx)
    md = ["# Noise study\n\n",
          f"Size **{ctx.args['size']}**, seeds {list(ctx.seeds)} (mean ± std over seeds; {common.seed_note(ctx)}). Each sweep starts from the "
          "clean sensor and turns one effect up; errors in mm (Accel mm/frame^2).\n"]
    for sweep, (_, _, _, xlabel, heavy) in SWEEPS.items():
        md.append(f"\n## {sweep}: against {xlabel} (heavy preset: {heavy:g})\n\n")
        for metric in ("mpjpe", "pa_mpjpe", "accel", "points"):
            md.append(f"{common.METRIC_LABELS[metric]}\n\n")
            md.append(common.markdown_table(common.data_rows(rows) if metric == "points" else rows, "model", "level",
                                            metric, filt=lambda r, s=sweep: r["mode"] == s, col_fmt=lambda c: f"{c:g}"))
            md.append("\n")
    md = "".join(md)
    common.write_results(ctx, rows, {"levels": levels, "base_effects": "clean",
                                     "effects": {s: {str(v): effects_for(s, v) for v in lv} for s, lv in levels.items()}},
                         md)
    common.plot_panels(rows, ctx.out / "noise.png", "level", common.METRICS, "",
                       panels=[(f"{s} (heavy = {SWEEPS[s][4]:g})", lambda r, s=s: r["mode"] == s, SWEEPS[s][3])
                               for s in levels], title="Noise study: one effect at a time over the clean sensor")
    ctx.log(f"wrote {ctx.out}/{STUDY}.csv, table.md, config.json, noise.png")
    print(md)
    return {"rows": rows, "out": ctx.out}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/noise_study.py", description=__doc__.split("\n")[0])
    common.add_common_args(p, STUDY)
    p.add_argument("--sigma", default=None, help="range-noise multiples of the datasheet sigma (0..50)")
    p.add_argument("--dropout", default=None, help="dropout base rates (0..0.95)")
    p.add_argument("--clutter", default=None, help="clutter probabilities per frame (0..1)")
    return p


def main(argv=None) -> int:
    return common.main(parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
