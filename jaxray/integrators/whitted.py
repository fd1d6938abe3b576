"""Whitted-style recursive ray tracing (Whitted 1980; pbrt's ``WhittedIntegrator``).

At every hit the integrator adds the surface's emission (front side) and its direct light: one
light sample per hit, chosen by power as in the path tracer (point lights exactly; area lights by
a point on them, so soft shadows converge over the pixel's samples), weighted by the BSDF's
``eval`` and tested by a shadow ray. Surfaces whose BSDF has only delta lobes (mirror, smooth
conductor, smooth dielectric) are not lit directly (their ``eval`` is zero); instead they spawn
the *deterministic* specular rays: the reflected ray with weight ``F * specular_reflectance``
and, for dielectrics, the refracted ray with weight ``(1 - F) * specular_transmittance /
eta^2`` (radiance scaling across the interface), ``F`` the exact unpolarised Fresnel
reflectance; under total internal reflection ``F = 1`` and no refracted ray exists. Both
children are traced, so a sample's ray tree doubles at every dielectric; glossy and diffuse
surfaces end their branch.

``max_depth`` (static) counts ray generations as the path tracer counts segments: 1 sees
emitters only, 2 adds direct light at the first hit, each further level one more specular
bounce. The tree is traced breadth-first with static shapes: level ``k`` holds ``2**k`` ray slots
per camera sample (inactive slots cost no traversal), so ``max_depth`` is limited to 12.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..accel import intersect, occluded
from ..geometry.frame import (
    SHADOW_EPSILON,
    coordinate_system,
    normalize,
    offset_origin,
    to_local,
    to_world,
    vertex_extent,
)
from ..materials.registry import DELTA_TYPES, REGISTRY
from ..scene.arrays import SceneArrays
from .path import _bsdf, _dispatch, _sample_light
from .raycast import camera_rays

MAX_DEPTH_LIMIT = 12
_DELTA_CLASSES = tuple(REGISTRY[t] for t in sorted(DELTA_TYPES))
#: Uniform numbers one hit consumes: light pick and 2 for the point on the light.
_DIMS = 3


class WhittedIntegrator(eqx.Module):
    """Settings: ``max_depth`` (ray generations, module docstring), ``jitter`` (sample uniformly
    inside the pixel, default true; false: one deterministic ray through each pixel centre)."""

    max_depth: int = eqx.field(static=True, default=5)
    jitter: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if not (isinstance(self.max_depth, int) and 1 <= self.max_depth <= MAX_DEPTH_LIMIT):
            raise ValueError(
                f"max_depth is {self.max_depth!r}; expected an integer in [1, {MAX_DEPTH_LIMIT}] "
                "(the ray tree has 2**(max_depth - 1) slots per sample)"
            )

    def radiance(
        self, scene: SceneArrays, key: PRNGKeyArray, sample_index: Int[Array, " N"], spp: int
    ) -> tuple[Float[Array, "N 3"], Bool[Array, " N"]]:
        """Radiance of camera samples ``sample_index`` (sample ``i`` belongs to pixel
        ``i // spp``, jittered inside it); returns (radiance (N, 3), mask of non-finite samples,
        replaced by zero)."""
        return _trace(self.max_depth, self.jitter, scene, key, sample_index, spp)


def _uniforms(key, sample_index, slot, dims):
    """Random numbers of tree slot ``slot`` (unique over all levels) of each camera sample."""

    def one(i, s):
        k = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, i), 1), s)
        return jax.random.uniform(k, (dims,))

    return jax.vmap(one)(sample_index, slot)


def _flat(x, m):
    return x.reshape((m,) + x.shape[2:])


def _trace(max_depth: int, jitter: bool, scene: SceneArrays, key, sample_index, spp):
    n = sample_index.shape[0]
    o, d, tmax = camera_rays(scene, key, sample_index, spp, jitter=jitter)
    dtype = o.dtype
    is_delta_kind = jnp.asarray([isinstance(t, _DELTA_CLASSES) for t in scene.bsdf_tables])
    # Level-k arrays are (2**k, N, ...): slot-major, so that children concatenate.
    beta = jnp.ones((1, n, 3), dtype)
    active = jnp.ones((1, n), bool)
    o, d, tmax = o[None], d[None], tmax[None]
    radiance = jnp.zeros((n, 3), dtype)
    u_refl = jnp.array([0.5, 0.5, 0.0], dtype)  # u[2] < F: the reflected lobe whenever F > 0
    u_refr = jnp.array([0.5, 0.5, 1.0 - 2.0**-24], dtype)  # the refracted one whenever F < 1
    for level in range(max_depth):
        width = beta.shape[0]
        m = width * n
        hits = intersect(
            scene.accel,
            _flat(o, m),
            _flat(d, m),
            _flat(tmax, m),
            active=_flat(active, m),
            coherent=level == 0,  # camera rays in pixel order
        )
        hit = _flat(active, m) & (hits.prim >= 0)
        prim = jnp.maximum(hits.prim, 0)
        v = scene.tri_p[prim]
        ng = scene.tri_n[prim]
        uv = hits.uv
        p = v[:, 0] + uv[:, :1] * (v[:, 1] - v[:, 0]) + uv[:, 1:] * (v[:, 2] - v[:, 0])
        wo = -_flat(d, m)
        cos_o = jnp.sum(ng * wo, axis=-1)
        b = _flat(beta, m)
        le = jnp.where((hit & (cos_o > 0))[:, None], scene.tri_emission[prim], 0.0)
        contrib = b * le
        mat = scene.tri_material[prim]
        kind = scene.mat_kind[mat]
        delta = is_delta_kind[kind]
        last = level + 1 == max_depth
        if last:
            radiance = radiance + contrib.reshape(width, n, 3).sum(0)
            break
        sample_rep = jnp.tile(sample_index, width)
        slot = jnp.repeat(jnp.arange(width) + width, n)  # heap numbering: unique per level
        u = _uniforms(key, sample_rep, slot, _DIMS)

        extent = vertex_extent(v, p)

        def shade(p, ng, wo, mat, u, extent):
            s, t = coordinate_system(ng)
            kind, tables = _bsdf(scene, mat)
            wo_l = to_local(wo, s, t, ng)
            wl, li, _, ok, y = _sample_light(scene, p, u)
            wi_l = to_local(normalize(wl), s, t, ng)
            f = _dispatch(kind, tables, "eval", wo_l, wi_l)
            so = offset_origin(p, ng, wl, extent)
            children = []
            for uc, want_refl in ((u_refl, True), (u_refr, False)):
                bs = _dispatch(kind, tables, "sample", wo_l, uc)
                same_side = bs.wi[2] * wo_l[2] > 0
                keep = (bs.pdf > 0) & (same_side == want_refl)
                wi = to_world(bs.wi, s, t, ng)
                children.append(
                    (
                        offset_origin(p, ng, wi, extent),
                        wi,
                        jnp.where(keep, bs.pdf, 0.0) * bs.weight,
                        keep,
                    )
                )
            return f * li, ok, so, y - so, children

        direct, ok, so, sd, children = jax.vmap(shade)(p, ng, wo, mat, u, extent)
        nee = hit & ~delta & ok & jnp.any(direct > 0, axis=-1)
        blocked = occluded(
            scene.accel, so, sd, jnp.full((m,), 1.0 - SHADOW_EPSILON, dtype), active=nee
        )
        contrib = contrib + jnp.where((nee & ~blocked)[:, None], b * direct, 0.0)
        radiance = radiance + contrib.reshape(width, n, 3).sum(0)
        new = []
        for co, cd, cw, keep in children:
            alive = hit & delta & keep & jnp.any(cw > 0, axis=-1)
            new.append((co, cd, b * cw, alive))
        o, d, beta, active = (
            jnp.concatenate([c[i].reshape((width, n) + c[i].shape[1:]) for c in new])
            for i in range(4)
        )
        tmax = jnp.full(active.shape, jnp.inf, dtype)
    finite = jnp.all(jnp.isfinite(radiance), axis=-1)
    return jnp.where(finite[:, None], radiance, 0.0), ~finite
