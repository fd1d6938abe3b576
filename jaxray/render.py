"""``render``: progressive rendering of a scene, sharded over all devices."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._errors import JaxrayError, SceneError
from ._sharding import devices, map_batch
from .distributed import barrier, is_main_process, is_multiprocess, replicate, replicated_output
from .integrators.registry import make
from .scene.arrays import SceneArrays, scene_arrays
from .scene.description import Scene


@dataclass
class RenderResult:
    #: (H, W, 3) float32 linear radiance, the mean over all samples.
    image: np.ndarray
    stats: dict = field(default_factory=dict)


def make_integrator(scene: Scene, integrator: str | None = None, **overrides):
    """The integrator for ``scene`` (its settings; ``integrator`` names another type)."""
    if integrator is not None:
        overrides["type"] = integrator
    return make(scene.integrator, scene.source, **overrides)


#: Bytes one path of a pass holds at the pass's peak (path state, hit records, shadow rays, random
#: numbers, traversal queue). XLA's buffer assignment of the Cornell box pass on CPU reports about
#: 330 B/path (``compiled.memory_analysis().temp_size_in_bytes`` summed over devices, 64^2 to 256^2,
#: 4 spp); twice that leaves room for larger scenes' traversal state.
BYTES_PER_PATH = 640


def available_memory_bytes() -> int:
    """Memory the render may use: free device memory on accelerators, MemAvailable on the host."""
    dev = jax.local_devices()[0]
    stats = getattr(dev, "memory_stats", lambda: None)()
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


def plan_pass(scene: Scene, spp: int, preferred: int, budget: int | None = None) -> int:
    """Samples per pixel per pass: the largest divisor of ``spp`` <= ``preferred`` whose buffers fit
    in ``budget`` bytes (default: half the available memory). Raises if even one sample per pixel
    per pass does not fit, with the estimate, instead of letting the allocation crash."""
    budget = available_memory_bytes() // 2 if budget is None else budget
    pixels = scene.camera.width * scene.camera.height
    for k in range(min(preferred, spp), 0, -1):
        if spp % k == 0 and pixels * k * BYTES_PER_PATH <= budget:
            return k
    need = pixels * BYTES_PER_PATH
    raise JaxrayError(
        f"{scene.source}: camera resolution {scene.camera.width}x{scene.camera.height} needs about "
        f"{need / 2**30:.1f} GiB per sample pass; {budget / 2**30:.1f} GiB is available for it. "
        "Lower width/height."
    )


def scene_fingerprint(scene: Scene, *parts) -> str:
    """Hash of everything that determines the image (geometry, materials, lights, camera, settings)."""
    h = hashlib.sha256()
    v, f = scene.triangles()
    h.update(np.ascontiguousarray(v).tobytes())
    h.update(np.ascontiguousarray(f).tobytes())
    for s in scene.shapes:
        h.update(repr((s.name, s.material, s.emission, len(s.faces))).encode())
    h.update(repr(sorted(scene.materials.items())).encode())
    h.update(repr(scene.point_lights).encode())
    cam = dataclasses.asdict(scene.camera)
    cam["to_world"] = np.asarray(scene.camera.to_world).tolist()
    h.update(repr(sorted(cam.items())).encode())
    h.update(repr((scene.integrator, scene.accel, parts)).encode())
    return h.hexdigest()


def _load_checkpoint(path: Path, fingerprint: str, shape, state=None):
    """(passes done, running sum, render time, integrator state or None). ``state`` (the fresh
    state of a stateful integrator) gives the structure the saved ``state_<i>`` leaves fill."""
    if not path.is_file():
        return 0, None, 0.0, state
    try:
        with np.load(path, allow_pickle=False) as z:
            leaves, treedef = jax.tree_util.tree_flatten(state)
            saved = [np.asarray(z[f"state_{i}"]) if f"state_{i}" in z else None
                     for i in range(len(leaves))]
            if (
                str(z["fingerprint"]) != fingerprint
                or tuple(z["sum"].shape) != shape
                or any(v is None or v.shape != jnp.shape(x) for v, x in zip(saved, leaves))
            ):
                raise JaxrayError(
                    f"{path}: checkpoint belongs to another render (scene, seed or spp differ); "
                    "remove it or pass another output directory"
                )
            if state is not None:
                state = jax.tree_util.tree_unflatten(
                    treedef, [jnp.asarray(v, jnp.asarray(x).dtype) for v, x in zip(saved, leaves)]
                )
            return (int(z["passes"]), np.asarray(z["sum"], np.float32), float(z["time_s"]),
                    state)
    except JaxrayError:
        raise
    except Exception as e:  # noqa: BLE001 (any unreadable npz: corrupt, truncated, not a zip)
        raise JaxrayError(f"{path}: unreadable checkpoint ({e}); remove it to start over") from None


def _save_checkpoint(path: Path, fingerprint: str, passes: int, total, time_s: float,
                     state=None):
    from .io import atomic_path

    leaves = {f"state_{i}": np.asarray(x)
              for i, x in enumerate(jax.tree_util.tree_leaves(state))}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, fingerprint=fingerprint, passes=passes, sum=np.asarray(total),
                 time_s=time_s, **leaves)


def _build_pass(integrator, arrays: SceneArrays, spp_pass: int, num_devices: int | None):
    h, w = arrays.camera.height, arrays.camera.width
    if hasattr(integrator, "init_state"):
        return jax.jit(
            lambda arrays, key, state: integrator.render_pass(arrays, key, spp_pass, state)
        )
    if hasattr(integrator, "render_pass"):
        return jax.jit(lambda arrays, key: integrator.render_pass(arrays, key, spp_pass))

    def one_pass(arrays, key):
        idx = jnp.arange(h * w * spp_pass, dtype=jnp.int32)

        def kernel(rep, idx):
            arrays, key = rep
            return integrator.radiance(arrays, key, idx, spp_pass)

        radiance, bad = map_batch(kernel, (arrays, key), idx, num_devices=num_devices,
                                  interleave=True)
        pixel_sum = radiance.reshape(h * w, spp_pass, 3).sum(axis=1)
        return pixel_sum.reshape(h, w, 3), jnp.sum(bad)

    return jax.jit(one_pass)


def _build_step(integrator, arrays: SceneArrays, spp_pass: int, num_devices: int | None):
    """``_build_pass`` with the pass key and the running sums inside the program:
    ``(arrays, seed, index, pixel_sum, nonfinite[, state]) -> (pixel_sum + the pass's pixel sums,
    nonfinite + its non-finite count[, state])`` with key ``fold_in(key(seed), index)``. A pass
    then costs the host one dispatch and no eager operation (each of which compiles on first use
    and, read back, waits for the device), and passes can be enqueued back to back."""
    one_pass = _build_pass(integrator, arrays, spp_pass, num_devices)

    def step(arrays, seed, index, total, nonfinite, *state):
        key = jax.random.fold_in(jax.random.key(seed), index)
        pixel_sum, bad, *state = one_pass(arrays, key, *state)
        # several processes: the sums on every device, so each process can read them
        return (replicated_output(total + pixel_sum),
                replicated_output(nonfinite + jnp.asarray(bad, jnp.int32)), *state)  # fmt: skip

    return jax.jit(step)


#: Compiled pass programs, keyed by everything that shapes them (integrator settings, array
#: shapes/dtypes and static fields, samples per pass, devices), so sweeps and repeated renders of
#: the same scene structure compile once per process. Least recently used first; bounded.
_PASS_CACHE: dict = {}
_PASS_CACHE_SIZE = 16


def clear_compile_cache() -> None:
    """Forget compiled pass programs (benchmarks that time compilation call it first)."""
    _PASS_CACHE.clear()


def _compiled(build, integ, arrays, spp_pass, num_devices, args, carry):
    """(``build(...)`` compiled for ``args``, whether it came from the cache)."""
    leaves, treedef = jax.tree_util.tree_flatten((arrays, args, carry))
    try:
        cache_key = (build.__name__, integ, treedef,
                     tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves), spp_pass,
                     num_devices, len(devices()))  # fmt: skip
        hash(cache_key)
    except TypeError:  # an integrator with array fields: not hashable, compile every time
        cache_key = None
    if cache_key is not None and cache_key in _PASS_CACHE:
        _PASS_CACHE[cache_key] = _PASS_CACHE.pop(cache_key)  # most recently used last
        return _PASS_CACHE[cache_key], True
    step = build(integ, arrays, spp_pass, num_devices)
    compiled = step.lower(arrays, *args, *carry).compile()
    if cache_key is not None:
        _PASS_CACHE[cache_key] = compiled
        while len(_PASS_CACHE) > _PASS_CACHE_SIZE:
            _PASS_CACHE.pop(next(iter(_PASS_CACHE)))
    return compiled, False


def _compiled_pass(integ, arrays, spp_pass, num_devices, key, carry):
    """(compiled ``_build_pass``, whether it came from the cache)."""
    return _compiled(_build_pass, integ, arrays, spp_pass, num_devices, (key,), carry)


def _compiled_step(integ, arrays, spp_pass, num_devices, carry):
    """(compiled ``_build_step``, whether it came from the cache)."""
    h, w = arrays.camera.height, arrays.camera.width
    args = (np.int32(0), np.int32(0), np.zeros((h, w, 3), np.float32), np.int32(0))
    return _compiled(_build_step, integ, arrays, spp_pass, num_devices, args, carry)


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
    callback_at: Callable[[int], Collection[int]] | None = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every_s: float = 10.0,
) -> RenderResult:
    """Render ``scene`` with ``spp`` samples per pixel; same ``seed`` -> same image.

    Samples are taken in passes of ``spp_per_pass`` (default from the scene's integrator settings),
    each pass one compiled program; ``callback(pass_index, running_mean_image, stats)`` is called
    after the passes ``callback_at(number_of_passes)`` names (default: every pass) and after every
    checkpoint save (used for progressive error curves). Passes with no host work after them are
    enqueued without waiting: the device never idles between them; ``stats["time_s"]`` (the
    render time so far) leaves out the host work done at the passes where the render waits.

    ``checkpoint``: a file where the running sum is saved (atomically, at most every
    ``checkpoint_every_s`` seconds and after the last pass). If it exists and belongs to the same
    scene, seed and pass plan, rendering resumes after its last completed pass; the result equals
    an uninterrupted render. The caller removes it once the outputs are written.

    Stateful (progressive) integrators define ``init_state(arrays) -> state`` (a pytree of
    arrays) and ``render_pass(arrays, key, spp, state) -> (pixel_sum, nonfinite_count, state)``;
    the state is carried from pass to pass and saved in the checkpoint. Optional
    ``resolve(mean, state, spp) -> image`` turns the running mean of the pixel sums into the
    image (default: the mean), ``state_stats(arrays, state) -> dict`` adds to the stats.
    """
    t_setup = time.perf_counter()
    spp = scene.spp if spp is None else spp
    if not isinstance(spp, (int, np.integer)) or isinstance(spp, bool) or spp <= 0:
        raise SceneError(f"{scene.source}: spp is {spp!r}; expected a positive integer")
    if not isinstance(seed, (int, np.integer)) or not -(2**31) <= seed < 2**31:
        raise SceneError(f"{scene.source}: seed is {seed!r}; expected an integer in "
                         "[-2**31, 2**31)")  # fmt: skip
    integ = make_integrator(scene, integrator)
    if arrays is None:
        arrays, host_stats = scene_arrays(scene)
    else:
        host_stats = {"accel_build_s": 0.0, "num_triangles": int(arrays.tri_p.shape[0])}
    if is_multiprocess():
        if not hasattr(integ, "radiance"):
            raise SceneError(
                f"{scene.source}: integrator {type(integ).__name__} renders in one process only "
                f"(this run has {jax.process_count()} processes)"
            )
        arrays = replicate(arrays)
    spp_pass = plan_pass(scene, int(spp), spp_per_pass or scene.integrator.spp_per_pass)
    n_pass = int(spp) // spp_pass
    h, w = scene.camera.height, scene.camera.width

    state = integ.init_state(arrays) if hasattr(integ, "init_state") else None
    t0 = time.perf_counter()
    compiled, cached = _compiled_step(integ, arrays, spp_pass, num_devices,
                                      () if state is None else (state,))  # fmt: skip
    compile_s = time.perf_counter() - t0
    barrier("jaxray-render")  # processes compile at different speeds

    if progress is None:
        progress = sys.stderr.isatty()
    total = np.zeros((h, w, 3), np.float32)
    t_render = 0.0
    first = 0
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        fingerprint = scene_fingerprint(scene, seed, spp, spp_pass, integ)
        loaded = _load_checkpoint(checkpoint, fingerprint, (h, w, 3), state)
        if loaded[1] is not None:
            first, total, t_render, state = loaded
    stats = dict(host_stats, resumed_from_pass=first)
    call_at = set(range(n_pass)) if callback_at is None else set(callback_at(n_pass))
    bar = tqdm(total=n_pass, initial=first, desc="render", unit="pass", disable=not progress,
               leave=False)
    seed32, nonfinite = np.int32(seed), np.int32(0)
    waits = 0
    checkpoint_s = callback_s = 0.0
    setup_s = time.perf_counter() - t_setup - compile_s - host_stats["accel_build_s"]
    last_save = t_seg = time.perf_counter()
    in_flight = None  # the running sum of a dispatched pass nobody has waited for yet
    for i in range(first, n_pass):
        out = compiled(arrays, seed32, np.int32(i), total, nonfinite,
                       *([] if state is None else [state]))  # fmt: skip
        total, nonfinite = out[0], out[1]
        if state is not None:
            state = out[2]
        if in_flight is not None:  # pass i is queued behind pass i - 1: wait for i - 1 only
            in_flight.block_until_ready()
            bar.update(1)
        save = checkpoint is not None and (
            i == n_pass - 1 or time.perf_counter() - last_save >= checkpoint_every_s
        )
        call = callback is not None and (i in call_at or save)
        if not (save or call or i == n_pass - 1):
            in_flight = total
            continue
        jax.block_until_ready((total, nonfinite, state))
        t_render += time.perf_counter() - t_seg
        in_flight = None
        waits += 1
        bar.update(1)
        if save:
            t1 = time.perf_counter()
            if is_main_process():  # several processes: one file, written once
                _save_checkpoint(checkpoint, fingerprint, i + 1, total, t_render, state)
            last_save = time.perf_counter()
            checkpoint_s += last_save - t1
        if call:
            t1 = time.perf_counter()
            done = (i + 1) * spp_pass
            callback(i, _resolve(integ, total, state, done), {"time_s": t_render, "spp": done})
            callback_s += time.perf_counter() - t1
        t_seg = time.perf_counter()
    bar.close()
    image = _resolve(integ, total, state, n_pass * spp_pass)
    samples = h * w * n_pass * spp_pass
    stats.update(
        time_s=t_render,
        compile_s=compile_s,
        compile_cached=cached,
        setup_s=setup_s,
        checkpoint_s=checkpoint_s,
        callback_s=callback_s,
        waits=waits,
        spp=n_pass * spp_pass,
        spp_per_pass=spp_pass,
        passes=n_pass,
        samples_per_s=samples / max(t_render, 1e-12),
        nonfinite_samples=int(nonfinite),
        devices=len(devices()[: num_devices or None]),
        integrator=type(integ).__name__,
        max_depth=getattr(integ, "max_depth", None),
        resolution=[w, h],
    )
    if hasattr(integ, "state_stats"):
        stats.update(integ.state_stats(arrays, state))
    return RenderResult(image=image, stats=stats)


def _resolve(integ, total, state, spp: int) -> np.ndarray:
    mean = np.asarray(total) / np.float32(spp)  # on the host: no eager device operation
    if hasattr(integ, "resolve"):
        mean = integ.resolve(mean, state, spp)
    return np.asarray(mean, dtype=np.float32)

