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
    """Structural similarity (scikit-image) over colour channels, with an explicit data range."""
    from skimage.metrics import structural_similarity

    a, b = _pair(image, reference)
    rng = float(b.max() - b.min()) if data_range is None else float(data_range)
    return float(structural_similarity(a, b, data_range=rng, channel_axis=-1))
