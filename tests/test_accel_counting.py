"""Host-side traversal counters (jaxray.accel.counting): the replayed traversal finds the same
closest hits as the brute-force oracle, and its counts obey the bounds a BVH must respect."""

import numpy as np
import pytest
import trimesh

from jaxray.accel import build_accel, intersect_brute
from jaxray.accel.counting import traversal_counts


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


@pytest.mark.parametrize("kind", ["bvh", "bvh4", "bvh8"])
def test_counts_bounds(mesh, kind):
    v, f = mesh
    o, d = _rays(v, 300, 0)
    accel = build_accel(v, f, kind=kind, lanes=64)
    c = traversal_counts(accel, v, f, o, d)
    brute = intersect_brute(v, f, o, d)
    hit = np.asarray(brute.prim) >= 0
    assert 0.2 < hit.mean() < 0.95
    # the replay finds the oracle's closest hits (float64 Moller-Trumbore vs float32 watertight)
    assert ((c["t"] < np.inf) == hit).mean() > 0.99
    both = hit & (c["t"] < np.inf)
    np.testing.assert_allclose(c["t"][both], np.asarray(brute.t)[both], rtol=1e-4)
    width = getattr(accel, "width", 2)
    assert (c["box"] == width * c["inner"]).all()
    assert (c["inner"] >= 1).all()  # the root is always visited
    # a hit needs a leaf; every leaf visit tests between 1 and leaf_size triangles
    assert (c["leaf"][hit] >= 1).all()
    assert (c["tri"] >= c["leaf"]).all() and (c["tri"] <= accel.leaf_size * c["leaf"]).all()
    # far fewer tests than brute force (1280 triangles), and misses cost less than hits
    assert c["tri"].mean() < 0.05 * len(f)
    assert c["tri"][~hit].mean() < c["tri"][hit].mean()
    # any-hit never does more work than closest-hit
    a = traversal_counts(accel, v, f, o, d, any_hit=True)
    assert (a["tri"] <= c["tri"]).all() and (a["inner"] <= c["inner"]).all()
    assert (a["tri"] < c["tri"]).any()


def test_wide_rows_visit_fewer_nodes(mesh):
    v, f = mesh
    o, d = _rays(v, 300, 1)
    n = {k: traversal_counts(build_accel(v, f, kind=k, lanes=64), v, f, o, d)["inner"].mean()
         for k in ("bvh", "bvh4", "bvh8")}
    assert n["bvh8"] < n["bvh4"] < n["bvh"]
