"""Watertight ray–triangle intersection (Woop, Benthin, Wald 2013, "Watertight Ray/Triangle
Intersection", JCGT 2(1)). Single ray, single triangle; vmap outside.

The ray is first reduced to a :class:`RayFrame` (dominant axis ``kz``, shear ``S``) once per ray;
every triangle is then translated to the ray origin, sheared so the ray becomes the +z axis, and
tested with three 2D edge functions ``U, V, W`` whose signs decide inside/outside.

Watertightness needs the edge function of an edge shared by two triangles to be *exactly*
antisymmetric; see ``_edge`` for how that survives XLA's multiply-add contraction.

Degenerate (zero-area) triangles give ``det == 0`` when collinear in the sheared frame and are
rejected; the accel builders additionally drop faces of exactly zero area on the host.
"""

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int


class RayFrame(NamedTuple):
    """Per-ray constants of the watertight test."""

    o: Float[Array, "3"]
    k: Int[Array, "3"]  # (kx, ky, kz) permutation, kz = dominant axis of |d|
    s: Float[Array, "3"]  # (Sx, Sy, Sz)


def ray_frame(o: Float[Array, "3"], d: Float[Array, "3"]) -> RayFrame:
    ad = jnp.abs(d)
    kz = jnp.where(ad[0] >= ad[1], jnp.where(ad[0] >= ad[2], 0, 2), jnp.where(ad[1] >= ad[2], 1, 2))
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dz = _pick(d, kz)
    kx, ky = jnp.where(dz < 0, ky, kx), jnp.where(dz < 0, kx, ky)  # keep winding
    # dz == 0 only for d == 0: the frame is then garbage and every t becomes nan -> miss.
    sz = 1.0 / dz
    s = jnp.stack([_pick(d, kx) * sz, _pick(d, ky) * sz, sz])
    return RayFrame(o=o, k=jnp.stack([kx, ky, kz]).astype(jnp.int32), s=s)


def _pick(v, k):
    """``v[..., k]`` for a 3-vector by selects (exact, vectorises; no gather)."""
    return jnp.where(k == 0, v[..., 0], jnp.where(k == 1, v[..., 1], v[..., 2]))


def _edge(p, q, zero):
    """2D edge function ``px*qy - py*qx`` with both products rounded before the subtraction, so it
    is exactly antisymmetric (``edge(p, q) == -edge(q, p)``) and exactly 0 for ``p == q``.

    XLA:CPU contracts ``a*b - c*d`` into a fused multiply-add (measured: ~35% of float32 results
    differ), which would break watertightness on shared edges and let zero-area triangles through.
    Adding a *run-time* zero (``o - o`` of the ray origin, which no compiler may fold for floats)
    to each product forces it to be rounded first.
    """
    a = p[..., 0] * q[..., 1] + zero
    b = p[..., 1] * q[..., 0] + zero
    return a - b


class TriangleHit(NamedTuple):
    hit: Bool[Array, ""]
    t: Float[Array, ""]
    u: Float[Array, ""]
    v: Float[Array, ""]


def triangle_distance(ray: RayFrame, verts: Float[Array, "3 3"]):
    """Core of the watertight test: ``(ok, t, u, v)`` with ``ok`` = the ray's line passes through
    the (non-degenerate) triangle at ``t > 0``; the caller applies its own ``tmax``."""
    rel = verts - ray.o  # (3 vertices, 3)
    kx, ky, kz = ray.k[0], ray.k[1], ray.k[2]
    rz = _pick(rel, kz)
    x = _pick(rel, kx) - ray.s[0] * rz
    y = _pick(rel, ky) - ray.s[1] * rz
    z = ray.s[2] * rz
    p2 = jnp.stack([x, y], axis=-1)  # (3, 2): A, B, C
    # U = edge(B, C) weights A, V = edge(C, A) weights B, W = edge(A, B) weights C.
    zero = ray.o[0] - ray.o[0]  # run-time 0 (nan for a non-finite origin: then no hit)
    uvw = _edge(p2[jnp.array([1, 2, 0])], p2[jnp.array([2, 0, 1])], zero)
    U, V, W = uvw[0], uvw[1], uvw[2]
    outside = ((U < 0) | (V < 0) | (W < 0)) & ((U > 0) | (V > 0) | (W > 0))
    det = U + V + W
    T = U * z[0] + V * z[1] + W * z[2]
    t = T / det
    ok = (~outside) & (det != 0) & (t > 0)
    inv = 1.0 / det
    return ok, t, V * inv, W * inv


def intersect_triangle_frame(
    ray: RayFrame, verts: Float[Array, "3 3"], tmax: Float[Array, ""]
) -> TriangleHit:
    """Watertight test of one triangle ``verts = (v0, v1, v2)`` for a prepared ray; hit iff
    ``0 < t < tmax``. Barycentrics: ``p = (1-u-v) v0 + u v1 + v v2``."""
    ok, t, u, v = triangle_distance(ray, verts)
    hit = ok & (t < tmax)
    return TriangleHit(hit=hit, t=jnp.where(hit, t, jnp.inf), u=u, v=v)


def intersect_triangle(
    o: Float[Array, "3"],
    d: Float[Array, "3"],
    v0: Float[Array, "3"],
    v1: Float[Array, "3"],
    v2: Float[Array, "3"],
    tmax=jnp.inf,
) -> TriangleHit:
    """Single ray, single triangle; vmappable. ``t`` is in units of ``|d|``; ``t=inf`` on miss."""
    verts = jnp.stack([v0, v1, v2])
    return intersect_triangle_frame(ray_frame(o, d), verts, jnp.asarray(tmax, verts.dtype))
