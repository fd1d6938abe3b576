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
import math
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .._errors import ConfigError
from .estimate import AdaptiveRadius, ConeProblem, GlobalRadius, PerMapRadius, problem_image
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

    def params(self) -> dict:
        return dict(self.model.describe(), kernel=self.kernel, shape=self.shape)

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
        }


def images(problems: Sequence[ConeProblem], model, kernel: str, shape) -> list[np.ndarray]:
    """The views' images for a radius model (host arrays)."""
    f = eqx.filter_jit(problem_image)
    return [np.asarray(f(p, model, kernel, jnp.asarray(shape, jnp.float32))) for p in problems]


def mse(problems: Sequence[ConeProblem], references, model, kernel: str, shape) -> float:
    """Mean square error over all pixels and channels of the views."""
    errs = [
        np.mean((img.astype(np.float64) - np.asarray(ref, np.float64)) ** 2)
        for img, ref in zip(images(problems, model, kernel, shape), references, strict=True)
    ]
    sizes = [np.asarray(ref).size for ref in references]
    return float(np.average(errs, weights=sizes))


def _check(problems, references, model, kernel):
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
    for i, (p, ref) in enumerate(zip(problems, references, strict=True)):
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
) -> FitResult:
    """Fit ``model``'s parameters (and the kernel ``shape`` with ``fit_shape``) so that the views
    of ``problems`` match ``references`` in MSE; returns the fitted model and the statistics."""
    K = _check(problems, references, model, kernel)
    if solver not in SOLVERS:
        raise ConfigError(f"fit_radius: solver is {solver!r}; expected one of {SOLVERS}")
    shape0 = float(K.shape if shape is None else shape)
    lo = _SHAPE_MIN.get(kernel, 0.0)
    if shape0 <= lo:
        raise ConfigError(f"fit_radius: kernel {kernel!r} needs shape > {lo}, got {shape0}")
    refs = [jnp.asarray(r, jnp.float32) for r in references]
    scale = [1.0 / max(float(jnp.sqrt(jnp.mean(r * r))), 1e-12) for r in refs]
    n_total = sum(r.size for r in refs)
    params, static = eqx.partition(model, eqx.is_inexact_array)
    y0 = (params, jnp.log(jnp.asarray(shape0 - lo, jnp.float32)))

    def unpack(y):
        p, log_s = y
        s = lo + jnp.exp(log_s) if fit_shape else jnp.asarray(shape0, jnp.float32)
        return eqx.combine(p, static), s

    def residuals(y, args):
        probs, rs = args
        m, s = unpack(y)
        out = []
        for p, r, c in zip(probs, rs, scale, strict=True):
            out.append(((problem_image(p, m, kernel, s) - r) * c).ravel())
        return jnp.concatenate(out) / math.sqrt(n_total)

    def objective(y, args):
        res = residuals(y, args)
        return jnp.sum(res * res)

    args = (tuple(problems), tuple(refs))
    if solver == "lm":
        solve = eqx.filter_jit(
            lambda y0, args: optx.least_squares(
                residuals, optx.LevenbergMarquardt(rtol=rtol, atol=atol), y0, args,
                max_steps=max_steps, throw=False,
            )
        )
    else:
        solve = eqx.filter_jit(
            lambda y0, args: optx.minimise(
                objective, optx.BFGS(rtol=rtol, atol=atol), y0, args,
                max_steps=max_steps, throw=False,
            )
        )
    initial = mse(problems, references, model, kernel, shape0)
    t0 = time.perf_counter()
    sol = solve(y0, args)
    jax.block_until_ready(sol.value)
    elapsed = time.perf_counter() - t0
    fitted, s = unpack(sol.value)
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
        final_mse=mse(problems, references, fitted, kernel, float(s)),
        iterations=int(sol.stats["num_steps"]),
        converged=bool(sol.result == optx.RESULTS.successful),
        time_s=elapsed,
        at_gather_radius=at_edge,
    )


def model_for(name: str, num_maps: int, radius: float | Sequence[float], alpha: float = 0.0):
    """A radius model by name: ``global``, ``per_map`` or ``adaptive``, started at ``radius``."""
    r = np.broadcast_to(np.asarray(radius, np.float64), (num_maps,) if np.ndim(radius) else ())
    if name == "global":
        return GlobalRadius(jnp.log(jnp.asarray(float(np.mean(r)), jnp.float32)))
    r = np.broadcast_to(r, (num_maps,))
    if name == "per_map":
        return PerMapRadius(jnp.log(jnp.asarray(r, jnp.float32)))
    if name == "adaptive":
        return AdaptiveRadius(jnp.log(jnp.asarray(r, jnp.float32)), jnp.asarray(alpha, jnp.float32))
    raise ConfigError(f"radius model is {name!r}; expected 'global', 'per_map' or 'adaptive'")
