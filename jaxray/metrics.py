"""Image error metrics on float linear images (H, W, C). Pure functions of numpy arrays."""

from __future__ import annotations

import numpy as np


def _pair(image, reference):
    a = np.asarray(image, np.float64)
    b = np.asarray(reference, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"image shape {a.shape} differs from reference shape {b.shape}")
    return a, b


def mse(image, reference) -> float:
    a, b = _pair(image, reference)
    return float(np.mean((a - b) ** 2))


def relmse(image, reference, eps: float = 1e-2) -> float:
    """Relative MSE, mean of (x - y)^2 / (y^2 + eps) (Rousselle et al.)."""
    a, b = _pair(image, reference)
    return float(np.mean((a - b) ** 2 / (b * b + eps)))


def psnr(image, reference, data_range: float | None = None) -> float:
    """Peak signal-to-noise ratio in dB; ``data_range`` defaults to the reference's maximum."""
    a, b = _pair(image, reference)
    peak = float(b.max()) if data_range is None else float(data_range)
    err = np.mean((a - b) ** 2)
    if err == 0:
        return float("inf")
    return float(10.0 * np.log10(peak * peak / err))


def ssim(image, reference, data_range: float | None = None) -> float:
    """Structural similarity (Wang et al. 2004) as scikit-image's ``structural_similarity``
    computes it by default: 7x7 uniform windows, sample (co)variances, K1 = 0.01, K2 = 0.03, the
    mean over the windows that lie inside the image, then over colour channels; ``data_range``
    defaults to the reference's max - min. Numpy only: importing scikit-image/scipy costs about a
    second, which the experiment runner paid in every process."""
    a, b = _pair(image, reference)
    win = 7
    if min(a.shape[:2]) < win:
        raise ValueError(f"SSIM needs images of at least {win}x{win} pixels, got {a.shape[:2]}")
    rng = float(b.max() - b.min()) if data_range is None else float(data_range)
    c1, c2 = (0.01 * rng) ** 2, (0.03 * rng) ** 2
    cov_norm = win * win / (win * win - 1.0)

    def box(x):  # means over every win x win window inside the image: (H - 6, W - 6, C)
        c = np.zeros((x.shape[0] + 1, x.shape[1] + 1, x.shape[2]))
        np.cumsum(np.cumsum(x, axis=0), axis=1, out=c[1:, 1:])  # summed-area table
        return (c[win:, win:] - c[:-win, win:] - c[win:, :-win] + c[:-win, :-win]) / (win * win)

    ux, uy = box(a), box(b)
    vx = cov_norm * (box(a * a) - ux * ux)
    vy = cov_norm * (box(b * b) - uy * uy)
    vxy = cov_norm * (box(a * b) - ux * uy)
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    return float(s.reshape(-1, s.shape[-1]).mean(axis=0).mean())
