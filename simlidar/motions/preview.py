"""Matplotlib previews of a Motion on the default body: a .png strip of frames or a .gif.

The mesh is drawn as a flat-shaded Poly3DCollection (or, with skeleton=True, the joints
and bones), over a ground grid, from a fixed camera so the travel is visible.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from simlidar.atomic import atomic_path
from simlidar.motions.record import Motion
from simlidar.skeleton import PARENTS

_LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
_GIF_FPS = 10.0   # the animation is subsampled to this rate: enough to read the motion, small files


def _draw(ax, verts, joints, faces, skeleton: bool, bounds, title: str) -> None:
    """Draw one frame: ground grid over `bounds` ((x0, x1), (y0, y1)), the body, a title."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    (x0, x1), (y0, y1) = bounds
    gx = np.arange(np.floor(x0), np.ceil(x1) + 0.5, 0.5)
    gy = np.arange(np.floor(y0), np.ceil(y1) + 0.5, 0.5)
    for x in gx:
        ax.plot([x, x], [gy[0], gy[-1]], [0, 0], color="0.8", lw=0.5)
    for y in gy:
        ax.plot([gx[0], gx[-1]], [y, y], [0, 0], color="0.8", lw=0.5)
    if skeleton:
        for j, p in enumerate(PARENTS):
            if p >= 0:
                ax.plot(*zip(joints[p], joints[j]), color="tab:blue", lw=2)
        ax.scatter(*joints.T, color="tab:red", s=6)
    else:
        tri = verts[faces]                                             # (F, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        shade = 0.35 + 0.65 * np.clip(n @ _LIGHT, 0, 1)
        col = np.array([0.85, 0.65, 0.5])[None] * shade[:, None]
        ax.add_collection3d(Poly3DCollection(tri, facecolors=col, edgecolors="none"))
    # The camera follows the pelvis, so a walker stays in view and full size.
    half = 1.1
    cx, cy = joints[0, 0], joints[0, 1]
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_zlim(0, 2 * half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=12, azim=-60)
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


def render_preview(motion: Motion, out: str | os.PathLike, *, skeleton: bool = False, frames: int = 6,
                   body=None) -> Path:
    """Render `motion` to `out` (.png: `frames` evenly spaced frames side by side; .gif: animation).

    Written atomically (temp file, rename). Returns the path written.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".png", ".gif"):
        raise ValueError(f"out: got {str(out)!r}, expected a .png or .gif path")
    if frames < 1:
        raise ValueError(f"frames: got {frames}, expected >= 1")
    if body is None:
        from simlidar.body import load_body
        body = load_body()
    verts, joints = body.forward(motion.pose, motion.betas, motion.trans)
    faces = body.faces
    pts = joints[:, :, :2].reshape(-1, 2)
    bounds = ((pts[:, 0].min() - 1.2, pts[:, 0].max() + 1.2), (pts[:, 1].min() - 1.2, pts[:, 1].max() + 1.2))
    with atomic_path(out) as tmp:
        if kind == ".png":
            idx = np.linspace(0, len(motion) - 1, frames).round().astype(int)
            fig = plt.figure(figsize=(2.6 * frames, 3.2), dpi=100)
            for i, f in enumerate(idx):
                ax = fig.add_subplot(1, frames, i + 1, projection="3d")
                _draw(ax, verts[f], joints[f], faces, skeleton, bounds, f"{motion.name[:30]}  t={f / motion.fps:.2f}s")
            fig.tight_layout()
            fig.savefig(tmp)
            plt.close(fig)
        else:
            from PIL import Image

            step = max(1, int(round(motion.fps / _GIF_FPS)))
            images = []
            for f in range(0, len(motion), step):
                fig = plt.figure(figsize=(4, 4), dpi=80)
                ax = fig.add_subplot(projection="3d")
                _draw(ax, verts[f], joints[f], faces, skeleton, bounds, f"{motion.name[:40]}  t={f / motion.fps:.2f}s")
                buf = io.BytesIO()
                fig.savefig(buf, format="png")
                plt.close(fig)
                buf.seek(0)
                images.append(Image.open(buf).convert("P", palette=Image.ADAPTIVE))
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                           duration=int(1000 * step / motion.fps), loop=0)
    return out
