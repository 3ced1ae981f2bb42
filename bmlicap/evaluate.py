"""Score a trained checkpoint on a dataset: the paper's metric table, overall and per sequence.

Command line::

    python -m bmlicap.evaluate --ckpt runs/X/best.pt --data FILE [--data FILE2 ...] [--out DIR]
        [--batch-size 8] [--no-pve] [--device cpu|cuda]

Windows are cut as the run cut its validation windows (``config.window``, non-overlapping, the
same normalisation; point sampling from a fixed seed, so scores repeat). Rows of the table:

- the model (``lidarcap`` / ``lidarcap-transformer`` / ``bmlicap``): joints by forward kinematics of the
  predicted rotations with the ground-truth betas (the model predicts no shape, as LiDARCap),
  placed at the regressed root;
- ``<model> (regressed joints)``: the temporal model's joint head (bmlicap: the aggregator's finest
  fused level), before the IK (no mesh, no PVE);
- ``trivial (mean pose at centroid)``: the mean training pose (stored in the checkpoint), with
  the ground-truth betas, its pelvis at each frame's point centroid.

Metrics (``bmlicap.metrics``, REFERENCE.md section 2): MPJPE, PA-MPJPE and PVE in mm (root
aligned), acceleration error in mm/frame^2 (LiDARCap's, no fps scaling; differences inside each
window), PCK@0.3 / PCK@0.5 as fractions of joints within 0.3 / 0.5 of a 0.5127 m torso. The
ground truth is the file's joints; PVE's meshes (both sides) come from ``simlidar.body.load_body``
(the licensed SMPL when ``SMPL_MODEL_DIR`` points at it, else the default body), which is the
body the data were made with only if the generator used the same one.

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
from bmlicap.models import build_model
from bmlicap.checkpoint import load_checkpoint, load_state_strict
from bmlicap.configs import from_dict
from bmlicap.ik import forward_kinematics
from bmlicap.rotation6d import axis_angle_to_matrix
from bmlicap.train import TrainConfig, model_joints
from bmlicap.cli import run_command

__all__ = ["COLUMNS", "load_model", "predict", "metric_rows", "to_markdown", "main"]

# (key in the row dict, header with units)
COLUMNS = (("method", "method"), ("sequence", "sequence"), ("windows", "windows"), ("frames", "frames"),
           ("mpjpe", "MPJPE (mm)"), ("pa_mpjpe", "PA-MPJPE (mm)"), ("pve", "PVE (mm)"),
           ("accel", "Accel (mm/frame^2)"), ("pck30", "PCK@0.3 (fraction)"), ("pck50", "PCK@0.5 (fraction)"))
TRIVIAL = "trivial (mean pose at centroid)"


def load_model(path, device="cpu") -> tuple[torch.nn.Module, TrainConfig, dict]:
    """(network in eval mode, its TrainConfig, the checkpoint dict) from a training checkpoint."""
    ckpt = load_checkpoint(path, kind="train")
    try:
        cfg = from_dict(TrainConfig, ckpt["config"])
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path}: its configuration does not fit this code ({e})") from None
    net = build_model(cfg.net)
    load_state_strict(net, ckpt["model"], str(path))
    return net.to(device).eval(), cfg, ckpt


@torch.no_grad()
def predict(net, cfg: TrainConfig, ckpt: dict, windows, batch_size: int = 8, device="cpu", body=None,
            with_pve: bool = True, progress: bool = False):
    """Run the model and the baselines over ``windows`` (a WindowDataset).

    Returns a dict: ``sequence`` (W,) names; ``gt`` (W, T, 24, 3); for each method name
    ``{"joints": (W, T, 24, 3), "pve": (W, T) mm or None}``; all joints in metres.
    """
    from tqdm import tqdm

    name = cfg.model
    methods = {name: defaultdict(list), f"{name} (regressed joints)": defaultdict(list), TRIVIAL: defaultdict(list)}
    gts, seqs = [], []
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
    res = {"sequence": np.asarray(seqs), "gt": np.concatenate(gts)}
    for m, d in methods.items():
        res[m] = {"joints": np.concatenate(d["joints"]), "pve": np.concatenate(d["pve"]) if d.get("pve") else None}
    return res


def metric_rows(res: dict, fps: float | None = None) -> list[dict]:
    """Rows (method x overall and each sequence) of the metric table from :func:`predict`'s result."""
    rows = []
    names = [k for k in res if k not in ("sequence", "gt")]
    groups = [("all", np.ones(len(res["sequence"]), bool))]
    groups += [(s, res["sequence"] == s) for s in sorted(set(res["sequence"].tolist()))]
    for m in names:
        for seq, sel in groups:
            if not sel.any():
                continue
            r = metrics.evaluate(res[m]["joints"][sel], res["gt"][sel], fps=fps)
            pve = res[m]["pve"]
            r["pve"] = float(pve[sel].mean()) if pve is not None else float("nan")
            T = res["gt"].shape[1]
            rows.append({"method": m, "sequence": seq, "windows": int(sel.sum()), "frames": int(sel.sum()) * T, **r})
    return rows


def _fmt(key, v) -> str:
    if isinstance(v, str):
        return v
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
    p.add_argument("--device", choices=("cpu", "cuda"), default=None)
    p.add_argument("--quiet", action="store_true")
    return p


def run(args) -> list[dict]:
    if args.batch_size < 1:
        raise ValueError(f"--batch-size is {args.batch_size}, expected >= 1")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    net, cfg, ckpt = load_model(args.ckpt, device)
    seqs = [s for path in args.data for s in bdata.read(path)]
    windows = bdata.WindowDataset(seqs, replace(cfg.window, stride=None), augment=None, seed=int(ckpt["seed"]))
    if len(windows) == 0:
        raise ValueError(f"--data {' '.join(args.data)}: no window of {cfg.window.frames} frames (sequences too short)")
    from simlidar.body import load_body
    res = predict(net, cfg, ckpt, windows, args.batch_size, device, load_body(), not args.no_pve, not args.quiet)
    fps = {s.fps for s in seqs}
    rows = metric_rows(res, fps.pop() if len(fps) == 1 else None)
    out = pathlib.Path(args.out) if args.out else pathlib.Path(args.ckpt).parent / f"eval-{pathlib.Path(args.data[0]).stem}"
    out.mkdir(parents=True, exist_ok=True)
    md = to_markdown(rows)
    (out / "metrics.md").write_text(md)
    with open(out / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([h for _, h in COLUMNS])
        for r in rows:
            w.writerow([r[k] for k, _ in COLUMNS])
    (out / "eval.json").write_text(json.dumps({
        "ckpt": str(args.ckpt), "data": list(args.data), "epoch": ckpt.get("epoch"), "model": cfg.model,
        "config": ckpt["config"], "seed": ckpt["seed"], "windows": len(windows), "units": dict(metrics.UNITS)},
        indent=2) + "\n")
    print(md, end="")
    print(f"wrote {out / 'metrics.md'} and {out / 'metrics.csv'}", file=sys.stderr)
    return rows


def main(argv=None) -> int:
    return run_command(_parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
