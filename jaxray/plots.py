"""Experiment figures (matplotlib, Agg): error against time, equal-time strips with error maps.

Each function takes plain data (lists, numpy images) and writes one PNG atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io import atomic_path, linear_to_srgb

METRIC_LABELS = {"mse": "MSE", "relmse": "relMSE", "flip": "FLIP", "psnr": "PSNR (dB)",
                 "ssim": "SSIM"}  # fmt: skip


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight")
    _pyplot().close(fig)
    return path


def error_vs_time(series, path, *, metrics=("mse", "relmse"), title: str = "") -> Path:
    """Log-log error against render seconds, one panel per metric, one line per run.

    ``series``: ``[(method, label, rows)]``; ``rows`` are dicts with ``time_s`` and the metrics.
    Runs of the same method share a colour. Points with zero time or error are left out (log axes).
    """
    plt = _pyplot()
    metrics = list(metrics) or ["mse"]
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(5.2 * len(metrics), 4.2), squeeze=False, layout="constrained"
    )
    methods = list(dict.fromkeys(m for m, _, _ in series))
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(methods)}
    styles = ["-", "--", ":", "-."]
    count: dict[str, int] = {}
    for method, label, rows in series:
        k = count.get(method, 0)
        count[method] = k + 1
        for ax, metric in zip(axes[0], metrics):
            pts = [(r["time_s"], r[metric]) for r in rows
                   if metric in r and r["time_s"] > 0 and r[metric] > 0]  # fmt: skip
            if not pts:
                continue
            t, e = np.asarray(pts).T
            ax.plot(t, e, styles[k % len(styles)], marker="o", ms=3, color=colours[method],
                    label=label)  # fmt: skip
    from matplotlib.ticker import NullFormatter

    for ax, metric in zip(axes[0], metrics):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("render time (s)")
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def error_map(image: np.ndarray, reference: np.ndarray, eps: float = 1e-2) -> np.ndarray:
    """Per-pixel relative squared error, averaged over channels: (x - y)^2 / (y^2 + eps)."""
    a = np.asarray(image, np.float64)
    b = np.asarray(reference, np.float64)
    return np.mean((a - b) ** 2 / (b * b + eps), axis=-1)


def equal_time_strip(entries, reference: np.ndarray, path, *, title: str = "") -> Path:
    """Top row: the reference and each method's image at (about) equal render time, sRGB;
    bottom row: false-colour relative squared error maps on one shared log scale.

    ``entries``: ``[(label, image, seconds, spp)]``.
    """
    plt = _pyplot()
    from matplotlib.colors import LogNorm

    n = len(entries) + 1
    fig, axes = plt.subplots(2, n, figsize=(2.4 * n + 0.6, 5.0), squeeze=False)
    maps = [error_map(img, reference) for _, img, _, _ in entries]
    positive = np.concatenate([m[m > 0].ravel() for m in maps] + [np.zeros(0)])
    lo, hi = np.percentile(positive, [1, 99.5]) if positive.size else (1e-6, 1.0)
    norm = LogNorm(vmin=max(lo, 1e-8), vmax=max(hi, lo * 10, 1e-7))
    axes[0][0].imshow(linear_to_srgb(reference))
    axes[0][0].set_title("reference", fontsize=8)
    axes[1][0].axis("off")
    im = None
    for j, ((label, img, secs, spp), m) in enumerate(zip(entries, maps), start=1):
        axes[0][j].imshow(linear_to_srgb(img))
        axes[0][j].set_title(f"{label}\n{secs:.3g} s, {spp} spp", fontsize=7)
        im = axes[1][j].imshow(np.maximum(m, norm.vmin), cmap="inferno", norm=norm)
        axes[1][j].set_title(f"relMSE {m.mean():.3g}", fontsize=7)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if im is not None:
        fig.colorbar(im, ax=list(axes[1]), shrink=0.8, label="relative squared error")
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
