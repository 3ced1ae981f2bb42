"""Look at generated data: ``python -m simlidar.preview DIR --sequence 0 --out seq0.png``.

A figure of one frame of a sequence: the whole sweep from above (coloured by semantic class,
the subject in red), a close bird's-eye view around the subject, and a side view, both with the
subject's ground-truth skeleton; and the crop the dataset stores for that frame, coloured by
body part. ``--gif`` animates the sequence (the crop and skeleton, every frame).

A dataset file without full sweeps is re-simulated for the shown frame from the configuration
and seed it records (``simlidar.generate.Generator.sweep``): same scene, people, motions and
sensor; fresh noise outside the subject's region.

All views are in the sensor frame (x forward, y left, z up), metres.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from simlidar import rotations as rot
from simlidar.atomic import atomic_path
from simlidar.labels import Semantic
from simlidar.skeleton import PARENTS

# One colour per semantic class (index = Semantic value); people are grey, the subject red.
SEMANTIC_COLOURS = {
    Semantic.UNLABELLED: "#000000", Semantic.GROUND: "#b8b8b8", Semantic.BUILDING: "#8c6d46",
    Semantic.VEHICLE: "#1f77b4", Semantic.VEGETATION: "#2ca02c", Semantic.POLE: "#9467bd",
    Semantic.PERSON: "#ff7f0e", Semantic.CLUTTER: "#e377c2", Semantic.OTHER: "#7f7f7f",
}
SUBJECT_COLOUR = "#d62728"


def _skeleton(ax, joints, a: int, b: int, colour="k"):
    for j, p in enumerate(PARENTS):
        if p >= 0:
            ax.plot([joints[j, a], joints[p, a]], [joints[j, b], joints[p, b]], "-", color=colour, lw=1.2)
    ax.plot(joints[:, a], joints[:, b], "o", color=colour, ms=2)


def _scatter_labels(ax, points, semantic, instance, a, b, size):
    colours = np.array([SEMANTIC_COLOURS.get(Semantic(int(c)), "#000000") for c in semantic]) if len(points) else []
    subject = instance == 1
    ax.scatter(points[~subject, a], points[~subject, b], s=size, c=colours[~subject] if len(points) else None,
               linewidths=0)
    ax.scatter(points[subject, a], points[subject, b], s=size * 4, c=SUBJECT_COLOUR, linewidths=0)


def draw_frame(fig, sweep: dict | None, crop: dict, title: str = ""):
    """Draw one frame into a matplotlib figure.

    sweep : None or dict with points (M, 3), semantic (M,), instance (M,) in the sensor frame
    crop : dict with point_clouds (P, 3), body_label (P,), body_part (P,), points_num, joints
        (24, 3) sensor-frame ground truth (``full_joints + trans``)
    """

    joints = crop["joints"]
    centre = joints.mean(0)
    half = 1.6
    axes = fig.subplots(1, 4 if sweep is not None else 2)
    axes = np.atleast_1d(axes)
    k = 1  # without a sweep: the crop from above, then from the side
    if sweep is not None:
        ax = axes[0]
        _scatter_labels(ax, sweep["points"], sweep["semantic"], sweep["instance"], 0, 1, 0.3)
        ax.plot(0, 0, "k^", ms=6)
        ax.set_aspect("equal")
        lim = max(20.0, 1.3 * float(np.abs(centre[:2]).max()))
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_title("sweep from above (x forward, y left)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        # Close views of the subject with the scene around it.
        near = np.all(np.abs(sweep["points"] - centre) < [half, half, 2.5], axis=1)
        for ax, (a, b, name) in zip(axes[1:3], ((0, 1, "from above"), (0, 2, "from the side"))):
            _scatter_labels(ax, sweep["points"][near], sweep["semantic"][near], sweep["instance"][near], a, b, 3)
            _skeleton(ax, joints, a, b)
            ax.set_aspect("equal")
            ax.set_xlim(centre[a] - half, centre[a] + half)
            ax.set_ylim(centre[b] - (half if b < 2 else 1.2), centre[b] + (half if b < 2 else 1.2))
            ax.set_title(f"subject {name}")
            ax.set_xlabel("xyz"[a] + " (m)")
            ax.set_ylabel("xyz"[b] + " (m)")
        k = 3
    ax = axes[k]
    n = int(crop["points_num"])
    pts = crop["point_clouds"]
    if n > 0:
        on = crop["body_label"] > 0
        ax.scatter(pts[~on, 0], pts[~on, 2], s=4, c="#999999", linewidths=0, label="not the subject")
        ax.scatter(pts[on, 0], pts[on, 2], s=4, c=crop["body_part"][on], cmap="tab20", vmin=0, vmax=23,
                   linewidths=0, label="subject, by body part")
        ax.legend(loc="lower left", fontsize=6)
    else:
        ax.text(0.5, 0.5, "subject hidden", transform=ax.transAxes, ha="center")
    _skeleton(ax, joints, 0, 2)
    ax.set_aspect("equal")
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[2] - 1.2, centre[2] + 1.2)
    ax.set_title(f"stored crop ({n} real points, side)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    if sweep is None:
        ax = axes[0]
        if n > 0:
            on = crop["body_label"] > 0
            ax.scatter(pts[~on, 0], pts[~on, 1], s=4, c="#999999", linewidths=0)
            ax.scatter(pts[on, 0], pts[on, 1], s=4, c=crop["body_part"][on], cmap="tab20", vmin=0, vmax=23,
                       linewidths=0)
        _skeleton(ax, joints, 0, 1)
        ax.set_aspect("equal")
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_title("stored crop from above")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


def draw_tracking(scan, crop, *, obstacles: np.ndarray, base, trail: np.ndarray, title: str,
                  frame_title: str) -> np.ndarray:
    """The tracking env's picture, (H, W, 3) uint8: a 20 m bird's-eye view of the world around the
    base (the obstacles, the sweep with the subject in red, its path so far and skeleton, the base
    as a triangle along its heading), then ``draw_frame``'s views in the sensor frame.

    scan : a ``simlidar.capture.Scan`` (people[0] is the subject); crop : its ``simlidar.crop`` crop
    obstacles : (K, 3, 2) world xy triangles, metres; base : (x, y, yaw) metres, radians
    trail : (L, 2) the subject's world xy so far; title, frame_title : the two panels' titles
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    truth = scan.people[0]
    fig = Figure(figsize=(18.0, 4.4), dpi=80)
    FigureCanvasAgg(fig)
    left, right = fig.subfigures(1, 2, width_ratios=[1.05, 4.0])
    ax = left.subplots()
    r, o = scan.sensor_rotation, scan.sensor_origin
    half = 10.0
    c = np.array([base[0], base[1]])
    near = np.all(np.abs(obstacles.mean(1) - c) < 3 * half, axis=1)
    ax.add_collection(PolyCollection(obstacles[near], facecolors="#c9bfae", edgecolors="none"))
    world = scan.points @ r.T + o  # sensor -> world
    sub = scan.instance == 1
    ax.scatter(world[~sub, 0], world[~sub, 1], s=2, c="#777777", linewidths=0)
    ax.scatter(world[sub, 0], world[sub, 1], s=3, c=SUBJECT_COLOUR, linewidths=0)
    ax.plot(trail[:, 0], trail[:, 1], "-", color=SUBJECT_COLOUR, lw=1, alpha=0.6)
    joints_w = truth.joints @ r.T + o
    for j, p in enumerate(PARENTS):
        if p >= 0:
            ax.plot(joints_w[[j, p], 0], joints_w[[j, p], 1], "k-", lw=1)
    yaw = base[2]
    shape = np.array([[0.45, 0.0], [-0.3, 0.25], [-0.3, -0.25]]) @ rot.rot_z(yaw)[:2, :2].T + c
    ax.fill(shape[:, 0], shape[:, 1], color="#1f77b4")
    ax.plot([c[0], c[0] + 2 * np.cos(yaw)], [c[1], c[1] + 2 * np.sin(yaw)], "-", color="#1f77b4", lw=1)
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    sweep = {"points": scan.points, "semantic": scan.semantic, "instance": scan.instance}
    crop_d = {"point_clouds": crop.points, "body_label": crop.body_label, "body_part": crop.body_part,
              "points_num": crop.points_num, "joints": truth.joints}
    draw_frame(right, sweep, crop_d, frame_title)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def _frame_crop(ds, row: int) -> dict:
    f = ds.frame(row)
    return dict(point_clouds=f["point_clouds"], body_label=f["body_label"], body_part=f["body_part"],
                points_num=f["points_num"], joints=f["full_joints"] + f["trans"])


def _sweep(ds, row: int, position: int, frame: int) -> dict:
    if ds.has_full_scans:
        s = ds.full_scan(row)
        return dict(points=s["points"], semantic=s["semantic"], instance=s["instance"])
    from simlidar.generate import Generator, config_from_mapping
    cfg = {k: v for k, v in ds.config.items() if k != "shard"}
    gen = Generator(config_from_mapping(cfg, "the dataset's configuration"))
    scan = gen.sweep(ds.sequences[position].index, frame)
    return dict(points=scan.points, semantic=scan.semantic, instance=scan.instance)


def _atomic(out: Path, write):
    """Write ``out`` through ``write(tmp_path)``, atomically."""
    with atomic_path(out) as tmp:
        write(tmp)


def preview(path, sequence: int = 0, frame: int | None = None, out="preview.png", gif: bool = False,
            fps: float | None = None) -> Path:
    """Write the preview of one sequence (position ``sequence`` in the file) to ``out``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from simlidar.dataset import open_dataset

    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.h5"))
        if not files:
            raise ValueError(f"{p} holds no dataset (.h5) file")
        if len(files) > 1:
            raise ValueError(f"{p} holds {len(files)} dataset files ({', '.join(f.name for f in files)}): "
                             "expected the path of one of them")
        p = files[0]
    out = Path(out)
    wanted = (".gif",) if gif else (".png", ".jpg", ".jpeg", ".pdf", ".svg")
    if out.suffix.lower() not in wanted:
        raise ValueError(f"--out {out}: expected a file ending in {' or '.join(wanted)}")
    with open_dataset(p) as ds:
        if not 0 <= sequence < len(ds.sequences):
            raise ValueError(f"sequence is {sequence}, expected 0..{len(ds.sequences) - 1} for {p}")
        info = ds.sequences[sequence]
        if frame is None:
            frame = info.length // 2
        if not 0 <= frame < info.length:
            raise ValueError(f"frame is {frame}, expected 0..{info.length - 1}")
        title = f"{p.name}: sequence {info.index} ({info.scene}, {info.sensor}, {info.motion})"
        if not gif:
            row = info.start + frame
            fig = plt.figure(figsize=(17, 4.6))
            draw_frame(fig, _sweep(ds, row, sequence, frame), _frame_crop(ds, row), f"{title}, frame {frame}")
            fig.tight_layout()
            _atomic(out, lambda tmp: fig.savefig(tmp, dpi=110))
            plt.close(fig)
            return out
        from PIL import Image
        images = []
        for f in range(info.length):
            fig = plt.figure(figsize=(7, 3.6))
            draw_frame(fig, None, _frame_crop(ds, info.start + f), f"{title}, frame {f}")
            fig.tight_layout()
            fig.canvas.draw()
            images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]))
            plt.close(fig)
        _atomic(out, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                duration=int(1000 / (fps or info.fps)), loop=0))
        return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m simlidar.preview", description=__doc__.split("\n\n")[0])
    ap.add_argument("path", help="a dataset file, or a folder holding exactly one")
    ap.add_argument("--sequence", type=int, default=0, help="position of the sequence in the file")
    ap.add_argument("--frame", type=int, help="frame to show (default: the middle one)")
    ap.add_argument("--out", default="preview.png", help="PNG (or GIF with --gif) to write")
    ap.add_argument("--gif", action="store_true", help="animate the whole sequence")
    args = ap.parse_args(argv)
    try:
        out = preview(args.path, args.sequence, args.frame, args.out, args.gif)
    except (ValueError, OSError, KeyError) as exc:
        print(f"simlidar.preview: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
