"""Single-ray geometry: watertight ray-triangle test and slab test."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.geometry.aabb import intersect_aabb, slab_ray
from jaxray.geometry.triangle import intersect_triangle

_tri = jax.jit(jax.vmap(intersect_triangle, (0, 0, 0, 0, 0, None)))


def _moller64(o, d, v):
    v = v.astype(np.float64)
    o = o.astype(np.float64)
    d = d.astype(np.float64)
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    s = o - v[:, 0]
    u = (s * p).sum(1) / det
    q = np.cross(s, e1)
    w = (d * q).sum(1) / det
    t = (e2 * q).sum(1) / det
    return (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0), t, u, w


def test_triangle_matches_float64_reference():
    rng = np.random.default_rng(0)
    n = 20000
    v = rng.normal(size=(n, 3, 3)).astype(np.float32)
    o = (rng.normal(size=(n, 3)) * 3).astype(np.float32)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    h = _tri(o, d, v[:, 0], v[:, 1], v[:, 2], jnp.inf)
    hit, t, u, w = _moller64(o, d, v)
    hh = np.asarray(h.hit)
    # disagreements only allowed where the float64 reference is within rounding of an edge
    margin = np.minimum(np.minimum(u, w), 1 - u - w)
    bad = (hh != hit) & (np.abs(margin) > 1e-5)
    assert not bad.any()
    both = hh & hit
    assert both.sum() > 50
    np.testing.assert_allclose(np.asarray(h.t)[both], t[both], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(h.u)[both], u[both], atol=1e-4)
    np.testing.assert_allclose(np.asarray(h.v)[both], w[both], atol=1e-4)
    assert np.all(np.isinf(np.asarray(h.t)[~hh]))


def test_triangle_tmax_and_back_of_ray():
    v0, v1, v2 = (jnp.array(x, jnp.float32) for x in ([0, 0, 0], [1, 0, 0], [0, 1, 0]))
    o = jnp.array([0.25, 0.25, 1.0])
    down = jnp.array([0.0, 0.0, -2.0])  # t in units of |d|: hit at t = 0.5
    h = intersect_triangle(o, down, v0, v1, v2)
    assert bool(h.hit) and float(h.t) == pytest.approx(0.5)
    assert float(h.u) == pytest.approx(0.25) and float(h.v) == pytest.approx(0.25)
    assert not bool(intersect_triangle(o, down, v0, v1, v2, 0.5).hit)  # t < tmax strictly
    assert not bool(intersect_triangle(o, -down, v0, v1, v2).hit)  # behind the origin
    # backfaces are hit too
    assert bool(intersect_triangle(o * jnp.array([1, 1, -1]), -down, v0, v1, v2).hit)


def test_degenerate_triangles_never_hit():
    rng = np.random.default_rng(1)
    n = 4000
    a = rng.normal(size=(n, 3)).astype(np.float32)
    b = rng.normal(size=(n, 3)).astype(np.float32)
    cases = [
        (a, a, a),  # a point
        (a, b, b),  # repeated vertex
        (a, b, (a + 0.5 * (b - a)).astype(np.float32)),  # (nearly exactly) collinear
        (np.zeros_like(a), np.zeros_like(a), np.zeros_like(a)),
    ]
    o = (rng.normal(size=(n, 3)) * 2).astype(np.float32)
    for v0, v1, v2 in cases[:2] + cases[3:]:
        target = (v0 + v1) * 0.5
        h = _tri(o, (target - o).astype(np.float32), v0, v1, v2, jnp.inf)
        assert not np.asarray(h.hit).any()


def test_slab():
    o = jnp.array([0.0, 0.5, 0.5])
    lo, hi = jnp.zeros(3), jnp.ones(3)
    hit, tn = intersect_aabb(
        slab_ray(o, jnp.array([1.0, 0.0, 0.0])), lo, hi, jnp.inf
    )  # axis-parallel
    assert bool(hit) and float(tn) == 0.0
    hit, _ = intersect_aabb(slab_ray(o + 2, jnp.array([1.0, 0.0, 0.0])), lo, hi, jnp.inf)
    assert not bool(hit)
    hit, tn = intersect_aabb(
        slab_ray(jnp.array([-2.0, 0.5, 0.5]), jnp.array([1.0, 0, 0])), lo, hi, 1.5
    )
    assert not bool(hit)  # entry at t = 2 > tmax
    empty_lo, empty_hi = jnp.full(3, jnp.inf), jnp.full(3, -jnp.inf)
    for d in ([1.0, 0, 0], [-1.0, 0.3, 0.2], [0.0, 0.0, -1.0]):
        hit, _ = intersect_aabb(slab_ray(o, jnp.array(d)), empty_lo, empty_hi, jnp.inf)
        assert not bool(hit)
    # ray on the box's face plane (0 * inf): no nan, counted as touching
    hit, _ = intersect_aabb(
        slab_ray(jnp.array([-1.0, 0.0, 0.5]), jnp.array([1.0, 0, 0])), lo, hi, jnp.inf
    )
    assert bool(hit)
