"""Watertightness: dense rays aimed exactly at shared edges and vertices of closed meshes must never
slip through, neither through the BVH nor through the brute-force oracle.

Every ray starts a small distance ``delta`` outside the surface along the (averaged) normal of the
edge or vertex and points at a point ON the edge (``d = target - origin``, so the surface is at
``t ~ 1``); a closed mesh must report a hit with ``t <= 1 + 1e-3`` (something nearer is fine).
"""

import numpy as np
import pytest

import jaxray
from jaxray.accel import intersect_brute
from jaxray.data import data_path
from jaxray.scene import shapes as shp

from . import intersect, occluded

MESHES = {
    "cube": lambda: shp.cube(),
    "icosphere": lambda: shp.sphere(subdivisions=3),
    "armadillo": lambda: _ply("stanford/armadillo_meshlab_100k.ply"),
    "lucy": lambda: _ply("stanford/lucy_meshlab_100k.ply"),
}
PARAMS = ["cube", "icosphere", "armadillo", pytest.param("lucy", marks=pytest.mark.slow)]


def _ply(rel):
    path = data_path(rel)
    if not path.exists():
        pytest.skip(f"data file {path} not found (set JAXRAY_DATA)")
    import trimesh

    m = trimesh.load(path, process=False, force="mesh")
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)


def edge_and_vertex_rays(v, f, *, n_max, params=(0.5, 1e-3, 1 - 1e-3, 0.3), seed=0):
    """Rays at shared edges (at parameters ``params`` along each) from ``delta`` outside along the
    mean normal of the two faces, and rays at the vertices themselves along the mean normal of the
    vertex's fan. Only transversal rays are kept (the direction enters every face involved at more
    than ~15 degrees; grazing rays may legitimately miss). Vertices are matched by position, so
    meshes with split vertices (the cube) count as closed."""
    v64 = np.asarray(v, np.float64)
    f = np.asarray(f)
    _, inv = np.unique(v64, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    fk = inv[f]
    n = shp.face_normals(v, f)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    e = np.concatenate([fk[:, [0, 1]], fk[:, [1, 2]], fk[:, [2, 0]]])
    corner = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # original vertex ids
    face = np.tile(np.arange(len(f)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    ks = key[order]
    same = np.all(ks[1:] == ks[:-1], axis=1)
    i0, i1 = order[:-1][same], order[1:][same]  # pairs of half-edges sharing an edge
    nn = n[face[i0]] + n[face[i1]]
    good = np.linalg.norm(nn, axis=1) > 0.5  # faces < ~150 degrees apart
    i0, nn = i0[good], nn[good] / np.linalg.norm(nn[good], axis=1, keepdims=True)
    rng = np.random.default_rng(seed)
    n_edge = n_max // (len(params) + 1)
    if len(i0) > n_edge:
        pick = rng.choice(len(i0), n_edge, replace=False)
        i0, nn = i0[pick], nn[pick]
    a, b = v64[corner[i0, 0]], v64[corner[i0, 1]]
    tgt = [(a + s * (b - a)).astype(np.float32).astype(np.float64) for s in params]
    nrm = [nn] * len(params)
    # Vertex rays: mean of the unit normals of the fan, kept if it enters every fan face.
    uv_ = inv.max() + 1
    vn = np.zeros((uv_, 3))
    for c in range(3):
        np.add.at(vn, fk[:, c], n)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    worst = np.full(uv_, np.inf)
    for c in range(3):
        np.minimum.at(worst, fk[:, c], np.sum(n * vn[fk[:, c]], axis=1))
    rep = np.zeros(uv_, np.int64)
    rep[inv] = np.arange(len(inv))
    ok = np.nonzero(worst > 0.25)[0]
    if len(ok) > n_edge:
        ok = rng.choice(ok, n_edge, replace=False)
    tgt.append(v64[rep[ok]])
    nrm.append(vn[ok])
    tgt, nrm = np.concatenate(tgt), np.concatenate(nrm)
    delta = 1e-3 * np.ptp(v64, axis=0).max()
    o = (tgt + delta * nrm).astype(np.float32)
    d = (tgt - o.astype(np.float64)).astype(np.float32)
    return o, d


def count_misses(t, prim):
    t = np.asarray(t)
    prim = np.asarray(prim)
    assert np.all((prim < 0) == np.isinf(t)), "prim -1 <=> t = inf violated"
    return int(np.sum(~(t <= 1.0 + 1e-3)))


@pytest.mark.parametrize("name", PARAMS)
def test_no_misses_through_edges_and_vertices(name):
    v, f = MESHES[name]()
    big = len(f) > 10_000
    o, d = edge_and_vertex_rays(v, f, n_max=8_000 if big else 100_000)
    acc = jaxray.build_accel(v, f)
    hits = intersect(acc, o, d)
    assert count_misses(hits.t, hits.prim) == 0
    assert np.all(np.isfinite(np.asarray(hits.uv)))
    # The oracle tests every triangle: subsample on the big meshes to keep it fast.
    sub = np.random.default_rng(1).choice(
        len(o), min(len(o), 1000 if big else 20_000), replace=False
    )
    ref = intersect_brute(v, f, o[sub], d[sub])
    assert count_misses(ref.t, ref.prim) == 0
    np.testing.assert_allclose(np.asarray(hits.t)[sub], np.asarray(ref.t), rtol=1e-5)
    blocked = occluded(acc, o, d, np.float32(1.0 + 1e-3))
    assert int(np.sum(~np.asarray(blocked))) == 0


@pytest.mark.parametrize(
    "mesh,o,d",
    [
        ("cube", [-1.002, -1.0, 1.0], [0.002, 0.0, 0.0]),
        ("cube", [1.0014142, 1.0, 1.0014142], [-0.0014142, 0.0, -0.0014142]),
        (
            "icosphere",
            [-0.9168667793273926, 4.642748693480986e-21, -0.404177188873291],
            [0.0018233656883239746, -4.642748693480986e-21, 0.0008218288421630859],
        ),
    ],
    ids=["cube-edge", "cube-corner", "icosphere-vertex"],
)
def test_zero_direction_component_on_box_plane(mesh, o, d):
    """Rays with exactly zero direction components that run IN a plane of the BVH's boxes (along
    a cube edge, across a cube corner; an icosphere vertex whose normal has a 4.6e-21 component)
    and whose target (t ~ 1, up to the float32 rounding of ``o`` and ``d``) is a vertex of the
    closed mesh: the oracle hits, so the BVH must, at the same distance. (Before the exact
    zero-direction slab test these boxes were culled.)"""
    v, f = MESHES[mesh]()
    o, d = np.float32([o]), np.float32([d])
    ref = intersect_brute(v, f, o, d)
    np.testing.assert_allclose(np.asarray(ref.t), 1.0, rtol=1e-4)
    acc = jaxray.build_accel(v, f)
    hits = intersect(acc, o, d)
    np.testing.assert_array_equal(np.asarray(hits.t), np.asarray(ref.t))
    assert bool(np.asarray(occluded(acc, o, d, np.float32(1.0 + 1e-3)))[0])


@pytest.mark.parametrize("name", ["cube", "icosphere"])
def test_no_misses_from_inside(name):
    """Rays from the centre of a convex closed mesh through every edge point and vertex."""
    v, f = MESHES[name]()
    o_out, d_out = edge_and_vertex_rays(v, f, n_max=100_000)
    targets = o_out.astype(np.float64) + d_out
    o = np.zeros_like(o_out) + np.float32([1e-3, -2e-3, 3e-3])
    d = (targets - o).astype(np.float32)
    acc = jaxray.build_accel(v, f)
    hits = intersect(acc, o, d)
    t = np.asarray(hits.t)
    assert np.all(np.abs(d) > 1e-18)
    assert np.all(np.asarray(hits.prim) >= 0)
    np.testing.assert_allclose(t, 1.0, atol=1e-4)
