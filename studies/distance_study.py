"""Distance study: points on the body and each model's error against subject distance, per sensor.

    python studies/distance_study.py --quick
    python studies/distance_study.py --distances 5,10,15,20,30,40 --sensors ouster-os1-128,velodyne-vlp16,livox-avia

An open field (``studies.common.FIELD_XML``: a ground plane, the sensor on a 1.8 m pole) so nothing but
the distance and the sensor changes: the same test sequences (subjects, motions, headings, noise
draws) with the middle frame of the subject's motion at each distance, from 5 to 40 m, for each
sensor at 10 frames per second. The subject's bearing is drawn within +-40 degrees of the
sensor's forward axis (``simlidar.generate``): a Livox whose field of view is narrower sees some
sequences not at all, which is part of what the study measures (see ``points``).

Writes results/distance_study/: distance_study.csv, table.md, config.json, distance.png (points
on the body, MPJPE, PA-MPJPE, Accel against distance; a panel per sensor).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: put the repository root first on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402

from studies import common  # noqa: E402

STUDY = "distance_study"
DISTANCES = (5.0, 10.0, 15.0, 20.0, 30.0, 40.0)
QUICK_DISTANCES = (5.0, 10.0, 20.0, 40.0)
SENSORS = ("ouster-os1-128", "velodyne-vlp16", "livox-avia")
FPS = 10.0

def parse_sensors(text: str | None) -> tuple[str, ...]:
    from simlidar.sensors import SENSOR_NAMES
    if text is None:
        return SENSORS
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in SENSOR_NAMES]
    if bad or not names:
        raise ValueError(f"--sensors: {', '.join(bad) or 'none given'} unknown, expected some of {', '.join(SENSOR_NAMES)}")
    return names


def run(args) -> dict:
    ctx = common.context_from_args(args, STUDY)
    distances = common.parse_levels(args.distances, QUICK_DISTANCES if ctx.args["size"] != "full" else DISTANCES,
                                    "distances", 2.0, 100.0)
    sensors = parse_sensors(args.sensors)
    cells = common.Cells(ctx.cache, STUDY)
    scene = str(common.field_scene(ctx.cache / "scenes"))
    ctx.log(f"{STUDY}: size {ctx.args['size']}, seeds {list(ctx.seeds)}, distances {list(distances)} m, "
            f"sensors {list(sensors)}")
    from simlidar.body import load_body
    body = load_body()
    rows: list = []
    for seed in ctx.seeds:
        for sensor in sensors:
            for d in distances:
                spec = ctx.test_spec(seed, scene=scene, sensor=sensor, fps=FPS, distance=[d, d], mount="lidar_pole")
                rows += common.evaluate_level(ctx, cells, spec, seed, {"mode": sensor, "level": d}, body=body)
    common.stop_if_data_only(ctx)
    md = ["# Distance study\n\n",
          f"Size **{ctx.args['size']}**, seeds {list(ctx.seeds)} (mean ± std over seeds; {common.seed_note(ctx)}); an open field, "
          f"{FPS:g} fps. Errors in mm (Accel mm/frame^2) against the subject's distance (m).\n"]
    md.append("\n## Measured points per frame in the subject's crop\n\n")
    pts = [r for r in rows if r["metric"] == "points" and r["model"] == common.TRIVIAL_NAME]
    md.append(common.markdown_table([{**r, "model": r["mode"]} for r in pts], "model", "level", "points",
                                    fmt="{:.0f}", col_fmt=lambda c: f"{c:g} m"))
    for metric in common.METRICS:
        md.append(f"\n## {common.METRIC_LABELS[metric]}\n\n")
        md.append(common.markdown_table([{**r, "model": f"{r['model']} / {r['mode']}"} for r in rows], "model", "level",
                                        metric, col_fmt=lambda c: f"{c:g} m"))
    md = "".join(md)
    common.write_results(ctx, rows, {"distances_m": distances, "sensors": sensors, "fps": FPS,
                                     "scene": common.FIELD_XML}, md)
    common.plot_panels(rows, ctx.out / "distance.png", "level", ("points",) + common.METRICS,
                       "subject distance (m)", panels=[(s, lambda r, s=s: r["mode"] == s) for s in sensors],
                       title="Distance study")
    ctx.log(f"wrote {ctx.out}/{STUDY}.csv, table.md, config.json, distance.png")
    print(md)
    return {"rows": rows, "out": ctx.out}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/distance_study.py", description=__doc__.split("\n")[0])
    common.add_common_args(p, STUDY)
    p.add_argument("--distances", default=None, help="subject distances in m, each in 2..100 "
                                                     "(default 5,10,15,20,30,40; quick 5,10,20,40)")
    p.add_argument("--sensors", default=None, help=f"sensor names (default {','.join(SENSORS)})")
    return p


def main(argv=None) -> int:
    return common.main(parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
