"""The experiment runner: ``jaxray experiment configs/experiments/NAME.yaml --out DIR``.

``plan`` turns an :class:`~jaxray.config.ExperimentConfig` into runs (methods x sweep grid), each
keyed by a hash of its resolved configuration; ``run_experiment`` renders the runs that are not
finished yet and writes, under ``DIR``::

    experiment.json                 the resolved experiment: runs, keys, skipped methods
    reference/<key>/image.exr       a rendered reference, cached (or the configured image file)
    runs/<key>/config.json          the run's resolved configuration
    runs/<key>/image.exr, image.png the final image
    runs/<key>/progress.csv         progressive passes: seconds, spp, MSE, relMSE, PSNR, SSIM, FLIP
    runs/<key>/snapshots.npz        a few progressive images (equal-time strips)
    runs/<key>/result.json          timings + metrics; written last: its presence marks the run done
    runs.csv, runs.json             the run table (one row per run, tidy)
    progress.csv                    every run's progressive passes (one row per logged pass)
    error_vs_time.png, equal_time.png

Every file is written atomically. A finished run (``result.json`` present, same configuration) is
never rendered again; an interrupted jaxray run continues from its checkpoint (``checkpoint.npz``
and ``progress.partial.npz``, removed once the run is done), a Mitsuba run starts over. Reference
renders keep a checkpoint too.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import importlib.util
import io
import itertools
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import metrics as _metrics
from ._errors import ConfigError, JaxrayError
from .config import ALL_INTEGRATORS, ExperimentConfig, Method, Reference, Sweep
from .io import atomic_path, read_image, write_image, write_json

#: Bumped when the meaning of a resolved run configuration changes (it is part of every run key).
RUN_FORMAT = 1
#: Advisory lock file held by the process running an experiment in its output directory.
LOCK = ".lock"
#: What the runner writes at the top of the output directory (besides experiment.json).
OUTPUT_NAMES = ("runs", "reference", "runs.csv", "runs.json", "progress.csv", "error_vs_time.png",
                "equal_time.png")  # fmt: skip
#: Parameters of the ``mitsuba`` renderer (its integrator is Mitsuba's ``path``).
MITSUBA_PARAMS = ("variant",)
MITSUBA_DEFAULT_VARIANT = "llvm_ad_rgb"
TABLE_FIELDS = ("experiment", "key", "method", "label", "renderer", "integrator", "accel", "spp",
                "seed", "max_depth", "rr_depth", "spp_per_pass", "status", "time_s", "compile_s",
                "accel_build_s", "setup_s", "log_s", "checkpoint_s", "write_s", "wall_s",
                "overhead_s", "overhead_frac", "samples_per_s", "efficiency", "mse",
                "relmse", "psnr", "ssim", "flip", "nonfinite_samples", "devices")  # fmt: skip


@dataclass(frozen=True)
class Run:
    """One render of the experiment: ``config`` is everything that determines its image and
    metrics (JSON-able); ``key`` hashes it."""

    method: str
    label: str
    config: dict
    sweep: dict
    key: str


def _hash(obj) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_value)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _json_value(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (tuple, np.ndarray)):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def flip_available() -> bool:
    return importlib.util.find_spec("flip_evaluator") is not None


def llvm_library() -> str | None:
    """A shared LLVM library Mitsuba's LLVM variants can use: ``DRJIT_LIBLLVM_PATH`` when set,
    else the newest LLVM 17+ in the usual Debian/Ubuntu places (Dr.Jit's own default,
    ``libLLVM.so``, may be an older LLVM: 14-16 abort the process inside the first render)."""
    import glob

    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    for version in range(25, 16, -1):
        found = sorted(glob.glob(f"/usr/lib/*/libLLVM-{version}.so*")
                       + glob.glob(f"/usr/lib/*/libLLVM.so.{version}*")
                       + glob.glob(f"/usr/lib/llvm-{version}/lib/libLLVM*.so*"))  # fmt: skip
        if found:
            return found[0]
    return None


def mitsuba_missing(variant: str | None = None) -> str | None:
    """Why Mitsuba cannot render with ``variant`` (default ``MITSUBA_DEFAULT_VARIANT``) here, or
    None when it can (checked without importing it)."""
    if importlib.util.find_spec("mitsuba") is None:
        return "mitsuba is not importable"
    if (variant or MITSUBA_DEFAULT_VARIANT).startswith("llvm") and llvm_library() is None:
        return ("Mitsuba's LLVM variants need LLVM 17 or newer and none was found (Debian: "
                "libllvm19; or set DRJIT_LIBLLVM_PATH)")
    return None


def mitsuba_available(variant: str | None = None) -> bool:
    return mitsuba_missing(variant) is None


# ----------------------------------------------------------------------------------- scene + plan
def load_base_scene(cfg: ExperimentConfig):
    """The experiment's scene with its ``film`` resolution applied."""
    from .scene import load_scene

    scene = load_scene(cfg.scene)
    cam = scene.camera
    if cfg.width or cfg.height:
        cam = dataclasses.replace(
            cam, width=cfg.width or cam.width, height=cfg.height or cam.height
        )
    return scene.replace(camera=cam).validate()


def scene_key(scene) -> str:
    from .render import scene_fingerprint

    return scene_fingerprint(scene.replace(integrator=type(scene.integrator)(), accel="bvh"))[:16]


def _settings(scene, fields: dict):
    from .scene.description import IntegratorSettings

    return IntegratorSettings(
        type=fields["integrator"],
        max_depth=fields["max_depth"],
        rr_depth=fields["rr_depth"],
        spp_per_pass=fields["spp_per_pass"],
        params=tuple(sorted(fields["params"].items())),
    )


def _with_scene_params(scene, fields: dict) -> dict:
    """The scene file's integrator parameters (when it names the same integrator), then the
    method's: the resolved run configuration holds all of them."""
    own = dict(scene.integrator.params) if fields["integrator"] == scene.integrator.type else {}
    return {**fields, "params": {**own, **fields["params"]}}


def _check_jaxray(scene, fields: dict, where: str) -> None:
    from .accel import ACCEL_KINDS
    from .integrators.registry import INTEGRATORS, make

    if fields["integrator"] not in INTEGRATORS:
        raise ConfigError(
            f"{where}: integrator {fields['integrator']!r} is not registered; "
            f"expected one of {', '.join(INTEGRATORS)}"
        )
    if fields["accel"] not in ACCEL_KINDS:
        raise ConfigError(
            f"{where}: accel {fields['accel']!r} is not a structure; expected one of "
            f"{', '.join(ACCEL_KINDS)}"
        )
    try:
        make(_settings(scene, fields), where)
    except JaxrayError as e:
        raise ConfigError(str(e)) from None


def _grid(axes: list[Sweep]):
    if not axes:
        yield {}
        return
    for values in itertools.product(*(a.values for a in axes)):
        yield {a.field: v for a, v in zip(axes, values)}


def _method_fields(cfg: ExperimentConfig, scene, m: Method, integrator: str | None) -> dict:
    it = scene.integrator
    return {
        "integrator": integrator or m.integrator or it.type,
        "accel": m.accel or scene.accel,
        "spp": m.spp or cfg.spp or scene.spp,
        "seed": cfg.seed if m.seed is None else m.seed,
        "max_depth": m.max_depth or it.max_depth,
        "rr_depth": m.rr_depth or it.rr_depth,
        "spp_per_pass": m.spp_per_pass or it.spp_per_pass,
        "params": dict(m.params),
    }


def _expand(cfg: ExperimentConfig, scene) -> tuple[list[Method], list[dict]]:
    """Methods with ``integrator: "*"`` become one method per registered integrator that no other
    method names and that accepts the scene (``registry.make`` succeeds with its defaults)."""
    from .integrators.registry import INTEGRATORS, make

    explicit = {
        m.integrator or scene.integrator.type
        for m in cfg.methods
        if m.renderer == "jaxray" and m.integrator != ALL_INTEGRATORS
    }
    names = {m.name for m in cfg.methods}
    out, skipped = [], []
    for m in cfg.methods:
        if m.integrator != ALL_INTEGRATORS:
            out.append(m)
            continue
        for bad in m.exclude:  # configs may exclude integrators that are not registered yet
            if bad not in INTEGRATORS:
                skipped.append({"method": m.name, "integrator": bad,
                                "reason": "excluded, and not registered"})  # fmt: skip
        for name in INTEGRATORS:
            if name in explicit or name in m.exclude:
                continue
            fields = _with_scene_params(scene, _method_fields(cfg, scene, m, name))
            try:
                make(_settings(scene, fields), m.where)
            except JaxrayError as e:
                skipped.append({"method": m.name, "integrator": name, "reason": str(e)})
                continue
            label = name if name not in names else f"{m.name}-{name}"
            out.append(dataclasses.replace(m, name=label, integrator=name, exclude=()))
    return out, skipped


def plan(cfg: ExperimentConfig, scene, reference_key: str) -> tuple[list[Run], list[dict]]:
    """Every run of the experiment (checked: a bad combination raises :class:`ConfigError` naming
    the config line), and the methods left out with the reason (e.g. Mitsuba not installed)."""
    methods, skipped = _expand(cfg, scene)
    runs: list[Run] = []
    skey = scene_key(scene)
    top_param_axes = [a for a in cfg.sweep if a.field.startswith("params.")]
    used_param_axes: set[str] = set()
    for m in methods:
        if m.renderer == "mitsuba":
            variant = dict(m.params).get("variant")
            if not mitsuba_available(variant):
                reason = mitsuba_missing(variant) or "mitsuba is not importable"
                skipped.append({"method": m.name, "reason": reason})
                continue
            missing = mitsuba_unsupported(scene, dict(m.params).get("variant"))
            if missing:
                skipped.append({"method": m.name, "reason": "Mitsuba cannot render this scene "
                                "exactly: " + "; ".join(missing)})  # fmt: skip
                continue
        own = {a.field for a in m.sweep}
        fields0 = _method_fields(cfg, scene, m, None)
        axes = []
        for a in cfg.sweep:
            if a.field in own:
                continue
            if m.renderer == "mitsuba" and (a.field == "accel" or a.field.startswith("params.")):
                continue  # structure and jaxray integrator parameters do not apply to Mitsuba
            if a.field.startswith("params."):
                from .integrators.registry import INTEGRATORS, integrator_class

                if fields0["integrator"] not in INTEGRATORS:
                    continue  # reported by the check below
                names = {
                    f.name for f in dataclasses.fields(integrator_class(fields0["integrator"]))
                }
                if a.field[7:] not in names:
                    continue
                used_param_axes.add(a.field)
            axes.append(a)
        axes += list(m.sweep)
        for point in _grid(axes):
            fields = _method_fields(cfg, scene, m, None)
            for k, v in point.items():
                if k.startswith("params."):
                    fields["params"][k[7:]] = v
                else:
                    fields[k] = v
            where = m.where + (f" (sweep point {_short(point)})" if point else "")
            if m.renderer == "mitsuba":
                if fields["integrator"] != "path":
                    raise ConfigError(
                        f"{m.where}: the mitsuba renderer is Mitsuba's path tracer; integrator "
                        f"{fields['integrator']!r} is not available there"
                    )
                bad = sorted(set(fields["params"]) - set(MITSUBA_PARAMS))
                if bad:
                    raise ConfigError(
                        f"{where}: mitsuba has no parameter {bad[0]!r}; its parameters are "
                        f"{', '.join(MITSUBA_PARAMS)}"
                    )
                fields["accel"] = None
                fields["params"].setdefault("variant", MITSUBA_DEFAULT_VARIANT)
            else:
                fields = _with_scene_params(scene, fields)
                _check_jaxray(scene, fields, where)
            config = {
                "format": RUN_FORMAT,
                "experiment": cfg.name,
                "method": m.name,
                "renderer": m.renderer,
                "scene": cfg.scene,
                "scene_key": skey,
                "width": scene.camera.width,
                "height": scene.camera.height,
                "reference_key": reference_key,
                **fields,
            }
            config = json.loads(json.dumps(config, default=_json_value))
            label = m.name + (
                "[" + ", ".join(f"{k}={_short(v)}" for k, v in point.items()) + "]" if point else ""
            )
            runs.append(Run(m.name, label, config, point, _hash(config)))
    for a in top_param_axes:
        if a.field not in used_param_axes:
            raise ConfigError(f"{a.where}: no method's integrator has parameter {a.field[7:]!r}")
    seen: dict[str, str] = {}
    for r in runs:
        if r.key in seen:
            raise ConfigError(
                f"{cfg.source}: runs {seen[r.key]!r} and {r.label!r} resolve to the same "
                "configuration; remove one"
            )
        seen[r.key] = r.label
    return runs, skipped


def _short(v) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


# ------------------------------------------------------------------------------------ reference
def reference_key(cfg: ExperimentConfig, scene) -> str:
    ref = cfg.reference
    if ref.image is not None:
        return "file-" + hashlib.sha256(Path(ref.image).read_bytes()).hexdigest()[:16]
    return _hash(_reference_fields(cfg, scene))


def _reference_fields(cfg: ExperimentConfig, scene) -> dict:
    ref = cfg.reference
    it = scene.integrator
    fields = {
        "format": RUN_FORMAT,
        "scene": cfg.scene,
        "scene_key": scene_key(scene),
        "width": scene.camera.width,
        "height": scene.camera.height,
        "integrator": ref.integrator,
        "accel": ref.accel or scene.accel,
        "spp": ref.spp,
        "seed": ref.seed,
        "max_depth": ref.max_depth or it.max_depth,
        "rr_depth": ref.rr_depth or it.rr_depth,
        "spp_per_pass": ref.spp_per_pass or it.spp_per_pass,
        "params": dict(ref.params),
    }
    return _with_scene_params(scene, fields)


def _check_reference(cfg: ExperimentConfig, scene) -> None:
    if cfg.reference.image is None:
        _check_jaxray(scene, _reference_fields(cfg, scene), cfg.reference.where)


def reference_image(cfg: ExperimentConfig, scene, out: Path, *, progress: bool = False,
                    log: Callable[[str], None] = print) -> tuple[np.ndarray, dict]:  # fmt: skip
    """The reference image: the configured file, or a render cached under the reference cache."""
    ref: Reference = cfg.reference
    h, w = scene.camera.height, scene.camera.width
    if ref.image is not None:
        img = read_image(ref.image)
        info = {"image": ref.image, "key": reference_key(cfg, scene)}
        k = img.shape[0] // h
        if k > 1 and img.shape[:2] == (k * h, k * w):
            # a box-filtered render at k x the resolution, averaged over k x k blocks, is the
            # box-filtered render at this resolution
            img = img.reshape(h, k, w, k, 3).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)
            info["downsampled"] = k
    else:
        fields = _reference_fields(cfg, scene)
        key = _hash(fields)
        cache = Path(ref.cache) if os.path.isabs(ref.cache) else out / ref.cache
        folder = cache / key
        info = {"key": key, "image": str(folder / "image.exr"), **fields}
        if (folder / "reference.json").is_file():
            img = read_image(folder / "image.exr")
        else:
            from .render import render

            log(f"rendering the reference ({fields['integrator']}, {fields['spp']} spp) "
                f"into {folder}")  # fmt: skip
            rscene = scene.replace(accel=fields["accel"], integrator=_settings(scene, fields))
            result = render(rscene, spp=fields["spp"], seed=fields["seed"], progress=progress,
                            checkpoint=folder / "checkpoint.npz")  # fmt: skip
            img = result.image
            write_image(folder / "image.exr", img)
            write_image(folder / "image.png", img)
            write_json(folder / "reference.json", {**info, "stats": result.stats,
                                                   "versions": versions()})  # fmt: skip
            (folder / "checkpoint.npz").unlink(missing_ok=True)
    if img.shape != (h, w, 3):
        raise ConfigError(
            f"{ref.where}: reference image {info['image']} is {img.shape[1]}x{img.shape[0]}; "
            f"the experiment renders {w}x{h}"
        )
    if not np.isfinite(img).all():
        raise ConfigError(f"{ref.where}: reference image {info['image']} has NaN/Inf pixels")
    return img, info


# -------------------------------------------------------------------------------------- metrics
def image_metrics(image: np.ndarray, reference: np.ndarray, names) -> dict:
    """The requested metrics of ``image`` against ``reference`` (FLIP only when installed)."""
    out = {}
    peak = float(reference.max())
    for name in names:
        if name == "mse":
            out[name] = _metrics.mse(image, reference)
        elif name == "relmse":
            out[name] = _metrics.relmse(image, reference)
        elif name == "psnr":
            out[name] = _metrics.psnr(image, reference, data_range=peak)
        elif name == "ssim":
            out[name] = _metrics.ssim(image, reference)
        elif name == "flip" and flip_available():
            import flip_evaluator

            _, mean, _ = flip_evaluator.evaluate(
                np.ascontiguousarray(reference, np.float32),
                np.ascontiguousarray(image, np.float32),
                "HDR",
            )
            out[name] = float(mean)
    return out


def log_passes(n_pass: int, points: int) -> list[int]:
    """Pass indices (0-based) logged for a run of ``n_pass`` passes: log-spaced, last included."""
    k = np.unique(np.round(np.geomspace(1, n_pass, max(points, 1))).astype(int)) - 1
    return sorted(set(k.tolist()) | {n_pass - 1})


class _Recorder:
    """``render(callback=...)``: logs metrics at log-spaced passes and keeps a few snapshots.

    With ``checkpoint`` (the render's checkpoint file) and ``state``: whenever the render has just
    saved its checkpoint, the log so far is saved to ``state`` too, and a resumed render continues
    the log of the interrupted one (entries from passes it redoes are dropped)."""

    def __init__(self, reference, names, spp: int, points: int, snapshots: int,
                 checkpoint: Path | None = None, state: Path | None = None):  # fmt: skip
        self.reference, self.names, self.spp = reference, names, spp
        self.points, self.n_snap = points, snapshots
        self.checkpoint, self.state = checkpoint, state
        self.rows: list[dict] = []
        self.snapshots: dict[int, np.ndarray] = {}
        self.logged: set[int] | None = None
        self.started = False
        self.snap: set[int] = set()
        self.seconds = 0.0
        self._ckpt_mtime = self._mtime()
        if state is not None and state.is_file() and self._ckpt_mtime is not None:
            with np.load(state, allow_pickle=False) as z:
                self.rows = json.loads(str(z["rows"]))
                self.snapshots = {int(i): z["images"][j] for j, i in enumerate(z["passes"])}

    def _mtime(self) -> int | None:
        try:
            return self.checkpoint.stat().st_mtime_ns if self.checkpoint is not None else None
        except FileNotFoundError:
            return None

    def passes(self, n_pass: int) -> set[int]:
        """The passes to score (``render(callback_at=)``): the render waits for the device only
        there (and at its checkpoints)."""
        logged = log_passes(n_pass, self.points)
        self.logged = set(logged)
        pick = np.unique(np.round(np.geomspace(1, len(logged), max(self.n_snap, 1)))) - 1
        self.snap = {logged[int(j)] for j in pick} | {n_pass - 1}
        return self.logged

    def __call__(self, i: int, image: np.ndarray, stats: dict) -> None:
        t0 = time.perf_counter()
        if self.logged is None:
            self.passes(self.spp // (stats["spp"] // (i + 1)))
        if not self.started:
            # i: the first pass called back now; what the state holds is older (it is saved
            # with the checkpoint, which a resumed render continues after)
            self.started = True
            self.rows = [r for r in self.rows if r["pass"] < i]
            self.snapshots = {k: v for k, v in self.snapshots.items() if k < i}
        if i in self.logged:
            row = {"pass": i, "spp": stats["spp"], "time_s": stats["time_s"]}
            row.update(image_metrics(image, self.reference, self.names))
            self.rows.append(row)
            if i in self.snap:
                self.snapshots[i] = np.asarray(image, np.float32).copy()
        mtime = self._mtime()
        if self.state is not None and mtime is not None and mtime != self._ckpt_mtime:
            self._ckpt_mtime = mtime
            passes = sorted(self.snapshots)
            with atomic_path(self.state) as tmp, open(tmp, "wb") as f:
                np.savez(f, rows=json.dumps(self.rows), passes=np.asarray(passes, np.int64),
                         images=np.stack([self.snapshots[k] for k in passes])
                         if passes else np.zeros((0, 1, 1, 3), np.float32))  # fmt: skip
        self.seconds += time.perf_counter() - t0


# ------------------------------------------------------------------------------------ renderers
def _render_jaxray(run: Run, scene, rec: _Recorder, progress: bool, checkpoint_every_s: float):
    """``render`` with a checkpoint in the run folder: a killed run resumes after its last saved
    pass (the image equals an uninterrupted render's; ``time_s`` adds up the passes of both
    processes, ``compile_s`` is the last process's)."""
    from .render import render

    c = run.config
    rscene = scene.replace(accel=c["accel"], integrator=_settings(scene, c), spp=c["spp"])
    result = render(rscene, spp=c["spp"], seed=c["seed"], progress=progress, callback=rec,
                    callback_at=rec.passes, checkpoint=rec.checkpoint,
                    checkpoint_every_s=checkpoint_every_s)  # fmt: skip
    return result.image, result.stats


def import_mitsuba(variant: str):
    """Mitsuba 3 with ``variant`` set. Its LLVM backend needs LLVM 17+ (14-16 crash it): on
    Debian ``libllvm19``, passed to Dr.Jit through ``DRJIT_LIBLLVM_PATH`` (:func:`llvm_library`);
    without one, a :class:`ConfigError` instead of the crash."""
    missing = mitsuba_missing(variant)
    if missing:
        raise ConfigError(f"mitsuba variant {variant!r} is not available here: {missing}")
    if variant.startswith("llvm"):
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm_library()
    import mitsuba as mi

    try:
        mi.set_variant(variant)
    except (ImportError, AttributeError, RuntimeError) as e:
        raise ConfigError(f"mitsuba variant {variant!r} is not available here: {e}") from None
    return mi


def mitsuba_unsupported(scene, variant: str | None = None) -> list[str]:
    """What ``jaxray.interop.to_mitsuba`` cannot export faithfully from ``scene`` (empty: all)."""
    from .interop import to_mitsuba

    import_mitsuba(variant or MITSUBA_DEFAULT_VARIANT)
    return to_mitsuba(scene)[1]


def _plan_passes(spp: int, preferred: int) -> int:
    return max(k for k in range(1, min(preferred, spp) + 1) if spp % k == 0)


def _render_mitsuba(run: Run, scene, rec: _Recorder, progress: bool, checkpoint_every_s: float):
    """Mitsuba's path tracer on the same scene (``jaxray.interop.to_mitsuba``), progressively:
    independent passes (one seed each) averaged, each timed; a first, untimed pass compiles."""
    from tqdm.auto import tqdm

    from .interop import to_mitsuba

    c = run.config
    mi = import_mitsuba(c["params"]["variant"])
    rscene = scene.replace(integrator=_settings(scene, {**c, "params": {}}), spp=c["spp"])
    d, unsupported = to_mitsuba(rscene)
    if unsupported:
        raise ConfigError(f"{run.label}: Mitsuba cannot render this scene exactly: "
                          + "; ".join(unsupported))  # fmt: skip
    t0 = time.perf_counter()
    mscene = mi.load_dict(d)
    build_s = time.perf_counter() - t0
    spp_pass = _plan_passes(c["spp"], c["spp_per_pass"])
    n_pass = c["spp"] // spp_pass
    base = c["seed"] * 1_000_003
    t0 = time.perf_counter()
    np.asarray(mi.render(mscene, spp=spp_pass, seed=base + n_pass))  # compile (untimed)
    compile_s = time.perf_counter() - t0
    total = np.zeros((scene.camera.height, scene.camera.width, 3), np.float64)
    t_render = 0.0
    for i in tqdm(range(n_pass), desc="mitsuba", unit="pass", disable=not progress, leave=False):
        t1 = time.perf_counter()
        img = np.asarray(mi.render(mscene, spp=spp_pass, seed=base + i))[..., :3]
        t_render += time.perf_counter() - t1
        total += img
        rec(
            i, (total / (i + 1)).astype(np.float32), {"time_s": t_render, "spp": (i + 1) * spp_pass}
        )
    image = (total / n_pass).astype(np.float32)
    w, h = scene.camera.width, scene.camera.height
    stats = {
        "time_s": t_render,
        "compile_s": compile_s,
        "accel_build_s": build_s,
        "spp": c["spp"],
        "spp_per_pass": spp_pass,
        "passes": n_pass,
        "samples_per_s": w * h * c["spp"] / max(t_render, 1e-12),
        "nonfinite_samples": int((~np.isfinite(image)).any(axis=-1).sum()),
        "devices": None,
        "mitsuba": {"version": mi.__version__, "variant": c["params"]["variant"]},
    }
    return image, stats


RENDERERS: dict[str, Callable] = {"jaxray": _render_jaxray, "mitsuba": _render_mitsuba}


# ------------------------------------------------------------------------------------ execution
def versions() -> dict:
    import jax

    from . import __version__

    return {
        "jaxray": __version__,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "backend": jax.default_backend(),
        "devices": len(jax.devices()),
    }


def _write_csv(path: Path, rows: list[dict], fields: list[str]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def _is_temp(p: Path) -> bool:
    """A temporary file of :func:`jaxray.io.atomic_path` (left behind by a killed write)."""
    return p.is_file() and p.name.startswith(".") and ".tmp" in p.name


def _clean_partial(folder: Path) -> None:
    """Remove what an interrupted attempt at this run left (temporary files, partial outputs)."""
    for p in folder.iterdir():
        if _is_temp(p) or (p.is_file() and p.name in _RUN_FILES):
            p.unlink()


_RUN_FILES = ("config.json", "image.exr", "image.png", "progress.csv", "snapshots.npz",
              "result.json", "error.txt")  # fmt: skip
#: A run's resume state: the render's checkpoint and the progressive log up to it.
CHECKPOINT, LOG_STATE = "checkpoint.npz", "progress.partial.npz"


def finished(folder: Path, run: Run) -> dict | None:
    """The run's result if it is finished with this configuration; raises if the folder holds a
    different run's result (nothing is overwritten)."""
    result = folder / "result.json"
    if not result.is_file():
        return None
    try:
        data = json.loads(result.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise JaxrayError(f"{result}: unreadable run result ({e}); move it away to redo the run")
    if data.get("config") != run.config:
        raise JaxrayError(
            f"{result}: holds the result of another configuration under key {run.key}; "
            "move it away to redo the run"
        )
    return data


def execute_run(run: Run, scene, reference: np.ndarray, cfg: ExperimentConfig, folder: Path,
                *, progress: bool = False, checkpoint_every_s: float = 10.0) -> dict:  # fmt: skip
    """Render one run and write its files (``result.json`` last), resuming from the run folder's
    checkpoint when an earlier attempt left one. Returns its result."""
    t_wall = time.perf_counter()
    folder.mkdir(parents=True, exist_ok=True)
    _clean_partial(folder)
    write_json(folder / "config.json", {"key": run.key, "label": run.label, "sweep": run.sweep,
                                        "config": run.config})  # fmt: skip
    write_s = time.perf_counter() - t_wall
    ckpt, state = folder / CHECKPOINT, folder / LOG_STATE
    if run.config["renderer"] != "jaxray":
        ckpt.unlink(missing_ok=True)
        state.unlink(missing_ok=True)
    rec = _Recorder(reference, cfg.metrics, run.config["spp"], cfg.log_points, cfg.snapshots,
                    checkpoint=ckpt, state=state)  # fmt: skip
    try:
        image, stats = RENDERERS[run.config["renderer"]](run, scene, rec, progress,
                                                         checkpoint_every_s)  # fmt: skip
    except JaxrayError:
        if not ckpt.exists():
            raise
        # a checkpoint of another pass plan (e.g. less memory now): start the run over
        ckpt.unlink()
        state.unlink(missing_ok=True)
        rec = _Recorder(reference, cfg.metrics, run.config["spp"], cfg.log_points, cfg.snapshots,
                        checkpoint=ckpt, state=state)  # fmt: skip
        image, stats = RENDERERS[run.config["renderer"]](run, scene, rec, progress,
                                                         checkpoint_every_s)  # fmt: skip
    t0 = time.perf_counter()
    final = image_metrics(image, reference, cfg.metrics)
    log_s = rec.seconds + time.perf_counter() - t0
    t0 = time.perf_counter()
    write_image(folder / "image.exr", image)
    write_image(folder / "image.png", image)
    cols = ["pass", "spp", "time_s", *[m for m in cfg.metrics if m in final]]
    _write_csv(folder / "progress.csv", rec.rows, cols)
    snap = sorted(rec.snapshots)
    with atomic_path(folder / "snapshots.npz") as tmp, open(tmp, "wb") as f:
        np.savez_compressed(
            f,
            passes=np.asarray(snap, np.int64),
            time_s=np.asarray(
                [next(r["time_s"] for r in rec.rows if r["pass"] == i) for i in snap]
            ),
            spp=np.asarray([next(r["spp"] for r in rec.rows if r["pass"] == i) for i in snap]),
            images=np.stack([rec.snapshots[i] for i in snap]).astype(np.float16),
        )
    write_s += time.perf_counter() - t0
    mse = final.get("mse")
    result = {
        "key": run.key,
        "label": run.label,
        "method": run.method,
        "sweep": run.sweep,
        "config": run.config,
        "metrics": final,
        "efficiency": None if not mse else 1.0 / (mse * stats["time_s"]),
        "timings": {},
        "stats": stats,
        "versions": versions(),
    }
    wall = time.perf_counter() - t_wall  # all but the result.json write below
    busy = stats["time_s"] + stats["compile_s"] + stats.get("accel_build_s", 0.0)
    overhead = max(wall - busy, 0.0)
    parts = {"setup_s": stats.get("setup_s", 0.0), "log_s": log_s,
             "checkpoint_s": stats.get("checkpoint_s", 0.0), "write_s": write_s}  # fmt: skip
    result["timings"] = {
        "time_s": stats["time_s"],
        "compile_s": stats["compile_s"],
        "accel_build_s": stats.get("accel_build_s", 0.0),
        **parts,
        "other_s": max(overhead - sum(parts.values()), 0.0),
        "wall_s": wall,
        "overhead_s": overhead,
        "overhead_frac": overhead / max(stats["time_s"], 1e-12),
    }
    write_json(folder / "result.json", result)
    ckpt.unlink(missing_ok=True)
    state.unlink(missing_ok=True)
    return result


def table_row(cfg: ExperimentConfig, result: dict) -> dict:
    c, t, s = result["config"], result["timings"], result["stats"]
    row = {k: c.get(k) for k in ("method", "renderer", "integrator", "accel", "spp", "seed",
                                 "max_depth", "rr_depth", "spp_per_pass")}  # fmt: skip
    row.update(experiment=cfg.name, key=result["key"], label=result["label"], status="done")
    row.update({k: t.get(k) for k in ("time_s", "compile_s", "accel_build_s", "setup_s", "log_s",
                                      "checkpoint_s", "write_s", "wall_s", "overhead_s",
                                      "overhead_frac")})  # fmt: skip
    row.update(samples_per_s=s.get("samples_per_s"), nonfinite_samples=s.get("nonfinite_samples"),
               devices=s.get("devices"), efficiency=result["efficiency"])  # fmt: skip
    row.update(result["metrics"])
    for k, v in sorted(c["params"].items()):
        row[f"params.{k}"] = json.dumps(v) if isinstance(v, list) else v
    return row


@dataclass
class ExperimentResult:
    out: Path
    rows: list[dict]
    rendered: list[str]
    skipped_runs: list[str]
    failed: list[str]
    skipped_methods: list[dict]
    #: Seconds of the invocation's phases: prepare (config, scene, plan), reference, runs,
    #: tables, figures.
    timings: dict = dataclasses.field(default_factory=dict)


def run_experiment(cfg: ExperimentConfig, out: str | os.PathLike, *, progress: bool = False,
                   dry_run: bool = False, log: Callable[[str], None] = print,
                   checkpoint_every_s: float = 10.0) -> ExperimentResult:  # fmt: skip
    """Run every unfinished run of ``cfg`` under ``out`` and (re)write the table and figures.

    Configuration problems raise :class:`ConfigError` before anything is written. A run that raises
    at render time is recorded in ``runs/<key>/error.txt`` and the others go on (it is retried on
    the next invocation). One process at a time holds ``out`` (``out/.lock``)."""
    t0 = time.perf_counter()
    out = Path(out)
    scene = load_base_scene(cfg)
    _check_reference(cfg, scene)
    runs, skipped_methods = plan(cfg, scene, reference_key(cfg, scene))
    for s in skipped_methods:
        log(f"skipping {s['method']}" + (f" ({s['integrator']})" if "integrator" in s else "")
            + f": {s['reason']}")  # fmt: skip
    exp_file = out / "experiment.json"
    if exp_file.is_file():
        prev = json.loads(exp_file.read_text())
        if prev.get("name") != cfg.name:
            raise ConfigError(
                f"{out}: holds experiment {prev.get('name')!r}, not {cfg.name!r}; "
                "use another --out directory"
            )
    elif out.is_dir():
        ours = sorted(p.name for p in out.iterdir() if p.name in OUTPUT_NAMES)
        if ours:
            raise ConfigError(
                f"{out}: holds {', '.join(ours)} but no experiment.json (not written by a jaxray "
                "experiment, or by one killed before it started); use another --out directory"
            )
    if dry_run:
        for r in runs:
            done = finished(out / "runs" / r.key, r) is not None
            log(f"{r.key}  {'done' if done else 'todo'}  {r.label}")
        return ExperimentResult(out, [], [], [], [], skipped_methods)
    with _exclusive(out):
        return _run(cfg, out, scene, runs, skipped_methods, progress, log, checkpoint_every_s,
                    t0)  # fmt: skip


@contextlib.contextmanager
def _exclusive(out: Path):
    """Hold ``out/.lock`` (an advisory lock, released when the process ends, even by SIGKILL)."""
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ConfigError(f"{out}: another jaxray experiment is running there") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _run(cfg, out: Path, scene, runs, skipped_methods, progress, log, ckpt_s,
         t_start: float) -> ExperimentResult:  # fmt: skip
    from tqdm.auto import tqdm

    timings = {}
    t0 = time.perf_counter()
    timings["prepare_s"] = t0 - t_start

    for p in out.iterdir():
        if _is_temp(p):
            p.unlink()
    experiment = {
        "name": cfg.name, "description": cfg.description, "source": cfg.source,
        "scene": cfg.scene, "reference": dataclasses.asdict(cfg.reference),
        "runs": [{"key": r.key, "label": r.label, "method": r.method, "sweep": r.sweep}
                 for r in runs],
        "skipped_methods": skipped_methods, "versions": versions(),
    }  # fmt: skip
    write_json(out / "experiment.json", experiment)
    reference, ref_info = reference_image(cfg, scene, out, progress=progress, log=log)
    write_json(out / "experiment.json", {**experiment, "reference_image": ref_info})
    t1 = time.perf_counter()
    timings["reference_s"] = t1 - t0
    results: dict[str, dict] = {}
    rendered, skipped_runs, failed = [], [], []
    todo = []
    for r in runs:
        done = finished(out / "runs" / r.key, r)
        if done is not None:
            results[r.key] = done
            skipped_runs.append(r.key)
        else:
            todo.append(r)
    if skipped_runs:
        log(f"{len(skipped_runs)} of {len(runs)} runs already finished in {out / 'runs'}")
    bar = tqdm(todo, desc=cfg.name, unit="run", disable=not progress)
    for r in bar:
        bar.set_postfix_str(r.label)
        folder = out / "runs" / r.key
        try:
            if (folder / CHECKPOINT).is_file():
                log(f"resuming {r.label} from {folder / CHECKPOINT}")
            results[r.key] = execute_run(r, scene, reference, cfg, folder, progress=progress,
                                         checkpoint_every_s=ckpt_s)  # fmt: skip
            rendered.append(r.key)
        except JaxrayError:
            raise
        except Exception as e:  # noqa: BLE001 (one failing run must not lose the sweep)
            with atomic_path(folder / "error.txt") as tmp:
                tmp.write_text(f"{r.label}\n{type(e).__name__}: {e}\n")
            log(f"run {r.label} failed: {type(e).__name__}: {e} (see {folder / 'error.txt'})")
            failed.append(r.key)
    bar.close()
    t2 = time.perf_counter()
    rows = [table_row(cfg, results[r.key]) for r in runs if r.key in results]
    write_tables(cfg, out, runs, results, rows)
    t3 = time.perf_counter()
    write_figures(cfg, out, runs, results, reference)
    timings.update(runs_s=t2 - t1, tables_s=t3 - t2, figures_s=time.perf_counter() - t3)
    return ExperimentResult(out, rows, rendered, skipped_runs, failed, skipped_methods, timings)


def write_tables(cfg: ExperimentConfig, out: Path, runs: list[Run], results: dict, rows) -> None:
    param_cols = sorted({k for r in rows for k in r if k.startswith("params.")})
    metric_cols = [m for m in cfg.metrics if any(m in r for r in rows)]
    fields = [f for f in TABLE_FIELDS if f not in ("mse", "relmse", "psnr", "ssim", "flip")]
    fields += metric_cols + param_cols
    _write_csv(out / "runs.csv", rows, fields)
    write_json(out / "runs.json", rows)
    prog = []
    for r in runs:
        if r.key not in results:
            continue
        for p in read_progress(out / "runs" / r.key):
            prog.append({"experiment": cfg.name, "key": r.key, "method": r.method,
                         "label": r.label, **p})  # fmt: skip
    _write_csv(
        out / "progress.csv",
        prog,
        ["experiment", "key", "method", "label", "pass", "spp", "time_s", *metric_cols],
    )


def read_progress(folder: Path) -> list[dict]:
    """A run's progressive log as dicts of floats (``pass`` and ``spp`` as ints)."""
    with open(folder / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: (int(v) if k in ("pass", "spp") else float(v)) for k, v in r.items() if v != ""}
            for r in rows]  # fmt: skip


def read_table(out: str | os.PathLike) -> list[dict]:
    """``runs.json`` of an experiment output directory."""
    return json.loads((Path(out) / "runs.json").read_text())


def write_figures(cfg, out: Path, runs: list[Run], results: dict, reference: np.ndarray) -> None:
    from . import plots

    done = [r for r in runs if r.key in results]
    if not done:
        return
    series = [(r.method, r.label, read_progress(out / "runs" / r.key)) for r in done]
    metrics = [m for m in ("mse", "relmse", "flip") if any(m in p for _, _, s in series for p in s)]
    plots.error_vs_time(series, out / "error_vs_time.png", metrics=metrics, title=cfg.name)
    # equal time: per method its runs at its largest spp; the budget is the shortest final time
    top = {}
    for r in done:
        if r.config["spp"] >= top.get(r.method, 0):
            top[r.method] = r.config["spp"]
    chosen = [r for r in done if r.config["spp"] == top[r.method]]
    budget = min(results[r.key]["timings"]["time_s"] for r in chosen)
    entries = []
    for r in chosen:
        with np.load(out / "runs" / r.key / "snapshots.npz") as z:
            times = z["time_s"]
            j = int(np.flatnonzero(times <= budget * (1 + 1e-9)).max(initial=0))
            entries.append((r.label, z["images"][j].astype(np.float32), float(times[j]),
                            int(z["spp"][j])))  # fmt: skip
    plots.equal_time_strip(entries, reference, out / "equal_time.png",
                           title=f"{cfg.name}: equal time ~{budget:.3g} s")  # fmt: skip


def summary(res: ExperimentResult) -> str:
    lines = []
    for r in res.rows:
        mse = r.get("mse")
        eff = r.get("efficiency")
        frac = r.get("overhead_frac")
        lines.append(
            f"{r['label']:<40} {r['spp']:>6} spp  {r['time_s']:8.3f} s  "
            + (f"MSE {mse:.3e}  eff {eff:.3g}  " if mse is not None and eff is not None else "")
            + (f"overhead {100 * frac:.1f}%" if frac is not None else "")
        )
    return "\n".join(lines)
