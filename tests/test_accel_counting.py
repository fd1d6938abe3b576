"""Host-side traversal counters (jaxray.accel.counting): the replayed traversal of every structure
finds the same closest hits as the brute-force oracle, and its counts obey the bounds each
structure must respect."""

import numpy as np
import pytest
import trimesh

from jaxray.accel import build_accel, intersect_brute
from jaxray.accel.counting import COUNT_KEYS, traversal_counts

KINDS = ["bvh", "bvh4", "bvh8", "hbvh", "kdtree", "octree", "bsp"]


@pytest.fixture(scope="module")
def mesh():
    m = trimesh.creation.icosphere(subdivisions=4)
    bump = 1 + 0.05 * np.random.default_rng(3).standard_normal((len(m.vertices), 1))
    return (np.asarray(m.vertices) * bump).astype(np.float32), np.asarray(m.faces)


def _rays(v, n, seed):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 3))
    o = 3 * u / np.linalg.norm(u, axis=1, keepdims=True)
    d = 0.6 * rng.standard_normal((n, 3)) - o
    return o.astype(np.float32), d.astype(np.float32)


@pytest.fixture(scope="module")
def rays(mesh):
    v, f = mesh
    o, d = _rays(v, 300, 0)
    return o, d, intersect_brute(v, f, o, d)


# hbvh: the default cost model puts some nodes in sphere mode on this round mesh; the lanes
# model puts every node in "both" mode
CASES = [(k, {}) for k in KINDS] + [("hbvh", {"cost_model": "lanes"})]


@pytest.mark.parametrize(("kind", "options"), CASES)
def test_counts_bounds(mesh, rays, kind, options):
    v, f = mesh
    o, d, brute = rays
    accel = build_accel(v, f, kind=kind, lanes=64, **options)
    if kind == "hbvh":
        modes = accel.stats["mode_counts"]
        if options:
            assert modes["both"] > 0 and modes["box"] == modes["sphere"] == 0
        else:
            assert modes["sphere"] > 0
    c = traversal_counts(accel, v, f, o, d)
    hit = np.asarray(brute.prim) >= 0
    assert 0.2 < hit.mean() < 0.95
    # the replay finds the oracle's closest hits (float64 Moller-Trumbore vs float32 watertight)
    assert ((c["t"] < np.inf) == hit).mean() > 0.99
    both = hit & (c["t"] < np.inf)
    np.testing.assert_allclose(c["t"][both], np.asarray(brute.t)[both], rtol=1e-4)
    assert set(COUNT_KEYS) <= set(c)
    if kind.startswith("bvh"):
        width = getattr(accel, "width", 2)
        assert (c["box"] == width * c["inner"]).all()
        assert (c["sphere"] == 0).all() and (c["plane"] == 0).all()
    elif kind == "hbvh":  # two children per visit, each by box, sphere or both
        assert (c["plane"] == 0).all() and (c["sphere"] > 0).any()
        assert (2 * c["inner"] <= c["box"] + c["sphere"]).all()
        assert (c["box"] + c["sphere"] <= 4 * c["inner"]).all()
    elif kind == "octree":
        assert (c["box"] == 8 * c["inner"]).all() and (c["sphere"] == 0).all()
    else:  # kd-tree, BSP: one plane per visit
        assert (c["plane"] == c["inner"]).all() and (c["box"] == 0).all()
    # a hit needs a leaf; a leaf visit tests at least one triangle (the BVHs' at most leaf_size)
    assert (c["leaf"][hit] >= 1).all()
    assert (c["tri"] >= c["leaf"]).all()
    if kind in ("bvh", "bvh4", "bvh8", "hbvh"):
        assert (c["inner"] >= 1).all()  # the root is always visited
        assert (c["tri"] <= accel.leaf_size * c["leaf"]).all()
    # far fewer tests than brute force (1280 triangles), and misses cost less than hits
    assert c["tri"].mean() < 0.05 * len(f)
    assert c["tri"][~hit].mean() < c["tri"][hit].mean()
    # any-hit never does more work than closest-hit, and finds a hit exactly where one exists
    a = traversal_counts(accel, v, f, o, d, any_hit=True)
    assert ((a["t"] < np.inf) == (c["t"] < np.inf)).all()
    assert (a["tri"] <= c["tri"]).all() and (a["inner"] <= c["inner"]).all()
    assert (a["tri"] < c["tri"]).any()


def test_wide_rows_visit_fewer_nodes(mesh):
    v, f = mesh
    o, d = _rays(v, 300, 1)
    n = {
        k: traversal_counts(build_accel(v, f, kind=k, lanes=64), v, f, o, d)["inner"].mean()
        for k in ("bvh", "bvh4", "bvh8")
    }
    assert n["bvh8"] < n["bvh4"] < n["bvh"]


def test_hbvh_box_spheres_count_like_the_bvh(mesh, rays):
    """With the thesis's box-corner spheres every node keeps its box (never looser), so the HBVH
    replay is the BVH's node for node."""
    v, f = mesh
    o, d, _ = rays
    h = build_accel(v, f, kind="hbvh", sphere="box", lanes=64)
    assert h.stats["mode_counts"]["sphere"] == h.stats["mode_counts"]["both"] == 0
    ch = traversal_counts(h, v, f, o, d)
    cb = traversal_counts(build_accel(v, f, kind="bvh", lanes=64), v, f, o, d)
    for k in ("inner", "box", "leaf", "tri"):
        np.testing.assert_array_equal(ch[k], cb[k])
    assert (ch["sphere"] == 0).all()


def test_shadow_segments_stop_at_tmax(mesh, rays):
    """A segment ending before the surface finds no hit and does no more work than the ray."""
    v, f = mesh
    o, d, brute = rays
    t = np.asarray(brute.t)
    hit = np.isfinite(t)
    tm = np.where(hit, 0.5 * t, 1e3).astype(np.float32)
    for kind in ("bvh", "kdtree", "octree"):
        acc = build_accel(v, f, kind=kind, lanes=64)
        c = traversal_counts(acc, v, f, o, d, tm, any_hit=True)
        assert not np.isfinite(c["t"][hit]).any()
        full = traversal_counts(acc, v, f, o, d)
        assert (c["tri"] <= full["tri"]).all()


def test_rejects_brute_force(mesh):
    v, f = mesh
    with pytest.raises(TypeError, match="expected a BVH"):
        traversal_counts(build_accel(v, f, kind="brute"), v, f, np.zeros((1, 3)), np.ones((1, 3)))
