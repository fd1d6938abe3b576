"""Z-buffer: primary visibility by rasterising triangles into a depth buffer (the classic
object-order algorithm), then the same AOVs / deferred shading as :mod:`.raycast`.

For each camera sample position (the pixel centres, or one jittered sub-pixel offset shared by
every pixel per sample in the shading modes: accumulation-buffer antialiasing) the rasteriser
loops over the triangles in index order. Each triangle is transformed to camera space, clipped
against the near plane (Sutherland-Hodgman; a triangle becomes a convex polygon of at most 4
vertices, stored as 4 with repeats), projected to the film, and its pixel bounding box is swept
in ``block`` x ``block`` tiles (static shape, dynamic count). A pixel is covered when its sample
point lies inside all polygon edges (2D edge functions); its depth is the distance along the
pixel's own camera ray to the triangle's plane, so depths are exactly those of ray casting
(``t`` from the ray origin on the near plane), not interpolated ``1/z``. The depth test is
strict, so of two triangles at the same depth the one with the smaller index wins, as in the
brute-force ray-casting oracle. Pixels beyond ``far_clip`` are rejected like rays past ``tmax``.

Shadow rays of the shading modes are still ray-cast (``jaxray.accel.occluded``): a hybrid
rasteriser, as in deferred renderers with ray-traced shadows. :func:`rasterize` returns the
depth / primitive-id buffers; ``ZBufferIntegrator.render_pass`` shades them.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ..accel import Hits
from ..camera.generate import generate_ray
from ..scene.arrays import SceneArrays
from .raycast import MODES, SHADING_MODES, check_mode, check_shading, shade


class ZBufferIntegrator(eqx.Module):
    """Rasterised primary visibility. ``mode``, ``specular``, ``exponent``, ``shadows`` and
    ``jitter`` as in :class:`~jaxray.integrators.raycast.RaycastIntegrator` (default mode
    ``depth``); ``block``: tile edge in pixels of the per-triangle bounding-box sweep (static,
    default 8)."""

    mode: str = eqx.field(static=True, default="depth")
    specular: float = 0.0
    exponent: float = 32.0
    shadows: bool = eqx.field(static=True, default=True)
    jitter: bool = eqx.field(static=True, default=True)
    block: int = eqx.field(static=True, default=8)

    def __check_init__(self):
        check_mode(self.mode, MODES)
        check_shading(self.specular, self.exponent)
        if not (isinstance(self.block, int) and 1 <= self.block <= 256):
            raise ValueError(f"block is {self.block!r}; expected an integer in [1, 256]")

    def render_pass(
        self, scene: SceneArrays, key: PRNGKeyArray, spp: int
    ) -> tuple[Float[Array, "H W 3"], Int[Array, ""]]:
        """Sum over ``spp`` rasterised samples per pixel of the AOV / shaded value, and the
        number of non-finite samples (replaced by zero)."""
        cam = scene.camera
        h, w = cam.height, cam.width

        def one(carry, s):
            total, bad = carry
            if self.jitter and self.mode in SHADING_MODES:
                offset = jax.random.uniform(jax.random.fold_in(key, s), (2,))
            else:
                offset = jnp.full((2,), 0.5, jnp.float32)
            o, d, tmax = pixel_rays(scene, offset)
            hits = rasterize(scene, o, d, tmax, offset, block=self.block)
            value, nonfinite = shade(self, scene, o, d, hits)
            return (total + value.reshape(h, w, 3), bad + jnp.sum(nonfinite)), None

        init = (jnp.zeros((h, w, 3), jnp.float32), jnp.zeros((), jnp.int32))
        (total, bad), _ = lax.scan(one, init, jnp.arange(spp))
        return total, bad


def pixel_rays(scene: SceneArrays, offset: Float[Array, " 2"]):
    """Camera rays through ``pixel + offset`` for every pixel, row-major: (o, d, tmax)."""
    cam = scene.camera
    ys, xs = jnp.meshgrid(jnp.arange(cam.height), jnp.arange(cam.width), indexing="ij")
    film = jnp.stack([xs.ravel(), ys.ravel()], -1).astype(jnp.float32) + offset
    return jax.vmap(lambda f: generate_ray(cam, f))(film)


def clip_triangle(v: Float[Array, "3 3"], dist: Float[Array, " 3"]):
    """Sutherland-Hodgman clip of triangle ``v`` to the half-space ``dist >= 0`` (``dist`` the
    signed distances of its vertices): a convex polygon of up to 4 vertices, returned as 4
    (the last one repeated: zero-length edges) and whether at least a triangle is left."""
    inside = dist >= 0
    cand, valid = [], []
    for k in range(3):
        a, b = v[k], v[(k + 1) % 3]
        da, db = dist[k], dist[(k + 1) % 3]
        cand.append(a)
        valid.append(inside[k])
        cross = (da >= 0) != (db >= 0)
        den = jnp.where(cross, da - db, 1.0)
        cand.append(a + (da / den) * (b - a))
        valid.append(cross)
    cand = jnp.stack(cand)  # (6, 3)
    valid = jnp.stack(valid)
    count = jnp.sum(valid)
    # Compact the valid candidates in order; pad with the last one.
    pos = jnp.cumsum(valid) - 1
    order = jnp.argsort(jnp.where(valid, pos, 6 + jnp.arange(6)))
    idx = jnp.minimum(jnp.arange(4), jnp.maximum(count - 1, 0))
    return cand[order[idx]], count >= 3


def rasterize(
    scene: SceneArrays,
    o: Float[Array, "R 3"],
    d: Float[Array, "R 3"],
    tmax: Float[Array, " R"],
    offset: Float[Array, " 2"],
    *,
    block: int = 8,
) -> Hits:
    """Closest hits of the pixel rays ``pixel_rays(scene, offset)`` by rasterisation: ``t``
    (inf on a miss), face ``prim`` (-1 on a miss) and barycentrics ``uv``, as ``intersect``."""
    cam = scene.camera
    h, w = cam.height, cam.width
    k = block
    hp, wp = -(-h // k) * k, -(-w // k) * k
    dt = o.dtype

    def grid(x, fill):
        x = x.reshape((h, w) + x.shape[1:])
        pad = [(0, hp - h), (0, wp - w)] + [(0, 0)] * (x.ndim - 2)
        return jnp.pad(x, pad, constant_values=fill)

    og, dg, tg = grid(o, 0.0), grid(d, 0.0), grid(tmax, 0.0)
    inv = jnp.linalg.inv(cam.to_world)
    tri = scene.tri_p
    pc = jnp.einsum("ij,fkj->fki", inv[:3, :3], tri) + inv[:3, 3]
    near = cam.near_clip
    hx, hy = cam.half_extent[0], cam.half_extent[1]

    def project(q):
        z = jnp.where(cam.orthographic, 1.0, jnp.maximum(q[:, 2], near))
        fx = (1.0 - q[:, 0] / (z * hx)) * 0.5 * w
        fy = (1.0 - q[:, 1] / (z * hy)) * 0.5 * h
        return jnp.stack([fx, fy], -1)

    local_x = jnp.arange(k)
    zbuf0 = jnp.full((hp, wp), jnp.inf, dt)
    pbuf0 = jnp.full((hp, wp), -1, jnp.int32)

    def triangle(f, bufs):
        poly, alive = clip_triangle(pc[f], pc[f, :, 2] - near)
        s = project(poly)  # (4, 2) film coordinates
        nxt = jnp.roll(s, -1, axis=0)
        area = jnp.sum(s[:, 0] * nxt[:, 1] - s[:, 1] * nxt[:, 0])
        sign = jnp.where(area >= 0, 1.0, -1.0)
        v0 = tri[f, 0]
        n = scene.tri_n[f]
        lo = jnp.ceil(jnp.min(s, axis=0) - offset)
        hi = jnp.floor(jnp.max(s, axis=0) - offset)
        lo = jnp.clip(lo, 0, jnp.array([w - 1, h - 1], dt)).astype(jnp.int32)
        hi = jnp.clip(hi, -1, jnp.array([w - 1, h - 1], dt)).astype(jnp.int32)
        ok = alive & (area != 0) & jnp.all(hi >= lo)
        nbx = jnp.where(ok, (hi[0] - lo[0]) // k + 1, 0)
        nby = jnp.where(ok, (hi[1] - lo[1]) // k + 1, 0)

        def tile(b, bufs):
            zbuf, pbuf = bufs
            x0 = jnp.minimum(lo[0] + (b % nbx) * k, wp - k)
            y0 = jnp.minimum(lo[1] + (b // nbx) * k, hp - k)
            px = (x0 + local_x).astype(dt)[None, :] + offset[0]
            py = (y0 + local_x).astype(dt)[:, None] + offset[1]
            inside = jnp.ones((k, k), bool)
            for e in range(4):
                a, c = s[e], nxt[e]
                edge = (c[0] - a[0]) * (py - a[1]) - (c[1] - a[1]) * (px - a[0])
                inside = inside & (sign * edge >= 0)
            ob = lax.dynamic_slice(og, (y0, x0, 0), (k, k, 3))
            db = lax.dynamic_slice(dg, (y0, x0, 0), (k, k, 3))
            tb = lax.dynamic_slice(tg, (y0, x0), (k, k))
            den = jnp.sum(db * n, -1)
            num = jnp.sum((v0 - ob) * n, -1)
            good = den != 0
            t = jnp.where(good, num / jnp.where(good, den, 1.0), jnp.inf)
            zb = lax.dynamic_slice(zbuf, (y0, x0), (k, k))
            pb = lax.dynamic_slice(pbuf, (y0, x0), (k, k))
            win = inside & good & (t > 0) & (t < tb) & (t < zb)
            zbuf = lax.dynamic_update_slice(zbuf, jnp.where(win, t, zb), (y0, x0))
            pbuf = lax.dynamic_update_slice(pbuf, jnp.where(win, f, pb), (y0, x0))
            return zbuf, pbuf

        return lax.fori_loop(0, nbx * nby, tile, bufs)

    zbuf, pbuf = lax.fori_loop(0, tri.shape[0], triangle, (zbuf0, pbuf0))
    t = zbuf[:h, :w].reshape(-1)
    prim = pbuf[:h, :w].reshape(-1)
    uv = _barycentrics(tri[jnp.maximum(prim, 0)], o + jnp.where(prim >= 0, t, 0.0)[:, None] * d)
    return Hits(t, prim, jnp.where((prim >= 0)[:, None], uv, 0.0))


def _barycentrics(v: Float[Array, "R 3 3"], p: Float[Array, "R 3"]) -> Float[Array, "R 2"]:
    """Weights (u, v) of vertices 1 and 2 of the point ``p`` of each triangle's plane."""
    e1, e2, q = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], p - v[:, 0]
    d11, d12, d22 = (jnp.sum(a * b, -1) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    q1, q2 = jnp.sum(q * e1, -1), jnp.sum(q * e2, -1)
    det = d11 * d22 - d12 * d12
    ok = det != 0
    inv = 1.0 / jnp.where(ok, det, 1.0)
    u = jnp.where(ok, (d22 * q1 - d12 * q2) * inv, 0.0)
    vv = jnp.where(ok, (d11 * q2 - d12 * q1) * inv, 0.0)
    return jnp.stack([u, vv], -1)
