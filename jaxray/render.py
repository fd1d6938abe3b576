"""``render``: progressive rendering of a scene, sharded over all devices."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._errors import SceneError
from ._sharding import devices, map_batch
from .integrators.path import PathIntegrator
from .scene.arrays import SceneArrays, scene_arrays
from .scene.description import Scene


@dataclass
class RenderResult:
    #: (H, W, 3) float32 linear radiance, the mean over all samples.
    image: np.ndarray
    stats: dict = field(default_factory=dict)


def make_integrator(scene: Scene, integrator: str | None = None, **overrides):
    name = integrator or scene.integrator.type
    if name != "path":
        raise SceneError(f"{scene.source}: integrator {name!r} is not available; expected 'path'")
    settings = {"max_depth": scene.integrator.max_depth, "rr_depth": scene.integrator.rr_depth}
    settings.update(overrides)
    return PathIntegrator(**settings)


def _pass_size(spp: int, preferred: int) -> int:
    """Largest number of samples per pixel per pass <= ``preferred`` that divides ``spp``."""
    for k in range(min(preferred, spp), 0, -1):
        if spp % k == 0:
            return k
    return 1


def _build_pass(integrator, arrays: SceneArrays, spp_pass: int, num_devices: int | None):
    h, w = arrays.camera.height, arrays.camera.width

    def one_pass(arrays, key):
        idx = jnp.arange(h * w * spp_pass, dtype=jnp.int32)

        def kernel(rep, idx):
            arrays, key = rep
            return integrator.radiance(arrays, key, idx, spp_pass)

        radiance, bad = map_batch(kernel, (arrays, key), idx, num_devices=num_devices)
        pixel_sum = radiance.reshape(h * w, spp_pass, 3).sum(axis=1)
        return pixel_sum.reshape(h, w, 3), jnp.sum(bad)

    return jax.jit(one_pass)


def render(
    scene: Scene,
    *,
    spp: int | None = None,
    seed: int = 0,
    integrator: str | None = None,
    spp_per_pass: int | None = None,
    progress: bool | None = None,
    num_devices: int | None = None,
    arrays: SceneArrays | None = None,
    callback: Callable[[int, np.ndarray, dict], None] | None = None,
) -> RenderResult:
    """Render ``scene`` with ``spp`` samples per pixel; same ``seed`` -> same image.

    Samples are taken in passes of ``spp_per_pass`` (default from the scene's integrator settings),
    each pass one compiled program; ``callback(pass_index, running_mean_image, stats)`` is called
    after every pass (used for progressive error curves and checkpoints).
    """
    spp = scene.spp if spp is None else spp
    if not isinstance(spp, (int, np.integer)) or isinstance(spp, bool) or spp <= 0:
        raise SceneError(f"{scene.source}: spp is {spp!r}; expected a positive integer")
    integ = make_integrator(scene, integrator)
    if arrays is None:
        arrays, host_stats = scene_arrays(scene)
    else:
        host_stats = {"accel_build_s": 0.0, "num_triangles": int(arrays.tri_p.shape[0])}
    spp_pass = _pass_size(int(spp), spp_per_pass or scene.integrator.spp_per_pass)
    n_pass = int(spp) // spp_pass
    h, w = scene.camera.height, scene.camera.width

    base_key = jax.random.key(seed)
    step = _build_pass(integ, arrays, spp_pass, num_devices)
    t0 = time.perf_counter()
    compiled = step.lower(arrays, base_key).compile()
    compile_s = time.perf_counter() - t0

    if progress is None:
        progress = sys.stderr.isatty()
    total = jnp.zeros((h, w, 3), jnp.float32)
    nonfinite = 0
    t_render = 0.0
    stats = dict(host_stats)
    bar = tqdm(total=n_pass, desc="render", unit="pass", disable=not progress, leave=False)
    for i in range(n_pass):
        t1 = time.perf_counter()
        pixel_sum, bad = compiled(arrays, jax.random.fold_in(base_key, i))
        total = total + pixel_sum
        total.block_until_ready()
        t_render += time.perf_counter() - t1
        nonfinite += int(bad)
        bar.update(1)
        if callback is not None:
            done = (i + 1) * spp_pass
            callback(i, np.asarray(total / done), {"time_s": t_render, "spp": done})
    bar.close()
    image = np.asarray(total / (n_pass * spp_pass), dtype=np.float32)
    samples = h * w * n_pass * spp_pass
    stats.update(
        time_s=t_render,
        compile_s=compile_s,
        spp=n_pass * spp_pass,
        spp_per_pass=spp_pass,
        passes=n_pass,
        samples_per_s=samples / max(t_render, 1e-12),
        nonfinite_samples=nonfinite,
        devices=len(devices()[: num_devices or None]),
        integrator=type(integ).__name__,
        max_depth=integ.max_depth,
        resolution=[w, h],
    )
    return RenderResult(image=image, stats=stats)

