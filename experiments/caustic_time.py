"""Error against CPU time on a caustic scene: SPPM (and any other jaxray integrator) against
jaxray's path tracer and Mitsuba 3's path tracer, all in one run, interleaved.

Every method is compiled (Mitsuba: its kernel traced and warmed up) before the clock starts; then
rounds run one pass of every unfinished method in turn (so machine load hits all of them alike),
each pass timed with ``time.process_time`` (CPU time of this process) and followed by the
method's current image against the reference (MSE, PSNR, relMSE). A method stops once its CPU
time passes the largest budget. The equal-time table takes, for every budget ``T``, each
method's last image at CPU time <= ``T``, and the gaps between methods in PSNR (MSE) and in
relative MSE (``10 log10`` of the ratio).

CPU time measures work, not wall-clock under load, when the process is pinned to one core and
both renderers use one thread (what the lead runs):

    XLA_FLAGS=--xla_cpu_multi_thread_eigen=false JAXRAY_HOST_DEVICES=1 taskset -c 1 \\
      python experiments/caustic_time.py --config configs/experiments/caustic-time.yaml \\
      --out results/caustic-time

The reference (``reference:``) is a long Mitsuba 3 path-traced render of the same scene (same
camera, resolution and max depth) or, where a path tracer cannot render the scene's light (a
caustic from a delta spot light: ``configs/experiments/caustic-time-spot.yaml``), a long jaxray
render (``{type: sppm, params}``), rendered in two halves with different seeds and cached under
``--cache`` (default ``OUT/cache``); the MSE between the halves over 4 is the reference's own
noise (MSE, variance only), reported with the results. Render it first on all cores
(``--reference-only``, not pinned); a pinned run without it renders it on one core.
``--crosscheck`` compares a cached reference with Mitsuba's light tracer (``ptracer``) where the
camera sees a diffuse surface directly (``OUT/crosscheck.json``). The scene's pbrt reference
render is not used: the scene descriptions differ from the pbrt file (see the scene files).

Writes ``OUT/caustic_time.json`` (config, curves, table, machine load), ``OUT/caustic_time.png``
(MSE against CPU time, log-log) and ``OUT/images.png`` (each method at the largest budget).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np
from _machine import cpu_info

import jaxray
from jaxray._errors import ConfigError
from jaxray.io import atomic_path, write_json
from jaxray.metrics import mse, psnr, relmse
from jaxray.render import _compiled_pass, _resolve, make_integrator, scene_fingerprint

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import error_metrics, read_config, with_integrator

DEFAULTS = {
    "scene": "configs/scenes/caustic-glass.yaml",
    "width": 70,
    "height": 100,
    "max_depth": 8,
    "budgets_s": [2, 8, 32],
    "seed": 0,
    # Reference: ref_spp samples per pixel in two halves of ref_spp_per_call-sample calls, by
    # Mitsuba's path tracer (all threads) or, for scenes whose light a path tracer cannot
    # sample (a caustic from a delta light), by a long jaxray render ({type: sppm, params}).
    "ref_spp": 65536,
    "ref_spp_per_call": 1024,
    "reference": {"type": "mitsuba"},
    # Independent check of a jaxray reference (--crosscheck): Mitsuba's light tracer (ptracer)
    # at this many samples per pixel, compared where the camera sees a diffuse surface directly.
    "crosscheck_spp": 1024,
    # jaxray methods: name -> integrator type, samples (iterations) per pass and parameters
    # (not "methods:", so that the experiment runner's config checks skip this file).
    "jaxray": {
        "sppm": {"type": "sppm", "spp_per_pass": 1, "params": {}},
        "path": {"type": "path", "spp_per_pass": 4, "params": {}},
    },
    # Mitsuba 3's path tracer (llvm_ad_rgb): samples per timed call; threads while timed.
    "mitsuba": {"spp_per_call": 16, "threads": 1},
}


def load_config(path: Path | None) -> dict:
    cfg = dict(DEFAULTS)
    if path is None:
        return cfg
    cfg.update(read_config(path, DEFAULTS))
    for key in ("width", "height", "max_depth", "ref_spp", "ref_spp_per_call"):
        if not isinstance(cfg[key], int) or cfg[key] < 1:
            raise ConfigError(f"{path}: {key} is {cfg[key]!r}; expected a positive integer")
    b = cfg["budgets_s"]
    if (
        not isinstance(b, list)
        or not b
        or not all(isinstance(x, (int, float)) and x > 0 for x in b)
    ):
        raise ConfigError(f"{path}: budgets_s is {b!r}; expected a list of positive seconds")
    if not isinstance(cfg["jaxray"], dict):
        raise ConfigError(
            f"{path}: jaxray is {cfg['jaxray']!r}; expected a mapping name -> {{type, ...}}"
        )
    for name, m in cfg["jaxray"].items():
        if not isinstance(m, dict) or "type" not in m:
            raise ConfigError(f"{path}: jaxray.{name} is {m!r}; expected a mapping with 'type'")
        extra = set(m) - {"type", "spp_per_pass", "params"}
        if extra:
            raise ConfigError(
                f"{path}: jaxray.{name} has unknown keys {sorted(extra)}; expected type, "
                "spp_per_pass, params"
            )
    ref = cfg["reference"]
    if not isinstance(ref, dict) or ref.get("type") not in ("mitsuba", "sppm", "photon", "path"):
        raise ConfigError(
            f"{path}: reference is {ref!r}; expected {{type: mitsuba}} or a jaxray integrator "
            "{type: sppm | photon | path, params: {...}}"
        )
    if set(ref) - {"type", "params"}:
        raise ConfigError(
            f"{path}: reference has unknown keys {sorted(set(ref) - {'type', 'params'})}; "
            "expected type, params"
        )
    if not isinstance(cfg["crosscheck_spp"], int) or cfg["crosscheck_spp"] < 1:
        raise ConfigError(
            f"{path}: crosscheck_spp is {cfg['crosscheck_spp']!r}; expected a positive integer"
        )
    if cfg["mitsuba"] is not None:
        extra = set(cfg["mitsuba"]) - {"spp_per_call", "threads"}
        if extra:
            raise ConfigError(
                f"{path}: mitsuba has unknown keys {sorted(extra)}; expected spp_per_call, threads"
            )
    return cfg


def get_scene(cfg: dict):
    scene = jaxray.load_scene(cfg["scene"])
    cam = dataclasses.replace(scene.camera, width=cfg["width"], height=cfg["height"])
    return scene.replace(camera=cam)


# ------------------------------------------------------------------------------- Mitsuba
def _mitsuba():
    from _peers import import_mitsuba

    mi = import_mitsuba()
    import drjit as dr

    return mi, dr


def _mitsuba_scene(scene, max_depth: int):
    from jaxray.interop import to_mitsuba

    mi, _ = _mitsuba()
    d, unsupported = to_mitsuba(with_integrator(scene, "path", max_depth))
    return mi.load_dict(d), unsupported


def _mitsuba_render(ms, spp: int, seed: int) -> np.ndarray:
    mi, dr = _mitsuba()
    img = mi.render(ms, spp=spp, seed=seed)
    dr.sync_thread()
    return np.asarray(img.numpy()[..., :3], np.float32)


def reference(scene, cfg: dict, cache: Path) -> tuple[np.ndarray, dict]:
    """The reference (mean of two independent halves) and its noise estimate, cached: Mitsuba's
    path tracer, or a jaxray integrator (``cfg["reference"]``). For SPPM the halves are two
    runs of ``ref_spp / 2`` iterations each: their difference measures the variance, not the
    bias left by the final gather radius (shared by both halves)."""
    spp, per_call, spec = cfg["ref_spp"], cfg["ref_spp_per_call"], cfg["reference"]
    kind = spec["type"]
    if kind == "mitsuba":  # (the cache key of earlier runs)
        ref_scene = with_integrator(scene, "path", cfg["max_depth"])
    else:
        ref_scene = with_integrator(scene, kind, cfg["max_depth"], per_call, spec.get("params"))
    key = scene_fingerprint(ref_scene, spp, per_call)[:16]
    path = cache / f"{kind}-ref-{key}.npz"
    if not path.is_file():
        halves = []
        t0 = time.perf_counter()
        calls = max(spp // (2 * per_call), 1)
        if kind == "mitsuba":
            ms, _ = _mitsuba_scene(scene, cfg["max_depth"])
        for h in range(2):
            if kind == "mitsuba":
                acc = np.zeros((scene.camera.height, scene.camera.width, 3), np.float64)
                for c in range(calls):
                    acc += _mitsuba_render(ms, per_call, seed=1_000_000 + h * 100_000 + c)
                halves.append((acc / calls).astype(np.float32))
            else:
                r = jaxray.render(ref_scene, spp=calls * per_call, seed=1_000_000 + h)
                halves.append(np.asarray(r.image, np.float32))
            print(f"reference half {h + 1}: {time.perf_counter() - t0:.0f} s")
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, a=halves[0], b=halves[1], time_s=time.perf_counter() - t0)
        print(f"reference: {spp} spp in {time.perf_counter() - t0:.0f} s -> {path}")
    z = np.load(path)
    a, b = z["a"], z["b"]
    ref = 0.5 * (a + b)
    info = {
        "file": str(path),
        "renderer": kind,
        "spp": spp,
        "render_s": float(z["time_s"]),
        # E|a - b|^2 = 2 var(half) = 4 var(mean): the reference's own MSE (variance only).
        "noise_mse": mse(a, b) / 4.0,
        "peak": float(ref.max()),
    }
    info["noise_psnr"] = float(10 * np.log10(info["peak"] ** 2 / info["noise_mse"]))
    return ref, info


def crosscheck(scene, cfg: dict, ref: np.ndarray, cache: Path) -> dict:
    """The reference against Mitsuba's light tracer (``ptracer``, all threads, two halves):
    it connects every light-path vertex on a diffuse surface to the camera, so it renders every
    path, caustics from delta lights included, at the pixels where the camera sees a diffuse
    surface directly (not those seen through glass). Compared on those pixels: the pixel centre
    and its 8 neighbours see a non-delta surface first (jaxray's primary hits)."""
    from jaxray.integrators.raycast import aov_buffers
    from jaxray.interop import to_mitsuba

    mi, _ = _mitsuba()
    spp, per_call = cfg["crosscheck_spp"], 256
    key = scene_fingerprint(with_integrator(scene, "path", cfg["max_depth"]), spp)[:16]
    path = cache / f"ptracer-{key}.npz"
    if not path.is_file():
        d, _ = to_mitsuba(with_integrator(scene, "path", cfg["max_depth"]))
        d["integrator"] = {"type": "ptracer", "max_depth": cfg["max_depth"]}
        ms = mi.load_dict(d)
        halves = []
        t0 = time.perf_counter()
        for h in range(2):
            calls = max(spp // (2 * per_call), 1)
            acc = sum(
                _mitsuba_render(ms, per_call, seed=2_000_000 + h * 100_000 + c).astype(np.float64)
                for c in range(calls)
            )
            halves.append((acc / calls).astype(np.float32))
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, a=halves[0], b=halves[1], time_s=time.perf_counter() - t0)
    z = np.load(path)
    a, b = z["a"], z["b"]
    pt = 0.5 * (a + b)
    prim = np.asarray(aov_buffers(scene).prim)
    mats = [s.material for s in scene.shapes for _ in range(len(s.faces))]
    delta = np.array([scene.materials[m].is_delta for m in mats])
    diffuse = (prim >= 0) & ~delta[np.maximum(prim, 0)]
    pad = np.pad(diffuse, 1, constant_values=False)
    h, w = diffuse.shape
    mask = np.all([pad[i : i + h, j : j + w] for i in range(3) for j in range(3)], axis=0)
    r, m = ref[mask], pt[mask]
    lit = r.mean(-1) > 0.01 * r.mean(-1).max()
    return {
        "file": str(path),
        "spp": spp,
        "render_s": float(z["time_s"]),
        "pixels": int(mask.sum()),
        "mean_ratio_ptracer_over_ref": (m.mean(0) / r.mean(0)).tolist(),
        "relmse": relmse(m, r),
        # the light tracer's own relMSE (variance of the mean of its halves)
        "ptracer_noise_relmse": relmse(a[mask], b[mask]) / 4.0,
        # pixels lit by more than 1% of the brightest: ratio of their sums
        "lit_ratio": float(m[lit].sum() / r[lit].sum()) if lit.any() else None,
        "psnr": psnr(m, r),
    }


# ------------------------------------------------------------------------------- methods
class _Jaxray:
    """One jaxray integrator as a sequence of compiled passes."""

    def __init__(self, scene, arrays, spec: dict, max_depth: int, seed: int):
        import jax

        self.spp_pass = int(spec.get("spp_per_pass", 1))
        s = with_integrator(scene, spec["type"], max_depth, self.spp_pass, spec.get("params"))
        self.integ = make_integrator(s)
        self.arrays = arrays
        self.key = jax.random.key(seed)
        self.state = self.integ.init_state(arrays) if hasattr(self.integ, "init_state") else None
        carry = () if self.state is None else (self.state,)
        t0 = time.perf_counter()
        self.compiled, _ = _compiled_pass(self.integ, arrays, self.spp_pass, None, self.key, carry)
        self.compile_s = time.perf_counter() - t0
        h, w = arrays.camera.height, arrays.camera.width
        self.total = np.zeros((h, w, 3), np.float32)
        self.passes = 0

    def step(self) -> float:
        """One pass; returns its CPU seconds."""
        import jax

        t0 = time.process_time()
        carry = [] if self.state is None else [self.state]
        out = self.compiled(self.arrays, jax.random.fold_in(self.key, self.passes), *carry)
        jax.block_until_ready(out)
        dt = time.process_time() - t0
        if self.state is not None:
            self.state = out[2]
        self.total = self.total + np.asarray(out[0])
        self.passes += 1
        return dt

    def image(self) -> np.ndarray:
        return _resolve(self.integ, self.total, self.state, self.passes * self.spp_pass)

    @property
    def spp(self) -> int:
        return self.passes * self.spp_pass

    def stats(self) -> dict:
        out = {"compile_s": self.compile_s, "integrator": type(self.integ).__name__}
        if hasattr(self.integ, "state_stats") and self.state is not None:
            out.update(self.integ.state_stats(self.arrays, self.state))
        return out


class _Mitsuba:
    def __init__(self, scene, spec: dict, max_depth: int, seed: int):
        _, dr = _mitsuba()
        self.ms, self.unsupported = _mitsuba_scene(scene, max_depth)
        self.spp_pass = int(spec.get("spp_per_call", 16))
        self.threads = int(spec.get("threads", 1))
        self.seed = seed
        self.default_threads = dr.thread_count()
        dr.set_thread_count(self.threads)
        t0 = time.perf_counter()
        _mitsuba_render(self.ms, self.spp_pass, seed=seed + 777_777)  # kernel trace + compile
        self.compile_s = time.perf_counter() - t0
        self.total = np.zeros((scene.camera.height, scene.camera.width, 3), np.float64)
        self.passes = 0

    def step(self) -> float:
        t0 = time.process_time()
        img = _mitsuba_render(self.ms, self.spp_pass, seed=self.seed + self.passes)
        dt = time.process_time() - t0
        self.total += img
        self.passes += 1
        return dt

    def image(self) -> np.ndarray:
        return (self.total / max(self.passes, 1)).astype(np.float32)

    @property
    def spp(self) -> int:
        return self.passes * self.spp_pass

    def stats(self) -> dict:
        return {
            "compile_s": self.compile_s,
            "threads": self.threads,
            "unsupported": self.unsupported,
        }


def run(cfg: dict, out: Path, cache: Path) -> dict:
    from jaxray.scene.arrays import scene_arrays

    scene = get_scene(cfg)
    ref, ref_info = reference(scene, cfg, cache)
    arrays, _ = scene_arrays(scene)
    methods: dict = {}
    for i, (name, spec) in enumerate(cfg["jaxray"].items()):
        methods[name] = _Jaxray(scene, arrays, spec, cfg["max_depth"], cfg["seed"] + i)
        print(f"{name}: compiled in {methods[name].compile_s:.1f} s")
    if cfg["mitsuba"] is not None:
        methods["mitsuba"] = _Mitsuba(scene, cfg["mitsuba"], cfg["max_depth"], cfg["seed"])
    budget = max(cfg["budgets_s"])
    cpu = {m: 0.0 for m in methods}
    curves: dict = {m: [] for m in methods}
    load_before = os.getloadavg()
    wall0 = time.perf_counter()
    while any(cpu[m] < budget for m in methods):
        for name, m in methods.items():
            if cpu[name] >= budget:
                continue
            cpu[name] += m.step()
            curves[name].append({"cpu_s": cpu[name], "spp": m.spp, **error_metrics(m.image(), ref)})
    wall = time.perf_counter() - wall0
    if "mitsuba" in methods:
        _, dr = _mitsuba()
        dr.set_thread_count(methods["mitsuba"].default_threads)

    table = []
    for t in cfg["budgets_s"]:
        row: dict = {"budget_s": t}
        for name, cu in curves.items():
            done = [p for p in cu if p["cpu_s"] <= t]
            row[name] = done[-1] if done else None
        for a in set(methods) - {"path", "mitsuba"}:
            for b in {"path", "mitsuba"} & set(methods):
                if row[a] is not None and row[b] is not None:
                    row[f"{a}_minus_{b}_db"] = row[a]["psnr"] - row[b]["psnr"]
                    # The same gap in relative MSE (less dominated by the brightest pixels).
                    ratio = row[b]["relmse"] / row[a]["relmse"]
                    row[f"{a}_minus_{b}_relmse_db"] = 10.0 * np.log10(ratio)
        table.append(row)
    images = {name: m.image() for name, m in methods.items()}
    _plots(out, curves, images, ref, cfg["budgets_s"])
    return {
        "config": cfg,
        "reference": ref_info,
        "methods": {name: m.stats() for name, m in methods.items()},
        "curves": curves,
        "equal_time": table,
        "wall_s": wall,
        "machine": {
            "load_avg_before": load_before,
            "load_avg_after": os.getloadavg(),
            **cpu_info(),
            "affinity": sorted(os.sched_getaffinity(0)),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
        },
    }


def _plots(out: Path, curves: dict, images: dict, ref: np.ndarray, budgets) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for name, cu in curves.items():
        ax.loglog([p["cpu_s"] for p in cu], [p["mse"] for p in cu], ".-", label=name)
    for t in budgets:
        ax.axvline(t, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("CPU time (s)")
    ax.set_ylabel("MSE vs reference")
    ax.legend(fontsize=8)
    with atomic_path(out / "caustic_time.png") as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    panels = {"reference": ref, **images}
    fig, axes = plt.subplots(1, len(panels), figsize=(2.2 * len(panels), 3.2))
    scale = float(np.percentile(ref, 99.5)) or 1.0
    for ax, (name, img) in zip(np.atleast_1d(axes), panels.items()):
        ax.imshow(np.clip(img / scale, 0, 1) ** (1 / 2.2))
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    with atomic_path(out / "images.png") as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", type=Path, help="YAML overriding DEFAULTS")
    ap.add_argument("--out", type=Path, default=Path("results/caustic-time"))
    ap.add_argument("--cache", type=Path, help="reference cache (default: OUT/cache)")
    ap.add_argument(
        "--crosscheck",
        action="store_true",
        help="compare the cached reference with Mitsuba's light tracer (OUT/crosscheck.json)",
    )
    ap.add_argument(
        "--reference-only",
        action="store_true",
        help="render (or find) the cached reference and stop: run it unpinned, on all cores",
    )
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    cache = args.cache or args.out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.reference_only or args.crosscheck:
        scene = get_scene(cfg)
        ref, info = reference(scene, cfg, cache)
        print(f"reference: {info}")
        if args.crosscheck:
            check = crosscheck(scene, cfg, ref, cache)
            write_json(args.out / "crosscheck.json", {"reference": info, "ptracer": check})
            print(f"crosscheck: {check}")
        return 0
    result = run(cfg, args.out, cache)
    result["script_wall_s"] = time.perf_counter() - t0
    write_json(args.out / "caustic_time.json", result)
    for row in result["equal_time"]:
        cells = "  ".join(
            f"{k} {v['psnr']:.2f} dB relMSE {v['relmse']:.3g} ({v['cpu_s']:.1f} s, {v['spp']} spp)"
            for k, v in row.items()
            if isinstance(v, dict)
        )
        gaps = "  ".join(f"{k} {v:+.2f}" for k, v in row.items() if k.endswith("_db"))
        print(f"T={row['budget_s']} s: {cells}\n    {gaps}")
    print(f"wrote {args.out / 'caustic_time.json'} ({result['script_wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
