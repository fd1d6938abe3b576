"""Degenerate geometry and rays: parallel and grazing rays, zero-area and needle triangles,
duplicate/coplanar overlapping triangles, rays starting on a surface, tmax = 0, zero direction
components, huge and tiny coordinates. Outputs must be finite (t may be +inf), ``prim == -1``
exactly when ``t == inf``, the BVH must agree with the brute-force oracle, and decisive rays (float64
answer far from any edge) must agree with the float64 oracle run under ``jax.enable_x64``."""

import warnings

import jax
import numpy as np
import pytest

import jaxray
from jaxray.accel import intersect_brute

from . import RayCase, intersect, occluded, ray_triangle_f64

F32 = np.float32


def _quad(z=0.0, s=1.0):
    v = F32([[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]])
    return v, np.int32([[0, 1, 2], [0, 2, 3]])


def _grid_rays(n, z0, dz, span=0.9, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-span, span, (n, 2))
    o = np.concatenate([xy, np.full((n, 1), z0)], 1).astype(F32)
    d = np.tile(F32([0, 0, dz]), (n, 1))
    return o, d


def _cases():
    cases = []
    v, f = _quad()
    # Rays parallel to the plane, in it and just above it.
    o = F32([[-2, 0, 0], [-2, 0, 1e-7], [-2, 0.3, 0], [0, -2, 0]])
    d = F32([[1, 0, 0], [1, 0, 0], [1, 0.1, 0], [0, 1, 0]])
    cases.append(RayCase("parallel", v, f, o, d, expect_hit=[False, False, False, False]))
    # Grazing rays (angle 1e-3 .. 1e-6 rad) from far away.
    ang = np.array([1e-3, 1e-4, 1e-5, 1e-6])
    o = np.stack([-1e3 * np.cos(ang) + 0.1, np.zeros(4), 1e3 * np.sin(ang)], 1).astype(F32)
    d = np.stack([np.cos(ang), np.zeros(4), -np.sin(ang)], 1).astype(F32)
    cases.append(RayCase("grazing", v, f, o, d, expect_hit=[True, None, None, None]))
    # Zero-area (point, collinear) and needle triangles next to a good one.
    vz = F32(
        [
            [0, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            [1, 0, 0],
            [2, 0, 0],
            [0, 0, 0],
            [1, 1e-6, 0],
            [2, 0, 0],
            [0, -1, 0],
            [2, -1, 0],
            [1, -2, 0],
        ]
    )
    fz = np.int32([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]])
    o = F32([[0, 0, 1], [1, 0, 1], [1, 5e-7, 1], [1, -1.5, 1], [1, 0, -1]])
    d = F32([[0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, 1]])
    cases.append(
        RayCase("zero_area_and_needle", vz, fz, o, d, expect_hit=[None, None, None, True, None])
    )
    # Duplicate and coplanar overlapping triangles: ties broken by the smaller face index.
    vd = np.concatenate([v, v, v * F32(0.5)])
    fd = np.concatenate([f, f + 4, f + 8])
    o, d = _grid_rays(256, 1.0, -1.0)
    cases.append(
        RayCase("duplicate_coplanar", vd, fd, o, d, expect_hit=[True] * 256, extra={"prim_max": 1})
    )
    # Rays starting exactly on the surface (t would be 0: not a hit), pointing away and into it.
    o, d = _grid_rays(64, 0.0, 1.0, seed=1)
    o2, d2 = _grid_rays(64, 0.0, -1.0, seed=2)
    cases.append(
        RayCase(
            "origin_on_surface",
            v,
            f,
            np.concatenate([o, o2]),
            np.concatenate([d, d2]),
            expect_hit=[None] * 128,
        )
    )
    # tmax = 0 and tmax = tiny: never a hit.
    o, d = _grid_rays(64, 1.0, -1.0, seed=3)
    cases.append(RayCase("tmax_zero", v, f, o, d, tmax=F32(0.0), expect_hit=[False] * 64))
    # Directions with zero components (inf in 1/d), including along an edge and at a vertex.
    o = F32([[0.5, 0.5, 1], [0, 0, 1], [1, 1, 1], [-1, 0, 1], [0.5, -2, 0.5], [0.2, 0.1, 1]])
    d = F32([[0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 1, -0.25], [0, 0, -1e-30]])
    cases.append(
        RayCase(
            "zero_direction_components", v, f, o, d, expect_hit=[True, True, True, True, None, True]
        )
    )
    # Zero direction: no hit, no nan.
    o = F32([[0, 0, 1], [0.5, 0.5, 0]])
    d = F32([[0, 0, 0], [0, 0, 0]])
    cases.append(RayCase("zero_direction", v, f, o, d, expect_hit=[False, False]))
    # Huge and tiny coordinates.
    # Woop's test forms edge functions ~|x|^2 and T ~ |x|^3 (x: coordinates relative to the ray
    # origin): within |x| in ~[1e-12, 1e12] rays must hit; beyond, T overflows to inf or underflows
    # to 0 and the ray may miss (measured: 1e15 and 1e-15 miss), but never produces nan.
    for name, s, z0, e in (
        ("huge_1e12", 1e12, 3e12, True),
        ("huge_1e6_offset", 1.0, 1e6, True),
        ("tiny_1e-12", 1e-12, 3e-12, True),
        ("huge_1e15", 1e15, 3e15, None),
        ("tiny_1e-15", 1e-15, 3e-15, None),
        ("huge_1e30", 1e30, 3e30, None),
        ("tiny_1e-30", 1e-30, 3e-30, None),
        ("denormal_1e-38", 1e-38, 3e-38, None),
    ):
        vv = v.astype(np.float64) * s + np.float64([0, 0, z0 if "offset" in name else 0])
        o, d = _grid_rays(64, 1.0, -1.0, seed=4)
        o = (
            o.astype(np.float64) * np.float64([s, s, z0 if "offset" not in name else 1])
            + np.float64([0, 0, z0 if "offset" in name else 0])
        ).astype(F32)
        cases.append(RayCase(name, vv.astype(F32), f, o, d, expect_hit=[e] * 64))
    return {c.name: c for c in cases}


RAY_CASES = _cases()
R_PAD = 256  # every case padded to the same ray count (and a tmax array): compiled code is shared


def _padded(c):
    n = len(c.origins)
    idx = np.minimum(np.arange(R_PAD), n - 1)
    tm = np.broadcast_to(F32(np.inf if c.tmax is None else c.tmax), (n,))
    return c.origins[idx], c.directions[idx], tm[idx], n


def _check_hits(h, n):
    t, prim, uv = (np.asarray(x) for x in (h.t, h.prim, h.uv))
    assert t.shape == (n,) and prim.shape == (n,)
    assert not np.any(np.isnan(t)) and np.all(np.isfinite(uv))
    assert np.all((prim < 0) == np.isinf(t)), "prim -1 <=> t inf"
    assert np.all(t[prim >= 0] > 0)
    return t, prim


@pytest.mark.parametrize("name", list(RAY_CASES))
def test_degenerate_case(name):
    c = RAY_CASES[name]
    n = len(c.origins)
    acc = jaxray.build_accel(c.vertices, c.faces)
    o, d, tm_pad, _ = _padded(c)
    h = intersect(acc, o, d, tm_pad)
    t, prim = _check_hits(h, R_PAD)
    ref = intersect_brute(c.vertices, c.faces, o, d, tm_pad)
    tr, pr = _check_hits(ref, R_PAD)
    t, prim, tr, pr = t[:n], prim[:n], tr[:n], pr[:n]
    np.testing.assert_array_equal(prim, pr)
    blocked = np.asarray(occluded(acc, o, d, np.minimum(tm_pad, F32(3e38))))[:n]
    np.testing.assert_array_equal(blocked, pr >= 0)
    for i, e in enumerate(c.expect_hit or []):
        if e is not None:
            assert (pr[i] >= 0) == e, (name, i, c.origins[i], c.directions[i], tr[i])
    if "prim_max" in c.extra:
        assert pr.max() <= c.extra["prim_max"]


@pytest.mark.parametrize("name", list(RAY_CASES))
def test_degenerate_case_matches_float64_oracle(name):
    """Float32 vs the same oracle in float64 (and a numpy float64 Möller–Trumbore) on decisive rays:
    those whose float64 barycentrics are > 1e-3 inside or outside every triangle."""
    c = RAY_CASES[name]
    if not 1e-12 <= np.abs(c.vertices).max() <= 1e12:
        pytest.skip("outside the float32 range of the edge-function products: float32 misses")
    o, d, tm_pad, n = _padded(c)
    r32 = intersect_brute(c.vertices, c.faces, o, d, tm_pad)
    with jax.enable_x64(True):
        r64 = intersect_brute(
            c.vertices.astype(np.float64),
            c.faces,
            o.astype(np.float64),
            d.astype(np.float64),
            tm_pad.astype(np.float64),
        )
        p64, t64 = np.asarray(r64.prim)[:n], np.asarray(r64.t)[:n]
        assert np.asarray(r64.t).dtype == np.float64
    tri = c.vertices.astype(np.float64)[c.faces]
    with np.errstate(all="ignore"):
        _, b1, b2, det = ray_triangle_f64(
            c.origins[:, None],
            c.directions[:, None],
            tri[None, :, 0],
            tri[None, :, 1],
            tri[None, :, 2],
        )
        margin = np.minimum(np.minimum(np.abs(b1), np.abs(b2)), np.abs(1 - b1 - b2))
    tm = np.inf if c.tmax is None else float(c.tmax)
    decisive = np.all((margin > 1e-3) | (det == 0) | ~np.isfinite(margin), axis=1) & (tm > 0)
    p32 = np.asarray(r32.prim)[:n]
    np.testing.assert_array_equal(p32[decisive] >= 0, p64[decisive] >= 0)
    hit = decisive & (p64 >= 0)
    np.testing.assert_allclose(np.asarray(r32.t)[:n][hit], t64[hit], rtol=1e-5)


@pytest.mark.parametrize("s", [1e19, 1e30, 3e38])
def test_bvh_build_does_not_overflow(s):
    """SAH box areas are products of float32 extents: computed in float64 they stay finite for
    any float32 scene (extents up to 6.8e38), so the build warns nothing (float32 products overflow
    above ~1.8e19: RuntimeWarning, inf costs) and its SAH cost is finite."""
    v, f = _quad(s=s)
    v = np.concatenate([v, v * F32(0.5) + F32([0, 0, s / 4])])
    f = np.concatenate([f, f + 4, f[:, ::-1] + 4])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        acc = jaxray.build_accel(v, f, leaf_size=1)
    assert np.isfinite(acc.stats["sah_cost"]) and acc.stats["sah_cost"] > 0
    assert acc.stats["n_triangles"] == len(f) and acc.stats["n_leaves"] == len(f)
    # (the triangle test itself is float32-limited to |x| <~ 1e12: see the huge_* cases)
