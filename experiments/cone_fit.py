"""Cone estimator study on the Cornell box (the thesis's Figures 4.26-4.28, at small sizes).

1. Kernels at equal photon count and equal radius: box, cone, Epanechnikov, Gaussian cone,
   truncated Gaussian and the naively normalised Gaussian (its 47 % underestimate shows).
2. Fitted vs heuristic radii across photon counts, evaluated on a held-out view with a fresh photon
   set: Mitsuba 0.6's 5 % of the bounding-sphere radius, a k-NN radius (k = 50), a fitted global
   radius and a fitted adaptive radius (Abramson). Fit time and iterations.
3. Voxel octree cache: per-frame time of an orbit of views read from one cache vs a photon gather
   per view, and the difference between the two images.

    python experiments/cone_fit.py --out results/cone_fit [--size 32] [--photons 10000 40000]

Writes ``OUT/cone_fit.json`` and ``OUT/cone_fit.png``. Times are wall-clock on this machine in
one run (compare ratios); pixels that see the emitter are left out of every MSE.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxray.cones.cache import build_cache, cached_view
from jaxray.cones.estimate import (
    AdaptiveRadius,
    GlobalRadius,
    camera_points,
    fixed_radius_estimate,
    problem_image,
    view_problem,
)
from jaxray.cones.fit import emitter_free_weights, fit_radius, model_for, mse
from jaxray.cones.kernels import KERNELS
from jaxray.io import write_json
from jaxray.photons.tracing import trace_photons
from jaxray.render import render
from jaxray.scene import load_scene
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import IntegratorSettings
from jaxray.scene.shapes import lookat

TRAIN = ((278.0, 273.0, -800.0), (278.0, 273.0, -799.0))
HELD_OUT = ((420.0, 330.0, -700.0), (250.0, 230.0, 300.0))
K_NN = 50


def view(size, origin, target):
    sc = load_scene("cornell-box")
    cam = dataclasses.replace(sc.camera, width=size, height=size,
                              to_world=lookat(origin, target, (0.0, 1.0, 0.0)))
    return sc.replace(camera=cam).validate()


def knn_model(problem, k_nn=K_NN):
    """The k-NN radius sqrt(k / (pi rho(x))) as an adaptive model (alpha = 1/2)."""
    rho = np.asarray(problem.maps[0].density())
    g = float(np.exp(np.mean(np.log(rho[rho > 0]))))
    return AdaptiveRadius(jnp.log(jnp.asarray([np.sqrt(k_nn / (np.pi * g))], jnp.float32)),
                          jnp.asarray(0.5, jnp.float32))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--spp", type=int, default=4, help="camera samples per pixel of the views")
    ap.add_argument("--ref-spp", type=int, default=512)
    ap.add_argument("--photons", type=int, nargs="+", default=[10000, 40000])
    ap.add_argument("--k", type=int, default=256)
    ap.add_argument("--orbit", type=int, default=6, help="views in the cache orbit")
    args = ap.parse_args(argv)
    out = {"machine": {"python": platform.python_version(), "jax": jax.__version__,
                       "devices": [str(d) for d in jax.devices()]}, "args": vars(args) | {
                           "out": str(args.out)}}
    scenes = {"train": view(args.size, *TRAIN), "held_out": view(args.size, *HELD_OUT)}
    arrays = {k: scene_arrays(s)[0] for k, s in scenes.items()}
    t0 = time.perf_counter()
    refs = {k: render(s, spp=args.ref_spp, integrator="path", seed=11, progress=False).image
            for k, s in scenes.items()}
    emitted = {k: render(s.replace(integrator=IntegratorSettings(type="path", max_depth=1)),
                         spp=64, seed=11, progress=False).image for k, s in scenes.items()}
    out["reference_s"] = time.perf_counter() - t0
    diag = float(np.linalg.norm(np.ptp(np.asarray(arrays["train"].tri_p).reshape(-1, 3), 0)))
    r_heur = 0.05 * diag / 2
    R = 4 * r_heur

    def problem_fn(n):
        trace = jax.jit(lambda a, key: trace_photons(a, key=key, num_photons=n, max_depth=6))
        gather = jax.jit(lambda a, ph, key: view_problem(a, ph, key=key, spp=args.spp,
                                                         max_depth=6, gather_radius=(R,), k=args.k))
        return trace, gather

    # 2. fitted vs heuristic radii across photon counts
    sweep = []
    for n in args.photons:
        trace, gather = problem_fn(n)
        ph = trace(arrays["train"], jax.random.key(1))
        fresh = trace(arrays["train"], jax.random.key(2))
        p_train = gather(arrays["train"], ph, jax.random.key(3))
        p_test = gather(arrays["held_out"], fresh, jax.random.key(4))
        w_train = emitter_free_weights(p_train, emitted["train"])
        w_test = emitter_free_weights(p_test, emitted["held_out"])
        row = {"photons": n, "stored": int(ph.valid.sum()),
               "neighbour_overflow_within_R": float(jnp.mean(p_train.maps[0].overflow))}
        heuristics = {"mitsuba_5pct": model_for("global", 1, r_heur), "knn50": knn_model(p_test)}
        for name, m in heuristics.items():
            row[name] = mse([p_test], [refs["held_out"]], m, "gaussian", 4.0, [w_test])
        for name, model in (("fit_global", model_for("global", 1, r_heur)),
                            ("fit_adaptive", model_for("adaptive", 1, r_heur, 0.0))):
            res = fit_radius([p_train], [refs["train"]], model=model, weights=[w_train],
                             max_steps=60)
            res2 = fit_radius([p_train], [refs["train"]], model=model, weights=[w_train],
                              max_steps=60)  # compiled: the solve alone
            row[name] = mse([p_test], [refs["held_out"]], res.model, "gaussian", 4.0, [w_test])
            row[name + "_fit"] = dict(res.to_json(), time_compiled_s=res2.time_s)
        row["gradient_memory"] = gradient_memory(p_train, refs["train"], r_heur)
        best = min(row[h] for h in heuristics)
        row["fitted_vs_best_heuristic"] = min(row["fit_global"], row["fit_adaptive"]) / best
        sweep.append(row)
        print({k: v for k, v in row.items() if not k.endswith("_fit")})
    out["radii"] = sweep

    # 1. kernels at equal photons and radius (the first photon count, heuristic radius), summed
    #    over every photon within the radius (no neighbour bound)
    trace, gather = problem_fn(args.photons[0])
    ph = trace(arrays["train"], jax.random.key(1))
    p = gather(arrays["held_out"], ph, jax.random.key(4))
    w = emitter_free_weights(p, emitted["held_out"])
    m = w > 0
    a = arrays["held_out"]

    def kernel_image(a, ph, key, name, shape):
        vp = camera_points(a, key=key, spp=args.spp, max_depth=6, direct=False)
        q = vp.position.shape[0]
        rad = vp.radiance + fixed_radius_estimate(a, vp, ph, ph.valid, jnp.full((q,), r_heur),
                                                  kernel=name, shape=shape)
        return jnp.mean(rad.reshape(args.size, args.size, args.spp, 3), axis=2)

    kernel_image = jax.jit(kernel_image, static_argnames=("name", "shape"))
    kern = {}
    imgs = {}
    ref = refs["held_out"]
    for name, K in KERNELS.items():
        img = np.asarray(kernel_image(a, ph, jax.random.key(4), name, K.shape))
        e = float(np.mean((img - ref)[m] ** 2))
        kern[name] = {"mse": e, "psnr": float(10 * np.log10(ref[m].max() ** 2 / e)),
                      "mean_ratio": float(img[m].mean() / ref[m].mean())}
        imgs[name] = img
    out["kernels"] = kern
    print(kern)

    # 3. voxel octree cache vs per-view gathers on an orbit
    cache_fn = jax.jit(lambda ph: build_cache(ph, ph.valid, radius=r_heur, depth=6, num_levels=3,
                                              capacity=int(ph.valid.shape[0]), k=args.k))
    t = time.perf_counter()
    cache = jax.block_until_ready(cache_fn(ph))
    build_first = time.perf_counter() - t
    t = time.perf_counter()
    cache = jax.block_until_ready(cache_fn(ph))
    build_s = time.perf_counter() - t
    cview = jax.jit(lambda a, c, key: cached_view(a, c, key=key, spp=args.spp, max_depth=6))
    dview = jax.jit(lambda a, ph, key: kernel_image(a, ph, key, "gaussian", 4.0))
    orbit = []
    for i in range(args.orbit):
        ang = np.radians(-25 + 50 * i / max(args.orbit - 1, 1))
        o = (278 + 1078 * np.sin(ang), 273.0, 279.6 - 1078 * np.cos(ang))
        a = scene_arrays(view(args.size, o, (278.0, 273.0, 279.6)))[0]
        jax.block_until_ready(cview(a, cache, jax.random.key(i)))  # compile / warm
        jax.block_until_ready(dview(a, ph, jax.random.key(i)))
        t = time.perf_counter()
        ic = np.asarray(jax.block_until_ready(cview(a, cache, jax.random.key(i))))
        tc = time.perf_counter() - t
        t = time.perf_counter()
        idd = np.asarray(jax.block_until_ready(dview(a, ph, jax.random.key(i))))
        td = time.perf_counter() - t
        m = idd.sum(-1) < 5.0
        orbit.append({"cache_s": tc, "gather_s": td,
                      "rel_rms": float(np.sqrt(np.mean((ic - idd)[m] ** 2)) / np.mean(idd[m])),
                      "mean_ratio": float(ic[m].mean() / idd[m].mean())})
    out["cache"] = {
        "build_s": build_s, "build_first_call_s": build_first,
        "voxels": [int(lv.num_voxels) for lv in cache.levels],
        "overflow": [bool(lv.overflow) for lv in cache.levels],
        "orbit": orbit,
        "cache_frame_s": float(np.mean([o["cache_s"] for o in orbit])),
        "gather_frame_s": float(np.mean([o["gather_s"] for o in orbit])),
        "breakeven_views": float(build_s / max(np.mean([o["gather_s"] - o["cache_s"]
                                                        for o in orbit]), 1e-9)),
    }
    out["cache"]["speedup_per_frame"] = out["cache"]["gather_frame_s"] / out["cache"][
        "cache_frame_s"]
    print(out["cache"])
    write_json(args.out / "cone_fit.json", out)
    plot(args.out / "cone_fit.png", sweep, imgs, refs["held_out"], w)


def gradient_memory(problem, ref, r):
    """XLA's temporary buffers for the reverse-mode gradient of the MSE in log r, against the
    size of the neighbour lists (Q k floats)."""
    ref = jnp.asarray(ref)

    def loss(log_r, p):
        return jnp.mean((problem_image(p, GlobalRadius(log_r), "gaussian", 4.0) - ref) ** 2)

    compiled = jax.jit(jax.grad(loss)).lower(jnp.log(jnp.asarray(r)), problem).compile()
    mem = compiled.memory_analysis()
    q, k = problem.maps[0].dist2.shape
    return {"temp_bytes": int(mem.temp_size_in_bytes), "argument_bytes":
            int(mem.argument_size_in_bytes), "neighbour_list_bytes": 4 * q * k,
            "Q": q, "k": k}


def plot(path, sweep, imgs, ref, w):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxray.io import atomic_path, linear_to_srgb

    names = list(imgs)
    fig, ax = plt.subplots(3, len(names) + 1, figsize=(2.2 * (len(names) + 1), 7))
    n = [r["photons"] for r in sweep]
    for key in ("mitsuba_5pct", "knn50", "fit_global", "fit_adaptive"):
        ax[0, 0].loglog(n, [r[key] for r in sweep], "o-", label=key)
    ax[0, 0].set_xlabel("photons")
    ax[0, 0].set_ylabel("held-out MSE")
    ax[0, 0].legend(fontsize=6)
    for a in ax[0, 1:]:
        a.axis("off")
    ax[1, 0].imshow(linear_to_srgb(ref))
    ax[1, 0].set_title("reference", fontsize=8)
    ax[2, 0].axis("off")
    for i, name in enumerate(names):
        ax[1, i + 1].imshow(linear_to_srgb(imgs[name]))
        ax[1, i + 1].set_title(name, fontsize=7)
        diff = (imgs[name] - ref).mean(-1) * (w > 0)
        lim = max(float(np.abs(diff).max()), 1e-6)
        ax[2, i + 1].imshow(diff, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax[2, i + 1].set_title(f"diff (+-{lim:.2g})", fontsize=7)
    for a in ax[1:].ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


if __name__ == "__main__":
    main()
