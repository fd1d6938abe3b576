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
bounce. The tree is traced breadth-first with static shapes: level ``k`` has ``2**k`` ray slots
per camera sample, its live rays compacted to the front of one of two buffers of
``2**(max_depth - 1)`` slots per sample (plus two shading blocks of slack), which every level after the camera rays reuses in one
loop (one level reads a buffer, its children fill the other; inactive slots cost no traversal),
so ``max_depth`` is limited to 12.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..accel import intersect, occluded
from ..accel.base import AbstractAccel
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


class _Rays(NamedTuple):
    """One ray generation, compacted: the first ``count`` entries are live."""

    o: Float[Array, "C 3"]
    d: Float[Array, "C 3"]
    tmax: Float[Array, " C"]
    beta: Float[Array, "C 3"]  # throughput from the camera
    owner: Int[Array, " C"]  # position of the ray's camera sample in the batch
    slot: Int[Array, " C"]  # heap slot in the sample's ray tree (unique over all levels)
    active: Bool[Array, " C"]


#: Rays shaded per block in the generations after the first (blocks past the live rays are
#: skipped, so shading costs what the live rays need, not the buffer's size).
SHADE_BLOCK = 4096


def _trace(max_depth: int, jitter: bool, scene: SceneArrays, key, sample_index, spp):
    n = sample_index.shape[0]
    o, d, tmax = camera_rays(scene, key, sample_index, spp, jitter=jitter)
    dtype = o.dtype
    is_delta_kind = jnp.asarray([isinstance(t, _DELTA_CLASSES) for t in scene.bsdf_tables])
    u_refl = jnp.array([0.5, 0.5, 0.0], dtype)  # u[2] < F: the reflected lobe whenever F > 0
    u_refr = jnp.array([0.5, 0.5, 1.0 - 2.0**-24], dtype)  # the refracted one whenever F < 1

    def shade(rays: _Rays, hits, level):
        """Emission, the shadow ray and the specular children of rays with ``hits``: (radiance
        (k, 3) without the direct light, direct light if unshadowed, shadow origin, segment, whether
        to trace it, reflected children, refracted children). ``level`` may be traced; at
        ``max_depth - 1`` only emission counts (no shadow rays, no children)."""
        hit = rays.active & (hits.prim >= 0)
        prim = jnp.maximum(hits.prim, 0)
        v = scene.tri_p[prim]
        ng = scene.tri_n[prim]
        uv = hits.uv
        p = v[:, 0] + uv[:, :1] * (v[:, 1] - v[:, 0]) + uv[:, 1:] * (v[:, 2] - v[:, 0])
        wo = -rays.d
        cos_o = jnp.sum(ng * wo, axis=-1)
        b = rays.beta
        emitted = b * jnp.where((hit & (cos_o > 0))[:, None], scene.tri_emission[prim], 0.0)
        more = level + 1 < max_depth
        mat = scene.tri_material[prim]
        delta = is_delta_kind[scene.mat_kind[mat]]
        u = _uniforms(key, sample_index[rays.owner], rays.slot, _DIMS)
        extent = vertex_extent(v, p)

        def one(p, ng, wo, mat, u, extent):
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
                    (offset_origin(p, ng, wi, extent), wi, jnp.where(keep, bs.pdf, 0.0) * bs.weight,
                     keep)
                )
            return f * li, ok, so, y - so, children

        direct, ok, so, sd, children = jax.vmap(one)(p, ng, wo, mat, u, extent)
        nee = more & hit & ~delta & ok & jnp.any(direct > 0, axis=-1)
        # heap slots as in a breadth-first tree whose level k holds 2**k slots per sample, the
        # reflected children first: slot s = 2**k + j has children 2**k + s and 2**(k+1) + s
        width = jnp.left_shift(1, level)
        inf = jnp.full(rays.tmax.shape, jnp.inf, dtype)
        refl, refr = (
            _Rays(co, cd, inf, b * cw, rays.owner, rays.slot + width * (1 + c),
                  more & hit & delta & keep & jnp.any(cw > 0, axis=-1))
            for c, (co, cd, cw, keep) in enumerate(children)
        )
        return emitted, b * direct, so, sd, nee, refl, refr

    def generation(rays: _Rays, count, level, coherent: bool, spare: _Rays | None = None):
        """Trace one generation of C rays (live rays first, ``count`` of them; None: any order):
        (radiance per ray (C, 3), the live children compacted to the front of a generation of
        ``size`` + 2 shading blocks of rays, how many). With ``count``, blocks of live rays are
        shaded and their children appended to ``spare`` (that long, contents ignored) in place.
        Past the live children only ``active`` (false) is reset: the other fields there are stale
        rays of earlier levels, so every consumer masks by ``active``."""
        m = rays.o.shape[0]
        hits = intersect(scene.accel, rays.o, rays.d, rays.tmax, active=rays.active,
                         coherent=coherent)
        if count is None:
            emitted, direct, so, sd, nee, refl, refr = shade(rays, hits, level)
            kids, filled = compact(join(refl, refr), size)
        else:
            piece = lambda i: lambda a: lax.dynamic_slice_in_dim(a, i * B, B)
            part = jax.eval_shape(shade, jax.tree_util.tree_map(piece(0), rays),
                                  jax.tree_util.tree_map(piece(0), hits), level)
            out = jax.tree_util.tree_map(lambda x: jnp.zeros((m,) + x.shape[1:], x.dtype),
                                         part[:5])

            def block(i, carry):
                def run(carry):
                    out, kids, filled = carry
                    *lit, refl, refr = shade(jax.tree_util.tree_map(piece(i), rays),
                                             jax.tree_util.tree_map(piece(i), hits), level)
                    out = jax.tree_util.tree_map(
                        lambda a, x: lax.dynamic_update_slice_in_dim(a, x, i * B, 0), out, tuple(lit))
                    # the block's live children, packed, go right after those of earlier blocks
                    # (the buffer has 2B slots of slack, so the write is never clamped)
                    packed, live = compact(join(refl, refr), 2 * B)
                    kids = jax.tree_util.tree_map(
                        lambda a, x: lax.dynamic_update_slice_in_dim(a, x, filled, 0), kids, packed)
                    return out, kids, filled + live

                return lax.cond(i * B < count, run, lambda carry: carry, carry)

            out, kids, filled = lax.fori_loop(0, m // B, block, (out, spare, jnp.int32(0)))
            emitted, direct, so, sd, nee = out
            kids = kids._replace(active=jnp.arange(kids.active.shape[0]) < filled)
        blocked = occluded(
            scene.accel, so, sd, jnp.full((m,), 1.0 - SHADOW_EPSILON, dtype), active=nee
        )
        radiance = emitted + jnp.where((nee & ~blocked)[:, None], direct, 0.0)
        return radiance, kids, filled

    join = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.concatenate([x, y]), a, b)

    def compact(kids: _Rays, size: int):
        """The live rays of ``kids`` at the front of a generation of ``size`` rays (their order
        kept), and how many there are."""
        pos = jnp.where(kids.active, jnp.cumsum(kids.active, dtype=jnp.int32) - 1, size)
        put = lambda a: jnp.zeros((size,) + a.shape[1:], a.dtype).at[pos].set(a, mode="drop")
        return jax.tree_util.tree_map(put, kids), jnp.sum(kids.active, dtype=jnp.int32)

    # Every generation runs in one loop over a buffer that holds the largest (2**(D-1) slots per
    # sample, rounded up to whole shading blocks; only live rays are traversed and shaded), so
    # compile time does not grow with max_depth: the unrolled levels compiled two traversals
    # each. Measured (CPU time, same session): the glass slab test's scene at max_depth 5,
    # compile and render 25.7 -> 8.5 s; compile and first pass of materials-box at 256^2 x 4 spp,
    # max_depth 5: 64 -> 33 s. Children are appended block by block to a second buffer (the two
    # swap every level), so a level's work over the whole buffer is the traversal's set-up, the
    # shadow rays' and the zeroed direct-light outputs, not a compaction of 2x the buffer.
    # Camera rays go first on their own where the accel has a packet traversal for them (the
    # BVH: ~2x the rays/s of single rays).
    size = n << (max_depth - 1)
    B = min(size, SHADE_BLOCK)  # shading block; the buffers hold size + 2B rays, B divides both
    size = -(-size // B) * B
    cam = _Rays(o, d, tmax, jnp.ones((n, 3), dtype), jnp.arange(n, dtype=jnp.int32),
                jnp.ones((n,), jnp.int32), jnp.ones((n,), bool))
    packets = type(scene.accel).intersect_coherent is not AbstractAccel.intersect_coherent
    grow = lambda a, k: jnp.concatenate([a, jnp.zeros((k,) + a.shape[1:], a.dtype)])

    def body(level, carry):
        radiance, rays, count, spare = carry
        contrib, kids, filled = generation(rays, count, level, coherent=False, spare=spare)
        radiance = radiance.at[rays.owner].add(jnp.where(rays.active[:, None], contrib, 0.0))
        return radiance, kids, filled, rays

    blank = jax.tree_util.tree_map(lambda a: jnp.zeros((size + 2 * B,) + a.shape[1:], a.dtype),
                                   cam)
    if packets:
        radiance, kids, filled = generation(cam, None, 0, coherent=True)
        first = 1
        carry = (radiance, jax.tree_util.tree_map(lambda a: grow(a, 2 * B), kids), filled, blank)
    else:
        rays = jax.tree_util.tree_map(lambda a: grow(a, size + 2 * B - n), cam)
        first, carry = 0, (jnp.zeros((n, 3), dtype), rays, jnp.int32(n), blank)
    radiance = lax.fori_loop(first, max_depth, body, carry)[0]
    finite = jnp.all(jnp.isfinite(radiance), axis=-1)
    return jnp.where(finite[:, None], radiance, 0.0), ~finite
