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


def _edge(px, py, qx, qy, zero):
    """2D edge function ``px*qy - py*qx`` with both products rounded before the subtraction, so it
    is exactly antisymmetric (``edge(p, q) == -edge(q, p)``) and exactly 0 for ``p == q``.

    XLA:CPU contracts ``a*b - c*d`` into a fused multiply-add (measured: ~35% of float32 results
    differ), which would break watertightness on shared edges and let zero-area triangles through.
    Adding a *run-time* zero (``o - o`` of the ray origin, which no compiler may fold for floats)
    to each product forces it to be rounded first.
    """
    return (px * qy + zero) - (py * qx + zero)


class TriangleHit(NamedTuple):
    hit: Bool[Array, ""]
    t: Float[Array, ""]
    u: Float[Array, ""]
    v: Float[Array, ""]


def triangle_distance(ray: RayFrame, verts: Float[Array, "3 3"]):
    """Core of the watertight test: ``(ok, t, u, v)`` with ``ok`` = the ray's line passes through
    the (non-degenerate) triangle at ``t > 0``; the caller applies its own ``tmax``."""
    comps = [verts[..., i, c] for i in range(3) for c in range(3)]
    o = [ray.o[..., c] for c in range(3)]
    k = [ray.k[..., c] for c in range(3)]
    s = [ray.s[..., c] for c in range(3)]
    return triangle_distance_soa(o, k, s, comps)


def triangle_distance_soa(o, k, s, v):
    """Elementwise (broadcasting) form of :func:`triangle_distance`: ``o, k, s`` are 3-lists of ray
    components, ``v`` a 9-list ``v0x, v0y, v0z, v1x, ..., v2z``. Written on separate component
    arrays so that batched calls are plain vectorised elementwise loops (no small trailing axes)."""
    zero = o[0] - o[0]  # run-time 0 (nan for a non-finite origin: then no hit)
    a = project_vertex_soa(o, k, s, *v[0:3], zero)
    b = project_vertex_soa(o, k, s, *v[3:6], zero)
    c = project_vertex_soa(o, k, s, *v[6:9], zero)
    return distance_from_projected(a, b, c, zero)


def project_vertex_soa(o, k, s, vx, vy, vz, zero):
    """A vertex in the ray's sheared frame (the ray is the +z axis from the origin): ``(x, y, z)``.
    Watertightness rests on a shared vertex projecting to the same values for every triangle, so
    a caller may project each vertex once per ray and reuse it (``BruteForce`` does)."""
    kx, ky, kz = k
    rx, ry, rz = vx - o[0], vy - o[1], vz - o[2]
    pick = lambda kk: jnp.where(kk == 0, rx, jnp.where(kk == 1, ry, rz))
    pz = pick(kz)
    # (+ zero: keep every product rounded, so results are bit-identical in every program)
    return pick(kx) - (s[0] * pz + zero), pick(ky) - (s[1] * pz + zero), s[2] * pz


def distance_from_projected(a, b, c, zero):
    """``(ok, t, u, v)`` from the three projected vertices (see :func:`project_vertex_soa`)."""
    ax, ay, az = a
    bx, by, bz = b
    cx, cy, cz = c
    U = _edge(bx, by, cx, cy, zero)
    V = _edge(cx, cy, ax, ay, zero)
    W = _edge(ax, ay, bx, by, zero)
    outside = ((U < 0) | (V < 0) | (W < 0)) & ((U > 0) | (V > 0) | (W > 0))
    det = U + V + W
    T = ((U * az + zero) + (V * bz + zero)) + (W * cz + zero)
    inv = 1.0 / det
    t = T * inv
    ok = (~outside) & (det != 0) & (t > 0)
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
