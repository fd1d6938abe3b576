"""Hash grid queries against brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.photons import accumulate, build_grid, gather


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(0)
    # Clustered points (dense blobs + sparse background) so some queries overflow k.
    centers = rng.uniform(-1, 1, (6, 3))
    blobs = centers[rng.integers(0, 6, 1500)] + 0.05 * rng.normal(size=(1500, 3))
    pts = np.concatenate([blobs, rng.uniform(-1.2, 1.2, (500, 3))]).astype(np.float32)
    valid = rng.uniform(size=len(pts)) < 0.9
    queries = np.concatenate([pts[:100] + 0.01, rng.uniform(-1.3, 1.3, (100, 3))]).astype(
        np.float32
    )
    return pts, valid, queries


def _brute(pts, valid, queries, r):
    d2 = ((queries[:, None, :].astype(np.float64) - pts[None].astype(np.float64)) ** 2).sum(-1)
    return np.where(valid[None] & (d2 < r * r), d2, np.inf)


@pytest.mark.parametrize("table_size", [7, 4096])  # 7: heavy hash collisions
@pytest.mark.parametrize("cell_scale", [1.0, 2.5])
def test_gather_matches_brute_force(cloud, table_size, cell_scale):
    pts, valid, queries = cloud
    r, k = 0.12, 16
    grid = jax.jit(build_grid, static_argnames="table_size")(
        jnp.asarray(pts), jnp.asarray(valid), r * cell_scale, table_size=table_size
    )
    nb = jax.jit(gather, static_argnames=("k", "reach", "chunk"))(
        grid, jnp.asarray(queries), r, k=k
    )
    d2 = _brute(pts, valid, queries, r)
    count = np.isfinite(d2).sum(1)
    np.testing.assert_array_equal(np.asarray(nb.count), count)
    np.testing.assert_array_equal(np.asarray(nb.overflow), count > k)
    assert (count > k).any() and (count == 0).any() and ((count > 0) & (count <= k)).any()
    ref = np.sort(d2, axis=1)[:, :k]
    got = np.asarray(nb.dist2)
    np.testing.assert_allclose(
        np.where(np.isfinite(ref), got, 0), np.where(np.isfinite(ref), ref, 0), rtol=1e-4, atol=1e-6
    )
    idx = np.asarray(nb.idx)
    m = len(pts)
    np.testing.assert_array_equal(idx == m, ~np.isfinite(ref))
    np.testing.assert_array_equal(np.isinf(got), ~np.isfinite(ref))
    # Returned indices are the points at those distances.
    hit = idx < m
    qi = np.nonzero(hit)[0]
    real = ((queries[qi] - pts[idx[hit]]) ** 2).sum(-1)
    np.testing.assert_allclose(real, got[hit], rtol=1e-4, atol=1e-6)
    assert valid[idx[hit]].all()


def test_gather_accept_and_per_query_radius(cloud):
    pts, valid, queries = cloud
    radius = np.linspace(0.03, 0.15, len(queries)).astype(np.float32)
    grid = build_grid(jnp.asarray(pts), jnp.asarray(valid), 0.15, table_size=1024)
    side = jnp.asarray(pts[:, 0] > 0)
    want = jnp.asarray(queries[:, 1] > 0)
    nb = gather(
        grid,
        jnp.asarray(queries),
        jnp.asarray(radius),
        k=8,
        accept=lambda w, idx: side[idx] == w,
        query_data=want,
    )
    d2 = _brute(pts, valid, queries, radius[:, None])
    d2 = np.where((pts[None, :, 0] > 0) == (queries[:, 1:2] > 0), d2, np.inf)
    np.testing.assert_array_equal(np.asarray(nb.count), np.isfinite(d2).sum(1))


def test_accumulate_sums_all_neighbours(cloud):
    pts, valid, queries = cloud
    r = 0.1
    weight = np.linspace(0.0, 1.0, len(pts)).astype(np.float32)
    grid = build_grid(jnp.asarray(pts), jnp.asarray(valid), r, table_size=512)
    w = jnp.asarray(weight)
    (s, s2), count = accumulate(
        grid, jnp.asarray(queries), r, lambda _, idx, d2: (w[idx], jnp.stack([d2, d2], -1))
    )
    d2 = _brute(pts, valid, queries, r)
    inside = np.isfinite(d2)
    np.testing.assert_array_equal(np.asarray(count), inside.sum(1))
    np.testing.assert_allclose(np.asarray(s), (inside * weight).sum(1), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(
        np.asarray(s2)[:, 1], np.where(inside, d2, 0).sum(1), rtol=1e-4, atol=1e-6
    )
