"""Wide BVHs (``bvh4``, ``bvh8``: the binary SAH tree collapsed into 4/8-child nodes) against the
brute-force oracle: closest hit and any hit, exact, on a real mesh and adversarial soups."""

import jax
import numpy as np
import pytest
import trimesh

from jaxray.accel import build_accel, intersect_brute, occluded_brute
from jaxray.accel.bvh import collapse_wide

from .test_accel import LOWRES, _check_closest, _intersect, _occluded, _rays_at, _soup

KINDS = ["bvh4", "bvh8"]


@pytest.fixture(scope="module")
def bunny():
    if not LOWRES.exists():
        pytest.skip(f"test mesh {LOWRES} not found (set JAXRAY_DATA to the data folder)")
    m = trimesh.load(LOWRES, process=False)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int64)


@pytest.mark.parametrize("kind", KINDS)
def test_wide_matches_brute_on_mesh(bunny, kind):
    V, F = bunny
    acc = build_accel(V, F, kind=kind, lanes=256)
    w = int(kind[3:])
    assert acc.width == w and acc.nodes.shape[1] == 8 * w
    s = dict(acc.stats)
    assert s["kind"] == kind and 2 < s["mean_children"] <= w
    assert s["wide_depth"] * (w - 1) + 2 <= acc.stack_size
    o, d = _rays_at(V, 2000, seed=5)
    b = intersect_brute(V, F, o, d)
    _check_closest(V, F, _intersect(acc, o, d), b, o, d)
    bt = np.where(np.isfinite(np.asarray(b.t)), np.asarray(b.t), 1.0)
    tmax = (bt * np.random.default_rng(1).uniform(0.5, 1.5, size=len(bt))).astype(np.float32)
    np.testing.assert_array_equal(
        np.asarray(_occluded(acc, o, d, tmax)), np.asarray(occluded_brute(V, F, o, d, tmax))
    )


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("soup", ["random", "coplanar", "axis_aligned", "degenerate"])
def test_wide_matches_brute_on_soups(kind, soup):
    V, F = _soup(soup, seed=3)
    acc = build_accel(V, F, kind=kind, lanes=256)
    rng = np.random.default_rng(4)
    n = 1000
    o = (rng.normal(size=(n, 3)) * 6).astype(np.float32)
    d = (V[rng.integers(0, len(V), n)] - o).astype(np.float32)
    _check_closest(V, F, _intersect(acc, o, d), intersect_brute(V, F, o, d), o, d)


@pytest.mark.parametrize("n", [0, 1, 3, 4, 5, 9])
def test_wide_tiny_meshes(n):
    """Root leaf, one level, empty mesh: every slot layout the collapse can produce."""
    rng = np.random.default_rng(n)
    V = rng.normal(size=(3 * max(n, 1), 3)).astype(np.float32)
    F = np.arange(3 * n).reshape(n, 3)
    o = (rng.normal(size=(300, 3)) * 4).astype(np.float32)
    d = -o + rng.normal(size=(300, 3)).astype(np.float32)
    b = intersect_brute(V, F, o, d)
    for kind in KINDS:
        h = _intersect(build_accel(V, F, kind=kind, lanes=64), o, d)
        np.testing.assert_array_equal(np.asarray(h.prim), np.asarray(b.prim))


def test_collapse_rejects_other_widths():
    with pytest.raises(ValueError, match="width"):
        collapse_wide({"left": np.array([-1])}, 3, 2, np.float32)


def test_wide_under_jit_matches_eager(bunny):
    V, F = bunny
    acc = build_accel(V, F, kind="bvh4", lanes=128)
    o, d = _rays_at(V, 300, seed=9)
    eager = acc.intersect(o, d, None, None)
    jitted = jax.jit(lambda a, o, d: a.intersect(o, d, None, None))(acc, o, d)
    np.testing.assert_array_equal(np.asarray(eager.prim), np.asarray(jitted.prim))
