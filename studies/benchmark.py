"""The BMLiCap benchmark: LiDARCap, Base (LiDARCap with a transformer) and BMLiCap on one fixed
simlidar benchmark, with the paper's ablations (Tables 2, 3 and 4) at the small size.

    python studies/benchmark.py --mode quick            # 20 runs of 80 steps, two at a time: under 20 minutes on 2 cores
    python studies/benchmark.py --mode full             # 25 runs of 432 steps: about 4 hours on 2 cores
    python studies/benchmark.py --list                  # the runs of a mode, and which are done
    python studies/benchmark.py --runs main/bmlicap/s0,t4/ms   # a subset (comma separated, or prefixes)
    python studies/benchmark.py --jobs 2                # two runs at once (each one thread: 2 cores)
    python studies/benchmark.py --epochs 10 --runs main/lidarcap,main/base,main/bmlicap
                                                        # a larger budget: runs-e10/, the same data

The benchmark, made by the script from fixed seeds (``simlidar.generate``): the ``street`` and
``crowd`` scenes with realistic sensor effects, three splits generated with different seeds (so
train, validation and test hold different sequences): ``train`` for training, ``val`` for the
checkpoint choice (``best.pt``: lowest validation MPJPE), ``test`` for the tables.

Runs, all at the small configurations and with the same budget (data, epochs, batch, seeds):

- ``main/<model>/s<seed>``: lidarcap, base (``lidarcap-transformer``) and bmlicap, every seed;
  ``main/bmlicap-pretrained/s<seed>``: BMLiCap as the paper trains it, its PointNet++ pretrained
  with ``bmlicap.pretrain --model bmlicap`` on the training frames, then ``--init-encoder``
  (first seed only in quick mode).
- ``t2/<repr>``: Table 2, the representation behind L_M (linear, DCT, B-spline; Bezier with TAD
  is ``main/bmlicap/s0``).
- ``t3/<schedule>-<tad|notad>``: Table 3, schedules x TAD (``(4, 8, 16)`` with TAD is the main run).
- ``t4/<components>``: Table 4's rows: multi-level tokens (ms), motion loss (ml), block mask
  (bm), aggregator (mma); all four is the main run, none of them is Base.

Every ablation runs at the first seed. Each run is a folder ``<work>/runs/<name>/`` holding
``bmlicap.train``'s run (its ``config.json`` has the configuration, seed and command) and
``eval/`` (``bmlicap.evaluate`` on the test split: metrics.md / metrics.csv / eval.json). A run
whose ``eval/metrics.csv`` exists is skipped; an interrupted training resumes (``--resume``); the
generated data and the pretrained encoder are made once and shared.

Results go to ``--out`` (default ``results/benchmark/<mode>``): ``results.md`` (the tables,
mean +- standard deviation over seeds, and the command), ``results.csv`` (one row per run and
method), ``errors.png`` (error against model, and the ablations), ``curves.png`` (validation
MPJPE against optimiser step of the main runs), ``config.json`` (mode, sizes,
seeds, command). Metrics are ``bmlicap.evaluate``'s: MPJPE, PA-MPJPE, PVE in mm, Accel in
mm/frame^2, PCK@0.3 / PCK@0.5; the trivial baseline (mean training pose at the point centroid)
comes from the same evaluation.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import statistics
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere: the repository's packages first
    sys.path.insert(0, str(ROOT))

from simlidar.atomic import atomic_path  # noqa: E402
from studies.common import MALLOC_ENV, run_child, stopped_line, stopping_children, versions  # noqa: E402

SCENES = ("street", "crowd")
SPLITS = ("train", "val", "test")
METRICS = (("mpjpe", "MPJPE (mm)"), ("pa_mpjpe", "PA-MPJPE (mm)"), ("pve", "PVE (mm)"),
           ("accel", "Accel (mm/frame^2)"), ("pck30", "PCK@0.3 (fraction)"), ("pck50", "PCK@0.5 (fraction)"))
TRIVIAL = "trivial (mean pose at centroid)"
MODEL_NAMES = {"lidarcap": "lidarcap", "base": "lidarcap-transformer", "bmlicap": "bmlicap",
               "bmlicap-pretrained": "bmlicap"}


@dataclass(frozen=True)
class Profile:
    """Sizes of one mode. sequences / frames: per scene and split; points: stored per crop."""
    name: str
    sequences: dict = field(default_factory=dict)  # split -> sequences per scene
    frames: int = 48
    points: int = 256
    seeds: tuple[int, ...] = (0, 1)
    epochs: int = 30
    pretrain_epochs: int = 5
    pretrained_seeds: int = 1  # how many of the seeds also train bmlicap-pretrained
    overrides: tuple[str, ...] = ()  # --set for every run (same budget for all models)
    bmlicap_overrides: tuple[str, ...] = ()  # --set for bmlicap runs only (network sizes)
    T: int = 16
    schedules: tuple[tuple[int, ...], ...] = ((16,), (8, 16), (4, 8, 16), (2, 4, 8, 16))
    main_schedule: tuple[int, ...] = (4, 8, 16)
    pretrain_points: int = 256
    data_seed: int = 2024
    runs_dir: str = "runs"  # under the work folder; --epochs N: runs-e<N>, beside the same data


PROFILES = {
    "quick": Profile("quick", sequences={"train": 8, "val": 2, "test": 3}, frames=32, points=256, seeds=(0, 1),
                     epochs=4, pretrain_epochs=2, pretrained_seeds=1, pretrain_points=64,
                     overrides=("window.points=64", "optim.batch_size=4")),
    # 25 runs of 432 steps at 8 x 128 points (about 2.5 CPU-seconds a step): about 4 hours on 2 cores
    "full": Profile("full", sequences={"train": 24, "val": 4, "test": 8}, frames=48, points=256, seeds=(0, 1, 2),
                    epochs=8, pretrain_epochs=5, pretrained_seeds=3, pretrain_points=128,
                    overrides=("window.points=128",)),
    # for the test: a few seconds per run on files the caller provides
    "tiny": Profile("tiny", sequences={"train": 1, "val": 1, "test": 1}, frames=12, points=32, seeds=(0,), epochs=1,
                    pretrain_epochs=1, pretrained_seeds=1, pretrain_points=32, T=8,
                    schedules=((8,), (4, 8), (2, 4, 8)), main_schedule=(4, 8),
                    overrides=("window.frames=8", "window.points=32", "window.stride=2", "optim.batch_size=3"),
                    bmlicap_overrides=("net.frames=8", "net.width=16", "net.layers=1", "net.heads=2", "net.ff=32",
                                       "net.head_hidden=16")),
}


@dataclass(frozen=True)
class Run:
    name: str
    model: str  # lidarcap | lidarcap-transformer | bmlicap
    seed: int
    table: str  # main | t2 | t3 | t4
    label: str  # the row label in its table
    overrides: tuple[str, ...] = ()
    pretrained: bool = False


def _sched(s) -> str:
    return "[" + ",".join(map(str, s)) + "]"


def plan(p: Profile) -> list[Run]:
    """Every run of a profile, in the order they are made (the main comparison first)."""
    runs = []
    for i, seed in enumerate(p.seeds):
        for key in ("lidarcap", "base", "bmlicap"):
            runs.append(Run(f"main/{key}/s{seed}", MODEL_NAMES[key], seed, "main", key))
        if i < p.pretrained_seeds:
            runs.append(Run(f"main/bmlicap-pretrained/s{seed}", "bmlicap", seed, "main", "bmlicap-pretrained",
                            pretrained=True))
    s0 = p.seeds[0]
    for rep in ("linear", "dct", "bspline"):
        runs.append(Run(f"t2/{rep}", "bmlicap", s0, "t2", rep, (f"net.representation={rep}",)))
    for sch in p.schedules:
        for tad in (True, False):
            if tuple(sch) == tuple(p.main_schedule) and tad:
                continue  # the main run
            if len(sch) == 1 and not tad:
                continue  # one level is the full fit: TAD changes nothing
            tag = "-".join(map(str, sch)) + ("-tad" if tad else "-notad")
            runs.append(Run(f"t3/{tag}", "bmlicap", s0, "t3", f"{_sched(sch)} {'TAD' if tad else 'no TAD'}",
                            (f"net.schedule={_sched(sch)}", f"net.tad={str(tad).lower()}")))
    off_ml = ("loss.motion=0", "loss.joints=1", "loss.fused=false")
    for tag, ov in (("ms", ("net.block_mask=false", "net.aggregator=false") + off_ml),
                    ("ms-ml", ("net.block_mask=false", "net.aggregator=false")),
                    ("ms-ml-bm", ("net.aggregator=false",)),
                    ("ms-ml-mma", ("net.block_mask=false",))):
        runs.append(Run(f"t4/{tag}", "bmlicap", s0, "t4", tag.replace("-", " + "), ov))
    return runs


def select(runs: list[Run], spec: str | None) -> list[Run]:
    """The runs named by a comma-separated list of names or name prefixes (None: all)."""
    if not spec:
        return runs
    out = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        hit = [r for r in runs if r.name == item or r.name.startswith(item.rstrip("/") + "/")]
        if not hit:
            raise ValueError(f"--runs: no run {item!r} (expected names or prefixes such as main, t3, "
                             f"main/bmlicap/s0; see --list)")
        out.extend(r for r in hit if r not in out)
    return [r for r in runs if r in out]


# ----------------------------------------------------------------------------- steps

def _env(threads: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads), **MALLOC_ENV)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    return env


def _call(argv: list[str], threads: int, log) -> None:
    log("  $ " + " ".join(argv[2:] if argv[0] == sys.executable else argv))
    r = run_child(argv, env=_env(threads), cwd=str(ROOT))
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["(no output)"]
        raise RuntimeError(f"{argv[2] if len(argv) > 2 else argv[0]} failed (exit {r.returncode}): {tail[0]}")


def data_path(work: pathlib.Path, split: str, scene: str) -> pathlib.Path:
    return work / "data" / f"{split}_{scene}" / "dataset.h5"


def make_data(p: Profile, work: pathlib.Path, threads: int, log, jobs: int = 1) -> None:
    """Generate every split of every scene that is not there yet (fixed seeds per split and scene)."""
    todo = []
    for si, split in enumerate(SPLITS):
        for ci, scene in enumerate(SCENES):
            path = data_path(work, split, scene)
            if path.is_file():
                continue
            seed = p.data_seed + 100 * si + 10 * ci
            todo.append([sys.executable, "-m", "simlidar.generate", "--scene", scene, "--sequences",
                         str(p.sequences[split]), "--frames", str(p.frames), "--noise", "realistic", "--points",
                         str(p.points), "--seed", str(seed), "--out", str(path.parent), "--quiet"]
                        + (["--resume"] if path.parent.exists() else []))
    with ThreadPoolExecutor(max(1, jobs)) as pool, stopping_children():
        for f in [pool.submit(_call, argv, threads, log) for argv in todo]:
            f.result()


_PRETRAIN_LOCK = threading.Lock()  # with --jobs, the first pretrained run makes the encoder, the others wait


def pretrain(p: Profile, work: pathlib.Path, threads: int, log) -> pathlib.Path:
    enc = work / "pretrain" / "encoder.pt"
    with _PRETRAIN_LOCK:
        if enc.is_file():
            return enc
        data = [a for scene in SCENES for a in ("--data", str(data_path(work, "train", scene)))]
        _call([sys.executable, "-m", "bmlicap.pretrain", *data, "--out", str(enc.parent), "--model", "bmlicap",
               "--epochs", str(p.pretrain_epochs), "--points", str(p.pretrain_points), "--seed", "0", "--quiet"],
              threads, log)
    return enc


def train_args(p: Profile, run: Run, work: pathlib.Path, encoder: pathlib.Path | None) -> list[str]:
    out = work / p.runs_dir / run.name
    data = [a for scene in SCENES for a in ("--data", str(data_path(work, "train", scene)))]
    val = [a for scene in SCENES for a in ("--val", str(data_path(work, "val", scene)))]
    sets = list(p.overrides) + (list(p.bmlicap_overrides) if run.model == "bmlicap" else []) + list(run.overrides)
    if run.model == "bmlicap" and not any(s.startswith("net.schedule=") for s in sets):
        sets.append(f"net.schedule={_sched(p.main_schedule)}")
    argv = [sys.executable, "-m", "bmlicap.train", "--model", run.model, "--config", "small", *data, *val,
            "--out", str(out), "--epochs", str(p.epochs), "--seed", str(run.seed), "--quiet", "--device", "cpu"]
    for s in sets:
        argv += ["--set", s]
    if run.pretrained:
        argv += ["--init-encoder", str(encoder)]
    return argv


def do_run(p: Profile, run: Run, work: pathlib.Path, threads: int, log) -> str:
    out = work / p.runs_dir / run.name
    metrics_csv = out / "eval" / "metrics.csv"
    if metrics_csv.is_file():
        return "skipped (done)"
    encoder = pretrain(p, work, threads, log) if run.pretrained else None
    t0 = time.monotonic()
    if (out / "last.pt").is_file():
        import torch
        done = torch.load(out / "last.pt", weights_only=True, map_location="cpu")
        if not (int(done["epoch"]) >= p.epochs and int(done["batch"]) == 0):
            _call([sys.executable, "-m", "bmlicap.train", "--out", str(out), "--resume", "--quiet", "--device", "cpu"],
                  threads, log)
    else:
        _call(train_args(p, run, work, encoder), threads, log)
    test = [a for scene in SCENES for a in ("--data", str(data_path(work, "test", scene)))]
    _call([sys.executable, "-m", "bmlicap.evaluate", "--ckpt", str(out / "best.pt"), *test, "--out", str(out / "eval"),
           "--quiet", "--device", "cpu"], threads, log)
    return f"done in {(time.monotonic() - t0) / 60:.1f} min"


# ----------------------------------------------------------------------------- tables

def read_metrics(path: pathlib.Path) -> dict[str, dict[str, float]]:
    """{method: {metric key: value}} of the ``all`` rows of an evaluation's metrics.csv."""
    out = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["sequence"] != "all":
                continue
            out[row["method"]] = {k: float(row[h]) if row[h] not in ("", "nan") else float("nan") for k, h in METRICS}
    return out


def read_log(path: pathlib.Path) -> dict:
    """From a run's log.csv: epochs, first and best validation MPJPE (mm), last training loss, minutes."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    val = [float(r["val_mpjpe_mm"]) for r in rows]
    return {"epochs": int(rows[-1]["epoch"]), "val_first": val[0], "val_best": min(val),
            "loss_first": float(rows[0]["loss"]), "loss_last": float(rows[-1]["loss"]),
            "minutes": float(rows[-1]["minutes"])}


def _mean_sd(xs: list[float]) -> tuple[float, float]:
    xs = [x for x in xs if x == x]
    if not xs:
        return float("nan"), float("nan")
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def _fmt(key: str, m: float, sd: float | None, n: int) -> str:
    if m != m:
        return "-"
    f = "{:.3f}" if key.startswith("pck") else "{:.1f}"
    return f.format(m) + (f" ± {f.format(sd)}" if sd is not None and n > 1 else "")


def collect(p: Profile, runs: list[Run], work: pathlib.Path) -> tuple[list[dict], dict]:
    """CSV rows (one per finished run and method) and the aggregated tables."""
    rows, res = [], {}
    for r in runs:
        path = work / p.runs_dir / r.name / "eval" / "metrics.csv"
        if not path.is_file():
            continue
        m = read_metrics(path)
        res[r.name] = m
        for method, vals in m.items():
            rows.append({"run": r.name, "table": r.table, "label": r.label, "seed": r.seed, "method": method, **vals})
    tables: dict[str, list] = {"main": [], "regressed": [], "t2": [], "t3": [], "t4": []}
    # the main comparison: mean +- sd over seeds of each model's row, the trivial baseline beside
    groups: dict[str, list[dict]] = {}
    for r in runs:
        if r.table == "main" and r.name in res:
            groups.setdefault(r.label, []).append(res[r.name][r.model])
            groups.setdefault("trivial", []).append(res[r.name][TRIVIAL])
    for label in ("trivial", "lidarcap", "base", "bmlicap", "bmlicap-pretrained"):
        if label in groups:
            g = groups[label]
            tables["main"].append((label, len(g), {k: _mean_sd([x[k] for x in g]) for k, _ in METRICS}))
    # the joints before the IK (the temporal model's / the aggregator's): where the error comes from
    reg: dict[str, list[dict]] = {}
    for r in runs:
        if r.table == "main" and r.name in res:
            reg.setdefault(r.label, []).append(res[r.name][f"{r.model} (regressed joints)"])
    for label, g in reg.items():
        tables["regressed"].append((label, len(g), {k: _mean_sd([x[k] for x in g]) for k, _ in METRICS}))
    s0 = p.seeds[0]
    ref = {lab: res.get(f"main/{lab}/s{s0}") for lab in ("base", "bmlicap")}
    for t in ("t2", "t3", "t4"):
        if t == "t4" and ref["base"]:
            tables[t].append(("Base (none)", 1, {k: (ref["base"]["lidarcap-transformer"][k], None) for k, _ in METRICS}))
        for r in runs:
            if r.table == t and r.name in res:
                tables[t].append((r.label, 1, {k: (res[r.name]["bmlicap"][k], None) for k, _ in METRICS}))
        if ref["bmlicap"]:
            main_label = {"t2": "bezier (TAD)", "t3": f"{_sched(p.main_schedule)} TAD (main)",
                          "t4": "ms + ml + bm + mma (main)"}[t]
            tables[t].append((main_label, 1, {k: (ref["bmlicap"]["bmlicap"][k], None) for k, _ in METRICS}))
    return rows, tables


TITLES = {"main": "Main comparison (test split, best validation checkpoint; mean ± sd over seeds)",
          "regressed": "The same runs' joints before the IK (LiDARCap/Base: the joint head; BMLiCap: the finest "
                       "fused level; no mesh, so no PVE)",
          "t2": "Table 2: the representation behind L_M (seed {s0})",
          "t3": "Table 3: level schedules x TAD (seed {s0})",
          "t4": "Table 4: components (ms multi-level tokens, ml motion loss, bm block mask, mma aggregator; seed {s0})"}


def to_markdown(p: Profile, tables: dict, command: str, missing: list[str], logs: dict | None = None,
                wall: str | None = None) -> str:
    lines = [f"# BMLiCap benchmark ({p.name} mode)", "",
             f"Made by `{command}`." + (f" {wall}" if wall else ""), "",
             f"Data: simlidar `street` + `crowd`, realistic effects; per scene {p.sequences['train']} train / "
             f"{p.sequences['val']} val / {p.sequences['test']} test sequences of {p.frames} frames (seed "
             f"{p.data_seed}). Training: small configurations, {p.epochs} epochs, seeds {list(p.seeds)}, overrides "
             f"{list(p.overrides) or 'none'}.", ""]
    if missing:
        lines += [f"Not finished: {', '.join(missing)}.", ""]
    tail = []
    if logs:
        tail += ["## Training runs (validation MPJPE in mm after the first epoch and at the best one)", "",
                  "| run | epochs | loss first -> last | val MPJPE first -> best | minutes |", "|---|---:|---:|---:|---:|"]
        for name, g in logs.items():
            tail.append(f"| {name} | {g['epochs']} | {g['loss_first']:.3f} -> {g['loss_last']:.3f} | "
                        f"{g['val_first']:.1f} -> {g['val_best']:.1f} | {g['minutes']:.1f} |")
        tail.append("")
    head = "| model | n | " + " | ".join(h for _, h in METRICS) + " |"
    sep = "|---|---:|" + "---:|" * len(METRICS)
    for t in ("main", "regressed", "t2", "t3", "t4"):
        if not tables[t]:
            continue
        lines += [f"## {TITLES[t].format(s0=p.seeds[0])}", "", head, sep]
        for label, n, vals in tables[t]:
            lines.append(f"| {label} | {n} | " + " | ".join(_fmt(k, *vals[k], n) for k, _ in METRICS) + " |")
        lines.append("")
    return "\n".join(lines + tail)


def draw(tables: dict, path: pathlib.Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    panels = [("main", k) for k in ("mpjpe", "pa_mpjpe", "accel")] + [(t, "mpjpe") for t in ("t2", "t3", "t4")]
    panels = [(t, k) for t, k in panels if tables[t]]
    if not panels:
        return
    names = dict(METRICS)
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    for ax, (t, k) in zip(axes.flat, panels):
        labels = [lab for lab, _, _ in tables[t]]
        m = np.array([v[k][0] for _, _, v in tables[t]])
        sd = np.array([v[k][1] if v[k][1] is not None else 0.0 for _, _, v in tables[t]])
        colors = ["tab:gray" if "trivial" in lab or "Base" in lab else
                  ("tab:red" if "bmlicap" in lab or "main" in lab or t != "main" else "tab:blue") for lab in labels]
        ax.bar(range(len(m)), m, yerr=sd, color=colors, capsize=3)
        ax.set_xticks(range(len(m)), labels, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(names[k])
        ax.set_title({"main": "main comparison", "t2": "Table 2 (representation)", "t3": "Table 3 (schedule x TAD)",
                      "t4": "Table 4 (components)"}[t] + f": {names[k]}", fontsize=9)
        finite = m[np.isfinite(m)]
        if len(finite):
            ax.set_ylim(0.8 * finite.min() if t != "main" else 0, 1.05 * (finite + sd[np.isfinite(m)]).max())
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def read_curve(path: pathlib.Path) -> tuple[list[int], list[float]]:
    """(optimiser steps, validation MPJPE in mm) at the end of every epoch of a run's log.csv."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [int(r["step"]) for r in rows], [float(r["val_mpjpe_mm"]) for r in rows]


def draw_curves(p: Profile, runs: list[Run], work: pathlib.Path, path: pathlib.Path, title: str) -> None:
    """Validation MPJPE against optimiser step of the main comparison's runs (one line per run,
    one colour per model): is the budget spent before the curves flatten?"""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"lidarcap": "tab:blue", "base": "tab:gray", "bmlicap": "tab:red", "bmlicap-pretrained": "tab:orange"}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    drawn = set()
    for r in runs:
        log = work / p.runs_dir / r.name / "log.csv"
        if r.table != "main" or not log.is_file():
            continue
        steps, val = read_curve(log)
        if not steps:
            continue
        ax.plot(steps, val, "-o", ms=3, color=colors[r.label], label=None if r.label in drawn else r.label,
                alpha=0.85, ls="-" if r.seed == p.seeds[0] else "--")
        drawn.add(r.label)
    if not drawn:
        plt.close(fig)
        return
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("validation MPJPE (mm)")
    ax.set_title(title + " (dashed: later seeds)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def write_results(p: Profile, runs: list[Run], work: pathlib.Path, out: pathlib.Path, command: str,
                  wall: str | None = None) -> str:
    """The tables, CSV, config.json and figures of every finished run; ``wall``: a sentence on the
    invocation's wall time, for its last write."""
    rows, tables = collect(p, runs, work)
    missing = [r.name for r in runs if not (work / p.runs_dir / r.name / "eval" / "metrics.csv").is_file()]
    logs = {r.name: read_log(work / p.runs_dir / r.name / "log.csv") for r in runs
            if (work / p.runs_dir / r.name / "eval" / "metrics.csv").is_file()}
    md = to_markdown(p, tables, command, missing, {k: v for k, v in logs.items() if v}, wall)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "results.md") as tmp:
        tmp.write_text(md)
    with atomic_path(out / "results.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, ["run", "table", "label", "seed", "method"] + [k for k, _ in METRICS])
            w.writeheader()
            w.writerows(rows)
    with atomic_path(out / "config.json") as tmp:
        tmp.write_text(json.dumps({"profile": asdict(p), "runs": [asdict(r) for r in runs], "command": command,
                                   "work": str(work), "missing": missing, "wall": wall,
                                   "versions": versions()}, indent=2) + "\n")
    draw(tables, out / "errors.png", f"BMLiCap benchmark, {p.name} mode (test split)")
    draw_curves(p, runs, work, out / "curves.png", f"BMLiCap benchmark, {p.name} mode: learning curves")
    return md


# ----------------------------------------------------------------------------- the command

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/benchmark.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=sorted(PROFILES), default="quick", help="quick | full (tiny: for the tests)")
    p.add_argument("--work", default=None, help="data and run folders (default runs/benchmark/<mode>)")
    p.add_argument("--out", default=None, help="tables and figure (default results/benchmark/<mode>)")
    p.add_argument("--runs", default=None, help="comma-separated run names or prefixes (default: all)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per child process (default 1)")
    p.add_argument("--jobs", type=int, default=2,
                   help="runs (and data splits) made at once, each a child process of --threads threads "
                        "(default 2: the 2 cores the quick mode is sized for)")
    p.add_argument("--epochs", type=int, default=None,
                   help="training epochs instead of the mode's (a larger budget; default folders get -e<N>)")
    p.add_argument("--list", action="store_true", help="list the runs and whether they are done, then stop")
    p.add_argument("--data-only", action="store_true", help="generate the benchmark data, then stop")
    return p


def main(argv=None) -> int:
    """The command; Ctrl-C or SIGTERM stops the runs under way (each training saves its place)
    and exits 130 or 143 in one line: the same command continues."""
    from simlidar.generate.signals import sigterm_as_interrupt
    try:
        with sigterm_as_interrupt():
            return _main(argv)
    except KeyboardInterrupt as e:
        return stopped_line(e, "finished runs are kept, a stopped training resumes")


def _main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        prof = PROFILES[args.mode]
        if args.threads < 1:
            raise ValueError(f"--threads is {args.threads}, expected >= 1")
        if args.jobs < 1:
            raise ValueError(f"--jobs is {args.jobs}, expected >= 1")
        if args.epochs is not None:
            if args.epochs < 1:
                raise ValueError(f"--epochs is {args.epochs}, expected >= 1")
            prof = replace(prof, name=f"{prof.name}-e{args.epochs}", epochs=args.epochs,
                           runs_dir=f"runs-e{args.epochs}")
        everything = plan(prof)
        runs = select(everything, args.runs)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    work = pathlib.Path(args.work or ROOT / "runs" / "benchmark" / args.mode)
    out = pathlib.Path(args.out or ROOT / "results" / "benchmark" / prof.name)
    done = lambda r: (work / prof.runs_dir / r.name / "eval" / "metrics.csv").is_file()  # noqa: E731
    if args.list:
        for r in runs:
            print(f"{'done' if done(r) else 'todo'}  {r.name}  ({r.model}, seed {r.seed})")
        return 0
    command = "python studies/benchmark.py " + " ".join(argv if argv is not None else sys.argv[1:])
    t0 = time.monotonic()
    print(f"benchmark {prof.name}: {len(runs)} runs, {args.jobs} at a time, work {work}, results {out}", flush=True)
    try:
        make_data(prof, work, args.threads, print, args.jobs)
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.data_only:
        print(f"data in {work / 'data'}")
        return 0
    lock, failed = threading.Lock(), []

    def one(i: int, r: Run) -> None:
        if failed:  # a run failed: start no new ones (those under way finish)
            return
        log = (lambda s: print(f"  [{r.name}] {s.strip()}", flush=True)) if args.jobs > 1 else print
        print(f"[{i + 1}/{len(runs)}] {r.name}", flush=True)
        try:
            status = do_run(prof, r, work, args.threads, log)
        except RuntimeError as e:
            failed.append(str(e))
            return
        with lock:
            print(f"  {r.name}: {status}", flush=True)
            write_results(prof, everything, work, out, command)  # the tables so far, after every run

    with ThreadPoolExecutor(args.jobs) as pool, stopping_children():
        for f in [pool.submit(one, i, r) for i, r in enumerate(runs)]:
            f.result()
    if failed:
        for e in failed:
            print(f"error: {e}", file=sys.stderr)
        write_results(prof, everything, work, out, command)
        return 1
    wall = (f"This invocation: {len(runs)} runs, {args.jobs} at a time, {(time.monotonic() - t0) / 60:.1f} min of "
            f"wall time (data and pretraining included), finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
            f"on {os.cpu_count()} CPUs.")
    md = write_results(prof, everything, work, out, command, wall)
    print(md)
    print(f"{len(runs)} runs in {(time.monotonic() - t0) / 60:.1f} min; wrote {out / 'results.md'}, results.csv, "
          "errors.png, curves.png", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
