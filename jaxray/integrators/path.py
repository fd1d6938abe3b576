"""Unidirectional path tracer with next-event estimation and multiple importance sampling.

Semantics follow Mitsuba 3's ``path`` integrator so images agree in expectation: ``max_depth``
counts path segments (1 = emitters seen directly, 2 = direct illumination), Russian roulette starts
at ``rr_depth`` with continuation probability ``min(max(beta) * eta**2, 0.95)`` (``eta`` the product
of the refractions' relative IORs), BSDF and emitter sampling are combined with the power
heuristic, one-sided area emitters radiate on the front of their faces. Delta lobes get no
next-event estimation (their ``eval`` is zero, so no shadow ray is traced for them).

The integrator is a wavefront loop over a pool of persistent lanes (path regeneration, Novak et al.
2010; Laine et al. 2013): every iteration advances each lane's path by one segment with one batched
closest-hit and one batched shadow query, and a lane whose path ended (escaped, absorbed, rouletted
or at ``max_depth``) writes its sample's radiance and takes the next sample of the batch, so no lane
shades a path that has left the scene while samples are queued. Random numbers are counter-based
per (sample, segment), so the image does not depend on the pool size or the schedule. Lanes without
a path are passed to traversal as inactive, so they cost no traversal work.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..accel import BVH, BruteForce, intersect, occluded
from ..camera.generate import generate_ray
from ..emitters import point as point_light
from ..geometry.frame import (
    SHADOW_EPSILON,
    coordinate_system,
    normalize,
    offset_origin,
    to_local,
    to_world,
    vertex_extent,
)
from ..geometry.sampling import square_to_triangle
from ..sampler import uniforms
from ..scene.arrays import SceneArrays

#: Persistent lanes with the brute-force accel (measured on the Cornell box, one core, 256^2 x 2
#: spp: 1.2x the samples/s of all samples in flight; 2048..16384 within noise).
BRUTE_LANES = 4096

#: Leaf-test slots of the binary BVH's traversal for the path's rays, as a fraction of its lanes,
#: where the BVH leaves the choice to traversal (``leaf_lanes=0``: lanes / 8). A path's rays in a
#: closed scene wait at leaves more often than rays from outside the mesh. Measured on
#: bunny-in-box's segment-2 and shadow rays (one thread, CPU time, same run, 2048 lanes): lanes/4
#: 0.85x the traversal time of lanes/8 (closest hits 0.88x, shadow rays 0.84x); lanes/5.3 0.87x,
#: lanes/2.7 0.89x, lanes/2 0.95x; 4096 lanes with lanes/4 0.93x. The whole path tracer, 128^2 x 2
#: spp: 0.91x (diffuse bunny) and 0.90x (glass) the CPU time per sample, the same image.
PATH_LEAF_FRACTION = 4

#: Uniform numbers one bounce consumes: light pick, 2 light position, 3 BSDF (direction and lobe),
#: roulette.
_DIMS_PER_BOUNCE = 7


def _bsdf(scene: SceneArrays, mat):
    """(kind, one BSDF per table) for material ``mat`` of one ray; rows of the tables the
    material is not in are clamped and ignored by ``_dispatch``."""
    slot = scene.mat_slot[mat]

    def row(table):
        n = jax.tree_util.tree_leaves(table)[0].shape[0]
        i = jnp.minimum(slot, n - 1)
        return jax.tree_util.tree_map(lambda x: x[i], table)

    return scene.mat_kind[mat], [row(t) for t in scene.bsdf_tables]


def _dispatch(kind, tables, method, *args):
    """Call ``method`` on the BSDF of this ray's kind. With one kind in the scene this is a plain
    call; otherwise every present kind is evaluated and the ray's result selected (under vmap a
    switch lowers to the same selects), so only kinds the scene has are compiled."""
    outs = [getattr(b, method)(*args) for b in tables]
    if len(outs) == 1:
        return outs[0]
    return jax.tree_util.tree_map(lambda *xs: lax.select_n(kind, *xs), *outs)


class PathIntegrator(eqx.Module):
    max_depth: int = eqx.field(static=True, default=6)
    rr_depth: int = eqx.field(static=True, default=5)
    #: Persistent lanes (paths in flight; a lane whose path ended takes the next sample). None:
    #: ``BRUTE_LANES`` with the brute-force accel, else every sample of the batch at once (the
    #: trees' traversal keeps its own lane pool, whose drain per query dominates small batches).
    lanes: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.max_depth < 1:
            raise ValueError(f"max_depth is {self.max_depth}; expected >= 1")
        if self.lanes is not None and (
            not isinstance(self.lanes, int) or isinstance(self.lanes, bool) or self.lanes < 1
        ):
            raise ValueError(f"lanes is {self.lanes!r}; expected an integer >= 1 or None")

    def radiance(
        self, scene: SceneArrays, key: PRNGKeyArray, sample_index: Int[Array, " N"], spp: int
    ) -> tuple[Float[Array, "N 3"], Bool[Array, " N"]]:
        """Radiance of camera samples ``sample_index``; sample ``i`` belongs to pixel ``i // spp``.

        Random numbers are drawn per sample index from ``key``, so the result does not depend on how
        the batch is split over devices. Returns (radiance (N, 3), mask of non-finite samples,
        which are replaced by zero).
        """
        return _trace(self, scene, key, sample_index, spp)


def _camera_rays(scene: SceneArrays, key, sample_index, spp):
    cam = scene.camera
    pixel = sample_index // spp
    dtype = cam.to_world.dtype
    px = (pixel % cam.width).astype(dtype)
    py = (pixel // cam.width).astype(dtype)
    u = uniforms(key, sample_index, 0, 2).astype(dtype)
    film = jnp.stack([px, py], axis=-1) + u
    return jax.vmap(lambda f: generate_ray(cam, f))(film)


def _mis(a, b):
    """Power-heuristic weight of ``a`` against ``b`` (pdfs >= 0); 0 when both are 0. Where the
    squares overflow (a pdf near a grazing emitter, > 1.8e19 in float32) the ratio of the smaller
    to the larger pdf gives the weight instead of inf / inf."""
    a2, b2 = a * a, b * b
    s = a2 + b2
    finite = s < jnp.inf
    direct = (s > 0) & finite
    w = a2 / jnp.where(direct, s, 1.0)
    big = a >= b
    r = jnp.where(big, b, a) / jnp.where(finite, 1.0, jnp.where(big, a, b))
    r2 = r * r
    w_big = jnp.where(big, 1.0, r2) / (1.0 + r2)
    return jnp.where(direct, w, jnp.where(s > 0, w_big, 0.0))


def _sample_light(scene: SceneArrays, p, u):
    """Pick a light by power and a point on it. Returns (direction to it (unnormalised, from p),
    radiance/intensity term already divided by the pick probability and the solid-angle density,
    solid-angle pdf for MIS (0 for delta lights), valid, the shadow ray's target). An area light's
    target is the sampled point moved off the emitter towards ``p`` (``offset_origin``): far from
    the origin the ``1 - SHADOW_EPSILON`` shortening of the segment alone is less than a float
    spacing of the point, and the shadow ray would hit the emitter itself."""
    n_area = scene.num_area_lights
    idx = jnp.searchsorted(scene.light_cdf, u[0], side="right")
    idx = jnp.minimum(idx, scene.light_cdf.shape[0] - 1)
    prev = jnp.where(idx > 0, scene.light_cdf[jnp.maximum(idx - 1, 0)], 0.0)
    pick = scene.light_cdf[idx] - prev
    outs = []
    if n_area > 0:
        tri = scene.light_tri[jnp.minimum(idx, n_area - 1)]
        v = scene.tri_p[tri]
        b1, b2 = square_to_triangle(u[1:3])
        y = v[0] + b1 * (v[1] - v[0]) + b2 * (v[2] - v[0])
        wi = y - p
        dist2 = jnp.sum(wi * wi)
        wi_n = wi * lax.rsqrt(jnp.maximum(dist2, 1e-30))
        cos_l = -jnp.dot(scene.tri_n[tri], wi_n)
        ok = (cos_l > 0) & (pick > 0) & (dist2 > 0)
        # 0 (not ~1e30 from the clamp) where the sample is invalid, so no inf/NaN MIS weight
        # meets a zero cotangent in the backward pass
        pdf = jnp.where(ok, pick * dist2 / jnp.maximum(cos_l * scene.tri_area[tri], 1e-30), 0.0)
        le = scene.tri_emission[tri]
        target = offset_origin(y, scene.tri_n[tri], -wi, vertex_extent(v, y))
        outs.append((wi, jnp.where(ok, le / jnp.maximum(pdf, 1e-30), 0.0)[None], pdf, ok, target))
    if scene.num_point_lights > 0:
        j = jnp.clip(idx - n_area, 0, scene.num_point_lights - 1)
        y = scene.point_position[j]
        wi = y - p
        dist2 = jnp.sum(wi * wi)
        ok = (dist2 > 0) & (pick > 0)
        w = -wi * lax.rsqrt(jnp.maximum(dist2, 1e-30))  # from the light towards p
        li = point_light.intensity(scene, j, w) / jnp.maximum(dist2 * pick, 1e-30)
        # A point light is no surface: the shadow ray ends at the light itself (the target lies
        # past it so that the 1 - SHADOW_EPSILON shortening lands on it). Ending it short by
        # SHADOW_EPSILON of a long segment would leave room for an occluder around the light.
        beyond = p + wi / (1.0 - SHADOW_EPSILON)
        outs.append((wi, jnp.where(ok, li, 0.0)[None], jnp.zeros_like(pick), ok, beyond))
    if len(outs) == 1:
        wi, li, pdf, ok, y = outs[0]
        return wi, li[0], pdf, ok, y
    is_area = idx < n_area
    pick_ = lambda a, b: jnp.where(is_area, a, b)
    (wa, la, pa, oa, ya), (wp, lp, pp, op, yp) = outs
    return pick_(wa, wp), pick_(la, lp)[0], pick_(pa, pp), pick_(oa, op), pick_(ya, yp)


class _Lanes(NamedTuple):
    """Per-lane path state of the persistent-lane loop."""

    pos: Int[Array, " L"]  # queue position of the lane's sample; n once the queue is empty
    depth: Int[Array, " L"]  # segments traced so far
    o: Float[Array, "L 3"]
    d: Float[Array, "L 3"]
    tmax: Float[Array, " L"]
    beta: Float[Array, "L 3"]
    radiance: Float[Array, "L 3"]
    prev_pdf: Float[Array, " L"]  # solid-angle pdf of the BSDF sample that made the ray
    prev_delta: Bool[Array, " L"]
    eta: Float[Array, " L"]


def _pool_size(integrator: PathIntegrator, scene: SceneArrays, n: int) -> int:
    if integrator.lanes is not None:
        return min(integrator.lanes, n)
    if isinstance(scene.accel, BruteForce):
        return min(BRUTE_LANES, n)
    return n


def _path_accel(accel, n_rays: int):
    """``accel`` with the traversal settings for ``n_rays`` path rays per query
    (``PATH_LEAF_FRACTION`` of the lanes that traversal runs, ``min(lanes, n_rays)``)."""
    if isinstance(accel, BVH) and accel.width == 2 and accel.leaf_lanes == 0:
        pool = min(accel.lanes, n_rays)
        return dataclasses.replace(accel, leaf_lanes=max(1, pool // PATH_LEAF_FRACTION))
    return accel


def _trace(integrator: PathIntegrator, scene: SceneArrays, key, sample_index, spp):
    n = sample_index.shape[0]
    if n == 0:
        return jnp.zeros((0, 3), scene.tri_p.dtype), jnp.zeros((0,), bool)
    max_depth, rr_depth = integrator.max_depth, integrator.rr_depth
    L = _pool_size(integrator, scene, n)
    accel = _path_accel(scene.accel, L)
    # Every iteration advances each lane holding a path by one segment, and a lane whose path
    # ended takes the next queued sample at once: while samples are queued all L lanes work, so
    # there are at most n * max_depth / L such iterations, then at most max_depth drain the pool.
    n_iter = -(-n * max_depth // L) + max_depth
    dtype = scene.tri_p.dtype

    def fresh(pos):
        """Lanes starting the samples at queue positions ``pos``."""
        o, d, tmax = _camera_rays(scene, key, sample_index[jnp.minimum(pos, n - 1)], spp)
        zero = jnp.zeros((L,), dtype)
        return _Lanes(pos, jnp.zeros((L,), jnp.int32), o, d, tmax, jnp.ones((L, 3), dtype),
                      jnp.zeros((L, 3), dtype), zero, jnp.zeros((L,), bool), zero + 1)

    def step(carry):
        st, queued, out = carry
        live = st.pos < n
        hits = intersect(accel, st.o, st.d, st.tmax, active=live)
        hit = live & (hits.prim >= 0)
        prim = jnp.maximum(hits.prim, 0)
        v = scene.tri_p[prim]
        ng = scene.tri_n[prim]
        uv = hits.uv
        p = v[:, 0] + uv[:, :1] * (v[:, 1] - v[:, 0]) + uv[:, 1:] * (v[:, 2] - v[:, 0])
        # Lanes that missed or hold no path keep whatever direction they had (possibly NaN from a
        # failed sample); their results are discarded, but the backward pass multiplies a zero
        # cotangent by them, so they see the surface's normal instead (the double-where pattern).
        wo = jnp.where(hit[:, None], -st.d, ng)
        cos_o = jnp.sum(ng * wo, axis=-1)

        # Emission reached by BSDF sampling, MIS-weighted against next-event estimation.
        t = jnp.where(hit, hits.t, 0.0)
        le = jnp.where((cos_o > 0)[:, None], scene.tri_emission[prim], 0.0)
        pdf_em = scene.tri_light_pmf[prim] * t * t / jnp.maximum(
            jnp.abs(cos_o) * scene.tri_area[prim], 1e-30
        )
        w_em = jnp.where((st.depth == 0) | st.prev_delta, 1.0, _mis(st.prev_pdf, pdf_em))
        radiance = st.radiance + jnp.where(hit[:, None], st.beta * le * w_em[:, None], 0.0)
        depth = st.depth + 1
        more = hit & (depth < max_depth)

        # Next-event estimation and the next direction (stream = segment number: the sample's
        # numbers do not depend on which lane or iteration traces it).
        s = sample_index[jnp.minimum(st.pos, n - 1)]
        u = uniforms(key, s, depth, _DIMS_PER_BOUNCE).astype(dtype)  # float32 numbers in any dtype
        mat = scene.tri_material[prim]
        extent = vertex_extent(v, p)
        contrib, so, sd, ok_l, bs, wi, no = jax.vmap(partial(_shade, scene))(
            p, ng, wo, mat, u, extent
        )
        nee = more & ok_l
        blocked = occluded(
            accel, so, sd, jnp.full((L,), 1.0 - SHADOW_EPSILON, dtype), active=nee
        )
        radiance = radiance + jnp.where((nee & ~blocked)[:, None], st.beta * contrib, 0.0)
        beta = st.beta * bs.weight
        eta = st.eta * bs.eta
        q = jnp.minimum(jnp.max(beta, axis=-1) * eta * eta, 0.95)
        roulette = depth >= rr_depth
        beta = jnp.where(roulette[:, None], beta / jnp.where(q > 0, q, 1.0)[:, None], beta)
        survive = ~roulette | (u[:, 6] < q)
        cont = more & (bs.pdf > 0) & survive & jnp.any(beta > 0, axis=-1)

        # Finished paths leave their radiance; their lanes take the next queued samples.
        done = live & ~cont
        out = out.at[jnp.where(done, st.pos, n)].set(radiance, mode="drop")
        rank = jnp.cumsum(done, dtype=jnp.int32) - 1
        new = fresh(jnp.minimum(queued + rank, n))
        old = _Lanes(st.pos, depth, no, wi, jnp.full((L,), jnp.inf, dtype), beta, radiance,
                     bs.pdf, bs.delta, eta)
        st = jax.tree_util.tree_map(
            lambda a, b: jnp.where(done.reshape((L,) + (1,) * (a.ndim - 1)), a, b), new, old
        )
        return st, queued + jnp.sum(done, dtype=jnp.int32), out

    def body(_, carry):
        # a static trip count (reverse-mode differentiable); iterations after the last path
        # ended are skipped
        return lax.cond(jnp.any(carry[0].pos < n), step, lambda c: c, carry)

    init = (fresh(jnp.arange(L, dtype=jnp.int32)), jnp.int32(L), jnp.zeros((n, 3), dtype))
    radiance = lax.fori_loop(0, n_iter, body, init)[2]
    finite = jnp.all(jnp.isfinite(radiance), axis=-1)
    return jnp.where(finite[:, None], radiance, 0.0), ~finite


def _shade(scene, p, ng, wo, mat, u, extent):
    """Next-event estimation and BSDF sampling at one surface point: (NEE contribution, shadow
    ray origin and segment, whether it is worth tracing, BSDF sample, its world direction, the
    continuation ray's origin)."""
    s, tt = coordinate_system(ng)
    kind, tables = _bsdf(scene, mat)
    wo_l = to_local(wo, s, tt, ng)
    wl, li, pdf_l, ok_l, target = _sample_light(scene, p, u[0:3])
    dl = normalize(wl)
    dl_l = to_local(dl, s, tt, ng)
    f, pdf_b = _dispatch(kind, tables, "eval_pdf", wo_l, dl_l)
    w_l = jnp.where(pdf_l > 0, _mis(pdf_l, pdf_b), 1.0)
    contrib = f * li * w_l
    so = offset_origin(p, ng, dl, extent)
    ok_l = ok_l & jnp.any(contrib > 0)
    bs = _dispatch(kind, tables, "sample", wo_l, u[3:6])
    wi = to_world(bs.wi, s, tt, ng)
    no = offset_origin(p, ng, wi, extent)
    return contrib, so, target - so, ok_l, bs, wi, no
