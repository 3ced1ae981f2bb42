"""Drawing the Time-scale Motion Transformer's attention (the paper's Fig. 8).

:func:`draw_attention` takes the weights of ``BMLiCap.attention_maps`` ``(layers, H, N, N)`` for
one window and writes a PNG: one panel per chosen layer (first, middle, last), the mean over
heads, queries down and keys across, with lines between the token blocks (T point tokens, then
each level's motion tokens, coarse to fine) and the blocks named along the axes. Each weight is
shown against uniform attention over the keys its query may see (log2 of weight x allowed
keys: 0 is uniform, +1 twice as much), so what the model singles out stands out. Cells the
block-wise causal mask forbids are exactly 0 and show white.
"""
from __future__ import annotations

import numpy as np

from bmlicap.model import level_slices
from simlidar.atomic import atomic_path

__all__ = ["draw_attention", "chosen_layers"]


def chosen_layers(n: int, most: int = 3) -> list[int]:
    """Up to ``most`` layer indices spread over ``n`` layers, first and last included."""
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n, most))})


def draw_attention(maps_LHNN, T: int, schedule, path, title: str = "") -> None:
    """Write the attention figure of one window to ``path`` (PNG, atomically).

    maps_LHNN : (layers, H, N, N) float attention weights, N = T + sum(schedule)
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = np.asarray(maps_LHNN, dtype=np.float64)
    slices = level_slices(T, schedule)
    if maps.ndim != 4 or maps.shape[-1] != slices[-1][1] or maps.shape[-2] != maps.shape[-1]:
        raise ValueError(f"maps have shape {maps.shape}, expected (layers, H, {slices[-1][1]}, {slices[-1][1]})")
    layers = chosen_layers(len(maps))
    names = ["points"] + [f"L{l + 1} ({M})" for l, M in enumerate(schedule)]
    fig, axes = plt.subplots(1, len(layers), figsize=(4.4 * len(layers) + 0.8, 4.6), squeeze=False,
                             gridspec_kw={"wspace": 0.35})
    for ax, li in zip(axes[0], layers):
        A = maps[li].mean(0)  # mean over heads, (N, N)
        allowed = (A > 0).sum(1, keepdims=True)  # keys each query may see
        with np.errstate(divide="ignore"):
            rel = np.where(A > 0, np.log2(A * allowed), np.nan)
        im = ax.imshow(rel, cmap="coolwarm", vmin=-2, vmax=2, interpolation="nearest")
        for a, _ in slices[1:]:
            ax.axhline(a - 0.5, color="red", lw=0.8)
            ax.axvline(a - 0.5, color="red", lw=0.8)
        mids = [(a + b - 1) / 2 for a, b in slices]
        ax.set_xticks(mids, names, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(mids, names, fontsize=7)
        ax.set_xlabel("key token")
        if li == layers[0]:
            ax.set_ylabel("query token")
        ax.set_title(f"layer {li + 1} of {len(maps)} (mean of {maps.shape[1]} heads)", fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="log2(weight / uniform over allowed keys)")
    if title:
        fig.suptitle(title, fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
