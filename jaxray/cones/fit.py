"""Fitting the kernel radius (and optionally the kernel's shape) with optimistix.

The photons and the camera hit points are fixed during a fit (:class:`ConeProblem` holds their
neighbour lists), so the objective is a smooth function of a handful of parameters: the radius
model's log radii (and ``alpha`` for the adaptive model) and, with ``fit_shape``, the log of the
kernel's shape parameter. Two solvers:

- ``"lm"``: ``optx.least_squares`` with Levenberg-Marquardt on the per-pixel residuals
  ``(image - reference) / rms(reference)`` of every training view (forward-mode Jacobian, one
  JVP per parameter);
- ``"bfgs"``: ``optx.minimise`` with BFGS on their mean square (reverse-mode gradient).

Only kernels that vanish at ``d = r`` can be fitted: for the others an estimate jumps whenever a
photon crosses the support's edge and the pathwise gradient misses that boundary term (for the box
kernel it is ``-2 E / r``, always negative, whatever the true optimum).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax import lax
from jaxtyping import Array, Float

from .._errors import ConfigError, JaxrayError
from .estimate import (
    AdaptiveRadius,
    ConeProblem,
    CurvatureRadius,
    GlobalRadius,
    LepskiRadius,
    PerMapRadius,
    problem_image,
)
from .kernels import get_kernel

SOLVERS = ("lm", "bfgs")
#: Lower bound of a kernel's shape parameter during a fit (the cone needs k >= 1).
_SHAPE_MIN = {"cone": 1.0}


@dataclasses.dataclass
class FitResult:
    model: eqx.Module
    kernel: str
    shape: float
    solver: str
    #: MSE of the training views before and after the fit.
    initial_mse: float
    final_mse: float
    iterations: int
    converged: bool
    #: Wall time of the solve, compilation included.
    time_s: float
    #: Some fitted radius reached a view's gather radius (the neighbour lists hold nothing beyond
    #: it): gather again with a larger radius and refit.
    at_gather_radius: bool
    #: Fraction of the camera samples whose k-th neighbour lies inside the fitted kernel support
    #: while more photons were within the gather radius: their sums are truncated (gather again
    #: with a larger ``k``).
    truncated_fraction: float
    #: The training MSE at every point the solver evaluated, in order (the first is the start;
    #: Levenberg-Marquardt evaluates one point per step, rejected trial steps included): the loss
    #: curve.
    history: list = dataclasses.field(default_factory=list)
    #: Directions of the boundary correction the views were fitted with (0: none).
    support_directions: int = 0

    def params(self) -> dict:
        out = dict(self.model.describe(), kernel=self.kernel, shape=self.shape)
        if self.support_directions:
            out["support_directions"] = self.support_directions
        return out

    def to_json(self) -> dict:
        return {
            "params": self.params(),
            "solver": self.solver,
            "initial_mse": self.initial_mse,
            "final_mse": self.final_mse,
            "iterations": self.iterations,
            "converged": self.converged,
            "time_s": self.time_s,
            "at_gather_radius": self.at_gather_radius,
            "truncated_fraction": self.truncated_fraction,
            "history": list(self.history),
        }


def images(problems: Sequence[ConeProblem], model, kernel: str, shape) -> list[np.ndarray]:
    """The views' images for a radius model (host arrays)."""
    f = eqx.filter_jit(problem_image)
    return [np.asarray(f(p, model, kernel, jnp.asarray(shape, jnp.float32))) for p in problems]


def mse(problems: Sequence[ConeProblem], references, model, kernel: str, shape,
        weights=None) -> float:
    """Mean square error over the views' pixels and channels, weighted per pixel by ``weights``
    (one (H, W) array per view; default 1)."""
    num = den = 0.0
    imgs = images(problems, model, kernel, shape)
    for i, (img, ref) in enumerate(zip(imgs, references, strict=True)):
        w = np.ones(img.shape[:2]) if weights is None else np.asarray(weights[i], np.float64)
        err = (img.astype(np.float64) - np.asarray(ref, np.float64)) ** 2
        num += float(np.sum(w[..., None] * err))
        den += float(np.sum(w)) * img.shape[2]
    return num / max(den, 1e-300)


def emitter_free_weights(problem: ConeProblem, emission_reference) -> np.ndarray:
    """(H, W) pixel weights that leave out pixels whose emitted radiance seen directly (any
    camera sample's ``base`` or the reference's emission-only render, ``max_depth: 1``) is not
    zero: their error comes from where the pixel's samples fell on the emitter, not from the
    kernel, and would swamp the photon estimate's error."""
    base = np.asarray(problem.base).reshape(problem.height, problem.width, problem.spp, 3)
    sees = (base.max(axis=(2, 3)) > 0) | (np.asarray(emission_reference).max(axis=-1) > 0)
    return (~sees).astype(np.float32)


def _check(problems, references, model, kernel, weights):
    K = get_kernel(kernel)
    if not K.continuous:
        raise ConfigError(
            f"kernel {kernel!r} is discontinuous at the support's edge, so its radius gradient "
            "misses the photons crossing it; fit 'gaussian', 'epanechnikov' or 'cone'"
        )
    if len(problems) == 0 or len(problems) != len(references):
        raise ConfigError(
            f"fit_radius: {len(problems)} views and {len(references)} references; expected the "
            "same positive number"
        )
    if weights is not None and len(weights) != len(problems):
        raise ConfigError(f"fit_radius: {len(weights)} weight maps for {len(problems)} views")
    if len({None if p.support is None else p.support.shape[1] for p in problems}) > 1:
        raise ConfigError("fit_radius: the views mix boundary-corrected and uncorrected problems "
                          "(ConeProblem.support); fit one kind")
    for i, (p, ref) in enumerate(zip(problems, references, strict=True)):
        if weights is not None and tuple(np.shape(weights[i])) != (p.height, p.width):
            raise ConfigError(
                f"fit_radius: weights {i} has shape {np.shape(weights[i])}; expected "
                f"({p.height}, {p.width})"
            )
        if tuple(np.shape(ref)) != (p.height, p.width, 3):
            raise ConfigError(
                f"fit_radius: reference {i} has shape {np.shape(ref)}; the view renders "
                f"({p.height}, {p.width}, 3)"
            )
        n = None if isinstance(model, GlobalRadius) else int(model.log_radius.shape[0])
        if n is not None and len(p.maps) != n:
            raise ConfigError(
                f"fit_radius: view {i} has {len(p.maps)} photon maps; the radius model has "
                f"{n} radii"
            )
    return K


#: The history list of the fit in progress and its loss scale (the solver's host callback
#: appends to the innermost): the solve itself is one module-level compiled function, so a fit
#: with the same shapes, model structure and settings reuses its compilation.
_HISTORY: list[tuple[list, float]] = []


def _record(loss):
    if _HISTORY:
        history, scale2 = _HISTORY[-1]
        history.append(float(loss) * scale2)  # the weighted MSE


def _unpack(y, static, lo, fit_shape, shape0):
    p, log_s = y
    s = lo + jnp.exp(log_s) if fit_shape else shape0
    return eqx.combine(p, static), s


def _residuals(y, args, static, kernel, lo, fit_shape):
    probs, rs, sw, (shape0, scale, sqrt_n) = args
    m, s = _unpack(y, static, lo, fit_shape, shape0)
    out = [((problem_image(p, m, kernel, s) - r) * (w * scale)).ravel()
           for p, r, w in zip(probs, rs, sw, strict=True)]
    res = jnp.concatenate(out) / sqrt_n
    jax.debug.callback(_record, jnp.sum(lax.stop_gradient(res) ** 2))
    return res


@eqx.filter_jit
def _solve(y0, args, static, *, kernel, lo, fit_shape, solver, rtol, atol, max_steps):
    fn = functools.partial(_residuals, static=static, kernel=kernel, lo=lo, fit_shape=fit_shape)
    if solver == "lm":
        return optx.least_squares(fn, optx.LevenbergMarquardt(rtol=rtol, atol=atol), y0, args,
                                  max_steps=max_steps, throw=False)

    def objective(y, args):
        res = fn(y, args)
        return jnp.sum(res * res)

    return optx.minimise(objective, optx.BFGS(rtol=rtol, atol=atol), y0, args,
                         max_steps=max_steps, throw=False)


def fit_radius(
    problems: Sequence[ConeProblem],
    references: Sequence[Float[Array, "H W 3"]],
    *,
    model,
    kernel: str = "gaussian",
    shape: float | None = None,
    fit_shape: bool = False,
    solver: str = "lm",
    rtol: float = 1e-5,
    atol: float = 1e-8,
    max_steps: int = 100,
    weights: Sequence[Float[Array, "H W"]] | None = None,
) -> FitResult:
    """Fit ``model``'s parameters (and the kernel ``shape`` with ``fit_shape``) so that the views
    of ``problems`` match ``references`` in MSE (per-pixel ``weights``, e.g.
    :func:`emitter_free_weights`); returns the fitted model and the statistics."""
    K = _check(problems, references, model, kernel, weights)
    if solver not in SOLVERS:
        raise ConfigError(f"fit_radius: solver is {solver!r}; expected one of {SOLVERS}")
    shape0 = float(K.shape if shape is None else shape)
    lo = _SHAPE_MIN.get(kernel, 0.0)
    if shape0 <= lo:
        raise ConfigError(f"fit_radius: kernel {kernel!r} needs shape > {lo}, got {shape0}")
    refs = [jnp.asarray(r, jnp.float32) for r in references]
    ws = [jnp.ones(r.shape[:2], jnp.float32) if weights is None else jnp.asarray(w, jnp.float32)
          for r, w in zip(refs, weights or refs, strict=True)]
    # residuals relative to the weighted RMS of all references: sum of squares ~ relative MSE
    n_total = sum(float(jnp.sum(w)) * 3 for w in ws)
    rms = math.sqrt(sum(float(jnp.sum(w[..., None] * r * r)) for r, w in zip(refs, ws, strict=True))
                    / max(n_total, 1e-30))
    scale = 1.0 / max(rms, 1e-12)
    sqrt_w = [jnp.sqrt(w)[..., None] for w in ws]
    params, static = eqx.partition(model, eqx.is_inexact_array)
    y0 = (params, jnp.log(jnp.asarray(shape0 - lo, jnp.float32)))
    consts = (jnp.asarray(shape0, jnp.float32), jnp.asarray(scale, jnp.float32),
              jnp.asarray(math.sqrt(max(n_total, 1.0)), jnp.float32))
    args = (tuple(problems), tuple(refs), tuple(sqrt_w), consts)
    history: list[float] = []
    _HISTORY.append((history, rms * rms))
    try:
        t0 = time.perf_counter()
        sol = _solve(y0, args, static, kernel=kernel, lo=lo, fit_shape=fit_shape, solver=solver,
                     rtol=rtol, atol=atol, max_steps=max_steps)
        jax.block_until_ready(sol.value)
        elapsed = time.perf_counter() - t0
    finally:
        _HISTORY.pop()
    fitted, s = _unpack(sol.value, static, lo, fit_shape, consts[0])
    initial = mse(problems, references, model, kernel, shape0, weights)
    at_edge = any(
        bool(np.any(r >= 0.99 * float(mp.gather_radius)))
        for p in problems
        for r, mp in zip(fitted.radii(p), p.maps, strict=True)
    )
    return FitResult(
        model=fitted,
        kernel=kernel,
        shape=float(s),
        solver=solver,
        initial_mse=initial,
        final_mse=mse(problems, references, fitted, kernel, float(s), weights),
        iterations=int(sol.stats["num_steps"]),
        converged=bool(sol.result == optx.RESULTS.successful),
        time_s=elapsed,
        at_gather_radius=at_edge,
        truncated_fraction=truncated_fraction(problems, fitted),
        history=history,
        support_directions=0 if problems[0].support is None else int(
            problems[0].support.shape[1]),
    )


#: Relative tolerance of :func:`truncated_fraction`'s test ``d_k < r^2`` (float32 rounding of
#: ``sqrt`` then square is a few 1e-7).
_TRUNC_RTOL = 1e-5


def truncated_fraction(problems: Sequence[ConeProblem], model) -> float:
    """Fraction of (sample, map) pairs whose neighbour list is full before the kernel's edge."""
    bad = tot = 0
    for p in problems:
        for r, mp in zip(model.radii(p), p.maps, strict=True):
            d_k = np.asarray(mp.dist2[:, -1], np.float64)
            r = np.minimum(np.asarray(r, np.float64), float(mp.gather_radius))
            # a radius capped at the k-th neighbour's distance (r = sqrt(d_k) in float32) can
            # square to a hair above d_k: not truncated (the kernel vanishes there)
            bad += int(np.sum(np.asarray(mp.overflow) & (d_k < r * r * (1.0 - _TRUNC_RTOL))))
            tot += int(np.sum(np.asarray(mp.count) > 0))
    return bad / max(tot, 1)


def model_for(name: str, num_maps: int, radius: float | Sequence[float], alpha: float = 0.0):
    """A radius model by name: ``global``, ``per_map`` or ``adaptive``, started at ``radius``,
    ``curvature`` started at its AMSE optimum or ``lepski`` at its plain selection."""
    r = np.broadcast_to(np.asarray(radius, np.float64), (num_maps,) if np.ndim(radius) else ())
    if name == "global":
        return GlobalRadius(jnp.log(jnp.asarray(float(np.mean(r)), jnp.float32)))
    r = np.broadcast_to(r, (num_maps,))
    if name == "per_map":
        return PerMapRadius(jnp.log(jnp.asarray(r, jnp.float32)))
    if name == "adaptive":
        return AdaptiveRadius(jnp.log(jnp.asarray(r, jnp.float32)), jnp.asarray(alpha, jnp.float32))
    if name == "curvature":  # the AMSE optimum (``radius`` is not used: it is relative to h)
        return CurvatureRadius.analytic(num_maps)
    if name == "lepski":  # the plain selection at Gamma = 2 (``radius`` is not used either)
        return LepskiRadius.initial(num_maps)
    raise ConfigError(f"radius model is {name!r}; expected 'global', 'per_map', 'adaptive', "
                      "'curvature' or 'lepski'")


# --------------------------------------------------------------------------------------------
# `jaxray fit CONFIG --out DIR`

_FIT_KEYS = ("scene", "width", "height", "photons", "spp", "k", "gather_radius", "kernel", "shape",
             "fit_shape", "model", "radius", "alpha", "maps", "direct", "solver", "max_steps",
             "reference", "views", "fresh_photon_seed", "max_depth",
             "support_directions")  # fmt: skip
_PHOTON_KEYS = ("num", "seed")
_REF_KEYS = ("spp", "seed")
_VIEW_KEYS = ("origin", "target", "up", "fov")


@dataclasses.dataclass(frozen=True)
class View:
    origin: tuple | None = None
    target: tuple | None = None
    up: tuple = (0.0, 1.0, 0.0)
    fov: float | None = None


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """A radius fit: the scene, the photon set, the views fitted and held out, the model."""

    scene: str
    width: int = 32
    height: int = 32
    num_photons: int = 20000
    photon_seed: int = 1
    fresh_photon_seed: int = 2
    max_depth: int = 6
    spp: int = 4
    k: int = 96
    gather_radius: float = 0.0
    kernel: str = "gaussian"
    shape: float | None = None
    fit_shape: bool = False
    model: str = "global"
    radius: tuple = ()
    alpha: float = 0.0
    maps: str = "single"
    direct: bool = False
    solver: str = "lm"
    max_steps: int = 60
    reference_spp: int = 256
    reference_seed: int = 11
    #: Directions of the boundary correction (0: off).
    support_directions: int = 0
    train: tuple = (View(),)
    held_out: tuple = ()


def load_fit_config(path) -> FitConfig:
    """Parse a fit config file; errors name the file, line and field."""
    from pathlib import Path

    from ..scene.yaml_format import (
        _At,
        _bool,
        _check_keys,
        _choice,
        _int,
        _mapping,
        _num,
        _str,
        _vec3,
        read_yaml,
    )
    from .estimate import MAP_LAYOUTS
    from .kernels import KERNELS

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: fit config does not exist")
    try:
        doc = read_yaml(path)
    except JaxrayError as e:
        raise ConfigError(str(e)) from None
    at = _At(str(path))
    try:
        d = _mapping(doc, at, "a fit config mapping (scene: ..., views: ...)")
        _check_keys(d, _FIT_KEYS, at, required=("scene",))
        kw: dict = {"scene": _str(d["scene"], at.key(d, "scene"))}
        for name in ("width", "height", "spp", "k", "max_steps", "max_depth", "fresh_photon_seed",
                     "support_directions"):
            if name in d:
                kw[name] = _int(d[name], at.key(d, name),
                                lo=0 if name in ("fresh_photon_seed", "support_directions") else 1)
        for name in ("gather_radius", "alpha"):
            if name in d:
                kw[name] = _num(d[name], at.key(d, name), lo=0 if name == "gather_radius" else None)
        if "shape" in d:
            kw["shape"] = _num(d["shape"], at.key(d, "shape"), lo=0, lo_open=True)
        for name in ("fit_shape", "direct"):
            if name in d:
                kw[name] = _bool(d[name], at.key(d, name))
        if "kernel" in d:
            kw["kernel"] = _choice(d["kernel"], tuple(sorted(KERNELS)), at.key(d, "kernel"))
        if "model" in d:
            kw["model"] = _choice(d["model"], ("global", "per_map", "adaptive", "curvature",
                                               "lepski"), at.key(d, "model"))
        if "maps" in d:
            kw["maps"] = _choice(d["maps"], MAP_LAYOUTS, at.key(d, "maps"))
        if "solver" in d:
            kw["solver"] = _choice(d["solver"], SOLVERS, at.key(d, "solver"))
        if "radius" in d:
            v = d["radius"]
            vals = v if isinstance(v, list) else [v]
            ra = at.key(d, "radius")
            kw["radius"] = tuple(_num(x, ra.index(v, i) if isinstance(v, list) else ra, lo=0,
                                      lo_open=True) for i, x in enumerate(vals))
        if "photons" in d:
            pa = at.key(d, "photons")
            p = _mapping(d["photons"], pa)
            _check_keys(p, _PHOTON_KEYS, pa)
            if "num" in p:
                kw["num_photons"] = _int(p["num"], pa.key(p, "num"), lo=1)
            if "seed" in p:
                kw["photon_seed"] = _int(p["seed"], pa.key(p, "seed"), lo=0)
        if "reference" in d:
            ra = at.key(d, "reference")
            r = _mapping(d["reference"], ra)
            _check_keys(r, _REF_KEYS, ra)
            if "spp" in r:
                kw["reference_spp"] = _int(r["spp"], ra.key(r, "spp"), lo=1)
            if "seed" in r:
                kw["reference_seed"] = _int(r["seed"], ra.key(r, "seed"), lo=0)
        if "views" in d:
            va = at.key(d, "views")
            v = _mapping(d["views"], va)
            _check_keys(v, ("train", "held_out"), va, required=("train",))
            for split in ("train", "held_out"):
                if split not in v:
                    continue
                sa = va.key(v, split)
                items = v[split]
                if not isinstance(items, list) or (split == "train" and not items):
                    raise sa.error(f"expected a list of views, got {items!r}")
                views = []
                for i, item in enumerate(items):
                    ia = sa.index(items, i)
                    m = _mapping(item, ia, "a view {origin: [x, y, z], target: [x, y, z]}")
                    _check_keys(m, _VIEW_KEYS, ia, required=("origin", "target"))
                    views.append(View(
                        origin=_vec3(m["origin"], ia.key(m, "origin")),
                        target=_vec3(m["target"], ia.key(m, "target")),
                        up=_vec3(m.get("up", [0, 1, 0]), ia.key(m, "up")),
                        fov=_num(m["fov"], ia.key(m, "fov"), lo=0, hi=180, lo_open=True,
                                 hi_open=True) if "fov" in m else None,
                    ))
                kw[split] = tuple(views)
    except JaxrayError as e:
        raise ConfigError(str(e)) from None
    n_maps = 1 if kw.get("maps", "single") == "single" else 2
    if len(kw.get("radius", ())) not in (0, 1, n_maps):
        raise ConfigError(f"{path}: radius has {len(kw['radius'])} values; expected 1 or {n_maps}")
    return FitConfig(**kw)


def _view_scene(scene, view: View, cfg: FitConfig):
    from ..scene.shapes import lookat

    cam = dataclasses.replace(scene.camera, width=cfg.width, height=cfg.height)
    if view.origin is not None:
        cam = dataclasses.replace(cam, to_world=lookat(view.origin, view.target, view.up))
    if view.fov is not None:
        cam = dataclasses.replace(cam, fov=view.fov)
    return scene.replace(camera=cam).validate()


def run_fit_config(cfg: FitConfig, out, *, source: str = "<config>") -> dict:
    """Fit, evaluate on the held-out views and on a fresh photon set, write ``out/fit.json`` (a
    valid ``radius_file`` for ``integrator: cone``) and the fitted training view's image."""
    from pathlib import Path

    from ..io import write_image, write_json
    from ..photons.maps import scene_diagonal
    from ..photons.tracing import trace_photons
    from ..render import render
    from ..scene import load_scene
    from ..scene.arrays import scene_arrays
    from ..scene.description import IntegratorSettings
    from .estimate import view_problem

    out = Path(out)
    base = load_scene(cfg.scene)
    n_maps = 1 if cfg.maps == "single" else 2
    scenes = {"train": [_view_scene(base, v, cfg) for v in cfg.train],
              "held_out": [_view_scene(base, v, cfg) for v in cfg.held_out]}
    arrays = {k: [scene_arrays(s)[0] for s in v] for k, v in scenes.items()}
    a0 = arrays["train"][0]
    bsphere = 0.5 * float(scene_diagonal(a0))
    heur = [0.05 * bsphere] if n_maps == 1 else [0.0125 * bsphere, 0.05 * bsphere]
    r0 = list(cfg.radius) if cfg.radius else heur
    r0 = r0 * n_maps if len(r0) == 1 else r0
    R = cfg.gather_radius or 3.0 * max(r0)
    refs = {k: [render(s, spp=cfg.reference_spp, seed=cfg.reference_seed, integrator="path",
                       progress=False).image for s in v] for k, v in scenes.items()}
    emitted = {k: [render(s.replace(integrator=IntegratorSettings(type="path", max_depth=1)),
                          spp=cfg.reference_spp, seed=cfg.reference_seed, progress=False).image
                   for s in v] for k, v in scenes.items()}
    trace = jax.jit(lambda a, key: trace_photons(a, key=key, num_photons=cfg.num_photons,
                                                 max_depth=cfg.max_depth))
    t0 = time.perf_counter()
    photons = trace(a0, jax.random.key(cfg.photon_seed))
    fresh = trace(a0, jax.random.key(cfg.fresh_photon_seed))
    model = model_for(cfg.model, n_maps, r0, cfg.alpha)
    regathers = 0
    k = cfg.k
    rounds = []
    while True:
        problem = jax.jit(lambda a, ph, key, R, k=k: view_problem(
            a, ph, key=key, spp=cfg.spp, max_depth=cfg.max_depth, gather_radius=(R,) * n_maps,
            k=k, layout=cfg.maps, direct=cfg.direct, support_directions=cfg.support_directions))
        probs = {s: [problem(a, photons, jax.random.key(100 + i), R) for i, a in enumerate(v)]
                 for s, v in arrays.items()}
        weights = {k: [emitter_free_weights(p, e) for p, e in zip(v, emitted[k], strict=True)]
                   for k, v in probs.items()}
        res = fit_radius(probs["train"], refs["train"], model=model, kernel=cfg.kernel,
                         shape=cfg.shape, fit_shape=cfg.fit_shape, solver=cfg.solver,
                         max_steps=cfg.max_steps, weights=weights["train"])
        rounds.append(res.to_json())
        if regathers >= 4 or not (res.at_gather_radius or res.truncated_fraction > 0.01):
            break
        if res.at_gather_radius:
            R = 2.0 * R
        else:
            k = 2 * k
        model, regathers = res.model, regathers + 1
    total_s = time.perf_counter() - t0
    shape = res.shape
    heuristic = model_for("per_map" if n_maps == 2 else "global", n_maps, heur)
    k0 = get_kernel(cfg.kernel).shape if cfg.shape is None else cfg.shape
    probs_fresh = {s: [problem(a, fresh, jax.random.key(200 + i), R) for i, a in enumerate(v)]
                   for s, v in arrays.items()}
    evals = {}
    for split in ("train", "held_out"):
        for photon_set, ps in (("same_photons", probs), ("fresh_photons", probs_fresh)):
            if not ps[split]:
                continue
            w = [emitter_free_weights(p, e) for p, e in zip(ps[split], emitted[split], strict=True)]
            evals[f"{split}/{photon_set}"] = {
                "heuristic_mse": mse(ps[split], refs[split], heuristic, cfg.kernel, k0, w),
                "fitted_mse": mse(ps[split], refs[split], res.model, cfg.kernel, shape, w),
            }
    overflow = float(np.mean([float(jnp.mean(mp.overflow)) for p in probs["train"]
                              for mp in p.maps]))
    # the first round's starting MSE: the heuristic (or configured) radius
    report = dict(res.to_json(), initial_mse=rounds[0]["initial_mse"], rounds=rounds,
                  evaluation=evals, gather_radius=R, k=k, regathers=regathers,
                  heuristic_radius=heur, neighbour_overflow_fraction=overflow,
                  photons_stored=int(photons.valid.sum()), photon_overflow=bool(photons.overflow),
                  total_time_s=total_s, config=dataclasses.asdict(cfg), source=source)
    img = images(probs["train"][:1], res.model, cfg.kernel, shape)[0]
    write_image(out / "fitted_train0.exr", img)
    write_image(out / "reference_train0.exr", refs["train"][0])
    write_json(out / "fit.json", report)
    return report
