"""How well each motion representation keeps joint trajectories (the paper's Fig. 2).

For control-point ratios 1, 1/2, 1/4, 1/8, 1/16 of a window of ``T`` frames (``M =
max(2, round(ratio * T))`` control points), every representation of
:mod:`bmlicap.representations` encodes and decodes the 24 SMPL joint trajectories of every
window, and the result is compared with the original:

- ``pos_rmse_mm``: root mean square of the 3-D position error over frames and joints, mm;
- ``vel_err_mm_s``: mean norm of the error of the frame-to-frame velocity, mm/s;
- ``acc_err_mm_f2``: mean norm of the error of the second difference ``x[t-1] - 2x[t] +
  x[t+1]``, mm per frame squared (LiDARCap's accel error, not root-aligned here: the
  trajectories are the absolute ones a representation has to carry); ``acc_err_m_s2`` the
  same times fps^2, m/s^2.

Two budgets: ``points`` gives every representation the same number ``M`` of control points
(the Bezier anchor carries 9 numbers, the others 3); ``params`` gives the alternatives the
Bezier chain's number of floats (``min(T, 3M)`` control points).

Motions: the procedural library (``simlidar.motions``) through the body's forward
kinematics, plus every AMASS ``.npz`` under ``--amass DIR``.

Writes ``<out>/representation_error.csv``, ``table.md``, ``config.json``,
``example_trajectory.png`` (Fig. 2a) and ``boxplot.png`` (Fig. 2b)::

    python studies/representation_error.py --quick      # or: python -m studies.representation_error
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: put the repository root first on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse
import csv
import io
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from bmlicap import bezier
from simlidar import motions
from simlidar.atomic import atomic_path
from simlidar.body import load_body
from simlidar.motions import load_amass
from bmlicap.cli import check_out_dir, run_command
from bmlicap.representations import REPRESENTATIONS

RATIOS = (1.0, 1 / 2, 1 / 4, 1 / 8, 1 / 16)
RATIO_LABELS = ("1", "1/2", "1/4", "1/8", "1/16")
# The joint drawn in the example figure: a wrist swings fastest.
EXAMPLE_JOINT = 21  # right_wrist


@dataclass(frozen=True)
class Config:
    """Everything that makes a run; saved beside the results."""

    seed: int = 0
    fps: tuple[float, ...] = (10.0, 20.0)
    window: int = 32  # frames per window T
    duration: float = 12.8  # seconds per procedural motion
    repeats: int = 4  # procedural motions per action (different seeds)
    actions: tuple[str, ...] = ()  # empty: all of simlidar.motions.ACTIONS
    amass: str = ""  # folder of AMASS .npz files, searched recursively
    amass_limit: int = 0  # at most this many AMASS files (0: all)
    quick: bool = False
    out: str = "results/representation_error"
    representations: tuple[str, ...] = tuple(REPRESENTATIONS)

    def validate(self) -> "Config":
        if self.window < 16:
            raise ValueError(f"window: was {self.window}, expected at least 16 frames (ratio 1/16 needs 1 frame per point)")
        if not self.fps or any(not (f > 0) for f in self.fps):
            raise ValueError(f"fps: was {self.fps}, expected positive frame rates")
        if self.duration <= 0 or self.repeats < 1:
            raise ValueError(f"duration/repeats: were {self.duration}/{self.repeats}, expected > 0 / >= 1")
        unknown = [r for r in self.representations if r not in REPRESENTATIONS]
        if unknown:
            raise ValueError(f"representations: {unknown} unknown, expected some of {sorted(REPRESENTATIONS)}")
        if not self.amass_limit >= 0:
            raise ValueError(f"amass_limit (--amass-limit): was {self.amass_limit}, expected >= 0 (0: all files)")
        if self.amass and not Path(self.amass).is_dir():
            raise ValueError(f"amass: {self.amass!r} is not a folder, expected a folder of AMASS .npz files")
        return self


# ----------------------------------------------------------------------------- motions

def _procedural_joints(cfg: Config, fps: float, rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """(name, joints (T, 24, 3)) for each procedural motion: the one door to the library."""
    body = load_body()
    names = cfg.actions or tuple(motions.ACTIONS)
    out = []
    for name in names:
        if name not in motions.ACTIONS:
            raise ValueError(f"actions: {name!r} unknown, expected some of {', '.join(motions.ACTIONS)}")
        for rep in range(cfg.repeats):
            m = motions.make(name, rng, fps=fps, duration=cfg.duration)
            T = m.pose.shape[0]
            _, joints = body.forward(m.pose, np.repeat(m.betas[None], T, 0), m.trans)
            out.append((f"{name}#{rep}", np.asarray(joints, dtype=np.float64)))
    return out


def _amass_joints(cfg: Config, fps: float) -> list[tuple[str, np.ndarray]]:
    files = sorted(Path(cfg.amass).rglob("*.npz"))
    if cfg.amass_limit:
        files = files[: cfg.amass_limit]
    body = load_body()
    out = []
    for path in files:
        try:
            m = load_amass(path, fps=fps)
        except ValueError as exc:  # a shape file or other non-motion npz: skip, say so
            print(f"  skipping {path}: {exc}", file=sys.stderr)
            continue
        T = m.pose.shape[0]
        _, joints = body.forward(m.pose, np.repeat(m.betas[None], T, 0), m.trans)
        out.append((f"amass:{path.stem}", np.asarray(joints, dtype=np.float64)))
    return out


def load_sequences(cfg: Config, fps: float) -> tuple[list[tuple[str, np.ndarray]], str]:
    """All sequences at ``fps`` and the name of their source ("procedural", "procedural+amass")."""
    rng = np.random.default_rng([cfg.seed, int(round(fps * 1000))])
    seqs, source = _procedural_joints(cfg, fps, rng), "procedural"
    if cfg.amass:
        seqs += _amass_joints(cfg, fps)
        source += "+amass"
    return seqs, source


def windows(seqs: list[tuple[str, np.ndarray]], T: int) -> tuple[np.ndarray, list[str]]:
    """Non-overlapping windows of ``T`` frames: ``(W, T, 24, 3)`` and their sequence names."""
    out, names = [], []
    for name, J in seqs:
        for s in range(0, J.shape[0] - T + 1, T):
            out.append(J[s:s + T])
            names.append(name)
    if not out:
        raise ValueError(f"window: no sequence has {T} frames, expected longer motions (raise --duration)")
    return np.stack(out), names


# ----------------------------------------------------------------------------- metrics

def errors(J: np.ndarray, R: np.ndarray, fps: float) -> dict[str, np.ndarray]:
    """Per-window errors of reconstruction ``R`` against ``J``, both ``(W, T, K, 3)`` metres."""
    pos = np.sqrt(((R - J) ** 2).sum(-1).mean((1, 2))) * 1e3
    vel = np.linalg.norm(np.diff(R - J, axis=1), axis=-1).mean((1, 2)) * fps * 1e3
    acc = np.linalg.norm(np.diff(R - J, n=2, axis=1), axis=-1).mean((1, 2)) * 1e3
    return {"pos_rmse_mm": pos, "vel_err_mm_s": vel, "acc_err_mm_f2": acc,
            "acc_err_m_s2": acc * fps * fps / 1e3}


def control_points(ratio: float, T: int) -> int:
    return int(min(T, max(2, round(ratio * T))))


def evaluate_all(cfg: Config, J: np.ndarray, fps: float) -> tuple[list[dict], dict]:
    """Rows of the table and the per-window position RMSE for the box plots.

    ``J`` ``(W, T, 24, 3)``; returns (rows, {(ratio_label, rep): (W,) mm}) for the
    ``points`` budget.
    """
    T = J.shape[1]
    J_kt = J.swapaxes(1, 2)  # (W, K, T, 3): representations work along time
    rows, per_window = [], {}
    for ratio, label in zip(RATIOS, RATIO_LABELS):
        M = control_points(ratio, T)
        for budget in ("points", "params"):
            for name in cfg.representations:
                rep = REPRESENTATIONS[name]
                m = M if (budget == "points" or rep.floats_per_point == 9) else min(T, 3 * M)
                R = rep.reconstruct(J_kt, m).swapaxes(1, 2)
                e = errors(J, R, fps)
                if budget == "points":
                    per_window[(label, name)] = e["pos_rmse_mm"]
                rows.append({"fps": fps, "T": T, "ratio": label, "budget": budget,
                             "representation": name, "control_points": m,
                             "floats_per_joint": rep.budget(m), "windows": len(J),
                             **{f"{k}_mean": float(v.mean()) for k, v in e.items()},
                             **{f"{k}_median": float(np.median(v)) for k, v in e.items()}})
    return rows, per_window


# ----------------------------------------------------------------------------- output

def _atomic_write(path: Path, write) -> None:
    """Write through ``write(fileobj)`` into a temp file beside ``path``, then rename."""
    binary = path.suffix == ".png"
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w", **({} if binary else {"newline": ""})) as f:
        write(f)


def _winners(rows: list[dict], metric: str, tie_mm: float = 1e-6) -> dict:
    """{(fps, ratio, budget): (names, value)}: the lowest ``metric``; names joined by "="
    when several are within ``tie_mm`` of it (e.g. all exact at ratio 1)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["fps"], r["ratio"], r["budget"]), []).append((r[metric], r["representation"]))
    best = {}
    for key, vals in groups.items():
        low = min(v for v, _ in vals)
        best[key] = ("=".join(n for v, n in vals if v <= low + tie_mm), low)
    return best


def markdown(rows: list[dict], cfg: Config, source: str, counts: dict) -> str:
    out = io.StringIO()
    w = out.write
    w("# Representation error (paper Fig. 2)\n\n")
    w(f"Motions: **{source}**; windows of T = {cfg.window} frames; windows per fps: "
      + ", ".join(f"{f:g} fps: {n}" for f, n in counts.items())
      + f". Seed {cfg.seed}{', quick mode' if cfg.quick else ''}.\n\n")
    w("Errors are means over windows (pos: RMSE over frames and joints, mm; vel: mm/s; "
      "acc: LiDARCap second-difference error, mm/frame^2, and m/s^2).\n\n")
    for budget, title in (("points", "same number of control points M"),
                          ("params", "same number of floats as the Bezier chain (others get min(T, 3M) points)")):
        w(f"## Budget: {title}\n\n")
        w("| fps | ratio | M | representation | pos RMSE mm | vel mm/s | acc mm/f^2 | acc m/s^2 |\n")
        w("|---:|---:|---:|---|---:|---:|---:|---:|\n")
        for r in rows:
            if r["budget"] != budget:
                continue
            w(f"| {r['fps']:g} | {r['ratio']} | {r['control_points']} | {r['representation']} | "
              f"{r['pos_rmse_mm_mean']:.2f} | {r['vel_err_mm_s_mean']:.1f} | "
              f"{r['acc_err_mm_f2_mean']:.3f} | {r['acc_err_m_s2_mean']:.3f} |\n")
        w("\n")
    w("## Best representation per setting\n\n")
    w("| fps | ratio | budget | best pos RMSE | best acc error | bezier_tad vs bezier_uniform (pos) |\n")
    w("|---:|---:|---|---|---|---|\n")
    bp = _winners(rows, "pos_rmse_mm_mean")
    ba = _winners(rows, "acc_err_mm_f2_mean")
    lookup = {(r["fps"], r["ratio"], r["budget"], r["representation"]): r for r in rows}
    for key in bp:
        tad = lookup.get(key + ("bezier_tad",))
        uni = lookup.get(key + ("bezier_uniform",))
        vs = (f"{tad['pos_rmse_mm_mean']:.2f} vs {uni['pos_rmse_mm_mean']:.2f}"
              if tad and uni else "n/a")
        w(f"| {key[0]:g} | {key[1]} | {key[2]} | {bp[key][0]} ({bp[key][1]:.2f}) | "
          f"{ba[key][0]} ({ba[key][1]:.3f}) | {vs} |\n")
    return out.getvalue()


def plot_example(J: np.ndarray, fps: float, name: str, path: Path, joint: int = EXAMPLE_JOINT) -> None:
    """Fig. 2a: one joint's trajectory and its Bezier-TAD degradations at several ratios."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = J.shape[0]
    traj = J[:, joint]  # (T, 3)
    chain = bezier.fit(traj)
    t_fine = np.linspace(0, T - 1, 20 * T)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(RATIOS) - 1))
    for c, ax in enumerate(axes):
        ax.plot(np.arange(T) / fps, traj[:, c], "k.", ms=4, label="original frames")
        for (ratio, label), col in zip(list(zip(RATIOS, RATIO_LABELS))[1:], colors):
            M = control_points(ratio, T)
            knots = bezier.anchor_times(T, M)
            deg = bezier.degrade(chain, M)
            pos = bezier.evaluate(deg, t_fine, knots)[0]
            rmse = np.sqrt(((bezier.evaluate(deg, np.arange(T, dtype=float), knots)[0] - traj) ** 2)
                           .sum(-1).mean()) * 1e3
            ax.plot(t_fine / fps, pos[:, c], color=col, lw=1.2,
                    label=f"ratio {label} (M={M}, {rmse:.1f} mm)" if c == 0 else None)
            ax.plot(knots / fps, deg[:, 0, c], "o", color=col, ms=3)
        ax.set_ylabel(f"{'xyz'[c]} (m)")
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"Bezier + TAD degradation of the right wrist ({name}), T={T} at {fps:g} fps")
    fig.tight_layout()
    _atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)


def plot_boxes(per_window: dict, reps: tuple[str, ...], path: Path) -> None:
    """Fig. 2b: per-window position RMSE by ratio, a box per representation, a panel per fps."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fps_list = sorted(per_window)
    fig, axes = plt.subplots(1, len(fps_list), figsize=(6 * len(fps_list), 4.5), squeeze=False)
    colors = plt.cm.tab10(np.arange(len(reps)))
    width = 0.8 / len(reps)
    for ax, fps in zip(axes[0], fps_list):
        for k, (name, col) in enumerate(zip(reps, colors)):
            data = [per_window[fps][(label, name)] for label in RATIO_LABELS]
            pos = np.arange(len(RATIO_LABELS)) + (k - (len(reps) - 1) / 2) * width
            bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                            showfliers=False, manage_ticks=False)
            for box in bp["boxes"]:
                box.set_facecolor(col)
                box.set_alpha(0.75)
            ax.plot([], [], "s", color=col, label=name)
        ax.set_xticks(np.arange(len(RATIO_LABELS)), RATIO_LABELS)
        ax.set_xlabel("control-point ratio")
        ax.set_ylabel("position RMSE per window (mm)")
        ax.set_yscale("symlog", linthresh=1.0)  # ratio 1 is exactly 0 mm: no log scale
        ax.set_ylim(bottom=0.0)
        ax.set_title(f"{fps:g} fps")
        ax.legend(fontsize=8)
    fig.tight_layout()
    _atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)


# ----------------------------------------------------------------------------- main

def run(cfg: Config) -> dict:
    """Run the study; returns {"rows", "source", "counts", "out"}."""
    cfg.validate()
    out = check_out_dir(cfg.out)  # before minutes of work, not after
    t0 = time.perf_counter()
    rows, per_window, counts, example, sources = [], {}, {}, None, set()
    for fps in cfg.fps:
        print(f"[{time.perf_counter() - t0:6.1f}s] {fps:g} fps: making motions ...", flush=True)
        seqs, source = load_sequences(cfg, fps)
        sources.add(source)
        J, names = windows(seqs, cfg.window)
        counts[fps] = len(J)
        print(f"[{time.perf_counter() - t0:6.1f}s] {fps:g} fps: {len(seqs)} sequences, {len(J)} windows; "
              f"scoring {len(cfg.representations)} representations x {len(RATIOS)} ratios x 2 budgets", flush=True)
        r, pw = evaluate_all(cfg, J, fps)
        rows += r
        per_window[fps] = pw
        if example is None:
            # A window that moves: the 90th percentile of the wrist's path length.
            path_len = np.linalg.norm(np.diff(J[:, :, EXAMPLE_JOINT], axis=1), axis=-1).sum(1)
            k = int(np.argsort(path_len)[int(0.9 * (len(J) - 1))])
            example = (J[k], fps, names[k])
    source = "+".join(sorted(sources))
    fields = list(rows[0])

    def write_csv(f):
        f.write(f"# config: {json.dumps(asdict(cfg))}; source: {source}\n")
        wr = csv.DictWriter(f, fieldnames=fields)
        wr.writeheader()
        wr.writerows(rows)

    _atomic_write(out / "representation_error.csv", write_csv)
    _atomic_write(out / "table.md", lambda f: f.write(markdown(rows, cfg, source, counts)))
    _atomic_write(out / "config.json", lambda f: json.dump(
        {"config": asdict(cfg), "source": source, "windows": {str(k): v for k, v in counts.items()}},
        f, indent=2))
    plot_example(*example, out / "example_trajectory.png")
    plot_boxes(per_window, cfg.representations, out / "boxplot.png")
    print(f"[{time.perf_counter() - t0:6.1f}s] wrote {out}/representation_error.csv, table.md, "
          f"config.json, example_trajectory.png, boxplot.png ({source})")
    best = _winners(rows, "pos_rmse_mm_mean")
    for (fps, ratio, budget), (name, val) in best.items():
        if budget == "points":
            print(f"  {fps:g} fps ratio {ratio:>4}: best pos RMSE {name} {val:.2f} mm")
    return {"rows": rows, "source": source, "counts": counts, "out": out}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/representation_error.py",
                                description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer, shorter motions (under 2 minutes)")
    p.add_argument("--amass", default="", help="folder of AMASS .npz files to add (recursive)")
    p.add_argument("--amass-limit", type=int, default=0, help="use at most this many AMASS files")
    p.add_argument("--out", default=Config.out)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--window", type=int, default=Config.window, help="frames per window T (default 32)")
    p.add_argument("--fps", type=float, nargs="+", default=list(Config.fps))
    p.add_argument("--duration", type=float, default=None, help="seconds per procedural motion")
    p.add_argument("--repeats", type=int, default=None, help="procedural motions per action")
    p.add_argument("--actions", nargs="*", default=[], help="subset of simlidar.motions.ACTIONS")
    return p


def config_from_args(args: argparse.Namespace) -> Config:
    quick = args.quick
    return Config(
        seed=args.seed, fps=tuple(args.fps), window=args.window,
        duration=args.duration if args.duration is not None else (9.6 if quick else Config.duration),
        repeats=args.repeats if args.repeats is not None else (2 if quick else Config.repeats),
        actions=tuple(args.actions), amass=args.amass,
        amass_limit=args.amass_limit or (5 if quick and args.amass else 0),
        quick=quick, out=args.out)


def main(argv: list[str] | None = None) -> int:
    """The command: bad input, an unwritable --out and Ctrl-C are one line (``bmlicap.cli``)."""
    return run_command(_parser(), lambda args: run(config_from_args(args)), argv)


if __name__ == "__main__":
    sys.exit(main())
