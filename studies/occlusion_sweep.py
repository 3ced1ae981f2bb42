"""Occlusion sweep: each model's error under frame loss (paper Fig. 7) and physical occlusion.

    python studies/occlusion_sweep.py --quick                     # trains small models itself
    python studies/occlusion_sweep.py --ckpt lidarcap=runs/a/best.pt --ckpt base=runs/b/best.pt

Frame loss (paper Fig. 7): in every test window a share 0, 10, ..., 50 % of the frames is
removed, as one contiguous block at a random start (continuous) or at random frames (random).
The paper replaces a removed frame's points "with 90 % meaningless placeholders": here 90 % of
the frame's P points become placeholders (the window centre, mask off: ``bmlicap.data``'s own
padding) and the other 10 % stay measured points, so a removed frame keeps a sparse trace, as a
tracker that loses most of a person. The window's centring is the one of the intact window.
MPJPE, PA-MPJPE and Accel over all frames, a panel each for continuous and random.

Physical occlusion: the lab scene with a wall of boxes standing on an arc 3.5 m in front of the
sensor (the subject walks 6.5-7.5 m away, no passers-by), so the wall hides the body from the
feet up; its height steps so that the visible share of the body (the simulator's measured
``visible_share``, relative to the same frames without the wall) is about 100, 80, 60, 40, 20 %.
Every level holds the same subjects, motions, paths and noise draws (the same run seeds); only
the wall changes. Scored per level overall, per body part (torso, head, arms, legs), and per
visibility bin of each joint's own measured visible share (``joint_visibility``), so the error of
hidden joints is seen apart from that of visible ones. The models trained on the plain lab scene.
Crowd density as well: the crowd scene with 0, 6, 12 and 24 passers-by walking lanes across the
line of sight 2-4 m in front of the subject (its own paths cross it too rarely: they hid at most
4 % of the body), a level's people those of the level below plus more, the subject's motion and
the noise draws the same at every level; scored the same way against the measured visible share
relative to the empty scene.

Writes results/occlusion_sweep/: occlusion_sweep.csv, table.md, config.json, frame_loss.png,
physical_occlusion.png (overall: a panel for the wall, one for the crowd), physical_parts.png (per part), physical_visibility.png (bins).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: put the repository root first on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import re  # noqa: E402

import numpy as np  # noqa: E402

from studies import common  # noqa: E402

STUDY = "occlusion_sweep"
LOSS_RATIOS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
MODES = ("continuous", "random")
PLACEHOLDER_SHARE = 0.9
# Wall heights (m) giving about 100/80/60/40/20 % of the body's unoccluded visible share with
# the sensor 1.5 m up and the wall halfway to the subject (measured with a pilot run of this
# study: the measured share of every level is in the results).
WALL_HEIGHTS = (0.0, 1.0, 1.13, 1.27, 1.4)
WALL_RADIUS = 3.5  # m from the sensor
SUBJECT_DISTANCE = (6.5, 7.5)
# Passers-by walking lanes across the sensor-subject line of sight in the crowd scene (its
# sensor on the mast 2.5 m up at (0, -12), the subject within 1.5 m of the origin): lane k
# crosses x = -1.6..1.6 m at y from -2.0 (k = 0) to -3.8 m, 2-4 m in front of the subject, where
# a 1.7 m tall walker hides the subject below the shoulders from the mast. A level walks the
# first n lanes, so a level's people are the lower level's plus more (the same draws).
CROWD_LANES = tuple((0.9 + 0.1 * (k % 6), 1.6 if k % 2 else -1.6, -2.0 - 1.8 * k / 23,
                     -1.6 if k % 2 else 1.6, -2.0 - 1.8 * k / 23 + 0.2 * (k % 3 - 1)) for k in range(24))
CROWD = (0, 6, 12, 24)  # passers-by (lanes walked); measured: about 100, 76, 58, 35 % visible


# ----------------------------------------------------------------------------- frame loss

def drop_frames(T: int, ratio: float, mode: str, rng: np.random.Generator) -> np.ndarray:
    """(T,) bool, True for the removed frames: ``round(ratio * T)`` of them, one contiguous
    block at a uniform start ("continuous") or a uniform subset ("random")."""
    n = int(round(ratio * T))
    out = np.zeros(T, bool)
    if n == 0:
        return out
    if mode == "continuous":
        s = int(rng.integers(0, T - n + 1))
        out[s:s + n] = True
    elif mode == "random":
        out[rng.choice(T, n, replace=False)] = True
    else:
        raise ValueError(f"mode is {mode!r}, expected one of {MODES}")
    return out


def apply_frame_loss(window, removed: np.ndarray, rng: np.random.Generator, share: float = PLACEHOLDER_SHARE):
    """A copy of ``window`` whose ``removed`` frames hold ``share`` placeholders (points at the
    centre, mask False) and ``1 - share`` of their points, chosen at random."""
    w = window.copy()
    P = w.points.shape[1]
    n_ph = int(round(share * P))
    for t in np.flatnonzero(removed):
        idx = rng.choice(P, n_ph, replace=False)
        w.points[t, idx] = 0.0
        w.mask[t, idx] = False
    return w


class _Windows:
    """A list of windows in the shape bmlicap.evaluate.predict reads (len, window(i))."""

    def __init__(self, windows):
        self.windows = windows

    def __len__(self):
        return len(self.windows)

    def window(self, i):
        return self.windows[i]


# ----------------------------------------------------------------------------- physical occlusion

def wall_scene(height: float, folder: Path, base: str = "lab", radius: float = WALL_RADIUS,
               site: str = "lidar_tripod", half_angle_deg: float = 50.0, segments: int = 20) -> Path:
    """An MJCF file: scene ``base`` plus a wall of ``height`` metres on an arc of ``radius`` around
    the sensor ``site`` (covering +-``half_angle_deg`` of its forward direction); height 0 is the
    scene unchanged. Written into ``folder``, named by height."""
    from simlidar.scene import SCENES_DIR

    text = (SCENES_DIR / f"{base}.xml").read_text()
    m = re.search(rf'<site name="{site}" pos="([^"]+)" euler="([^"]+)"', text)
    if m is None:
        raise ValueError(f"scene {base}: no site {site} with pos and euler")
    o = np.array([float(v) for v in m.group(1).split()])
    yaw = np.radians(float(m.group(2).split()[2]))
    geoms = []
    if height > 0:
        step = np.radians(2 * half_angle_deg / segments)
        half_len = radius * np.tan(step / 2) * 1.08  # a little overlap: no gaps between boxes
        for k in range(segments):
            a = yaw - np.radians(half_angle_deg) + (k + 0.5) * step
            x, y = o[0] + radius * np.cos(a), o[1] + radius * np.sin(a)
            geoms.append(f'    <geom name="building_occluder_{k}" type="box" pos="{x:.4f} {y:.4f} {height / 2:.4f}" '
                         f'size="0.05 {half_len:.4f} {height / 2:.4f}" euler="0 0 {np.degrees(a):.3f}" '
                         f'material="plaster"/>')
    text = text.replace("</worldbody>", "\n".join(geoms + ["  </worldbody>"]), 1)
    # MuJoCo resolves assets relative to the file: keep the scene's own folder reachable.
    text = text.replace('file="', f'file="{SCENES_DIR}/')
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{base}_wall_{height:.3f}.xml"
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
    return path


def crowd_scene(n: int, folder: Path, base: str = "crowd") -> Path:
    """An MJCF file: scene ``base`` with its pedestrian paths replaced by the first ``n`` lanes of
    :data:`CROWD_LANES` (walked there and back at their speed, m/s). Written into ``folder``."""
    from simlidar.scene import SCENES_DIR

    if not 0 <= n <= len(CROWD_LANES):
        raise ValueError(f"crowd of {n} passers-by, expected 0..{len(CROWD_LANES)}")
    text = re.sub(r'\s*<numeric name="person_[^"]*" data="[^"]*"/>', "", (SCENES_DIR / f"{base}.xml").read_text())
    lanes = "".join(f'\n    <numeric name="person_{k:02d}" data="{v:g}  {x0:.3f} {y0:.3f}   {x1:.3f} {y1:.3f}"/>'
                    for k, (v, x0, y0, x1, y1) in enumerate(CROWD_LANES[:n]))
    text = text.replace("<custom>", "<custom>" + lanes, 1)
    text = text.replace('file="', f'file="{SCENES_DIR}/')  # assets stay reachable
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{base}_lanes_{n}.xml"
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
    return path


# ----------------------------------------------------------------------------- the study

def frame_loss_cells(ctx: common.Context, cells: common.Cells, ratios, rows: list) -> None:
    from simlidar.body import load_body
    body = load_body()
    for seed in ctx.seeds:
        spec = ctx.test_spec(seed)
        path = ctx.data(spec)
        seqs = None
        for mi, (name, ckpt) in enumerate(ctx.model_paths(seed).items()):
            model = None
            for mode in MODES:
                for ratio in ratios:
                    if mode == "random" and ratio == 0:
                        continue  # the same as continuous at 0
                    key = {"part": "frame_loss", "data": spec.key(), "ckpt": str(ckpt), "name": name,
                           "mode": mode, "ratio": ratio, "seed": seed, "share": PLACEHOLDER_SHARE,
                           "ckpt_mtime": Path(ckpt).stat().st_mtime, "trivial": mi == 0}

                    def compute():
                        nonlocal model, seqs
                        model = model or common.load_model(name, ckpt)
                        seqs = seqs or common.read_sequences(path)
                        ws = common.cut_windows(seqs, model.window, seed)
                        rng = np.random.default_rng([seed, int(ratio * 1000), MODES.index(mode)])
                        lost = [apply_frame_loss(w, drop_frames(len(w.points), ratio, mode, rng), rng)
                                for w in ws.windows]
                        res = common.predict(model, _Windows(lost), body)
                        out = []
                        for method in ((name, common.TRIVIAL_NAME) if mi == 0 else (name,)):
                            base = {"part": "frame_loss", "model": method, "mode": mode, "level": ratio * 100,
                                    "seed": seed, "checkpoint": name}
                            out += common.long_rows(base, common.score(res[method], res["gt"]))
                        return out

                    got, cached = cells.run(key, compute)
                    ctx.log(f"  frame loss seed {seed} {name} {mode} {ratio:.0%}: MPJPE "
                            f"{next(r['value'] for r in got if r['metric'] == 'mpjpe' and r['model'] == name):.0f} mm"
                            + (" (cached)" if cached else ""))
                    rows += got
    # random at 0 % is continuous at 0 %: copied so both panels start at 0
    rows += [{**r, "mode": "random"} for r in list(rows)
             if r.get("part") == "frame_loss" and r["mode"] == "continuous" and r["level"] == 0]


def physical_cells(ctx: common.Context, cells: common.Cells, heights, crowd, rows: list) -> None:
    """Rows of the wall levels (``heights``, m) and of the crowd levels (``crowd``: passers-by
    crossing the line of sight, :func:`crowd_scene`), ``level`` the measured visible share of the
    body in % of the first level's."""
    from simlidar.body import load_body
    body = load_body()
    scenes = ctx.cache / "scenes"
    for seed in ctx.seeds:
        for mode, levels in (("wall", heights), ("crowd", crowd)):
            ref = None
            for k, v in enumerate(levels):
                if mode == "wall":
                    spec = ctx.test_spec(seed, scene=str(wall_scene(v, scenes)), distance=list(SUBJECT_DISTANCE),
                                         mount="lidar_tripod")
                    fields = {"wall_height_m": v}
                else:
                    spec = ctx.test_spec(seed, scene=str(crowd_scene(int(v), scenes)), occluders=1.0)
                    fields = {"crowd_people": int(v)}
                got = common.evaluate_level(ctx, cells, spec, seed, {"part": "physical", "mode": mode, **fields,
                                                                      "level_index": k}, body=body)
                if not got:  # --data-only
                    continue
                share = np.mean([r["value"] for r in got if r["metric"] == "visible_share"])
                ref = share if ref is None else ref  # the first level is the reference
                for r in got:
                    r["level"] = round(100 * share / max(ref, 1e-9), 1)  # measured, relative to the first
                ctx.log(f"  {mode} {v:g} seed {seed}: visible {100 * share / max(ref, 1e-9):.0f} % of the first level")
                rows += got


def physical_level_rows(rows: list, mode: str = "wall") -> list:
    """Physical rows with ``level`` set to the mean measured visibility of their level index
    over seeds (so a curve's points line up across seeds)."""
    phys = [r for r in rows if r.get("part") == "physical" and r["mode"] == mode]
    by_k: dict = {}
    for r in phys:
        by_k.setdefault(r["level_index"], []).append(r["level"])
    mean = {k: round(float(np.mean(v)), 1) for k, v in by_k.items()}
    return [{**r, "level": mean[r["level_index"]]} for r in phys]


def table(rows: list, ctx: common.Context, ratios, heights) -> str:
    # by level: random's 0 % (a copy of continuous's, appended last) comes first in its table too
    fl = sorted((r for r in rows if r.get("part") == "frame_loss"), key=lambda r: r["level"])
    ph = physical_level_rows(rows)
    out = ["# Occlusion sweep\n\n",
           f"Size **{ctx.args['size']}**, seeds {list(ctx.seeds)} (mean ± std over seeds; {common.seed_note(ctx)}), models: "
           + ", ".join(sorted({r['checkpoint'] for r in rows})) + f"; `{common.TRIVIAL_NAME}` is the mean training "
           "pose at the point centroid. Errors in mm (Accel mm/frame^2).\n"]
    for mode in MODES:
        for metric in common.METRICS:
            out.append(f"\n## Frame loss, {mode}: {common.METRIC_LABELS[metric]} against the share of frames lost (%)\n\n")
            out.append(common.markdown_table(fl, "model", "level", metric,
                                             filt=lambda r, m=mode: r["mode"] == m, col_fmt=lambda c: f"{c:g} %"))
    out.append("\n## Physical occlusion (wall): against the measured visible share of the body (% of unoccluded)\n\n")
    hs = {r["level"]: r["wall_height_m"] for r in ph}
    out.append("Wall heights: " + ", ".join(f"{v:g} % at {hs[v]:.2f} m" for v in sorted(hs, reverse=True)) + ".\n\n")
    for metric in ("mpjpe", "pa_mpjpe", "accel", "points"):
        out.append(f"\n### {common.METRIC_LABELS[metric]}\n\n")
        out.append(common.markdown_table(common.data_rows(ph) if metric == "points" else ph, "model", "level", metric,
                                         col_fmt=lambda c: f"{c:g} %"))
    out.append("\n### MPJPE (mm) per body part\n\n")
    part_rows = [{**r, "model": f"{r['model']} / {r['metric'][6:]}", "metric": "part"} for r in ph
                 if r["metric"].startswith("mpjpe_") and not r["metric"].startswith("mpjpe_vis")]
    out.append(common.markdown_table(part_rows, "model", "level", "part", col_fmt=lambda c: f"{c:g} %"))
    out.append("\n### MPJPE (mm) by each joint's measured visibility (share of its part's surface seen)\n\n")
    vis_rows = []
    for r in ph:
        if r["metric"].startswith("mpjpe_vis"):
            k = int(r["metric"][-1])
            vis_rows.append({**r, "model": f"{r['model']} / {common.VIS_LABELS[k]}", "metric": "vis"})
    out.append(common.markdown_table(vis_rows, "model", "level", "vis", col_fmt=lambda c: f"{c:g} %"))
    out.append("\nShare of joints in each visibility bin (all models see the same frames):\n\n")
    share_rows = [{**r, "model": common.VIS_LABELS[int(r["metric"][-1])], "metric": "share"} for r in ph
                  if r["metric"].startswith("share_vis") and r["model"] == common.TRIVIAL_NAME]
    out.append(common.markdown_table(share_rows, "model", "level", "share", fmt="{:.2f}",
                                     col_fmt=lambda c: f"{c:g} %"))
    cr = physical_level_rows(rows, "crowd")
    if cr:
        people = {r["level"]: r["crowd_people"] for r in cr}
        out.append("\n## Physical occlusion (crowd): against the measured visible share of the body (% of an "
                   "empty crowd scene)\n\nPassers-by crossing the line of sight 2-4 m in front of the subject: "
                   + ", ".join(f"{v:g} % with {people[v]}" for v in sorted(people, reverse=True)) + ".\n")
        for metric in ("mpjpe", "pa_mpjpe", "accel", "points"):
            out.append(f"\n### {common.METRIC_LABELS[metric]}\n\n")
            out.append(common.markdown_table(common.data_rows(cr) if metric == "points" else cr, "model", "level",
                                             metric, col_fmt=lambda c: f"{c:g} %"))
    return "".join(out)


def plots(rows: list, ctx: common.Context) -> list[str]:
    fl = [r for r in rows if r.get("part") == "frame_loss"]
    ph = physical_level_rows(rows)
    common.plot_panels(fl, ctx.out / "frame_loss.png", "level", common.METRICS, "frames lost (% of the window)",
                       panels=[(f"{m} frame loss", lambda r, m=m: r["mode"] == m) for m in MODES],
                       title="Frame loss (paper Fig. 7)")
    cr = physical_level_rows(rows, "crowd")
    common.plot_panels(ph + cr, ctx.out / "physical_occlusion.png", "level", ("mpjpe", "pa_mpjpe", "accel", "points"),
                       "visible share of the body (% of unoccluded)", title="Physical occlusion",
                       panels=[("a wall between sensor and subject", lambda r: r["mode"] == "wall"),
                               ("passers-by in the crowd scene", lambda r: r["mode"] == "crowd",
                                "visible share of the body (% of an empty crowd scene)")][:2 if cr else 1],
                       invert_x=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from simlidar.atomic import atomic_path

    names = [n for n in dict.fromkeys(r["model"] for r in ph)]
    for fname, keys, labels, title in (
            ("physical_parts.png", [f"mpjpe_{p}" for p in common.BODY_PARTS], list(common.BODY_PARTS),
             "MPJPE per body part"),
            ("physical_visibility.png", [f"mpjpe_vis{k}" for k in range(len(common.VIS_LABELS))],
             [f"joints {v} visible" for v in common.VIS_LABELS], "MPJPE by each joint's measured visibility")):
        fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False, sharey=True)
        for ax, key, lab in zip(axes[0], keys, labels):
            for i, n in enumerate(names):
                s = sorted((q for q in common.summarise([r for r in ph if r["model"] == n], ("level",), key)
                            if np.isfinite(q["mean"])), key=lambda q: q["level"])
                if not s:
                    continue
                xs = [q["level"] for q in s]
                ax.plot(xs, [q["mean"] for q in s], marker="o", color=plt.cm.tab10(i), label=n, ms=4,
                        ls="--" if n == common.TRIVIAL_NAME else "-")
                ax.fill_between(xs, [q["min"] for q in s], [q["max"] for q in s], color=plt.cm.tab10(i), alpha=0.2)
            ax.set_title(lab, fontsize=9)
            ax.invert_xaxis()  # occlusion grows to the right
            ax.set_xlabel("visible share of the body (% of unoccluded)")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("MPJPE (mm)")
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"Physical occlusion by a wall: {title} (line: mean over seeds; band: min-max over seeds)",
                     fontsize=10)
        fig.tight_layout()
        with atomic_path(ctx.out / fname) as tmp:
            fig.savefig(tmp, dpi=100)
        plt.close(fig)
    return ["frame_loss.png", "physical_occlusion.png", "physical_parts.png", "physical_visibility.png"]


def run(args) -> dict:
    ratios = tuple(r / 100 for r in common.parse_levels(args.loss, [100 * r for r in LOSS_RATIOS], "loss", 0, 90))
    heights = common.parse_levels(args.walls, WALL_HEIGHTS, "walls", 0, 3.0)
    crowd = common.parse_levels(args.crowd, CROWD, "crowd", 0, len(CROWD_LANES)) if args.crowd != "" else ()
    if any(v != int(v) for v in crowd):
        raise ValueError(f"--crowd {args.crowd}: expected whole numbers of passers-by")
    if crowd and crowd[0] != 0:
        raise ValueError(f"--crowd: the first count is {crowd[0]:g}, expected 0 (the empty scene, the reference)")
    if heights[0] != 0:
        raise ValueError(f"--walls: the first height is {heights[0]:g}, expected 0 (the unoccluded reference)")
    ctx = common.context_from_args(args, STUDY)
    cells = common.Cells(ctx.cache, STUDY)
    ctx.log(f"{STUDY}: size {ctx.args['size']}, seeds {list(ctx.seeds)}, loss {[f'{r:.0%}' for r in ratios]}, "
            f"walls {list(heights)} m")
    rows: list = []
    if not args.skip_frame_loss:
        frame_loss_cells(ctx, cells, ratios, rows)
    if not args.skip_physical:
        physical_cells(ctx, cells, heights, crowd, rows)
    common.stop_if_data_only(ctx)
    md = table(rows, ctx, ratios, heights)
    common.write_results(ctx, rows, {"loss_ratios": ratios, "wall_heights_m": heights,
                                     "placeholder_share": PLACEHOLDER_SHARE, "wall_radius_m": WALL_RADIUS,
                                     "subject_distance_m": SUBJECT_DISTANCE, "crowd_people": crowd,
                                     "crowd_lanes": CROWD_LANES}, md)
    pngs = plots(rows, ctx)
    ctx.log(f"wrote {ctx.out}/{STUDY}.csv, table.md, config.json, {', '.join(pngs)}")
    print(md)
    return {"rows": rows, "out": ctx.out}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python studies/occlusion_sweep.py", description=__doc__.split("\n")[0])
    common.add_common_args(p, STUDY)
    p.add_argument("--loss", default=None, help="frame-loss levels in %% (default 0,10,20,30,40,50; each < 90)")
    p.add_argument("--walls", default=None, help="wall heights in m, the first 0 (default 0,1,1.13,1.27,1.4)")
    p.add_argument("--crowd", default=None, help="passers-by crossing the line of sight in the crowd scene, the "
                                                 f"first 0 (default 0,6,12,24; at most {len(CROWD_LANES)}; empty: none)")
    p.add_argument("--skip-frame-loss", action="store_true")
    p.add_argument("--skip-physical", action="store_true")
    return p


def main(argv=None) -> int:
    return common.main(parser(), run, argv)


if __name__ == "__main__":
    sys.exit(main())
