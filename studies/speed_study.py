"""Speed study: each model's error against locomotion speed, with the sensor's rolling sweep on and off.

    python studies/speed_study.py --quick
    python studies/speed_study.py --speeds 0.8,2,3.5,5,6 --ckpt lidarcap=runs/a/best.pt

The open field (``studies.common.FIELD_XML``; the lab is too small for a 6 m/s sprint), the
subject's middle frame 8-12 m from the sensor. Every level is the same test sequences (subjects,
positions, headings, noise draws from the same run seeds) with the subject moving at one speed, from a walk (0.8 m/s) to a sprint (6 m/s); the
gait is the one that covers the speed (walk up to 2 m/s, jog to 3.2 m/s, run above). Each is made
twice: with motion distortion (the realistic preset's 9 sectors per sweep: a body part is seen at
the time the sweep passes it) and without (one sector: a frozen frame at the frame's time), so
the distortion's own share of the error at each speed is the gap between the two lines.

Writes results/speed_study/: speed_study.csv, table.md, config.json, speed.png (MPJPE, PA-MPJPE,
Accel against speed; a panel each for distortion on and off).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: put the repository root first on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402

from studies import common  # noqa: E402

STUDY = "speed_study"
SPEEDS = (0.8, 1.5, 2.5, 3.5, 4.5, 6.0)
QUICK_SPEEDS = (0.8, 2.5, 4.5, 6.0)
DISTORTION = {"on": None, "off": 1}  # None: the preset's sectors; 1: a frozen frame
DISTANCE = (8.0, 12.0)  # m, the middle frame's; a sprint covers 20 m in a sequence


def gait_for(speed: float) -> str:
    """The locomotion action that covers ``speed`` m/s (simlidar.motions.gait.GAITS ranges)."""
    return "walk" if speed <= 2.0 else ("jog" if speed <= 3.2 else "run")


def run(args) -> dict:
    ctx = common.context_from_args(args, STUDY)
    speeds = common.parse_levels(args.speeds, QUICK_SPEEDS if ctx.args["size"] != "full" else SPEEDS,
                                 "speeds", 0.5, 6.5)
    cells = common.Cells(ctx.cache, STUDY)
    ctx.log(f"{STUDY}: size {ctx.args['size']}, seeds {list(ctx.seeds)}, speeds {list(speeds)} m/s")
    from simlidar.body import load_body
    body = load_body()
    scene = str(common.field_scene(ctx.cache / "scenes"))
    rows: list = []
    for seed in ctx.seeds:
        for v in speeds:
            for mode, sectors in DISTORTION.items():
                spec = ctx.test_spec(seed, scene=scene, mount="lidar_pole", distance=list(DISTANCE),
                                     motions=[[gait_for(v), 1.0]], speed=[v, v], distortion=sectors)
                rows += common.evaluate_level(ctx, cells, spec, seed, {"level": v, "mode": f"distortion {mode}",
                                                                       "gait": gait_for(v)}, body=body)
    common.stop_if_data_only(ctx)
    md = ["# Speed study\n\n",
          f"Size **{ctx.args['size']}**, seeds {list(ctx.seeds)} (mean ± std over seeds; {common.seed_note(ctx)}). Errors in mm (Accel "
          "mm/frame^2), against the subject's speed (m/s). Gaits: "
          + ", ".join(f"{v:g} m/s {gait_for(v)}" for v in speeds) + ".\n"]
    for mode in DISTORTION:
        for metric in common.METRICS:
            md.append(f"\n## Distortion {mode}: {common.METRIC_LABELS[metric]}\n\n")
            md.append(common.markdown_table(rows, "model", "level", metric,
                                            filt=lambda r, m=mode: r["mode"] == f"distortion {m}",
                                            col_fmt=lambda c: f"{c:g} m/s"))
    md.append("\n## Distortion on minus off: MPJPE (mm), mean over seeds\n\n")
    diff = []
    on = {(r["model"], r["level"], r["seed"]): r["value"] for r in rows
          if r["metric"] == "mpjpe" and r["mode"] == "distortion on"}
    for r in rows:
        if r["metric"] == "mpjpe" and r["mode"] == "distortion off" and (r["model"], r["level"], r["seed"]) in on:
            diff.append({**r, "metric": "gap", "value": on[(r["model"], r["level"], r["seed"])] - r["value"]})
    md.append(common.markdown_table(diff, "model", "level", "gap", col_fmt=lambda c: f"{c:g} m/s"))
    md = "".join(md)
    common.write_results(ctx, rows, {"speeds_m_s": speeds, "distortion_sectors": DISTORTION,
                                     "scene": common.FIELD_XML, "distance_m": DISTANCE,
                                     "gaits": {v: gait_for(v) for v in speeds}}, md)
    common.plot_panels(rows, ctx.out / "speed.png", "level", common.METRICS, "subject speed (m/s)",
                       panels=[(f"motion distortion {m}", lambda r, m=m: r["mode"] == f"distortion {m}")
                               for m in DISTORTION], title="Speed study")
    ctx.log(f"wrote {ctx.out}/{STUDY}.csv, table.md, config.json, speed.png")
    print(md)
    return {"rows": rows, "out": ctx.out}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/speed_study.py", description=__doc__.split("\n")[0])
    common.add_common_args(p, STUDY)
    p.add_argument("--speeds", default=None, help="speeds in m/s, each in 0.5..6.5 (default 0.8,1.5,2.5,3.5,4.5,6; "
                                                  "quick 0.8,2.5,4.5,6)")
    return p


def main(argv=None) -> int:
    return common.main(parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
