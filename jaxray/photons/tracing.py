"""Photon tracing from the scene's lights (wavefront: every photon path advances one bounce per
iteration with one batched closest-hit query).

Emission: a light is picked in proportion to its power (the scene's ``light_cdf``: ``pi A L`` for a
one-sided diffuse emitter face, ``4 pi I`` for a point light, the cone's integral for a spot
light); an area light emits from a uniform point of the face into the cosine-weighted front
hemisphere, a point light uniformly over the sphere, a spot light uniformly in its cutoff cone
weighted by the falloff (``jaxray.emitters.point``). Every photon path starts with flux
``Phi_light / (pick probability * num_photons)``, so the stored powers are already normalised by
the number of emitted paths.

Scattering: the scene's BSDFs in importance (adjoint) transport mode (refraction does not scale
flux by ``1/eta^2``), sampled at every bounce. Russian roulette (from bounce ``rr_depth``) keeps a
photon with probability ``min(1, lum(beta') / lum(beta))`` and rescales it, so surviving photons
keep roughly their power (pbrt's photon roulette). Photons are stored at every hit of a surface
whose sampled lobe is not a delta (never on mirrors or smooth glass); the caustic flag marks paths
L S+ D (at least one scattering, all of them delta).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, PRNGKeyArray

from ..accel import intersect
from ..emitters import point as point_light
from ..geometry.frame import coordinate_system, offset_origin, to_local, to_world, vertex_extent
from ..geometry.sampling import square_to_cosine_hemisphere, square_to_triangle
from ..integrators.path import _bsdf, _dispatch
from ..scene.arrays import SceneArrays
from .maps import DELTA_BSDFS
from .record import Photons

#: Which photons ``trace_photons`` stores: every non-delta hit, or only caustic (L S+ D) ones.
STORE_KINDS = ("all", "caustic")
_LUMA = (0.2126, 0.7152, 0.0722)


def _uniforms(key, index, stream, dims):
    def one(i):
        return jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, i), stream), (dims,))

    return jax.vmap(one)(index)


def _luminance(c):
    return c @ jnp.asarray(_LUMA, c.dtype)


def importance_mode(scene: SceneArrays) -> SceneArrays:
    """``scene`` with every BSDF that has a transport mode switched to importance (light paths)."""
    tables = tuple(
        eqx.tree_at(lambda b: b.importance, t, jnp.ones_like(t.importance))
        if hasattr(t, "importance")
        else t
        for t in scene.bsdf_tables
    )
    return eqx.tree_at(lambda s: s.bsdf_tables, scene, tables)


def specular_bounds(scene: SceneArrays) -> tuple[Float[Array, " 3"], Float[Array, ""]]:
    """Centre and radius of a sphere around every triangle with a delta (specular) material, the
    target of guided emission; radius 0 when the scene has none."""
    delta_kind = jnp.asarray([isinstance(t, DELTA_BSDFS) for t in scene.bsdf_tables])
    is_delta = delta_kind[scene.mat_kind[scene.tri_material]]
    p = scene.tri_p.reshape(-1, 3)
    mask = jnp.repeat(is_delta, 3)[:, None]
    big = jnp.asarray(jnp.finfo(p.dtype).max, p.dtype)
    lo = jnp.min(jnp.where(mask, p, big), axis=0)
    hi = jnp.max(jnp.where(mask, p, -big), axis=0)
    any_delta = jnp.any(is_delta)
    centre = jnp.where(any_delta, 0.5 * (lo + hi), 0.0)
    radius = jnp.where(any_delta, 0.5 * jnp.linalg.norm(jnp.where(any_delta, hi - lo, 0.0)), 0.0)
    return centre, radius


def _cone(y, centre, radius):
    """Axis, cos(theta_max) and 1 - cos(theta_max) of the cone from ``y`` around the sphere
    (``ok`` false when ``y`` is inside it or the sphere is empty)."""
    w = centre - y
    dist2 = jnp.sum(w * w)
    ok = (radius > 0) & (dist2 > radius * radius)
    safe = jnp.where(ok, dist2, 1.0)
    w = jnp.where(ok, w, jnp.array([0.0, 0.0, 1.0], y.dtype)) / jnp.sqrt(jnp.where(ok, dist2, 1.0))
    sin2 = jnp.where(ok, radius * radius / safe, 0.5)
    cos_max = jnp.sqrt(1.0 - sin2)
    return w, cos_max, sin2 / (1.0 + cos_max), ok


def _sample_cone(w, cos_max, one_minus, u):
    cos_t = 1.0 - u[0] * one_minus
    sin_t = jnp.sqrt(jnp.maximum(1.0 - cos_t * cos_t, 0.0))
    phi = 2.0 * jnp.pi * u[1]
    s, t = coordinate_system(w)
    return to_world(jnp.stack([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t]), s, t, w)


def _guided(d_default, y, u, guide, target, base_pdf):
    """One-sample mixture: with probability ``guide`` a direction uniform in the cone from ``y``
    around the ``target`` sphere, else ``d_default`` (drawn from ``base_pdf``). Returns the
    direction and its mixture pdf (the estimator divides by it, so the photons stay unbiased)."""
    centre, radius = target
    w, cos_max, one_minus, ok = _cone(y, centre, radius)
    q = jnp.where(ok, guide, 0.0)
    use_cone = u[2] < q
    d = jnp.where(use_cone, _sample_cone(w, cos_max, one_minus, u[:2]), d_default)
    in_cone = ok & (jnp.dot(d, w) >= cos_max)
    pdf_cone = jnp.where(in_cone, 1.0 / (2.0 * jnp.pi * jnp.where(ok, one_minus, 1.0)), 0.0)
    return d, q * pdf_cone + (1.0 - q) * base_pdf(d)


def _emit_one(scene: SceneArrays, u, num_photons, guide=0.0, target=None):
    n_area = scene.num_area_lights
    idx = jnp.minimum(
        jnp.searchsorted(scene.light_cdf, u[0], side="right"), scene.light_cdf.shape[0] - 1
    )
    prev = jnp.where(idx > 0, scene.light_cdf[jnp.maximum(idx - 1, 0)], 0.0)
    pick = scene.light_cdf[idx] - prev
    scale = 1.0 / (jnp.where(pick > 0, pick, 1.0) * num_photons)
    outs = []
    if n_area > 0:
        tri = scene.light_tri[jnp.minimum(idx, n_area - 1)]
        v = scene.tri_p[tri]
        b1, b2 = square_to_triangle(u[1:3])
        y = v[0] + b1 * (v[1] - v[0]) + b2 * (v[2] - v[0])
        n = scene.tri_n[tri]
        s, t = coordinate_system(n)
        d = to_world(square_to_cosine_hemisphere(u[3:5]), s, t, n)
        le = scene.tri_emission[tri] * scale
        if guide > 0:
            d, pdf = _guided(
                d, y, u[3:6], guide, target, lambda d: jnp.maximum(jnp.dot(d, n), 0.0) / jnp.pi
            )
            # Le cos / (pdf_A pdf_w) = A Le cos / pdf_w (zero behind the one-sided emitter).
            cos = jnp.maximum(jnp.dot(d, n), 0.0)
            ok = (pdf > 0) & (cos > 0)
            power = jnp.where(ok, scene.tri_area[tri] * cos / jnp.where(ok, pdf, 1.0), 0.0) * le
        else:
            # Le cos / (pdf_A pdf_w) = Le cos / ((1/A) (cos/pi)) = pi A Le.
            power = jnp.pi * scene.tri_area[tri] * le
        outs.append((offset_origin(y, n, d, vertex_extent(v, y)), d, power))
    if scene.num_point_lights > 0:
        j = jnp.clip(idx - n_area, 0, scene.num_point_lights - 1)
        d, weight, _ = point_light.sample_emission(scene, j, u[3:5])
        if guide > 0:
            y = scene.point_position[j]
            d, pdf = _guided(
                d, y, u[3:6], guide, target, lambda d: point_light.emission_pdf(scene, j, d)
            )
            # I(w) / pdf; pdf >= (1 - guide) * the cone's density > 0 wherever I(w) > 0
            inten = point_light.intensity(scene, j, d)
            power = jnp.where(pdf > 0, inten / jnp.where(pdf > 0, pdf, 1.0), 0.0) * scale
        else:
            power = weight * scale
        outs.append((scene.point_position[j], d, power))
    if len(outs) == 1:
        o, d, power = outs[0]
    else:
        is_area = idx < n_area
        (oa, da, pa), (op, dp, pp) = outs
        o, d, power = (jnp.where(is_area, a, b) for a, b in ((oa, op), (da, dp), (pa, pp)))
    return o, d, jnp.where(pick > 0, power, 0.0)


def emit_photons(
    scene: SceneArrays, *, key: PRNGKeyArray, num_photons: int, guide: float = 0.0
) -> tuple[Float[Array, "N 3"], Float[Array, "N 3"], Float[Array, "N 3"]]:
    """Origins, unit directions and flux (W, divided by ``num_photons``) of photon paths leaving
    the lights. The expected sum of the fluxes is the lights' total power.

    ``guide`` (static, 0 <= guide < 1): the fraction of photons aimed into the cone from their
    emission point around the specular surfaces' bounding sphere (:func:`specular_bounds`; Jensen's
    projection maps, as a one-sample mixture with the light's own distribution, so every
    direction keeps a non-zero pdf and the fluxes stay unbiased). 0: the light's distribution.
    """
    if not 0.0 <= guide < 1.0:
        raise ValueError(f"emit_photons: guide is {guide!r}; expected 0 <= guide < 1")
    dims = 6 if guide > 0 else 5
    u = _uniforms(key, jnp.arange(num_photons, dtype=jnp.int32), 0, dims)
    target = specular_bounds(scene) if guide > 0 else None
    return jax.vmap(lambda u: _emit_one(scene, u, num_photons, guide, target))(u)


def trace_photons(
    scene: SceneArrays,
    *,
    key: PRNGKeyArray,
    num_photons: int,
    max_depth: int,
    capacity: int | None = None,
    rr_depth: int = 1,
    store: str = "all",
    min_bounces: int = 0,
    guide: float = 0.0,
) -> Photons:
    """Trace ``num_photons`` photon paths of at most ``max_depth`` surface hits each.

    ``store="all"`` keeps every photon that lands on a non-delta surface (the global map; consumers
    select direct, caustic or indirect photons with ``bounces`` and ``caustic``);
    ``store="caustic"`` keeps only L S+ D photons and ends a path at its first non-delta surface
    (the caustic map). ``capacity`` (default ``num_photons * max_depth``, which cannot overflow)
    bounds the stored photons; ``overflow`` reports that more arrived. ``min_bounces`` (static)
    stores only photons with at least that many scatterings (SPPM's 1: direct light is the shadow
    rays' job), so a capacity sized for the indirect photons suffices. ``guide``: see
    :func:`emit_photons`. Same key, same photons.
    """
    if store not in STORE_KINDS:
        raise ValueError(f"trace_photons: store is {store!r}; expected one of {STORE_KINDS}")
    if num_photons < 1 or max_depth < 1:
        raise ValueError(
            f"trace_photons: num_photons={num_photons}, max_depth={max_depth}; expected >= 1"
        )
    if min_bounces < 0:
        raise ValueError(f"trace_photons: min_bounces is {min_bounces}; expected >= 0")
    capacity = num_photons * max_depth if capacity is None else capacity
    if capacity < 1:
        raise ValueError(f"trace_photons: capacity is {capacity}; expected >= 1")
    scene = importance_mode(scene)
    n = num_photons
    index = jnp.arange(n, dtype=jnp.int32)
    o, d, beta = emit_photons(scene, key=key, num_photons=n, guide=guide)
    caustic_only = store == "caustic"

    def bounce(state, k):
        o, d, beta, active, specular = state
        hits = intersect(scene.accel, o, d, None, active=active)
        hit = active & (hits.prim >= 0)
        prim = jnp.maximum(hits.prim, 0)
        v = scene.tri_p[prim]
        ng = scene.tri_n[prim]
        uv = hits.uv
        p = v[:, 0] + uv[:, :1] * (v[:, 1] - v[:, 0]) + uv[:, 1:] * (v[:, 2] - v[:, 0])
        mat = scene.tri_material[prim]
        u = _uniforms(key, index, k + 1, 4)

        def scatter(ng, wo, mat, u):
            s, t = coordinate_system(ng)
            kind, tables = _bsdf(scene, mat)
            bs = _dispatch(kind, tables, "sample", to_local(wo, s, t, ng), u[:3])
            return bs, to_world(bs.wi, s, t, ng)

        bs, wi = jax.vmap(scatter)(ng, -d, mat, u)
        caustic = specular & (k > 0)
        stored = hit & ~bs.delta & (caustic if caustic_only else True) & (k >= min_bounces)
        record = (p, -d, beta, ng, stored, jnp.full((n,), k, jnp.int32), caustic, mat)

        new_beta = beta * bs.weight
        lum_old, lum_new = _luminance(beta), _luminance(new_beta)
        q = jnp.where(
            lum_old > 0, jnp.minimum(lum_new / jnp.where(lum_old > 0, lum_old, 1.0), 1.0), 0.0
        )
        roulette = k + 1 >= rr_depth
        new_beta = jnp.where(roulette, new_beta / jnp.where(q > 0, q, 1.0)[:, None], new_beta)
        survive = ~roulette | (u[:, 3] < q)
        active = hit & (bs.pdf > 0) & survive & jnp.any(new_beta > 0, axis=-1) & (k + 1 < max_depth)
        specular = specular & bs.delta
        if caustic_only:
            active = active & specular
        o = jax.vmap(offset_origin)(p, ng, wi, vertex_extent(v, p))
        return (o, wi, new_beta, active, specular), record

    state = (o, d, beta, jnp.any(beta > 0, axis=-1), jnp.ones((n,), bool))
    _, rec = lax.scan(bounce, state, jnp.arange(max_depth, dtype=jnp.int32))
    # (max_depth, N, ...) -> (N * max_depth, ...) in (path, bounce) order, then compact.
    rec = jax.tree_util.tree_map(
        lambda x: jnp.swapaxes(x, 0, 1).reshape((n * max_depth,) + x.shape[2:]), rec
    )
    p, wi, power, normal, stored, bounces, caustic, mat = rec
    total = jnp.sum(stored, dtype=jnp.int32)
    (slot,) = jnp.nonzero(stored, size=capacity, fill_value=n * max_depth)
    valid = slot < n * max_depth
    slot = jnp.minimum(slot, n * max_depth - 1)

    def take(x, fill=0):
        y = x[slot]
        mask = valid.reshape(valid.shape + (1,) * (y.ndim - 1))
        return jnp.where(mask, y, jnp.asarray(fill, y.dtype))

    return Photons(
        position=take(p),
        wi=take(wi),
        power=take(power),
        normal=take(normal),
        valid=valid,
        num_emitted=jnp.asarray(n, jnp.int32),
        overflow=total > capacity,
        bounces=take(bounces),
        caustic=take(caustic, False),
        material=take(mat),
    )
