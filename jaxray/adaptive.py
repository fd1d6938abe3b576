"""Adaptive sampling over an image-plane quadtree: tiles whose estimated error is below a threshold
stop receiving samples.

>>> res = render_adaptive(scene, threshold=1e-3, spp_max=256, seed=0)
>>> res.image, res.spp, res.stats["samples_saved"]

The image is covered by a grid of square root tiles (``max_tile`` pixels, a power of two); every
leaf of the quadtree below them is *active* (sampled), *converged* or *exhausted*. Each pass gives
every pixel of every active leaf ``spp_per_pass`` more samples, then each active leaf is judged on
the per-pixel running statistics of the luminance ``Y`` of its samples (sum and sum of squares,
float64 on the host):

* estimated error of a pixel: the variance of its mean, ``s^2 / n``, relative to its squared mean,
  ``s^2 / n / (mean^2 + eps)`` with ``eps = 1e-2`` (the offset of :func:`jaxray.metrics.relmse`,
  so dark pixels do not keep sampling forever); the tile's error is the mean over its pixels: the
  tile's expected relMSE;
* error below ``threshold`` (after at least ``min_spp`` samples) -> converged: the tile gets no
  more samples;
* otherwise a tile larger than ``min_tile`` splits into its four quadrants, which are judged on
  their own from the next pass on (a tile averages the estimate over its pixels, so the estimate
  is stable while the tile is large, and regions stop independently once split);
* ``spp_max`` samples -> exhausted.

Every pixel of a leaf has the same sample count (leaves are sampled as a whole and children inherit
their parent's history), so the image is the per-pixel sample mean. Stopping depends on the samples
themselves, so a stopped pixel's mean is not exactly unbiased; the bias is of the order of the
error it was stopped at (checked in tests against analytic and high-spp references).

Samples are the integrator's own: sample ``p * spp_per_pass + s`` of pixel ``p`` in pass ``i``,
random numbers from ``fold_in(key(seed), i)``, as in :func:`jaxray.render.render`; with nothing
stopping early the image is bit-identical to ``render(scene, spp=spp_max, seed=seed)``. Only the
active pixels are traced, in fixed-size chunks (one compiled program, reported apart from the
render time; the last chunk of a pass is padded and masked).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import SceneError
from ._sharding import map_batch
from .render import _compiled, make_integrator
from .scene.arrays import SceneArrays, scene_arrays
from .scene.description import Scene

#: Rec. 709 luminance weights (the error estimate's scalar).
_Y = (0.2126, 0.7152, 0.0722)
#: Offset of the relative error (as :func:`jaxray.metrics.relmse`).
REL_EPS = 1e-2

ACTIVE, CONVERGED, EXHAUSTED = 0, 1, 2


@dataclass
class AdaptiveResult:
    #: (H, W, 3) float32 per-pixel sample mean.
    image: np.ndarray
    #: (H, W) int samples each pixel received.
    spp: np.ndarray
    #: (H, W) estimated variance of each pixel's mean luminance (``s^2 / n``).
    variance: np.ndarray
    #: leaves of the final quadtree: (x0, y0, size, state, pass it stopped at or -1, error)
    tiles: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)


def _pass_fn(integrator, spp_pass: int, num_devices):
    def one_pass(arrays: SceneArrays, key, pix, valid):
        idx = (pix[:, None] * spp_pass + jnp.arange(spp_pass, dtype=pix.dtype)).reshape(-1)

        def kernel(rep, idx):
            arrays, key = rep
            return integrator.radiance(arrays, key, idx, spp_pass)

        radiance, bad = map_batch(kernel, (arrays, key), idx, num_devices=num_devices)
        rad = radiance.reshape(pix.shape[0], spp_pass, 3)
        y = rad[..., 0] * _Y[0] + rad[..., 1] * _Y[1] + rad[..., 2] * _Y[2]
        bad = bad.reshape(pix.shape[0], spp_pass) & valid[:, None]
        return rad.sum(axis=1), y.sum(axis=1), (y * y).sum(axis=1), jnp.sum(bad)

    return jax.jit(one_pass)


def _build_adaptive_pass(integrator, arrays, spp_pass: int, num_devices):
    """``_pass_fn`` in the form ``render._compiled`` caches: repeated adaptive renders of one
    scene and settings share the compiled program."""
    return _pass_fn(integrator, spp_pass, num_devices)


def _tile_pixels(x0, y0, size, w, h):
    return slice(y0, min(y0 + size, h)), slice(x0, min(x0 + size, w))


def mean_variance(n: np.ndarray, sum_y: np.ndarray, sum_y2: np.ndarray):
    """Per-pixel mean and variance of the mean, ``s^2 / n`` (inf for n < 2), from running sums."""
    n = n.astype(np.float64)
    safe = np.maximum(n, 2)
    mean = sum_y / np.maximum(n, 1)
    var = np.maximum(sum_y2 - sum_y * mean, 0.0) / (safe - 1)
    return mean, np.where(n >= 2, var / safe, np.inf)


def pixel_error(n: np.ndarray, sum_y: np.ndarray, sum_y2: np.ndarray) -> np.ndarray:
    """Estimated relMSE of each pixel's mean: ``s^2 / n / (mean^2 + REL_EPS)`` (inf for n < 2)."""
    mean, var = mean_variance(n, sum_y, sum_y2)
    return var / (mean * mean + REL_EPS)


def render_adaptive(
    scene: Scene,
    *,
    threshold: float,
    spp_max: int | None = None,
    spp_per_pass: int | None = None,
    min_spp: int | None = None,
    max_tile: int = 16,
    min_tile: int = 4,
    seed: int = 0,
    integrator: str | None = None,
    arrays: SceneArrays | None = None,
    num_devices: int | None = None,
    chunk_pixels: int | None = None,
) -> AdaptiveResult:
    """Render ``scene`` adaptively (module docstring): at most ``spp_max`` (default the scene's
    spp) samples per pixel in passes of ``spp_per_pass`` (default the integrator's), tiles stop
    once their estimated relMSE is below ``threshold`` after at least ``min_spp`` (default one
    pass, at least 2) samples. Active pixels are traced ``chunk_pixels`` (default an eighth of
    the image, at least 64) at a time: one compiled program, at most one partly empty chunk per
    pass."""
    src = scene.source
    spp_max = scene.spp if spp_max is None else spp_max
    spp_pass = spp_per_pass or scene.integrator.spp_per_pass
    min_spp = max(2, spp_pass) if min_spp is None else min_spp
    for name, v, lo in (
        ("chunk_pixels", 1 if chunk_pixels is None else chunk_pixels, 1),
        ("spp_max", spp_max, 1),
        ("spp_per_pass", spp_pass, 1),
        ("min_spp", min_spp, 2),
        ("min_tile", min_tile, 1),
    ):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
            raise SceneError(f"{src}: render_adaptive {name} is {v!r}; expected an integer >= {lo}")
    if spp_max % spp_pass:
        raise SceneError(
            f"{src}: render_adaptive spp_max={spp_max} is not a multiple of spp_per_pass={spp_pass}"
        )
    if not (np.isfinite(threshold) and threshold >= 0):
        raise SceneError(f"{src}: render_adaptive threshold is {threshold!r}; expected >= 0")
    for name, v in (("max_tile", max_tile), ("min_tile", min_tile)):
        if v & (v - 1):
            raise SceneError(f"{src}: render_adaptive {name} is {v}; expected a power of two")
    if min_tile > max_tile:
        raise SceneError(f"{src}: render_adaptive min_tile={min_tile} > max_tile={max_tile}")
    integ = make_integrator(scene, integrator)
    if arrays is None:
        arrays, host_stats = scene_arrays(scene)
    else:
        host_stats = {"accel_build_s": 0.0}
    h, w = scene.camera.height, scene.camera.width
    n_pix = h * w
    total = np.zeros((n_pix, 3), np.float32)
    sum_y = np.zeros(n_pix)
    sum_y2 = np.zeros(n_pix)
    count = np.zeros(n_pix, np.int64)
    # leaves: x0, y0, size, state, stop pass, error
    leaves = [
        [x, y, max_tile, ACTIVE, -1, np.inf]
        for y in range(0, h, max_tile)
        for x in range(0, w, max_tile)
    ]
    step_c, compile_s, render_s = None, 0.0, 0.0
    chunk = min(n_pix, max(64, -(-n_pix // 8)) if chunk_pixels is None else chunk_pixels)
    base_key = jax.random.key(seed)
    per_pass, nonfinite, n_pass = [], 0, spp_max // spp_pass
    for i in range(n_pass):
        act = np.zeros((h, w), bool)
        for x0, y0, s, state, *_ in leaves:
            if state == ACTIVE:
                act[_tile_pixels(x0, y0, s, w, h)] = True
        pix = np.nonzero(act.reshape(-1))[0].astype(np.int32)
        if len(pix) == 0:
            break
        n = len(pix)
        n_chunks = -(-n // chunk)
        padded = np.full(n_chunks * chunk, pix[0], np.int32)
        padded[:n] = pix
        valid = np.arange(n_chunks * chunk) < n
        if step_c is None:
            t0 = time.perf_counter()
            step_c, _ = _compiled(
                _build_adaptive_pass, integ, arrays, spp_pass, num_devices,
                (base_key, jnp.asarray(padded[:chunk]), jnp.asarray(valid[:chunk])), (),
            )
            compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        key = jax.random.fold_in(base_key, i)
        outs = [
            step_c(
                arrays, key, padded[c * chunk : (c + 1) * chunk], valid[c * chunk : (c + 1) * chunk]
            )
            for c in range(n_chunks)
        ]
        got = jax.device_get(outs)
        s_rgb, s_y, s_y2 = (np.concatenate([o[k] for o in got]) for k in range(3))
        bad = sum(int(o[3]) for o in got)
        render_s += time.perf_counter() - t0
        total[pix] = total[pix] + s_rgb[:n]
        sum_y[pix] += s_y[:n]
        sum_y2[pix] += s_y2[:n]
        count[pix] += spp_pass
        nonfinite += int(bad)
        per_pass.append({"pass": i, "active_pixels": n, "padded_pixels": n_chunks * chunk})
        err = pixel_error(count, sum_y, sum_y2).reshape(h, w)
        nxt = []
        for leaf in leaves:
            x0, y0, s, state = leaf[:4]
            if state != ACTIVE:
                nxt.append(leaf)
                continue
            sl = _tile_pixels(x0, y0, s, w, h)
            e = float(err[sl].mean())
            n_t = int(count.reshape(h, w)[sl].flat[0])
            if n_t >= min_spp and e < threshold:
                nxt.append([x0, y0, s, CONVERGED, i, e])
            elif n_t >= spp_max:
                nxt.append([x0, y0, s, EXHAUSTED, i, e])
            elif s > min_tile:
                c = s // 2
                nxt.extend(
                    [xx, yy, c, ACTIVE, -1, e]
                    for yy in (y0, y0 + c)
                    for xx in (x0, x0 + c)
                    if xx < w and yy < h
                )
            else:
                nxt.append([x0, y0, s, ACTIVE, -1, e])
        leaves = nxt
    spp = count.reshape(h, w)
    image = (total / np.maximum(spp.reshape(-1, 1), 1).astype(np.float32)).reshape(h, w, 3)
    samples = int(count.sum())
    uniform = n_pix * spp_max
    states = [leaf[3] for leaf in leaves]
    stats = dict(
        host_stats,
        time_s=render_s,
        compile_s=compile_s,
        chunk_pixels=int(chunk),
        passes=len(per_pass),
        per_pass=per_pass,
        samples=samples,
        samples_uniform=uniform,
        samples_saved=1.0 - samples / uniform,
        samples_per_s=samples / max(render_s, 1e-12),
        nonfinite_samples=nonfinite,
        threshold=float(threshold),
        spp_max=int(spp_max),
        spp_per_pass=int(spp_pass),
        min_spp=int(min_spp),
        max_tile=int(max_tile),
        min_tile=int(min_tile),
        leaves=len(leaves),
        leaves_converged=states.count(CONVERGED),
        leaves_exhausted=states.count(EXHAUSTED),
        integrator=type(integ).__name__,
        resolution=[w, h],
    )
    tiles = [tuple(leaf[:5]) + (float(leaf[5]),) for leaf in leaves]
    variance = mean_variance(count, sum_y, sum_y2)[1].reshape(h, w)
    return AdaptiveResult(image=image, spp=spp, variance=variance, tiles=tiles, stats=stats)
