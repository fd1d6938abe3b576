"""View-independent voxel octree cache of photon irradiance (the thesis's section 4.2).

Build (once per photon set, jittable, static capacity): the photons' bounding cube is divided into
``2^depth`` cells per axis; every cell that holds photons becomes a voxel storing the mean photon
position, the mean normal of the side the photons arrived on and the irradiance there, estimated
with the cone kernel from the photons within the radius (``E = sum_j Phi_j K(|x_v - x_j|; r)``
with the back-face term; the splat of every photon's Gaussian into the voxels, written as a
gather so that no scatter-add is needed). Voxels are keyed by their Morton code and by the
orientation class of their normal (dominant axis and sign), so the two sides of a wall or the
faces meeting at a corner get separate voxels. The octree is linear (Gargantini): each level is
a sorted key array, level ``l`` holding the cells of depth ``depth - l``; an ancestor's code is
its descendants' code shifted by 3 bits per level.

Lookup (per camera hit point ``x`` with normal ``n`` turned towards the viewer): trilinear
interpolation between the 8 voxel centres of the finest level around ``x`` (binary search for each
key), keeping only voxels of the same orientation class whose normal agrees with ``n`` and whose
plane passes within a cell of ``x``; the weights are renormalised over the voxels kept. Where none
is kept, the next coarser level answers. The radiance is ``f(wo, n) E``, exact for diffuse surfaces
(an irradiance cache forgets the photons' directions).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..geometry.frame import coordinate_system, to_local
from ..integrators.path import _bsdf, _camera_rays, _dispatch
from ..materials.base import safe_div
from ..photons.grid import build_grid, gather
from ..photons.maps import table_size
from ..photons.record import Photons
from ..photons.visible import walk
from ..scene.arrays import SceneArrays
from .estimate import facing_normal, kernel_sum

#: Deepest level: 3 * 9 Morton bits + 3 orientation bits fit in a non-negative int32.
MAX_DEPTH = 9
_EMPTY = jnp.iinfo(jnp.int32).max


class VoxelLevel(eqx.Module):
    #: Sorted voxel keys (Morton code << 3 | orientation class); ``_EMPTY`` in unused slots.
    keys: Int[Array, " V"]
    position: Float[Array, "V 3"]
    normal: Float[Array, "V 3"]
    irradiance: Float[Array, "V 3"]
    cell_size: Float[Array, ""]
    #: More occupied cells than the capacity: some voxels are missing (rebuild larger).
    overflow: Bool[Array, ""]
    num_voxels: Int[Array, ""]


class VoxelOctree(eqx.Module):
    #: Finest level first.
    levels: tuple[VoxelLevel, ...]
    origin: Float[Array, 3]
    depth: int = eqx.field(static=True)
    cos_min: float = eqx.field(static=True)


def _spread(v):
    """Insert two zero bits between the low 10 bits of ``v`` (uint32)."""
    v = v & jnp.uint32(0x3FF)
    v = (v | (v << 16)) & jnp.uint32(0x030000FF)
    v = (v | (v << 8)) & jnp.uint32(0x0300F00F)
    v = (v | (v << 4)) & jnp.uint32(0x030C30C3)
    v = (v | (v << 2)) & jnp.uint32(0x09249249)
    return v


def morton(cell: Int[Array, "... 3"]) -> Int[Array, ...]:
    c = cell.astype(jnp.uint32)
    code = _spread(c[..., 0]) | (_spread(c[..., 1]) << 1) | (_spread(c[..., 2]) << 2)
    return code.astype(jnp.int32)


def orientation(n: Float[Array, "... 3"]) -> Int[Array, ...]:
    """Orientation class 0..5 of a normal: dominant axis * 2 + (component < 0)."""
    axis = jnp.argmax(jnp.abs(n), axis=-1)
    comp = jnp.take_along_axis(n, axis[..., None], axis=-1)[..., 0]
    return (axis * 2 + (comp < 0)).astype(jnp.int32)


def _key(cell, orient):
    return (morton(cell) << 3) | orient


def build_cache(
    photons: Photons,
    member: Bool[Array, " M"],
    *,
    radius: Float[Array, ""] | float,
    kernel: str = "gaussian",
    shape: float = 4.0,
    depth: int = 6,
    num_levels: int = 3,
    capacity: int,
    k: int = 64,
    cos_min: float = 0.8,
) -> VoxelOctree:
    """Voxel octree of the irradiance of the photons with ``member`` (jittable)."""
    if not 1 <= depth <= MAX_DEPTH:
        raise ValueError(f"depth is {depth}; expected 1..{MAX_DEPTH}")
    if not 1 <= num_levels <= depth:
        raise ValueError(f"num_levels is {num_levels}; expected 1..depth ({depth})")
    m = photons.position.shape[0]
    valid = photons.valid & member
    dtype = photons.position.dtype
    big = jnp.asarray(jnp.finfo(dtype).max, dtype)
    lo = jnp.min(jnp.where(valid[:, None], photons.position, big), axis=0)
    hi = jnp.max(jnp.where(valid[:, None], photons.position, -big), axis=0)
    extent = jnp.maximum(jnp.max(hi - lo), jnp.asarray(1e-6, dtype)) * 1.001
    origin = jnp.where(jnp.all(hi >= lo), lo, 0.0)
    lit = photons.normal * jnp.where(jnp.sum(photons.normal * photons.wi, -1) < 0, -1.0, 1.0)[:, None]
    orient = orientation(lit)
    r = jnp.asarray(radius, dtype)
    grid = build_grid(photons.position, valid, r, table_size=table_size(m))

    def accept(nv, idx):
        j = jnp.minimum(idx, m - 1)
        return (photons.wi[j] @ nv > 0) & (jnp.abs(photons.normal[j] @ nv) >= cos_min)

    levels = []
    for lvl in range(num_levels):
        d = depth - lvl
        h = extent / (1 << d)
        cell = jnp.clip(jnp.floor((photons.position - origin) / h), 0, (1 << d) - 1).astype(
            jnp.int32
        )
        keys = jnp.where(valid, _key(cell, orient), _EMPTY)
        order = jnp.argsort(keys)
        skeys = keys[order]
        first = jnp.concatenate([jnp.ones((1,), bool), skeys[1:] != skeys[:-1]]) & (
            skeys != _EMPTY
        )
        seg = jnp.cumsum(first) - 1
        n_vox = jnp.sum(first)
        seg = jnp.where((skeys != _EMPTY) & (seg < capacity), seg, capacity)

        def segsum(x, seg=seg):
            return jax.ops.segment_sum(x, seg, num_segments=capacity + 1, indices_are_sorted=True)[
                :capacity
            ]

        cnt = segsum(jnp.ones((m,), dtype))
        pos = segsum(photons.position[order]) / jnp.maximum(cnt, 1.0)[:, None]
        nsum = segsum(lit[order])
        nlen = jnp.linalg.norm(nsum, axis=-1, keepdims=True)
        nrm = jnp.where(nlen > 0, nsum / jnp.where(nlen > 0, nlen, 1.0), 0.0)
        vkeys = segsum(jnp.where(first, skeys, 0).astype(jnp.int32)).astype(jnp.int32)
        used = cnt > 0
        vkeys = jnp.where(used, vkeys, _EMPTY)
        nb = gather(grid, pos, r, k=k, accept=accept, query_data=nrm)
        found = (nb.idx < m) & used[:, None]
        pw = jnp.where(found[..., None], photons.power[jnp.minimum(nb.idx, m - 1)], 0.0)
        rq = jnp.full((capacity,), r, dtype)
        E = kernel_sum(kernel, jnp.where(found, nb.dist2, jnp.inf), rq, jnp.asarray(shape, dtype),
                       pw)
        levels.append(
            VoxelLevel(
                keys=vkeys,
                position=pos,
                normal=nrm,
                irradiance=E,
                cell_size=h,
                overflow=n_vox > capacity,
                num_voxels=jnp.minimum(n_vox, capacity).astype(jnp.int32),
            )
        )
    return VoxelOctree(levels=tuple(levels), origin=origin, depth=depth, cos_min=cos_min)


_CORNERS = jnp.asarray([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], jnp.int32)


def lookup(
    cache: VoxelOctree, x: Float[Array, "Q 3"], n: Float[Array, "Q 3"]
) -> tuple[Float[Array, "Q 3"], Int[Array, " Q"]]:
    """Interpolated irradiance at points ``x`` whose normal ``n`` faces the viewer, and the level
    that answered (``len(levels)`` where none did: irradiance 0)."""
    orient = orientation(n)
    out = jnp.zeros_like(x)
    level_used = jnp.full(x.shape[:1], len(cache.levels), jnp.int32)
    for li in reversed(range(len(cache.levels))):
        lv = cache.levels[li]
        res = 1 << (cache.depth - li)
        g = (x - cache.origin) / lv.cell_size - 0.5
        base = jnp.floor(g).astype(jnp.int32)
        t = g - base
        cells = base[:, None, :] + _CORNERS[None]
        inside = jnp.all((cells >= 0) & (cells < res), axis=-1)
        key = _key(jnp.clip(cells, 0, res - 1), orient[:, None])
        pos = jnp.minimum(jnp.searchsorted(lv.keys, key), lv.keys.shape[0] - 1)
        hit = inside & (lv.keys[pos] == key)
        nv = lv.normal[pos]
        pv = lv.position[pos]
        agree = jnp.sum(nv * n[:, None, :], -1) >= cache.cos_min
        plane = jnp.abs(jnp.sum(nv * (x[:, None, :] - pv), -1)) <= lv.cell_size
        tw = jnp.where(_CORNERS[None] == 1, t[:, None, :], 1.0 - t[:, None, :])
        w = jnp.prod(tw, axis=-1) * (hit & agree & plane)
        wsum = jnp.sum(w, axis=-1)
        ok = wsum > 1e-6
        E = jnp.einsum("qc,qcj->qj", w, lv.irradiance[pos]) / jnp.where(ok, wsum, 1.0)[:, None]
        out = jnp.where(ok[:, None], E, out)
        level_used = jnp.where(ok, li, level_used)
    return out, level_used


def cached_view(
    scene: SceneArrays, cache: VoxelOctree, *, key: PRNGKeyArray, spp: int, max_depth: int
) -> Float[Array, "H W 3"]:
    """A view rendered from the cache: emitters through specular chains plus
    ``beta f(wo, n) E(x)`` at each sample's visible point (mean over ``spp`` per pixel)."""
    cam = scene.camera
    q = cam.width * cam.height * spp
    index = jnp.arange(q, dtype=jnp.int32)
    o, d, tmax = _camera_rays(scene, key, index, spp)
    vp = walk(scene, o, d, tmax, jnp.ones((q, 3), o.dtype), jnp.ones((q,), bool), key=key,
              index=index, max_depth=max_depth, emission=True, direct=False)
    n_f = facing_normal(vp.normal, vp.wo)
    E, _ = lookup(cache, vp.position, n_f)

    def f_normal(ng, wo, mat, nf):
        s, t = coordinate_system(ng)
        kind, tables = _bsdf(scene, mat)
        wi_l = to_local(nf, s, t, ng)
        return safe_div(_dispatch(kind, tables, "eval", to_local(wo, s, t, ng), wi_l),
                        jnp.abs(wi_l[2:3]))

    f = jax.vmap(f_normal)(vp.normal, vp.wo, vp.material, n_f)
    radiance = vp.radiance + jnp.where(vp.found[:, None], vp.beta * f * E, 0.0)
    img = radiance.reshape(cam.height, cam.width, spp, 3)
    return lax.stop_gradient(jnp.mean(img, axis=2))
