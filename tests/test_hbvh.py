"""HBVH: exact agreement with the brute-force oracle (every node-test mode exercised), spheres that
hold their subtrees, and the cost model / tightness statistics recomputed independently."""

import itertools

import equinox as eqx
import numpy as np
import pytest
import trimesh

from jaxray.accel import (
    HBVH,
    AbstractAccel,
    build_accel,
    intersect,
    intersect_brute,
    occluded,
    occluded_brute,
)
from jaxray.accel._traverse import leaf_code
from jaxray.data import data_path

from .test_accel import _check_closest, _rays_at, _soup

LOWRES = data_path("stanford", "bunny_npm_lowres.ply")
_intersect = eqx.filter_jit(intersect)
_occluded = eqx.filter_jit(occluded)

# (options, which modes the bunny build must use): the defaults; box-corner spheres; spheres made
# cheap (sphere tests dominate); the lanes cost model (tightest volume; on the bunny's flat nodes
# that is nearly always the box: "both" is exercised on a round mesh below)
VARIANTS = {
    "tight": ({}, ()),
    "box_spheres": ({"sphere": "box"}, ()),
    "cheap_spheres": ({"sphere_cost": 0.05, "box_cost": 1.0}, ("sphere",)),
    "lanes": ({"cost_model": "lanes"}, ()),
}


def _rows(acc):
    nodes = np.asarray(acc.nodes)
    n_inner = int(acc.stats["n_inner"])
    n_rows = nodes.shape[0]
    refs = np.ascontiguousarray(nodes[:n_inner, 12:14]).view(np.int32).astype(np.int64)
    modes = np.ascontiguousarray(nodes[:n_inner, 14:16]).view(np.int32).astype(np.int64)
    lo = np.stack([nodes[:n_inner, 0:3], nodes[:n_inner, 6:9]], 1).astype(np.float64)
    hi = np.stack([nodes[:n_inner, 3:6], nodes[:n_inner, 9:12]], 1).astype(np.float64)
    cen = np.stack([nodes[:n_inner, 16:19], nodes[:n_inner, 20:23]], 1)
    rad = np.stack([nodes[:n_inner, 19], nodes[:n_inner, 23]], 1)
    return refs, modes, lo, hi, cen, rad, n_rows


def _leaf_range(acc, ref):
    code = leaf_code(ref, acc.nodes.dtype)
    return code >> acc.leaf_bits, (code & ((1 << acc.leaf_bits) - 1)) + 1


def _subtree_rows(acc, refs, n_rows, ref):
    """Triangle rows (leaf order) under a child reference, by plain recursion."""
    if ref == n_rows:
        return []
    if ref < 0:
        s, c = _leaf_range(acc, ref)
        return list(range(s, s + c))
    return _subtree_rows(acc, refs, n_rows, refs[ref, 0]) + _subtree_rows(
        acc, refs, n_rows, refs[ref, 1]
    )


@pytest.fixture(scope="module")
def bunny():
    if not LOWRES.exists():
        pytest.skip(f"test mesh {LOWRES} not found (set JAXRAY_DATA to the data folder)")
    m = trimesh.load(LOWRES, process=False)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int64)
    accs = {k: build_accel(V, F, kind="hbvh", lanes=256, **o) for k, (o, _) in VARIANTS.items()}
    return V, F, accs


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_matches_brute_on_bunny(bunny, variant):
    V, F, accs = bunny
    acc = accs[variant]
    assert isinstance(acc, HBVH) and isinstance(acc, AbstractAccel)
    for m in VARIANTS[variant][1]:
        assert acc.stats["mode_counts"][m] > 0.2 * acc.stats["n_inner"], acc.stats["mode_counts"]
    o, d = _rays_at(V, 3000, seed=0)
    # and 1000 rays starting inside the mesh's spheres/boxes (origins near the surface), in the
    # same closest-hit query: one compiled traversal (two ray counts compiled two)
    rng = np.random.default_rng(2)
    o2 = (V[rng.integers(0, len(V), 1000)] + rng.normal(size=(1000, 3)) * 0.002).astype(np.float32)
    d2 = rng.normal(size=(1000, 3)).astype(np.float32)
    oo, dd = np.concatenate([o, o2]), np.concatenate([d, d2])
    b = intersect_brute(V, F, oo, dd)
    assert 0.2 < float(np.mean(np.asarray(b.prim)[:3000] >= 0)) < 0.95
    _check_closest(V, F, _intersect(acc, oo, dd), b, oo, dd)
    bt = np.where(np.isfinite(np.asarray(b.t)), np.asarray(b.t), 1.0)[:3000]
    tmax = (bt * np.random.default_rng(1).uniform(0.5, 1.5, size=len(bt))).astype(np.float32)
    np.testing.assert_array_equal(
        np.asarray(_occluded(acc, o, d, tmax)), np.asarray(occluded_brute(V, F, o, d, tmax))
    )


@pytest.mark.parametrize(
    "variant", [pytest.param("lanes", marks=pytest.mark.slow), "cheap_spheres"]
)
def test_matches_brute_on_round_mesh(variant):
    m = trimesh.creation.icosphere(subdivisions=4)
    V = (np.asarray(m.vertices) * [2.0, 1.0, 1.5]).astype(np.float32)
    F = np.asarray(m.faces, np.int64)
    acc = build_accel(V, F, kind="hbvh", lanes=256, **VARIANTS[variant][0])
    used = acc.stats["mode_counts"]
    assert used["sphere" if variant == "cheap_spheres" else "both"] > 0, used
    o, d = _rays_at(V, 2000, seed=5)
    rng = np.random.default_rng(6)
    o2 = rng.uniform(-0.5, 0.5, size=(1000, 3)).astype(np.float32)  # inside the closed mesh:
    d2 = rng.normal(size=(1000, 3)).astype(np.float32)  # every ray hits
    # both ray sets in one closest-hit query: one compiled traversal (two ray counts compiled two)
    oo, dd = np.concatenate([o, o2]), np.concatenate([d, d2])
    b = intersect_brute(V, F, oo, dd)
    h = _intersect(acc, oo, dd)
    _check_closest(V, F, h, b, oo, dd)
    assert (np.asarray(h.prim)[2000:] >= 0).all()
    tmax = np.where(np.isfinite(np.asarray(b.t)), np.asarray(b.t), 1.0)[:2000].astype(np.float32)
    np.testing.assert_array_equal(  # tmax exactly at the hit: strict, so not occluded
        np.asarray(_occluded(acc, o, d, tmax)), np.asarray(occluded_brute(V, F, o, d, tmax))
    )


@pytest.mark.slow
def test_tmax_and_active(bunny):
    V, F, accs = bunny
    acc = accs["lanes"]
    o, d = _rays_at(V, 1000, seed=3)
    full = _intersect(acc, o, d)
    ft = np.asarray(full.t)
    tmax = np.where(np.arange(len(ft)) % 2 == 0, ft * 1.001, ft * 0.999)
    tmax = np.where(np.isfinite(tmax), tmax, 10.0).astype(np.float32)
    _check_closest(V, F, _intersect(acc, o, d, tmax), intersect_brute(V, F, o, d, tmax), o, d)
    active = np.random.default_rng(4).random(len(o)) < 0.4
    ha = _intersect(acc, o, d, None, active)
    np.testing.assert_array_equal(np.asarray(ha.prim)[active], np.asarray(full.prim)[active])
    assert (np.asarray(ha.prim)[~active] == -1).all()
    assert not np.asarray(_occluded(acc, o, d, 10.0, active))[~active].any()


@pytest.mark.parametrize("kind", ["random", "coplanar", "axis_aligned", "degenerate"])
@pytest.mark.parametrize("variant", ["tight", "cheap_spheres", "lanes"])
def test_matches_brute_on_soups(kind, variant):
    V, F = _soup(kind, seed=7)
    acc = build_accel(V, F, kind="hbvh", lanes=256, **VARIANTS[variant][0])
    rng = np.random.default_rng(11)
    n = 1500
    o = (rng.normal(size=(n, 3)) * 6).astype(np.float32)
    tgt = V[rng.integers(0, len(V), n)] + rng.normal(size=(n, 3)).astype(np.float32) * 0.3
    if kind in ("coplanar", "axis_aligned"):  # also rays exactly at vertices, and axis-parallel
        tgt[: n // 3] = V[rng.integers(0, len(V), n // 3)]
        o[n // 3 : n // 2] = (
            tgt[n // 3 : n // 2]
            + np.float32(5) * np.eye(3, dtype=np.float32)[rng.integers(0, 3, n // 2 - n // 3)]
        )
    d = (tgt - o).astype(np.float32)
    _check_closest(V, F, _intersect(acc, o, d), intersect_brute(V, F, o, d), o, d)
    np.testing.assert_array_equal(
        np.asarray(_occluded(acc, o, d, 1.0)), np.asarray(occluded_brute(V, F, o, d, 1.0))
    )


def test_empty_and_single_triangle():
    V = np.zeros((3, 3), np.float32)
    o = np.ones((5, 3), np.float32)
    d = -np.ones((5, 3), np.float32)
    for FF in (np.array([[0, 1, 2]]), np.zeros((0, 3), np.int64)):
        acc = build_accel(V, FF, kind="hbvh", lanes=64)
        assert (np.asarray(_intersect(acc, o, d).prim) == -1).all()
        assert not np.asarray(_occluded(acc, o, d, 10.0)).any()
    V = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32)
    acc = build_accel(V, np.array([[0, 1, 2]]), kind="hbvh", lanes=64, **VARIANTS["lanes"][0])
    # five rays like the empty queries' (same structure shapes and statics): their compiled
    # traversal instead of one of its own
    z1 = np.tile(np.float32([[0, 0, 1]]), (5, 1))  # from (0, 0, 1) along -z
    h = _intersect(acc, z1, -z1)
    assert (np.asarray(h.prim) == 0).all() and np.asarray(h.t) == pytest.approx(1.0)


def test_bad_options():
    V, F = _soup("random", seed=1, n=20)
    with pytest.raises(ValueError, match="sphere must be one of"):
        build_accel(V, F, kind="hbvh", sphere="ritter2")
    with pytest.raises(ValueError, match="cost_model"):
        build_accel(V, F, kind="hbvh", cost_model="fast")
    with pytest.raises(ValueError, match="sphere_cost must be > 0"):
        build_accel(V, F, kind="hbvh", sphere_cost=0.0)


@pytest.fixture(scope="module")
def small():
    m = trimesh.creation.icosphere(subdivisions=2)
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])
    V = (np.asarray(m.vertices) @ rot[:3, :3].T * [3.0, 1.0, 0.5]).astype(np.float32)
    return V, np.asarray(m.faces, np.int64)


@pytest.mark.parametrize("sphere", ["tight", "box"])
def test_spheres_hold_their_subtrees(small, sphere):
    V, F = small
    acc = build_accel(V, F, kind="hbvh", leaf_size=2, sphere=sphere)
    refs, _, lo, hi, cen, rad, n_rows = _rows(acc)
    tris = np.asarray(acc.tris)[:, :9].astype(np.float64).reshape(-1, 3, 3)
    box_r = 0.5 * np.linalg.norm(hi - lo, axis=-1)
    checked = 0
    for i, c in itertools.product(range(refs.shape[0]), range(2)):
        rows = _subtree_rows(acc, refs, n_rows, refs[i, c])
        if not rows:
            assert rad[i, c] < 0
            continue
        pts = tris[rows].reshape(-1, 3)
        dist = np.linalg.norm(pts - cen[i, c].astype(np.float64), axis=1)
        assert dist.max() <= rad[i, c], (i, c)  # rounded-up radius holds every vertex exactly
        assert (pts >= lo[i, c]).all() and (pts <= hi[i, c]).all()
        # tight: never larger than the box-corner sphere; box: it is the box-corner sphere
        assert rad[i, c] <= box_r[i, c] * (1 + 1e-5)
        if sphere == "box":
            assert rad[i, c] >= box_r[i, c] * (1 - 1e-6)
        checked += 1
    assert checked == 2 * refs.shape[0] - 1 or checked >= refs.shape[0]


def _direct_cost(acc, modes, box_cost, sphere_cost, tri_cost, lanes=False):
    """The cost model evaluated by walking the tree (no DP)."""
    refs, _, lo, hi, _, rad, n_rows = _rows(acc)
    e = np.maximum(hi - lo, 0)
    a_box = e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]
    a_sph = 2 * np.pi * rad.astype(np.float64) ** 2
    A = np.stack([a_box, a_sph, np.minimum(a_box, a_sph)], -1)
    rl, rh = lo[0].min(0), hi[0].max(0)
    re = rh - rl
    a_root = re[0] * re[1] + re[1] * re[2] + re[2] * re[0]
    C = [box_cost, sphere_cost, box_cost + sphere_cost]
    if lanes:
        C = [box_cost + sphere_cost] * 3

    def visit(row, p):
        total = 0.0
        for c in range(2):
            r = refs[row, c]
            if r == n_rows:
                total += p * box_cost  # empty slot: its (empty) box is still tested
                continue
            m = modes[row, c]
            total += p * C[m]
            pc = A[row, c, m] / a_root
            if r < 0:
                total += pc * _leaf_range(acc, r)[1] * tri_cost
            else:
                total += visit(r, pc)
        return total

    return visit(0, 1.0)


@pytest.mark.parametrize(
    "costs", [{}, {"sphere_cost": 0.2, "box_cost": 0.6, "tri_cost": 2.0}, {"cost_model": "lanes"}]
)
def test_cost_model_is_the_optimum(small, costs):
    V, F = small
    acc = build_accel(V, F, kind="hbvh", leaf_size=2, **costs)
    s = acc.stats
    bc, sc, tc = s["box_cost"], s["sphere_cost"], s["tri_cost"]
    lanes = s["cost_model"] == "lanes"
    _, modes, *_ = _rows(acc)
    assert _direct_cost(acc, modes, bc, sc, tc, lanes) == pytest.approx(s["sah_cost"], rel=1e-9)
    box_only = np.zeros_like(modes)  # the plain BVH: boxes only, at box_cost
    assert _direct_cost(acc, box_only, bc, sc, tc) == pytest.approx(s["bvh_sah_cost"], rel=1e-9)
    if not lanes:  # the BVH's assignment is one the DP could pick
        assert s["sah_cost"] <= s["bvh_sah_cost"]
    else:  # every test pays for both volumes: more than the BVH unless spheres cull a lot
        assert s["sah_cost"] <= _direct_cost(acc, box_only, bc, sc, tc, lanes)
    rng = np.random.default_rng(0)
    refs = _rows(acc)[0]
    empty = refs == _rows(acc)[-1]
    for _ in range(30):  # no other assignment is cheaper
        other = np.where(empty, 0, rng.integers(0, 3, size=modes.shape))
        assert _direct_cost(acc, other, bc, sc, tc, lanes) >= s["sah_cost"] * (1 - 1e-12)
    if not costs:  # default constants: the box-only model is the BVH's own SAH cost
        bvh = build_accel(V, F, kind="bvh", leaf_size=2)
        assert s["bvh_sah_cost"] == pytest.approx(bvh.stats["sah_cost"], rel=1e-5)


def test_tightness_and_hierarchy_cost(small):
    V, F = small
    acc = build_accel(V, F, kind="hbvh", leaf_size=2, cost_model="lanes")
    refs, modes, lo, hi, _, rad, n_rows = _rows(acc)
    s = acc.stats
    vb = np.prod(np.maximum(hi - lo, 0), axis=-1)
    vs = 4 / 3 * np.pi * rad.astype(np.float64) ** 3
    vol = np.stack([vb, vs, np.minimum(vb, vs)], -1)
    chosen = np.take_along_axis(vol, modes[..., None], 2)[..., 0]
    rl, rh = lo[0].min(0), hi[0].max(0)
    v_root = np.prod(rh - rl)
    nonempty = refs != n_rows
    for key, v in (("hierarchy_cost", chosen), ("bvh_hierarchy_cost", vb)):
        assert s[key] == pytest.approx((v_root + v[nonempty].sum()) / v_root, rel=1e-9)
    for key, v in (("tightness_mean", chosen), ("bvh_tightness_mean", vb)):
        taus = []
        for row in range(refs.shape[0]):
            parent = v_root
            if row:
                i, c = np.argwhere(refs == row)[0]
                parent = v[i, c]
            taus.append(parent / v[row].sum())
        assert s[key] == pytest.approx(np.mean(taus), rel=1e-9)
    # box intersected with the sphere where that is smaller: never looser than the boxes alone
    assert s["hierarchy_cost"] <= s["bvh_hierarchy_cost"]
    assert s["mode_counts"]["both"] > 0
