"""Noise of a renderer at a given spp, estimated from the spread of pass images (batch means).

PSNR against a reference, one render at a time, is a poor yardstick for comparing two unbiased
renderers at low spp: in the Cornell box about 1% of the pixels partly see the light, each of
their samples is a coin flip at the light's radiance, and those pixels hold ~90% of the squared
error. One render's MSE is then a sum of ~100 independent squared errors and spreads by ~1 dB from
seed to seed, whatever the renderer. The expected squared error is ``var + bias^2``; ``var``, the
per-pixel variance of the image, can be estimated from the same samples with many more degrees of
freedom: a render of ``spp`` samples split into ``n`` passes gives ``n`` independent pass images
of ``spp / n`` samples, and the spread of those images estimates the variance of their mean.
Whether two renderers estimate the same image is tested apart with ``z2``, the squared difference
of their mean images in units of its variance (about 1 when they agree).
"""

from __future__ import annotations

import numpy as np

import jaxray


def jaxray_pass_images(scene, spp: int, passes: int, seed: int) -> np.ndarray:
    """``passes`` independent images of ``spp // passes`` samples, float64 ``(passes, H, W, 3)``,
    from one ``jaxray.render`` of ``spp`` samples (differences of its running pixel sums)."""
    sums = []

    def keep(_i, mean, stats):
        sums.append(np.asarray(mean, np.float64) * stats["spp"])

    jaxray.render(scene, spp=spp, seed=seed, spp_per_pass=spp // passes, progress=False,
                  callback=keep)  # fmt: skip
    sums = np.stack(sums)
    return np.diff(sums, axis=0, prepend=0.0) / (spp // passes)


def mitsuba_pass_images(mi, mscene, spp: int, passes: int, seed: int) -> np.ndarray:
    """The same for Mitsuba: ``passes`` renders of ``spp // passes`` samples with distinct seeds
    (the independent sampler's renders, added, are distributed as one render of ``spp``)."""
    n = spp // passes
    images = [mi.render(mscene, spp=n, seed=seed * passes + i) for i in range(passes)]
    return np.stack([np.asarray(im, np.float64)[..., :3] for im in images])


def pass_noise(images: np.ndarray, per_image: int) -> tuple[np.ndarray, np.ndarray, float]:
    """From ``m`` independent, identically distributed pass images ``(m, H, W, 3)``: their mean
    image, the per-pixel variance of an image made of ``per_image`` passes (the sample variance
    of the passes over ``per_image``), and the jackknife standard error (leave one pass out) of
    that variance's mean over the image."""
    x = np.asarray(images, np.float64)
    m = x.shape[0]
    if m < 3:
        raise ValueError(f"pass_noise needs at least 3 pass images, got {m}")
    s1, s2 = x.sum(0), (x * x).sum(0)
    var = (s2 - s1 * s1 / m) / (m - 1)
    loo = np.array([
        np.mean(s2 - xi * xi - (s1 - xi) ** 2 / (m - 1)) / (m - 2) for xi in x
    ])  # fmt: skip
    se = float(np.sqrt((m - 1) / m * np.sum((loo - loo.mean()) ** 2))) / per_image
    return s1 / m, np.maximum(var, 0.0) / per_image, se


def z2(mean: np.ndarray, var_mean: np.ndarray, other: np.ndarray, var_other: np.ndarray) -> float:
    """Mean over the pixels (and channels) of ``(mean - other)^2 / (var_mean + var_other)``, the
    squared difference of two independent estimates in units of its variance: about 1 when both
    estimate the same image (a little above 1 with variances estimated from few passes), larger
    where one is biased. Pixels with no variance in either are left out."""
    v = var_mean + var_other
    ok = v > 0
    return float(np.mean((mean - other)[ok] ** 2 / v[ok]))


def mse_sd(images: np.ndarray, per_image: int) -> float:
    """Standard deviation, from render to render, of the MSE (over pixels and channels) of an
    image made of ``per_image`` passes, about its expectation: the error of each pixel taken as
    Gaussian with the channel covariance of the passes (``Var(sum_c e_c^2) = 2 |C|_F^2``), so a
    lower bound where pixels have heavy tails. It is what makes one render's PSNR spread: a few
    pixels that partly see the light carry most of the error."""
    x = np.asarray(images, np.float64)
    d = x - x.mean(0)
    cov = np.einsum("mhwc,mhwk->hwck", d, d) / (x.shape[0] - 1) / per_image
    n = cov.shape[0] * cov.shape[1] * cov.shape[2]
    return float(np.sqrt(2 * np.sum(cov**2)) / n)


def per_pixel_gap_db(var_a: np.ndarray, var_b: np.ndarray) -> tuple[float, float]:
    """Mean over the pixels of ``10 log10(var_b / var_a)`` (luminance variances; pixels where
    either is 0 left out) and its standard error: how much less noisy ``a`` is than ``b``, pixel
    by pixel. Unlike the ratio of the summed variances it is not swayed by the few pixels where
    a rare bright path landed in one renderer's passes; pixels being independent, its standard
    error is the spread of the per-pixel values over the square root of their number."""
    lum = np.array([0.2126, 0.7152, 0.0722])
    a, b = var_a @ lum, var_b @ lum
    ok = (a > 0) & (b > 0)
    r = 10 * np.log10(b[ok] / a[ok])
    return float(r.mean()), float(r.std(ddof=1) / np.sqrt(r.size))
