"""The binary BVH's host build (``jaxray.accel.bvh.build_bvh_arrays``): tree invariants, the
binned-SAH choice at the root against a direct per-plane evaluation, independence of the tree
from the number of build threads, and the kept faces and stored corners for any vertex dtype.
Traversal against the oracle is in ``test_accel.py``."""

import os
import pathlib

import numpy as np
import pytest
import trimesh

from jaxray.accel import _traverse
from jaxray.accel.bvh import build_bvh_arrays, valid_faces

DATA = pathlib.Path(os.environ.get("JAXRAY_DATA", "/work/shared/data"))
LOWRES = DATA / "stanford" / "bunny_npm_lowres.ply"


def _mesh(kind, seed=0, n=3000):
    rng = np.random.default_rng(seed)
    if kind == "bunny":
        if not LOWRES.exists():
            pytest.skip(f"test mesh {LOWRES} not found (set JAXRAY_DATA to the data folder)")
        m = trimesh.load(LOWRES, process=False)
        V, F = np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int64)
        for _ in range(2):  # ~15k triangles: deep enough for the subtree jobs and small bins
            V, F = trimesh.remesh.subdivide(V, F)
        return np.asarray(V, np.float32), np.asarray(F, np.int64)
    if kind == "random":
        c = rng.normal(size=(n, 1, 3)) * 3
        V = (c + rng.normal(size=(n, 3, 3)) * 0.3).reshape(-1, 3)
    elif kind == "duplicates":  # many copies of a few triangles: equal centroids, median splits
        base = rng.normal(size=(5, 3, 3))
        V = base[rng.integers(0, 5, size=n)].reshape(-1, 3)
    elif kind == "outlier":  # one triangle far from a cluster: split off alone as a leaf
        V = rng.normal(size=(n, 3, 3))
        V[0] += 100.0
        V = V.reshape(-1, 3)
    elif kind == "degenerate":  # a third zero-area, mixed with good ones
        V = rng.normal(size=(n, 3, 3))
        V[::3, 2] = V[::3, 0]
        V = V.reshape(-1, 3)
    else:
        raise AssertionError(kind)
    return V.astype(np.float32), np.arange(len(V)).reshape(-1, 3)


def _tri_boxes(arrs):
    """Triangle boxes in leaf order (rows of ``tris``)."""
    n = int(arrs["tree"]["count"][0])
    t = arrs["tris"][:n, :9].reshape(n, 3, 3)
    return t.min(axis=1), t.max(axis=1)


@pytest.mark.parametrize("kind", ["bunny", "random", "duplicates", "degenerate"])
@pytest.mark.parametrize("leaf_size", [1, 4])
def test_tree_invariants(kind, leaf_size):
    V, F = _mesh(kind)  # the bunny's top levels (> 8192 triangles) bin a sample
    _assert_valid_tree(V, F, build_bvh_arrays(V, F, leaf_size=leaf_size), leaf_size)


@pytest.mark.parametrize("kind", ["random", "duplicates", "degenerate", "outlier"])
@pytest.mark.parametrize("leaf_size", [1, 4])
def test_tree_invariants_sampled_binning(kind, leaf_size):
    """Nodes above ``bin_sample`` triangles choose their split from a sample; their children's
    boxes are still the exact bounds of all their triangles, also where the median fallback
    ("duplicates") or a leaf child ("outlier": the root splits off the far triangle) occurs."""
    V, F = _mesh(kind)
    arrs = build_bvh_arrays(V, F, leaf_size=leaf_size, bin_sample=64)
    _assert_valid_tree(V, F, arrs, leaf_size)


def _assert_valid_tree(V, F, arrs, leaf_size):
    tree, st = arrs["tree"], arrs["stats"]
    left, start, count, lo, hi = (tree[k] for k in ("left", "start", "count", "lo", "hi"))
    keep = np.nonzero(valid_faces(V, F))[0]
    n = len(keep)
    assert st["n_triangles"] == n and st["n_dropped_degenerate"] == len(F) - n
    # leaf order: every kept face exactly once, original ids in col 9, vertices of that face
    prim = arrs["tris"][:n, 9].view(np.int32)
    np.testing.assert_array_equal(np.sort(prim), keep)
    np.testing.assert_array_equal(arrs["tris"][:n, :9].reshape(n, 3, 3), V[F[prim]])
    # children: adjacent, ranges split the parent's range exactly, left before right
    inner = np.nonzero(left >= 0)[0]
    a, b = left[inner], left[inner] + 1
    assert (a > inner).all()
    np.testing.assert_array_equal(start[a], start[inner])
    np.testing.assert_array_equal(start[b], start[inner] + count[a])
    np.testing.assert_array_equal(count[a] + count[b], count[inner])
    assert (count[a] > 0).all() and (count[b] > 0).all()
    # every node reached exactly once from the root; leaves hold at most leaf_size triangles
    assert sorted(np.concatenate([[0], a, b]).tolist()) == list(range(len(left)))
    leaves = left < 0
    assert (count[leaves] <= leaf_size).all() and count[leaves].sum() == n
    assert (count[inner] > leaf_size).all()
    # node boxes are the exact bounds of their triangles
    tlo, thi = _tri_boxes(arrs)
    order = np.argsort(start[leaves], kind="stable")
    ls, lc = start[leaves][order], count[leaves][order]
    np.testing.assert_array_equal(ls, np.concatenate([[0], np.cumsum(lc)[:-1]]))  # leaves tile
    for ids in (np.nonzero(leaves)[0], inner[:200]):
        for i in ids:
            s, c = start[i], count[i]
            np.testing.assert_array_equal(lo[i], tlo[s : s + c].min(axis=0))
            np.testing.assert_array_equal(hi[i], thi[s : s + c].max(axis=0))
    # the flat rows carry the same boxes and references
    nodes = arrs["nodes"]
    np.testing.assert_array_equal(nodes[: len(inner), 0:3], lo[a])
    np.testing.assert_array_equal(nodes[: len(inner), 9:12], hi[b])
    ref_a = nodes[: len(inner), 12].view(np.int32)
    leaf_a = leaves[a]
    codes = _traverse.leaf_code(ref_a[leaf_a], np.float32)
    bits = arrs["leaf_bits"]
    np.testing.assert_array_equal(codes >> bits, start[a][leaf_a])
    np.testing.assert_array_equal((codes & ((1 << bits) - 1)) + 1, count[a][leaf_a])


def _root_sah_reference(V, F, bins):
    """Binned SAH at the root written plainly: per axis, per bin boundary, the cost of the two
    sides from their triangles' exact boxes."""
    keep = valid_faces(V, F)
    t = V[F[keep]].astype(np.float32)
    lo, hi = t.min(axis=1), t.max(axis=1)
    c = lo + hi
    best = np.inf
    for ax in range(3):
        cmin, cmax = c[:, ax].min(), c[:, ax].max()
        if cmax <= cmin:
            continue
        scale = np.float32(bins / (cmax - cmin))
        b = np.minimum(((c[:, ax] - cmin) * scale).astype(np.int64), bins - 1)
        for j in range(bins - 1):
            lm = b <= j
            if lm.all() or not lm.any():
                continue
            cost = 0.0
            for m in (lm, ~lm):
                e = hi[m].max(axis=0).astype(np.float64) - lo[m].min(axis=0)
                cost += (e[0] * e[1] + e[1] * e[2] + e[2] * e[0]) * m.sum()
            best = min(best, cost)
    return best


def _root_cost(tree):
    a = tree["left"][0]
    cost = 0.0
    for i in (a, a + 1):
        e = tree["hi"][i].astype(np.float64) - tree["lo"][i]
        cost += (e[0] * e[1] + e[1] * e[2] + e[2] * e[0]) * tree["count"][i]
    return cost


@pytest.mark.parametrize("kind", ["bunny", "random"])
def test_root_split_is_the_binned_sah_minimum(kind):
    V, F = _mesh(kind)
    arrs = build_bvh_arrays(V, F, bins=16, bin_sample=0)  # every triangle binned
    assert _root_cost(arrs["tree"]) == pytest.approx(_root_sah_reference(V, F, 16), rel=1e-5)


@pytest.mark.parametrize("kind", ["bunny", "random"])
def test_sampled_binning_is_close_to_the_exact_one(kind):
    """Binning 2048 evenly spaced triangles of every larger node: the root split costs within 3%
    of the exact binned-SAH minimum and the whole tree's SAH cost is within 1.5% of the tree
    built from all triangles (measured: <= 1.4% and <= 0.1%)."""
    V, F = _mesh(kind, n=40000)
    assert len(F) > 4 * 2048
    exact = build_bvh_arrays(V, F, bins=16, bin_sample=0)
    sampled = build_bvh_arrays(V, F, bins=16, bin_sample=2048)
    assert _root_cost(sampled["tree"]) <= 1.03 * _root_sah_reference(V, F, 16)
    ratio = sampled["stats"]["sah_cost"] / exact["stats"]["sah_cost"]
    assert abs(ratio - 1) < 0.015


@pytest.mark.parametrize("kind", ["bunny", "duplicates"])
def test_tree_does_not_depend_on_threads(kind):
    V, F = _mesh(kind)
    one = build_bvh_arrays(V, F, threads=1)
    two = build_bvh_arrays(V, F, threads=2)
    for k in ("nodes", "tris"):
        np.testing.assert_array_equal(one[k], two[k])
    for k in one["tree"]:
        np.testing.assert_array_equal(one["tree"][k], two["tree"][k])
    assert one["stats"]["sah_cost"] == two["stats"]["sah_cost"]


def test_valid_faces_halves_in_threads():
    """Above 65,536 faces the builder tests the two halves in two threads: same faces kept."""
    V, F = _mesh("degenerate", seed=3, n=70000)
    V[5] = np.nan
    one = build_bvh_arrays(V, F, threads=1)
    two = build_bvh_arrays(V, F, threads=2)
    keep = np.nonzero(valid_faces(V, F))[0]
    assert len(keep) < len(F) - 20000
    for arrs in (one, two):
        n = arrs["stats"]["n_triangles"]
        np.testing.assert_array_equal(np.sort(arrs["tris"][:n, 9].view(np.int32)), keep)
    np.testing.assert_array_equal(one["nodes"], two["nodes"])


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.int64])
@pytest.mark.parametrize("threads", [1, 2])
def test_kept_faces_and_triangles_for_any_vertex_dtype(dtype, threads):
    """The builder's own validity test and corner gather (one gather for both, per half in the
    threads above 65,536 faces) keep exactly ``valid_faces``' faces and store their corners as
    float32 rows, for float16/32/64 and integer vertices with NaN, inf and zero-area faces."""
    rng = np.random.default_rng(7)
    V = rng.normal(size=(5000, 3)) * 40
    F = rng.integers(0, len(V), size=(70000, 3))
    F[:300, 2] = F[:300, 0]  # repeated corner: zero area
    F[300:600] = F[300:600, [0, 1, 1]]
    if np.issubdtype(dtype, np.floating):
        V[3] = np.nan
        V[11, 2] = np.inf
    V = V.astype(dtype)
    keep = np.nonzero(valid_faces(V, F))[0]
    assert len(F) - 20000 < len(keep) < len(F) - 600
    arrs = build_bvh_arrays(V, F, threads=threads)
    n = arrs["stats"]["n_triangles"]
    assert n == len(keep)
    prim = arrs["tris"][:n, 9].view(np.int32)
    np.testing.assert_array_equal(np.sort(prim), keep)
    corners = V.astype(np.float32)[F[prim]].reshape(n, 9)
    np.testing.assert_array_equal(arrs["tris"][:n, :9], corners)
    _assert_valid_tree(V.astype(np.float32), F, arrs, 4)


def test_bin_sample_must_be_zero_or_at_least_two():
    V, F = _mesh("random", n=50)
    with pytest.raises(ValueError, match="bin_sample must be 0"):
        build_bvh_arrays(V, F, bin_sample=1)
