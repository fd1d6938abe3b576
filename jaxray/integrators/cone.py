"""``integrator: cone``: photon mapping with the Gaussian cone estimator (``jaxray.cones``).

Every pass traces a fresh photon set (``num_photons`` paths, ``max_depth`` surface hits each),
follows each camera sample through specular chains to its first non-delta surface and estimates
the radiance there from the photons' neighbour lists with a normalised kernel
(:mod:`jaxray.cones.kernels`) and the back-face term; passes average independent photon sets.

``direct: false`` (default) visualises the photon maps directly, direct light included (the
estimator the radius fit is about); ``direct: true`` computes direct light by shadow rays and
leaves only photons that scattered at least once in the maps (Jensen's split without the final
gather). ``maps: caustic_global`` splits the photons into a caustic map (L S+ D) and a global map,
each with its own radius.

The radius: ``radius`` (one number, or one per map), ``radius_model`` (``global``, ``per_map``,
``adaptive`` with ``alpha``, ``curvature``, ``lepski`` or ``covariate``), or ``radius_file``,
the ``fit.json`` that ``jaxray fit`` wrote (its kernel and shape are used too; also a fit
result of the study ``experiments/cone_fit.py`` or of ``jaxray.cones.fit.fit_radius``'s
``to_json()``, whose ``params`` are the same). Without any, Jensen's / Mitsuba 0.6's defaults:
5 % (global) and
1.25 % (caustic) of the scene's bounding-sphere radius. Rendering sums over *every* photon within
the radius (``jaxray.photons.grid.accumulate``; only fits need bounded neighbour lists). The
adaptive model's pilot density counts the photons within ``gather_radius`` (default twice the
base radius), to which its radii are clipped. The curvature model
(:class:`jaxray.cones.estimate.CurvatureRadius`; without a ``radius_file`` at its analytic AMSE
constants, ``radius`` then being its factor ``exp(theta)``) takes its pilot from the ``pilot_k``
(default 256) nearest photons within ``gather_radius`` (default 30 % of the bounding-sphere
radius, the radius study's), as a fit does; so does the Lepski model
(:class:`jaxray.cones.estimate.LepskiRadius`; without a ``radius_file`` its plain selection at
``Gamma = 2``) and the covariate model (:class:`jaxray.cones.estimate.CovariateRadius`; only
from a ``radius_file`` (the study's or ``fit_radius``'s: ``jaxray fit`` does not fit it), whose
params hold its covariates' standardisation and weights, and
the ``num_photons``, ``k`` and ``gather_radius`` it was fitted at: its weights hold only there
(``log_density`` scales with the photon count). Where the config leaves ``num_photons``,
``pilot_k`` or ``gather_radius`` unset the fit's are used; a set value that differs is a
``SceneError`` naming the file, the field and both values).
``support_directions: 16`` turns on the boundary
correction (each estimate divided by the kernel's mass on the surface around the point, from the
surface's edges in that many directions; a ``radius_file`` fitted with it turns it on).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from .._errors import SceneError
from ..cones.estimate import (
    CURVATURE_FLOOR,
    LEPSKI_STEPS,
    MAP_LAYOUTS,
    AdaptiveRadius,
    CurvatureRadius,
    LepskiRadius,
    camera_points,
    fixed_radius_estimate,
    gather_map,
    map_members,
    support_distances,
)
from ..cones.estimate import radius_model as radius_model_from_spec
from ..cones.kernels import KERNELS, support_fraction
from ..photons.maps import scene_diagonal
from ..photons.tracing import trace_photons
from ..scene.arrays import SceneArrays

#: Relative radii of the heuristic defaults (fractions of the bounding-sphere radius).
HEURISTIC_GLOBAL = 0.05
HEURISTIC_CAUSTIC = 0.0125
RADIUS_MODELS = ("global", "per_map", "adaptive", "curvature", "lepski", "covariate")
#: The curvature and Lepski models' default gather radius (fraction of the bounding-sphere
#: radius).
CURVATURE_GATHER = 0.3


def _floats(value, what: str) -> tuple[float, ...]:
    vals = value if isinstance(value, (list, tuple)) else (value,)
    try:
        out = tuple(float(v) for v in vals)
    except (TypeError, ValueError):
        raise ValueError(f"{what} is {value!r}; expected a number or a list of numbers") from None
    if not all(v >= 0 for v in out):
        raise ValueError(f"{what} is {value!r}; expected radii >= 0")
    return out


def _fit_setting(path: str, spec: dict, field: str, key: str, given):
    """The covariate fit's recorded ``params[key]`` for the setting ``field``: the value to use
    when ``given`` is None (unset), else ``given``, which must equal it (its weights hold only
    at the fit's photon count, list length and gather radius)."""
    rec = spec.get(key)
    if not isinstance(rec, (int, float)) or isinstance(rec, bool) or rec <= 0:
        raise SceneError(
            f"{path}: params.{key} is {rec!r}; a covariate fit must record the {field} it was "
            "fitted at (CovariateRadius.initial records k and gather_radius, and num_photons "
            "if given)")
    if given is None:
        return float(rec) if key == "gather_radius" else int(rec)
    if not math.isclose(float(given), float(rec), rel_tol=1e-6):
        raise SceneError(
            f"{path}: {field} is {given!r} but the covariate fit's params.{key} is {rec!r}; its "
            f"weights hold only at the fit's settings (leave {field} unset to use the fit's)")
    return given


class ConeIntegrator(eqx.Module):
    max_depth: int = eqx.field(static=True)
    rr_depth: int = eqx.field(static=True)
    num_photons: int = eqx.field(static=True)
    kernel: str = eqx.field(static=True)
    shape: float = eqx.field(static=True)
    #: Radii (one, or one per map); 0 = the heuristic default.
    radius: tuple = eqx.field(static=True)
    radius_model: str = eqx.field(static=True)
    alpha: float = eqx.field(static=True)
    radius_file: str = eqx.field(static=True)
    gather_radius: float = eqx.field(static=True)
    maps: str = eqx.field(static=True)
    direct: bool = eqx.field(static=True)
    cos_min: float = eqx.field(static=True)
    #: Directions of the boundary correction (0: off): estimates are divided by the kernel's
    #: mass on the surface (``jaxray.cones.estimate.support_distances``).
    support_directions: int = eqx.field(static=True)
    #: The curvature model's (variance_power, curvature_power, floor, edge_power, pilot_shape).
    curvature: tuple = eqx.field(static=True)
    #: The Lepski model's (gamma, power, edge_power, steps, tau, pilot_shape).
    lepski: tuple = eqx.field(static=True)
    #: The covariate model's fitted params (``radius_file``'s, as sorted JSON; "" otherwise).
    covariate: str = eqx.field(static=True)
    pilot_k: int = eqx.field(static=True)

    def __init__(
        self,
        max_depth: int = 6,
        rr_depth: int = 3,
        num_photons: int | None = None,
        kernel: str = "gaussian",
        shape: float | None = None,
        radius=0.0,
        radius_model: str = "",
        alpha: float = 0.0,
        radius_file: str = "",
        gather_radius: float = 0.0,
        maps: str = "single",
        direct: bool = False,
        cos_min: float = 0.8,
        support_directions: int = 0,
        pilot_k: int | None = None,
    ):
        curv = (1 / 6, 1 / 6, CURVATURE_FLOOR, 0.0, 4.0)
        lep = (2.0, 1.0, 0.0, LEPSKI_STEPS, 0.25, 4.0)
        cov = ""
        self.radius_file = str(radius_file)
        if self.radius_file:
            spec = self._read_fit(self.radius_file)
            kernel = spec.get("kernel", kernel)
            shape = spec.get("shape", shape)
            support_directions = spec.get("support_directions", support_directions)
            radius_model = spec["model"]
            radius = spec["radius"]
            alpha = spec.get("alpha", 0.0)
            if radius_model == "curvature":
                try:
                    curv = tuple(float(spec.get(k, d)) for k, d in (
                        ("variance_power", None), ("curvature_power", None), ("floor", None),
                        ("edge_power", 0.0), ("pilot_shape", 4.0)))
                except (KeyError, TypeError, ValueError) as e:
                    raise SceneError(f"{radius_file}: curvature model params: {e}") from None
            if radius_model == "lepski":
                try:
                    lep = tuple(float(spec.get(k, d)) for k, d in (
                        ("gamma", None), ("power", None), ("edge_power", 0.0),
                        ("steps", LEPSKI_STEPS), ("tau", 0.25), ("pilot_shape", 4.0)))
                    lep = (*lep[:3], int(lep[3]), *lep[4:])
                except (KeyError, TypeError, ValueError) as e:
                    raise SceneError(f"{radius_file}: lepski model params: {e}") from None
            if radius_model == "covariate":
                try:  # with the file's own map count (one radius per map)
                    radius_model_from_spec(spec, len(_floats(spec["radius"], "radius")))
                except ValueError as e:
                    raise SceneError(f"{radius_file}: covariate model params: {e}") from None
                cov = json.dumps({k: spec[k] for k in ("names", "weights", "mu", "sd")}
                                 | {"pilot_shape": spec.get("pilot_shape", 4.0)}, sort_keys=True)
                num_photons, pilot_k, gather_radius = (
                    _fit_setting(radius_file, spec, field, key, given) for field, key, given in (
                        ("num_photons", "num_photons", num_photons), ("pilot_k", "k", pilot_k),
                        ("gather_radius", "gather_radius", gather_radius or None)))
        num_photons = 100_000 if num_photons is None else num_photons
        pilot_k = 256 if pilot_k is None else pilot_k
        if kernel not in KERNELS:
            raise ValueError(f"kernel is {kernel!r}; expected one of {sorted(KERNELS)}")
        if maps not in MAP_LAYOUTS:
            raise ValueError(f"maps is {maps!r}; expected one of {MAP_LAYOUTS}")
        n_maps = 1 if maps == "single" else 2
        self.radius = _floats(radius, "radius")
        if len(self.radius) not in (1, n_maps):
            raise ValueError(f"radius has {len(self.radius)} values; maps {maps!r} has {n_maps}")
        model = radius_model or ("global" if n_maps == 1 else "per_map")
        if model not in RADIUS_MODELS:
            raise ValueError(f"radius_model is {model!r}; expected one of {RADIUS_MODELS}")
        for name, v, lo in (("max_depth", max_depth, 1), ("num_photons", num_photons, 1),
                            ("rr_depth", rr_depth, 1), ("support_directions", support_directions, 0),
                            ("pilot_k", pilot_k, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} is {v!r}; expected an integer >= {lo}")
        self.max_depth, self.rr_depth, self.num_photons = max_depth, rr_depth, num_photons
        self.kernel = kernel
        self.shape = float(KERNELS[kernel].shape if shape is None else shape)
        self.radius_model = model
        self.alpha = float(alpha)
        self.gather_radius = float(gather_radius)
        self.maps = maps
        self.direct = bool(direct)
        self.cos_min = float(cos_min)
        self.support_directions = support_directions
        self.curvature = curv
        self.lepski = lep
        if model == "covariate" and not cov:
            raise ValueError(
                "radius_model covariate needs a radius_file (its fitted params: a fit result of "
                "experiments/cone_fit.py or of fit_radius(..., model=CovariateRadius.initial(...))"
                ".to_json(); `jaxray fit` does not fit this model)")
        self.covariate = cov
        self.pilot_k = pilot_k

    @staticmethod
    def _read_fit(path: str) -> dict:
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise SceneError(f"{p}: radius_file does not exist") from None
        except (OSError, ValueError) as e:
            raise SceneError(f"{p}: radius_file is not a readable JSON fit result ({e})") from None
        params = data.get("params") if isinstance(data, dict) else None
        if not isinstance(params, dict) or "model" not in params or "radius" not in params:
            raise SceneError(
                f"{p}: radius_file has no params.model / params.radius; expected the fit.json "
                "written by `jaxray fit`"
            )
        return params

    def _n_maps(self) -> int:
        return 1 if self.maps == "single" else 2

    def radii(self, scene: SceneArrays) -> jax.Array:
        """Base radius per map (traced): the configured ones, heuristic defaults where 0."""
        bsphere = 0.5 * scene_diagonal(scene)
        heur = ([HEURISTIC_GLOBAL] * self._n_maps() if self.radius_model == "global"
                else [HEURISTIC_CAUSTIC, HEURISTIC_GLOBAL][-self._n_maps():])
        given = self.radius if len(self.radius) == self._n_maps() else self.radius * self._n_maps()
        return jnp.stack([jnp.where(g > 0, g, h * bsphere) for g, h in zip(given, heur, strict=True)])

    def pilot_model(self, dtype=jnp.float32):
        """The curvature, Lepski or covariate model the passes render with (one radius per
        map: the configured or fitted factors ``exp(theta_m)``)."""
        n = self._n_maps()
        default = 2.0 ** (-1 / 6) if self.radius_model == "curvature" else 1.0
        theta = jnp.log(jnp.asarray([g if g > 0 else default for g in (
            self.radius if len(self.radius) == n else self.radius * n)], dtype))
        if self.radius_model == "curvature":
            vpow, cpow, floor, epow, pilot_shape = self.curvature
            return CurvatureRadius(theta, jnp.asarray(vpow, dtype), jnp.asarray(cpow, dtype),
                                   jnp.log(jnp.asarray(floor, dtype)), jnp.asarray(epow, dtype),
                                   pilot_shape=pilot_shape)
        if self.radius_model == "covariate":
            model = radius_model_from_spec(
                dict(json.loads(self.covariate), model="covariate", radius=1.0), n)
            return eqx.tree_at(lambda m: m.log_radius, model, theta)
        if self.radius_model == "lepski":
            gamma, power, epow, steps, tau, pilot_shape = self.lepski
            return LepskiRadius(theta, jnp.log(jnp.asarray(gamma, dtype)),
                                jnp.asarray(power, dtype), jnp.asarray(epow, dtype),
                                steps=steps, tau=tau, pilot_shape=pilot_shape)
        raise ValueError(f"radius_model {self.radius_model!r} has no pilot model")

    def render_pass(self, scene: SceneArrays, key, spp: int):
        k_photons, k_view = jax.random.split(key)
        photons = trace_photons(scene, key=k_photons, num_photons=self.num_photons,
                                max_depth=self.max_depth, rr_depth=self.rr_depth)
        r = self.radii(scene)
        n = self._n_maps()
        if self.radius_model == "global":
            r = jnp.broadcast_to(r[0], (n,))
        vp = camera_points(scene, key=k_view, spp=spp, max_depth=self.max_depth,
                           direct=self.direct)
        q = vp.position.shape[0]
        radiance = vp.radiance
        members = map_members(photons, self.maps, self.direct)
        rqs = []
        support = None
        pilot = self.radius_model in ("curvature", "lepski", "covariate")
        if pilot:
            R = (jnp.asarray(self.gather_radius, r.dtype) if self.gather_radius > 0
                 else CURVATURE_GATHER * 0.5 * scene_diagonal(scene))
            if self.support_directions > 0:  # the pilot is boundary corrected too (as in a fit)
                support = support_distances(scene, vp, R, directions=self.support_directions,
                                            cos_min=self.cos_min)
            model = self.pilot_model(r.dtype)
        for i, member in enumerate(members):
            if pilot:
                mp = gather_map(scene, vp, photons, member, gather_radius=R, k=self.pilot_k,
                                cos_min=self.cos_min)
                rqs.append(jnp.minimum(model.radius_from_gather(i, mp, support), R))
            elif self.radius_model == "adaptive":
                R = jnp.maximum(self.gather_radius, r[i]) if self.gather_radius > 0 else 2.0 * r[i]
                cnt = fixed_radius_estimate(scene, vp, photons, member, jnp.full((q,), R),
                                            kernel=self.kernel, shape=self.shape,
                                            cos_min=self.cos_min, weighted=False)[:, 0]
                model = AdaptiveRadius(jnp.log(r), jnp.asarray(self.alpha, r.dtype))
                rqs.append(jnp.minimum(model.radius_from_density(i, cnt / (jnp.pi * R * R)), R))
            else:
                rqs.append(jnp.full((q,), r[i]))
        if self.support_directions > 0 and support is None:
            support = support_distances(scene, vp, jnp.max(jnp.stack(rqs)),
                                        directions=self.support_directions, cos_min=self.cos_min)
        for member, rq in zip(members, rqs, strict=True):
            est = fixed_radius_estimate(scene, vp, photons, member, rq, kernel=self.kernel,
                                        shape=self.shape, cos_min=self.cos_min)
            if self.support_directions > 0:
                est = est / support_fraction(KERNELS[self.kernel], support, rq,
                                             jnp.asarray(self.shape, rq.dtype))[:, None]
            radiance = radiance + est
        img = jnp.mean(radiance.reshape(scene.camera.height, scene.camera.width, spp, 3), axis=2)
        img = img * spp
        bad = ~jnp.isfinite(img)
        return jnp.where(bad, 0.0, img), jnp.sum(jnp.any(bad, axis=-1))
