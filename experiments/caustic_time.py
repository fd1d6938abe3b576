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

The reference is a long Mitsuba 3 path-traced render of the same scene (same camera, resolution
and max depth), rendered in two halves with different seeds and cached under ``--cache`` (default
``OUT/cache``); the MSE between the halves over 4 is the reference's own noise (MSE), reported
with the results. Render it first on all cores (``--reference-only``, not pinned); a pinned run
without it renders it on one core. The scene's pbrt reference render is not used: the scene description differs
from the pbrt file in its lights (see ``configs/scenes/caustic-glass.yaml``).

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

import jaxray
from jaxray._errors import ConfigError
from jaxray.io import atomic_path, write_json
from jaxray.metrics import mse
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
    # Mitsuba path-traced reference: ref_spp samples per pixel in two halves (all threads).
    "ref_spp": 65536,
    "ref_spp_per_call": 1024,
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
    """Mitsuba path-traced reference (mean of two halves) and its noise estimate, cached."""
    spp, per_call = cfg["ref_spp"], cfg["ref_spp_per_call"]
    key = scene_fingerprint(with_integrator(scene, "path", cfg["max_depth"]), spp, per_call)[:16]
    path = cache / f"mitsuba-ref-{key}.npz"
    if not path.is_file():
        ms, _ = _mitsuba_scene(scene, cfg["max_depth"])
        halves = []
        t0 = time.perf_counter()
        for h in range(2):
            calls = max(spp // (2 * per_call), 1)
            acc = np.zeros((scene.camera.height, scene.camera.width, 3), np.float64)
            for c in range(calls):
                acc += _mitsuba_render(ms, per_call, seed=1_000_000 + h * 100_000 + c)
            halves.append((acc / calls).astype(np.float32))
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, a=halves[0], b=halves[1], time_s=time.perf_counter() - t0)
        print(f"reference: {spp} spp in {time.perf_counter() - t0:.0f} s -> {path}")
    z = np.load(path)
    a, b = z["a"], z["b"]
    ref = 0.5 * (a + b)
    info = {
        "file": str(path),
        "spp": spp,
        "render_s": float(z["time_s"]),
        # E|a - b|^2 = 2 var(half) = 4 var(mean): the reference's own MSE.
        "noise_mse": mse(a, b) / 4.0,
        "peak": float(ref.max()),
    }
    info["noise_psnr"] = float(10 * np.log10(info["peak"] ** 2 / info["noise_mse"]))
    return ref, info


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
            "cpus": os.cpu_count(),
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
    if args.reference_only:
        _, info = reference(get_scene(cfg), cfg, cache)
        print(f"reference: {info}")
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
