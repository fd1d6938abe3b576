"""Camera-side walks for photon mapping: follow a ray through delta (specular) bounces to its first
non-delta surface, the point where photon-map estimates are made (Jensen's "visible point",
pbrt's ``VisiblePoint``). Wavefront like the path tracer: one batched closest-hit query and one
batched shadow query per bounce.

Along the way the walk can add the emission it sees (emitters reached through specular chains are
light paths L S* E that no photon estimate covers) and next-event estimation at the visible point
(Jensen's direct term, by shadow rays, no MIS: emitters are never reached by BSDF sampling from a
non-delta vertex here).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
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
from ..integrators.path import _bsdf, _dispatch, _sample_light
from ..scene.arrays import SceneArrays
from .tracing import _uniforms

#: Uniform numbers per bounce: 3 light sample, 3 BSDF sample.
_DIMS = 6


class VisiblePoints(eqx.Module):
    position: Float[Array, "N 3"]
    #: Geometric normal of the surface (not flipped towards ``wo``).
    normal: Float[Array, "N 3"]
    #: Unit direction back along the ray that found the point.
    wo: Float[Array, "N 3"]
    material: Int[Array, " N"]
    #: Throughput from the ray's start to the point (specular weights along the chain).
    beta: Float[Array, "N 3"]
    #: A non-delta surface was reached within the depth limit.
    found: Bool[Array, " N"]
    #: Emission seen along the chain plus direct light at the point (when requested).
    radiance: Float[Array, "N 3"]


def walk(
    scene: SceneArrays,
    origin: Float[Array, "N 3"],
    direction: Float[Array, "N 3"],
    tmax: Float[Array, " N"],
    beta: Float[Array, "N 3"],
    active: Bool[Array, " N"],
    *,
    key: PRNGKeyArray,
    index: Int[Array, " N"],
    max_depth: int,
    emission: bool,
    direct: bool,
) -> VisiblePoints:
    """Follow each ray through at most ``max_depth`` segments until its first non-delta hit.

    ``emission``: add ``beta * Le`` of every emitter front face hit along the way (including the
    visible point's own emission). ``direct``: add next-event estimation (one light sample and a
    shadow ray) at the visible point when one more segment fits in ``max_depth``.
    """
    n = origin.shape[0]
    dtype = origin.dtype
    zeros3 = jnp.zeros((n, 3), dtype)

    def bounce(k, state):
        o, d, tmax, beta, active, radiance, vp = state
        hits = intersect(scene.accel, o, d, tmax, active=active)
        hit = active & (hits.prim >= 0)
        prim = jnp.maximum(hits.prim, 0)
        v = scene.tri_p[prim]
        ng = scene.tri_n[prim]
        uv = hits.uv
        p = v[:, 0] + uv[:, :1] * (v[:, 1] - v[:, 0]) + uv[:, 1:] * (v[:, 2] - v[:, 0])
        wo = -d
        if emission:
            front = jnp.sum(ng * wo, axis=-1) > 0
            le = jnp.where((hit & front)[:, None], scene.tri_emission[prim], 0.0)
            radiance = radiance + beta * le
        mat = scene.tri_material[prim]
        u = _uniforms(key, index, k + 1, _DIMS)

        extent = vertex_extent(v, p)

        def shade(p, ng, wo, mat, u, extent):
            s, t = coordinate_system(ng)
            kind, tables = _bsdf(scene, mat)
            wo_l = to_local(wo, s, t, ng)
            bs = _dispatch(kind, tables, "sample", wo_l, u[3:6])
            wi = to_world(bs.wi, s, t, ng)
            if not direct:
                return bs, wi, zeros3[0], p, p, jnp.asarray(False)
            wl, li, _, ok_l, y = _sample_light(scene, p, u[0:3])
            dl = normalize(wl)
            f = _dispatch(kind, tables, "eval", wo_l, to_local(dl, s, t, ng))
            contrib = f * li
            so = offset_origin(p, ng, dl, extent)
            return bs, wi, contrib, so, y - so, ok_l & jnp.any(contrib > 0)

        bs, wi, contrib, so, sd, ok_l = jax.vmap(shade)(p, ng, wo, mat, u, extent)
        is_vp = hit & ~bs.delta
        if direct:
            nee = is_vp & ok_l & (k + 1 < max_depth)
            blocked = occluded(
                scene.accel, so, sd, jnp.full((n,), 1.0 - SHADOW_EPSILON, dtype), active=nee
            )
            radiance = radiance + jnp.where((nee & ~blocked)[:, None], beta * contrib, 0.0)
        vp_p, vp_n, vp_wo, vp_mat, vp_beta, found = vp
        sel = lambda a, b: jnp.where(is_vp.reshape(is_vp.shape + (1,) * (a.ndim - 1)), a, b)
        vp = (
            sel(p, vp_p),
            sel(ng, vp_n),
            sel(wo, vp_wo),
            sel(mat, vp_mat),
            sel(beta, vp_beta),
            found | is_vp,
        )
        active = hit & bs.delta & (bs.pdf > 0) & (k + 1 < max_depth)
        beta = beta * bs.weight
        active = active & jnp.any(beta > 0, axis=-1)
        o = jax.vmap(offset_origin)(p, ng, wi, extent)
        tmax = jnp.full((n,), jnp.inf, dtype)
        return o, wi, tmax, beta, active, radiance, vp

    vp0 = (zeros3, zeros3, zeros3, jnp.zeros((n,), jnp.int32), zeros3, jnp.zeros((n,), bool))
    state = (origin, direction, tmax, beta, active, zeros3, vp0)
    *_, radiance, (p, ng, wo, mat, vbeta, found) = lax.fori_loop(0, max_depth, bounce, state)
    return VisiblePoints(
        position=p, normal=ng, wo=wo, material=mat, beta=vbeta, found=found, radiance=radiance
    )
