"""Score a trained checkpoint on a dataset: the paper's metric table, overall and per sequence.

Command line::

    python -m bmlicap.evaluate --ckpt runs/X/best.pt --data FILE [--data FILE2 ...] [--out DIR]
        [--batch-size 8] [--no-pve] [--betas auto|file|zero] [--device cpu|cuda]

``--data`` is any file or folder ``bmlicap.data.read`` reads, a ``simlidar.generate`` output
folder (holding one ``.h5``) included. Windows are cut as the run cut its validation windows
(``config.window``, non-overlapping, the same normalisation; point sampling from a fixed seed,
so scores repeat). Rows of the table:

- the model (``lidarcap`` / ``lidarcap-transformer`` / ``bmlicap``): joints by forward kinematics of the
  predicted rotations with the ground-truth betas (the model predicts no shape, as LiDARCap),
  placed at the regressed root;
- ``<model> (regressed joints)``: the temporal model's joint head (bmlicap: the aggregator's finest
  fused level), before the IK (no mesh, no PVE);
- ``trivial (mean pose at centroid)``: the mean training pose (stored in the checkpoint), with
  the ground-truth betas, its pelvis at each frame's point centroid.

Metrics (``bmlicap.metrics``, REFERENCE.md section 2): MPJPE, PA-MPJPE and PVE in mm (root
aligned), PCK@0.3 / PCK@0.5 as fractions of joints within 0.3 / 0.5 of a 0.5127 m torso, and
two acceleration errors in mm/frame^2 (no fps scaling): ``Accel`` as LiDARCap computes it, each
test sequence's windows laid end to end in frame order so the seams between windows count
(with its m/s^2 conversion beside it when the data have one frame rate), and ``Accel
in-window``, second differences inside each window only.

Body and betas. Ground truth and prediction are both posed through the same body
(``simlidar.body.load_body``: the licensed SMPL when ``SMPL_MODEL_DIR`` points at it, else the
default body) with the same betas: the betas convention of the data's authors as its reader
reports it (``Sequence.betas_convention``: LiDARCap's files are scored with zero betas, as
LiDARCap's packer and metrics do; the others with the file's betas), or ``--betas`` to choose.
Real (non-simlidar) data scored with the default body prints a one-line warning: its
numbers are not comparable with published ones. PVE runs over all of the body's vertices
(6,890 for SMPL), named in the table's ``PVE vertices`` column.

Writes ``metrics.md``, ``metrics.csv`` and ``eval.json`` (checkpoint, data, configuration) into
``--out`` (default: ``<checkpoint folder>/eval-<data stem>``) and prints the markdown table.
Bad input: one line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys
from collections import defaultdict
from dataclasses import replace

import numpy as np
import torch

from bmlicap import data as bdata
from bmlicap import metrics
from bmlicap.baselines import trivial_joints
from bmlicap.models import model_joints
from bmlicap.ik import forward_kinematics
from bmlicap.rotation6d import axis_angle_to_matrix
# Model loading lives with the run configuration; re-exported here, where callers first found it.
from bmlicap.runconfig import TrainConfig, load_model  # noqa: F401
from bmlicap.cli import check_out_dir, run_command, sweep_temporaries
from simlidar.atomic import atomic_path

__all__ = ["COLUMNS", "load_model", "predict", "metric_rows", "to_markdown", "main"]

# (key in the row dict, header with units)
COLUMNS = (("method", "method"), ("sequence", "sequence"), ("windows", "windows"), ("frames", "frames"),
           ("mpjpe", "MPJPE (mm)"), ("pa_mpjpe", "PA-MPJPE (mm)"), ("pve", "PVE (mm)"),
           ("pve_vertices", "PVE vertices"),
           ("accel", "Accel (mm/frame^2)"), ("accel_si", "Accel (m/s^2)"),
           ("accel_window", "Accel in-window (mm/frame^2)"),
           ("pck30", "PCK@0.3 (fraction)"), ("pck50", "PCK@0.5 (fraction)"))
TRIVIAL = "trivial (mean pose at centroid)"
BETAS = ("auto", "file", "zero")


def scoring_sequences(seqs, betas: str = "auto") -> list:
    """The sequences as they are scored: betas by their authors' convention, joints cleared.

    ``betas``: "auto" takes each sequence's ``betas_convention`` (what its reader knows of the
    format's authors), "file" / "zero" force one. Joints are cleared so that
    ``bmlicap.data.with_joints`` poses the ground truth through the same body as the
    prediction: a LiDARCap file's ``full_joints`` are SMPL's, and the loaded body may not be.
    Joints a reader posed with the authors' own body (``joints_body``: SLOPER4D's gendered
    SMPL, found beside the licensed one) stay, unless ``betas`` overrides the convention.
    """
    if betas not in BETAS:
        raise ValueError(f"--betas is {betas!r}, expected one of {BETAS}")
    out = []
    for s in seqs:
        conv = s.betas_convention if betas == "auto" else betas
        b = np.zeros_like(s.betas) if conv == "zero" else s.betas
        # joints of the authors' own body (SLOPER4D's gendered SMPL) are their ground truth as is
        keep = s.joints_body is not None and conv == s.betas_convention
        out.append(replace(s, betas=b, joints=s.joints if keep else None, betas_convention=conv))
    return out


LIVEHPS_SOURCES = ("freemotion", "noisemotion")


def _has_view(paths, view: int) -> bool:
    """Whether every FreeMotion / NoiseMotion pickle among ``paths`` holds LiDAR view ``view``."""
    for path in paths:
        try:
            seqs = bdata.read(path, view=view)
        except bdata.DatasetFormatError:
            return False
        if not seqs:
            return False
    return True


def average_rows(per_view: list[list[dict]]) -> list[dict]:
    """The rows of several views' tables (same methods and sequences, same order) averaged
    field by field, as LiveHPS's test averages its three views; one table passes through."""
    if len(per_view) == 1:
        return per_view[0]
    out = []
    for group in zip(*per_view):
        row = dict(group[0])
        for k, v in row.items():
            if isinstance(v, float):
                row[k] = float(np.mean([g[k] for g in group]))
        out.append(row)
    return out


def default_body_warning(seqs, body) -> str | None:
    """The one-line warning for real data scored with the default body, or None."""
    real = sorted({s.source for s in seqs if s.source != "simlidar"})
    if not real or getattr(getattr(body, "source", None), "kind", "smpl") != "default":
        return None
    return (f"warning: scoring {', '.join(real)} with the default body, not SMPL (set SMPL_MODEL_DIR to the "
            "licensed model): ground truth and prediction share the body, but the numbers are not "
            "comparable with published ones")


@torch.no_grad()
def predict(net, cfg: TrainConfig, ckpt: dict, windows, batch_size: int = 8, device="cpu", body=None,
            with_pve: bool = True, progress: bool = False):
    """Run the model and the baselines over ``windows`` (a WindowDataset).

    Returns a dict: ``sequence`` (W,) names; ``start`` (W,) first frames; ``gt`` (W, T, 24, 3); for each method name
    ``{"joints": (W, T, 24, 3), "pve": (W, T) mm or None}``; all joints in metres.
    """
    from tqdm import tqdm

    name = cfg.model
    methods = {name: defaultdict(list), f"{name} (regressed joints)": defaultdict(list), TRIVIAL: defaultdict(list)}
    gts, seqs, starts = [], [], []
    mpose = ckpt["mean_pose"].float()
    for a in tqdm(range(0, len(windows), batch_size), disable=not progress, leave=False):
        ws = [windows.window(i) for i in range(a, min(a + batch_size, len(windows)))]
        b = bdata.collate(ws)
        betas = b["betas"].to(device)
        out = net(b["points"].to(device))
        joints = {name: model_joints(out, betas, body).cpu(), f"{name} (regressed joints)": out.joints.float().cpu(),
                  TRIVIAL: trivial_joints(mpose.to(device), betas, b["points"].to(device), b["mask"].to(device),
                                          body).cpu()}
        for m, j in joints.items():
            methods[m]["joints"].append(j.numpy())
        if with_pve:
            # meshes without translation on both sides: PVE aligns each by its own root joint
            gt_j, gt_v = forward_kinematics(axis_angle_to_matrix(b["pose"].to(device)), betas, body=body, vertices=True)
            for m, R in ((name, out.rotmats.float()),
                         (TRIVIAL, axis_angle_to_matrix(mpose.to(device)).expand_as(out.rotmats))):
                pj, pv = forward_kinematics(R, betas, body=body, vertices=True)
                methods[m]["pve"].append(metrics.pve(pv, gt_v, pj, gt_j))
        gts.append(b["joints"].numpy())
        seqs.extend(b["sequence"])
        starts.extend(b["start"].tolist())
    res = {"sequence": np.asarray(seqs), "start": np.asarray(starts, np.int64), "gt": np.concatenate(gts)}
    for m, d in methods.items():
        res[m] = {"joints": np.concatenate(d["joints"]), "pve": np.concatenate(d["pve"]) if d.get("pve") else None}
    return res


def metric_rows(res: dict, fps: float | None = None) -> list[dict]:
    """Rows (method x overall and each sequence) of the metric table from :func:`predict`'s result.

    ``accel`` is LiDARCap's (each sequence's windows stitched in frame order, seams included;
    the overall row averages every second difference of every sequence), ``accel_window`` the
    same difference taken inside windows only; ``accel_si`` is ``accel`` in m/s^2 when ``fps``
    is given. ``pve_vertices`` is ``res["pve_vertices"]`` (the body's vertex count) when set.
    """
    rows = []
    names = [k for k in res if k not in ("sequence", "start", "gt", "pve_vertices")]
    groups = [("all", np.ones(len(res["sequence"]), bool))]
    groups += [(s, res["sequence"] == s) for s in sorted(set(res["sequence"].tolist()))]
    start = res.get("start")
    gt_seq = metrics.stitch_windows(res["gt"], res["sequence"], start) if start is not None else None
    for m in names:
        per_seq = {}
        if gt_seq is not None:
            pred_seq = metrics.stitch_windows(res[m]["joints"], res["sequence"], start)
            per_seq = {k: metrics.accel_error(pred_seq[k], gt_seq[k]) for k in gt_seq if len(gt_seq[k]) >= 3}
        for seq, sel in groups:
            if not sel.any():
                continue
            r = metrics.evaluate(res[m]["joints"][sel], res["gt"][sel])
            r["accel_window"] = r.pop("accel")
            errs = [v for k, v in per_seq.items() if seq == "all" or k == seq]
            r["accel"] = float(np.concatenate(errs).mean()) if errs else float("nan")
            r["accel_si"] = r["accel"] / metrics.M_TO_MM * fps ** 2 if fps else float("nan")
            pve = res[m]["pve"]
            r["pve"] = float(pve[sel].mean()) if pve is not None else float("nan")
            r["pve_vertices"] = int(res.get("pve_vertices") or 0) if pve is not None else 0
            T = res["gt"].shape[1]
            rows.append({"method": m, "sequence": seq, "windows": int(sel.sum()), "frames": int(sel.sum()) * T, **r})
    return rows


def _fmt(key, v) -> str:
    if isinstance(v, str):
        return v
    if key == "pve_vertices":
        return str(int(v)) if v else "-"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if not np.isfinite(v):
        return "-"
    return f"{v:.3f}" if key.startswith("pck") else f"{v:.1f}"


def to_markdown(rows: list[dict]) -> str:
    head = "| " + " | ".join(h for _, h in COLUMNS) + " |"
    sep = "|" + "|".join("---" if k in ("method", "sequence") else "---:" for k, _ in COLUMNS) + "|"
    body = ["| " + " | ".join(_fmt(k, r[k]) for k, _ in COLUMNS) + " |" for r in rows]
    return "\n".join([head, sep] + body) + "\n"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bmlicap.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a training checkpoint (best.pt / last.pt)")
    p.add_argument("--data", action="append", required=True, help="dataset file or folder, repeatable")
    p.add_argument("--out", default=None, help="output folder (default <ckpt folder>/eval-<data stem>)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--no-pve", action="store_true", help="skip the meshes (faster)")
    p.add_argument("--betas", choices=BETAS, default="auto",
                   help="betas both sides are posed with: the data's authors' convention (auto), the file's, or zero")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None)
    p.add_argument("--quiet", action="store_true")
    return p


def run(args) -> list[dict]:
    if args.batch_size < 1:
        raise ValueError(f"--batch-size is {args.batch_size}, expected >= 1")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    default_out = pathlib.Path(args.ckpt).parent / f"eval-{pathlib.Path(args.data[0]).stem}"
    out = check_out_dir(args.out if args.out else default_out)
    net, cfg, ckpt = load_model(args.ckpt, device)
    from simlidar.body import load_body
    body = load_body()
    seqs = scoring_sequences(bdata.read_many(args.data), args.betas)
    # LiveHPS's test scores every LiDAR view of FreeMotion / NoiseMotion and averages them
    views = [1]
    if any(s.source in LIVEHPS_SOURCES for s in seqs):
        views += [v for v in cfg.eval_views if v != 1 and _has_view(args.data, v)]
    warning = default_body_warning(seqs, body)
    if warning:
        print(warning, file=sys.stderr)
    per_view = []
    for v in views:
        if v != 1:
            seqs = scoring_sequences(bdata.read_many(args.data, view=v), args.betas)
        windows = bdata.WindowDataset(seqs, replace(cfg.window, stride=None), augment=None, seed=int(ckpt["seed"]),
                                      body=body)
        if len(windows) == 0:
            raise ValueError(f"--data {' '.join(args.data)}: no window of {cfg.window.frames} frames "
                             "(sequences too short)")
        res = predict(net, cfg, ckpt, windows, args.batch_size, device, body, not args.no_pve, not args.quiet)
        for m in (k for k, v in res.items() if k != "gt" and isinstance(v, dict) and "joints" in v):
            bad = ~np.isfinite(res[m]["joints"]).reshape(len(res[m]["joints"]), -1).all(1)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"{m}: non-finite joints in {int(bad.sum())} of {len(bad)} windows (first: "
                                 f"{res['sequence'][i]} from frame {windows.index[i][1]}); nothing scored")
        res["pve_vertices"] = int(body.num_vertices)
        fps = {s.fps for s in seqs}
        per_view.append(metric_rows(res, fps.pop() if len(fps) == 1 else None))
    rows = average_rows(per_view)
    out.mkdir(parents=True, exist_ok=True)
    sweep_temporaries(out)
    md = to_markdown(rows)
    with atomic_path(out / "metrics.md") as tmp:
        tmp.write_text(md)
    with atomic_path(out / "metrics.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([h for _, h in COLUMNS])
        for r in rows:
            w.writerow([r[k] for k, _ in COLUMNS])
    with atomic_path(out / "eval.json") as tmp:
        tmp.write_text(json.dumps({
            "ckpt": str(args.ckpt), "data": list(args.data), "epoch": ckpt.get("epoch"), "model": cfg.model,
            "config": ckpt["config"], "seed": ckpt["seed"], "windows": len(windows), "units": dict(metrics.UNITS),
            "body": body.source.kind, "pve_vertices": int(body.num_vertices),
            "betas": {s.name: s.betas_convention for s in seqs}, "views": views},
            indent=2) + "\n")
    print(md, end="")
    print(f"wrote {out / 'metrics.md'} and {out / 'metrics.csv'}", file=sys.stderr)
    return rows


def main(argv=None) -> int:
    return run_command(_parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
