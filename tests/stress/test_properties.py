"""Property tests (hypothesis) of the single-ray kernels against float64 numpy oracles: the
watertight ray–triangle test, the conservative slab test and ray–sphere (an icosphere through the
BVH vs float64 brute force and the analytic sphere), on random and adversarial inputs
(rays through shared edges and vertices, axis-aligned flat boxes, zero direction components,
magnitudes 1e-6 .. 1e6). Each example is a batch of rays drawn from a seed, jitted once."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxray
from jaxray.geometry.aabb import intersect_aabb, slab_ray
from jaxray.geometry.triangle import intersect_triangle
from jaxray.scene import shapes as shp

from . import ray_box_f64, ray_triangle_f64

N = 256
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True)


@jax.jit
def _tri(o, d, v0, v1, v2):
    h = jax.vmap(intersect_triangle)(o, d, v0, v1, v2)
    return h.hit, h.t, h.u, h.v


@jax.jit
def _box(o, d, lo, hi):
    def one(o, d, lo, hi):
        return intersect_aabb(slab_ray(o, d), lo, hi, jnp.asarray(jnp.inf, o.dtype))

    return jax.vmap(one)(o, d, lo, hi)


def _batch(seed, log_scale, log_offset, zero_axis):
    rng = np.random.default_rng(seed)
    s, off = 10.0**log_scale, 10.0**log_offset
    center = rng.uniform(-1, 1, 3) * off
    tri = (rng.uniform(-1, 1, (N, 3, 3)) * s + center).astype(np.float32)
    o = (rng.uniform(-3, 3, (N, 3)) * s + center).astype(np.float32)
    target = (rng.uniform(-1, 1, (N, 3)) * s + center).astype(np.float32)
    d = (target.astype(np.float64) - o).astype(np.float32)
    if zero_axis >= 0:
        d[: N // 2, zero_axis] = 0.0
    return tri, o, d


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    log_scale=st.integers(-6, 6),
    log_offset=st.integers(-6, 6),
    zero_axis=st.integers(-1, 2),
)
def test_triangle_matches_float64_on_decisive_rays(seed, log_scale, log_offset, zero_axis):
    tri, o, d = _batch(seed, log_scale, log_offset, zero_axis)
    hit, t, u, v = (np.asarray(x) for x in _tri(o, d, tri[:, 0], tri[:, 1], tri[:, 2]))
    assert not np.any(np.isnan(t)) and np.all(np.isinf(t) == ~hit)
    assert np.all(np.isfinite(u[hit])) and np.all(np.isfinite(v[hit]))
    t64, b1, b2, det = ray_triangle_f64(o, d, tri[:, 0], tri[:, 1], tri[:, 2])
    # Decisive: float64 barycentrics > 1e-4 away from every edge (float32 rounding of a point
    # relative to |center| / scale can shift it by ~1e-7 * 10^(offset - scale)).
    rel = 1e-4 * max(1.0, 10.0 ** (log_offset - log_scale))
    with np.errstate(invalid="ignore"):
        margin = np.minimum(np.minimum(np.abs(b1), np.abs(b2)), np.abs(1 - b1 - b2))
        tmargin = np.abs(t64) > 1e-4
    decisive = np.isfinite(margin) & (margin > rel) & (np.abs(det) > 0) & (rel < 1e-2)
    decisive &= tmargin | ~np.isfinite(t64)
    np.testing.assert_array_equal(hit[decisive], np.isfinite(t64)[decisive])
    both = decisive & hit & np.isfinite(t64)
    np.testing.assert_allclose(t[both], t64[both], rtol=1e-3 + 1e-6 * rel)


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    log_scale=st.integers(-6, 6),
    log_offset=st.integers(-6, 6),
    s=st.sampled_from([0.5, 0.25, 1e-3, 1 - 1e-3]),
)
def test_shared_edge_and_vertex_rays_hit_one_of_two_triangles(seed, log_scale, log_offset, s):
    """Two triangles sharing the edge (b, c); rays through the point ``b + s (c - b)`` (inside the
    edge: the end points are corners of the quad, which rays may pass outside of) from random
    origins on the front side: the pair must report at least one hit (no crack)."""
    if log_offset - log_scale > 3:
        return  # float32 spacing of the offset > 1e-4 of the triangle: the edge point is not on it
    rng = np.random.default_rng(seed)
    sc, off = 10.0**log_scale, 10.0**log_offset
    c0 = rng.uniform(-1, 1, 3) * off
    a, b, c, e = (rng.uniform(-1, 1, (4, N, 3)) * sc + c0).astype(np.float32)
    # e mirrored across the edge so that the quad (a, b, e, c) is roughly planar and convex.
    mid = 0.5 * (b.astype(np.float64) + c)
    e = (2 * mid - a).astype(np.float32)
    p = (b.astype(np.float64) + s * (c.astype(np.float64) - b)).astype(np.float32)
    n = np.cross(b.astype(np.float64) - a, c.astype(np.float64) - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    dirs = rng.normal(size=(N, 3))
    dirs = dirs + 2.0 * n  # within the front hemisphere mostly
    o = (p + dirs * sc).astype(np.float32)
    d = (p.astype(np.float64) - o).astype(np.float32)
    h1 = np.asarray(_tri(o, d, a, b, c)[0])
    h2 = np.asarray(_tri(o, d, b, e, c)[0])
    # Transversal only: the ray must cross both faces' planes at > ~3 degrees.
    n2 = np.cross(e.astype(np.float64) - b, c.astype(np.float64) - b)
    n2 /= np.maximum(np.linalg.norm(n2, axis=1, keepdims=True), 1e-300)
    du = d / np.maximum(np.linalg.norm(d.astype(np.float64), axis=1, keepdims=True), 1e-300)
    transversal = (np.abs(np.sum(du * n, 1)) > 0.05) & (np.abs(np.sum(du * n2, 1)) > 0.05)
    transversal &= np.sum(n * n2, 1) > 0.5
    assert np.all((h1 | h2)[transversal]), np.nonzero(~(h1 | h2) & transversal)


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    log_scale=st.integers(-6, 6),
    log_offset=st.integers(-6, 6),
    zero_axis=st.integers(-1, 2),
    flat_axis=st.integers(-1, 2),
)
def test_box_of_a_hit_triangle_is_hit(seed, log_scale, log_offset, zero_axis, flat_axis):
    """Conservativeness: whenever the watertight test hits a triangle at t, the triangle's float32
    bounding box (flat along ``flat_axis``) is hit, with entry <= t up to a few ulps (measured: a
    flat box's entry can exceed the triangle's t by 1-2 ulps; traversal only culls with the entry
    against the best t, so this can at most change which of two tied faces is reported); and the
    slab test agrees with float64 on decisive rays. Rays with an exactly-zero direction component are
    included (half of each batch when ``zero_axis >= 0``), also those starting exactly on a box plane
    (``0 * inf``: the slab is then everything, as in the float64 oracle)."""
    tri, o, d = _batch(seed, log_scale, log_offset, zero_axis)
    if flat_axis >= 0:
        tri[:, :, flat_axis] = tri[:, :1, flat_axis]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    if zero_axis >= 0:  # adversarial: the first eighths (d = 0 on that axis) start on box planes
        q = N // 8
        o[:q, zero_axis] = lo[:q, zero_axis]
        o[q : 2 * q, zero_axis] = hi[q : 2 * q, zero_axis]
    hit, t, _, _ = (np.asarray(x) for x in _tri(o, d, tri[:, 0], tri[:, 1], tri[:, 2]))
    bh, tn = (np.asarray(x) for x in _box(o, d, lo, hi))
    ok = hit
    assert np.all(bh[ok])
    assert np.all(tn[ok] <= t[ok] * np.float32(1 + 8 * np.finfo(np.float32).eps))
    h64, tn64 = ray_box_f64(o, d, lo, hi)
    # decisive: the float64 entry/exit interval is not within 1e-4 (relative) of empty
    with np.errstate(all="ignore"):
        t0 = (lo.astype(np.float64) - o) / d
        t1 = (hi.astype(np.float64) - o) / d
        tf = np.where(d == 0, np.inf, np.maximum(t0, t1)).min(axis=1)
        gap = np.abs(tf - tn64) / np.maximum(np.abs(tf) + np.abs(tn64), 1e-300)
    gap = np.where(np.isnan(gap), 0.0, gap)
    decisive = (gap > 1e-4) & np.all(np.isfinite(o), 1)
    decisive &= np.all(hi > lo, axis=1) | (flat_axis >= 0)
    np.testing.assert_array_equal(bh[decisive], h64[decisive])


_SPHERE = shp.sphere(radius=1.0, subdivisions=2)


@jax.jit
def _mesh_hits(acc, o, d):
    h = jaxray.intersect(acc, o, d)
    return h.t, h.prim


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    log_scale=st.integers(-4, 4),
    log_offset=st.integers(-4, 4),
    kind=st.sampled_from(["random", "vertex", "silhouette"]),
)
def test_sphere_mesh_matches_float64(seed, log_scale, log_offset, kind):
    """Ray-sphere (jaxray spheres are icospheres, 320 faces here) through the BVH against a
    float64 brute-force Möller–Trumbore over every face, for random rays, rays aimed exactly at
    vertices and rays at the silhouette (aim points at 0.97-1.0 radii): decisive rays (float64
    barycentrics > rel from every edge on every face) agree on hit/miss and t, rays at vertices
    always hit (watertight), and every hit point lies between the mesh's inscribed radius and the
    analytic sphere (|x - c| in [r_in, 1] s up to float32 rounding)."""
    if log_offset - log_scale > 3:
        return  # the mesh's float32 vertices are too coarse relative to its size
    rng = np.random.default_rng(seed)
    v, f = _SPHERE
    s, off = 10.0**log_scale, 10.0**log_offset
    c = rng.uniform(-1, 1, 3) * off
    v32 = (v.astype(np.float64) * s + c).astype(np.float32)
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if kind == "vertex":  # from the vertex's own side, transversal (within ~35 deg of its normal)
        target = v32[rng.integers(0, len(v32), N)].astype(np.float64)
        vn = (target - c) / np.linalg.norm(target - c, axis=1, keepdims=True)
        u = vn + 0.4 * u
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = (c + 3.0 * s * u).astype(np.float32)
    if kind != "vertex":
        w = rng.normal(size=(N, 3))
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        r = rng.uniform(0, 1.2, (N, 1)) if kind == "random" else rng.uniform(0.97, 1.0, (N, 1))
        target = c + r * s * w
    d = (target - o.astype(np.float64)).astype(np.float32)
    t, prim = (np.asarray(x) for x in _mesh_hits(jaxray.build_accel(v32, f), o, d))
    assert not np.any(np.isnan(t)) and np.all((prim < 0) == np.isinf(t))
    tri = v32.astype(np.float64)[f]
    with np.errstate(all="ignore"):
        t64, b1, b2, det = ray_triangle_f64(
            o[:, None], d[:, None], tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]
        )
        margin = np.minimum(np.minimum(np.abs(b1), np.abs(b2)), np.abs(1 - b1 - b2))
    t64 = t64.min(axis=1)
    rel = 1e-4 * max(1.0, 10.0 ** (log_offset - log_scale))
    decisive = np.all((margin > rel) | (det == 0), axis=1)
    np.testing.assert_array_equal(np.isfinite(t)[decisive], np.isfinite(t64)[decisive])
    both = decisive & np.isfinite(t) & np.isfinite(t64)
    np.testing.assert_allclose(t[both], t64[both], rtol=1e-4 + 1e-6 * rel)
    if kind == "vertex":
        assert np.all(prim >= 0)
    hit = prim >= 0
    x = o[hit].astype(np.float64) + t[hit, None] * d[hit].astype(np.float64)
    dist = np.linalg.norm(x - c, axis=1) / s
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r_in = np.min(np.abs(np.sum((tri[:, 0] - c) * n, axis=1))) / s
    slack = 1e-4 * max(1.0, 10.0 ** (log_offset - log_scale))
    assert np.all(dist >= r_in - slack) and np.all(dist <= 1.0 + slack), (dist.min(), dist.max())
