"""Photon-mapping studies, after the thesis's Figures 4.21-4.27. One run, one JSON (+ plots and
false-colour difference images) under ``--out``.

1. **Photon-count convergence** (Figs 4.21-4.25, 4.27): for each scene of ``convergence.scenes``
   (``cornell-glass``: the Cornell box with a glass sphere; ``bunny-in-box``; any scene name or
   file), the ``photon`` integrator with ``count * photon_scale`` photons per map for each
   ``photon_counts`` entry (the thesis's 500, 1000, 2000, 5000, 8000 against a 10,000 base, and
   beyond), against a high-spp path-traced reference: MSE, PSNR, relMSE, render time; MSE vs
   photons and vs time, log-log; a false-colour |difference| image per count.
2. **Error against time** on a caustic scene (``time.scene``, default the glass sphere caustic):
   SPPM, photon mapping (passes averaged), jaxray's path tracer and Mitsuba 3's path tracer (same
   scene through ``jaxray.interop.to_mitsuba``), PSNR at equal times (``time.budgets_s``); the
   PSNR gain of SPPM and photon mapping over both path tracers at each budget.
3. **Throughput**: photon paths/s of ``trace_photons`` and camera paths/s of the path tracer on
   the time-study scene, and their ratio.

The pbrt-v3 caustic-glass scene (``data:caustics/pbrt-v3_caustic-glass``) is lit by a spot light
and an environment, which jaxray does not have; ``time.scene`` takes any scene file, and the
default is the built-in-format glass-sphere caustic (``configs/scenes/caustic-sphere.yaml``).
The equal-CPU-time study on the caustic-glass scene (described in YAML with an area light,
``configs/scenes/caustic-glass.yaml``) is ``experiments/caustic_time.py``.
Timings are wall-clock on the current machine: compare ratios measured in one run.

    python experiments/photons.py --config configs/experiments/photons.yaml --out results/photons
    python experiments/photons.py --config configs/experiments/photons-tiny.yaml --out /tmp/ph
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from _machine import cpu_info

import jaxray
from jaxray._errors import ConfigError
from jaxray.io import atomic_path, write_json
from jaxray.render import scene_fingerprint
from jaxray.scene.description import Material, Shape
from jaxray.scene.loading import load_scene

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import error_metrics, read_config, with_integrator

DEFAULTS = {
    "res": 64,
    "ref_spp": 4096,
    "seed": 0,
    "convergence": {
        "scenes": ["cornell-glass", "bunny-in-box"],
        "photon_counts": [500, 1000, 2000, 5000, 8000, 10000, 20000, 50000],
        "base_count": 10000,
        "photon_scale": 10,
        "spp": 8,
        "spp_per_pass": 4,
        "max_depth": 8,
        # "direct" (visualise the global map) shows the photon count's effect; "final_gather"
        # hides most of it behind the gather rays' noise.
        "indirect": "direct",
    },
    "time": {
        "scene": "configs/scenes/caustic-sphere.yaml",
        "budgets_s": [2, 5, 10, 20, 40],
        "methods": ["sppm", "photon", "path", "mitsuba"],
        "photons_per_pass": 65536,
        "max_depth": 8,
        "sppm_initial_radius": 0.01,
    },
}


def load_config(path: Path | None) -> dict:
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULTS.items()}
    if path is None:
        return cfg
    for key, value in read_config(path, DEFAULTS).items():
        if isinstance(DEFAULTS[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{path}: {key} is {value!r}; expected a mapping")
            for sub in value:
                if sub not in DEFAULTS[key]:
                    raise ConfigError(
                        f"{path}: unknown key {key}.{sub!r}; expected one of "
                        f"{sorted(DEFAULTS[key])}"
                    )
            cfg[key].update(value)
        else:
            cfg[key] = value
    for key in ("res", "ref_spp"):
        if not isinstance(cfg[key], int) or cfg[key] < 1:
            raise ConfigError(f"{path}: {key} is {cfg[key]!r}; expected a positive integer")
    return cfg


def cornell_glass():
    """The Cornell box with a glass sphere (radius 90 mm) on the floor in front of the blocks."""
    scene = load_scene("cornell-box")
    ball = trimesh.creation.icosphere(subdivisions=4, radius=90.0)
    v = np.asarray(ball.vertices, np.float32) + np.array([370.0, 90.0, 120.0], np.float32)
    shape = Shape(
        name="glass_ball", vertices=v, faces=np.asarray(ball.faces, np.int32), material="glass"
    )
    materials = dict(scene.materials)
    materials["glass"] = Material(type="dielectric", params=(("ext_ior", 1.0), ("int_ior", 1.5)))
    return scene.replace(
        shapes=scene.shapes + (shape,), materials=materials, source="cornell-glass"
    ).validate()


def get_scene(name: str, res: int):
    scene = cornell_glass() if name == "cornell-glass" else load_scene(name)
    return scene.replace(camera=dataclasses.replace(scene.camera, width=res, height=res))


def reference(scene, spp: int, max_depth: int, cache: Path, seed: int) -> np.ndarray:
    """High-spp path-traced reference, cached by scene fingerprint."""
    ref_scene = with_integrator(scene, "path", max_depth, spp_per_pass=min(spp, 64))
    key = scene_fingerprint(ref_scene, spp, seed)[:16]
    path = cache / f"ref-{key}.npy"
    if path.is_file():
        return np.load(path)
    img = jaxray.render(ref_scene, spp=spp, seed=seed + 12345, progress=False).image
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, img)
    return img


def false_colour(path: Path, img, ref, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    diff = np.abs(img - ref).mean(-1)
    fig, ax = plt.subplots(figsize=(3.2, 3))
    im = ax.imshow(diff, cmap="inferno", vmin=0, vmax=max(float(np.percentile(diff, 99)), 1e-6))
    ax.set_title(title, fontsize=8)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)


def convergence_study(cfg, out: Path, cache: Path) -> dict:
    c = cfg["convergence"]
    results = {}
    for name in c["scenes"]:
        try:
            scene = get_scene(name, cfg["res"])
        except jaxray.JaxrayError as e:
            print(f"skipping scene {name}: {e}", file=sys.stderr)
            results[name] = {"skipped": str(e)}
            continue
        ref = reference(scene, cfg["ref_spp"], c["max_depth"], cache, cfg["seed"])
        rows = []
        for count in c["photon_counts"]:
            photons = int(count * c["photon_scale"])
            s = with_integrator(
                scene,
                "photon",
                c["max_depth"],
                c["spp_per_pass"],
                {"global_photons": photons, "caustic_photons": photons},
            )
            r = jaxray.render(s, spp=c["spp"], seed=cfg["seed"], progress=False)
            row = {
                "count": count,
                "photons_per_map": photons,
                "time_s": r.stats["time_s"],
                "compile_s": r.stats["compile_s"],
                **error_metrics(r.image, ref),
                "skipped": r.stats["skipped"],
                "knn_overflow": r.stats["knn_overflow"],
            }
            rows.append(row)
            false_colour(
                out / f"diff-{name}-{count}.png",
                r.image,
                ref,
                f"{name}: {count}x{c['photon_scale']} photons, PSNR {row['psnr']:.1f}",
            )
            print(f"{name} {count:>6}: PSNR {row['psnr']:.2f} dB, {row['time_s']:.2f} s")
        base = [r for r in rows if r["count"] == c["base_count"]]
        for r in rows:
            r["mse_over_base"] = r["mse"] / base[0]["mse"] if base and base[0]["mse"] > 0 else None
        slope = np.polyfit(
            np.log([r["photons_per_map"] for r in rows]),
            np.log([max(r["mse"], 1e-30) for r in rows]),
            1,
        )[0]
        results[name] = {"rows": rows, "mse_vs_photons_loglog_slope": float(slope)}
    return results


class _Budget(Exception):
    pass


def _progressive(scene, budget_s, ref, seed):
    """(time, metrics) after every pass of a progressive render until ``budget_s`` is spent."""
    curve = []

    def cb(i, image, stats):
        curve.append({"time_s": stats["time_s"], "spp": stats["spp"], **error_metrics(image, ref)})
        if stats["time_s"] >= budget_s:
            raise _Budget

    try:
        jaxray.render(
            scene,
            spp=1 << 20,
            seed=seed,
            progress=False,
            callback=cb,
            spp_per_pass=scene.integrator.spp_per_pass,
        )
    except _Budget:
        pass
    return curve


def _mitsuba_curve(scene, budget_s, ref, max_depth, seed):
    from _peers import import_mitsuba

    from jaxray.interop import to_mitsuba

    mi = import_mitsuba()
    d, unsupported = to_mitsuba(with_integrator(scene, "path", max_depth))
    ms = mi.load_dict(d)
    curve, spp = [], 1
    mi.render(ms, spp=1, seed=seed + 999)  # warm-up (kernel compile)
    while True:
        t0 = time.perf_counter()
        img = np.asarray(mi.render(ms, spp=spp, seed=seed).numpy()[..., :3], np.float32)
        t = time.perf_counter() - t0
        curve.append({"time_s": t, "spp": spp, **error_metrics(img, ref)})
        if t >= budget_s:
            return curve, unsupported
        spp *= 2


def _at(curve, t):
    done = [p for p in curve if p["time_s"] <= t]
    return done[-1]["psnr"] if done else None


def time_study(cfg, out: Path, cache: Path) -> dict:
    c = cfg["time"]
    scene = get_scene(c["scene"], cfg["res"])
    ref = reference(scene, cfg["ref_spp"], c["max_depth"], cache, cfg["seed"])
    budget = max(c["budgets_s"])
    n = c["photons_per_pass"]
    curves, notes = {}, {}
    settings = {
        "sppm": ("sppm", {"photons_per_pass": n, "initial_radius": c["sppm_initial_radius"]}),
        "photon": ("photon", {"global_photons": n, "caustic_photons": n}),
        "path": ("path", {}),
    }
    for method in c["methods"]:
        if method == "mitsuba":
            try:
                curves[method], unsupported = _mitsuba_curve(
                    scene, budget, ref, c["max_depth"], cfg["seed"]
                )
                notes[method] = unsupported
            except (SystemExit, ImportError, RuntimeError) as e:
                notes[method] = f"not run: {e}"
            continue
        if method not in settings:
            raise ConfigError(f"time.methods: {method!r}; expected sppm, photon, path, mitsuba")
        type_, params = settings[method]
        spp_pass = 4 if method == "path" else 1
        s = with_integrator(scene, type_, c["max_depth"], spp_pass, params)
        curves[method] = _progressive(s, budget, ref, cfg["seed"])
    table = []
    for t in c["budgets_s"]:
        row = {"budget_s": t, **{m: _at(cu, t) for m, cu in curves.items()}}
        for pm in ("sppm", "photon"):
            for pt in ("path", "mitsuba"):
                if row.get(pm) is not None and row.get(pt) is not None:
                    row[f"{pm}_minus_{pt}_db"] = row[pm] - row[pt]
        table.append(row)
    return {"scene": c["scene"], "curves": curves, "equal_time": table, "notes": notes}


def throughput(cfg) -> dict:
    import jax

    from jaxray.photons.tracing import trace_photons
    from jaxray.scene.arrays import scene_arrays

    c = cfg["time"]
    scene = get_scene(c["scene"], cfg["res"])
    arrays, _ = scene_arrays(scene)
    n = c["photons_per_pass"]
    f = jax.jit(lambda a, k: trace_photons(a, key=k, num_photons=n, max_depth=c["max_depth"]))
    jax.block_until_ready(f(arrays, jax.random.key(0)))
    reps = 3
    t0 = time.perf_counter()
    for i in range(reps):
        jax.block_until_ready(f(arrays, jax.random.key(i + 1)))
    photon_rate = reps * n / (time.perf_counter() - t0)
    r = jaxray.render(
        with_integrator(scene, "path", c["max_depth"], 4), spp=8, progress=False, arrays=arrays
    )
    path_rate = r.stats["samples_per_s"]
    return {
        "photon_paths_per_s": photon_rate,
        "path_samples_per_s": path_rate,
        "ratio": photon_rate / path_rate,
    }


def plots(out: Path, result: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conv = {k: v for k, v in result.get("convergence", {}).items() if "rows" in v}
    if conv:
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        for name, v in conv.items():
            rows = v["rows"]
            axes[0].loglog(
                [r["photons_per_map"] for r in rows], [r["mse"] for r in rows], "o-", label=name
            )
            axes[1].loglog([r["time_s"] for r in rows], [r["mse"] for r in rows], "o-", label=name)
        axes[0].set_xlabel("photons per map")
        axes[1].set_xlabel("render time (s)")
        for ax in axes:
            ax.set_ylabel("MSE vs path-traced reference")
            ax.legend(fontsize=7)
        with atomic_path(out / "convergence.png") as tmp:
            fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    if "time" in result:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for m, cu in result["time"]["curves"].items():
            ax.semilogx([p["time_s"] for p in cu], [p["psnr"] for p in cu], ".-", label=m)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("PSNR (dB)")
        ax.legend(fontsize=7)
        with atomic_path(out / "time.png") as tmp:
            fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", type=Path, help="YAML overriding DEFAULTS")
    ap.add_argument("--out", type=Path, default=Path("results/photons"))
    ap.add_argument("--cache", type=Path, help="reference cache (default: OUT/cache)")
    ap.add_argument(
        "--studies",
        nargs="+",
        default=["convergence", "time", "throughput"],
        choices=["convergence", "time", "throughput"],
    )
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    out = args.out
    cache = args.cache or out / "cache"
    out.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    result = {"config": cfg}
    if "convergence" in args.studies:
        result["convergence"] = convergence_study(cfg, out, cache)
    if "time" in args.studies:
        result["time"] = time_study(cfg, out, cache)
    if "throughput" in args.studies:
        result["throughput"] = throughput(cfg)
    import os

    result["machine"] = {"load_avg": os.getloadavg(), **cpu_info()}
    write_json(out / "photons.json", result)
    plots(out, result)
    print(f"wrote {out / 'photons.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
