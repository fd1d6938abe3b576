"""Per-sample random streams: uniform, uncorrelated across samples, dimensions and streams,
reproducible, and independent of how the batch is split."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.sampler import uniforms

N = 1 << 16


@pytest.fixture(scope="module")
def u():
    return np.asarray(uniforms(jax.random.key(3), jnp.arange(N, dtype=jnp.int32), 2, 6))


def test_range_and_uniformity(u):
    assert u.dtype == np.float32 and (u >= 0).all() and (u < 1).all()
    # chi-square over 64 bins per dimension: 63 dof, p = 1e-4 bound ~ 110
    for d in range(u.shape[1]):
        counts = np.bincount((u[:, d] * 64).astype(int), minlength=64)
        chi2 = ((counts - N / 64) ** 2 / (N / 64)).sum()
        assert chi2 < 110, (d, chi2)


def test_2d_uniformity(u):
    # pairs of dimensions used together (light position, BSDF direction): 16x16 cells
    for a, b in [(0, 1), (1, 2), (3, 4)]:
        cell = (u[:, a] * 16).astype(int) * 16 + (u[:, b] * 16).astype(int)
        counts = np.bincount(cell, minlength=256)
        chi2 = ((counts - N / 256) ** 2 / (N / 256)).sum()
        assert chi2 < 340, (a, b, chi2)  # 255 dof, p ~ 1e-4


def test_no_correlation_between_neighbours(u):
    lim = 5 / np.sqrt(N)
    assert abs(np.corrcoef(u[:-1, 0], u[1:, 0])[0, 1]) < lim  # adjacent samples
    for a in range(u.shape[1]):
        for b in range(a + 1, u.shape[1]):
            assert abs(np.corrcoef(u[:, a], u[:, b])[0, 1]) < lim  # dimensions
    w = np.asarray(uniforms(jax.random.key(3), jnp.arange(N, dtype=jnp.int32), 3, 6))
    assert abs(np.corrcoef(u[:, 0], w[:, 0])[0, 1]) < lim  # streams (bounces)
    v = np.asarray(uniforms(jax.random.key(4), jnp.arange(N, dtype=jnp.int32), 2, 6))
    assert abs(np.corrcoef(u[:, 0], v[:, 0])[0, 1]) < lim  # keys (passes)


def test_reproducible_and_split_independent(u):
    idx = jnp.arange(N, dtype=jnp.int32)
    again = np.asarray(jax.jit(uniforms, static_argnums=3)(jax.random.key(3), idx, 2, 6))
    np.testing.assert_array_equal(again, u)
    part = np.asarray(uniforms(jax.random.key(3), idx[1000:1010], 2, 6))
    np.testing.assert_array_equal(part, u[1000:1010])


def test_per_sample_streams(u):
    """One stream per sample (lanes of a persistent-lane loop at different depths) gives each
    sample the numbers of its own stream."""
    idx = jnp.arange(N, dtype=jnp.int32)
    streams = (jnp.arange(N) % 3 + 1).astype(jnp.int32)
    mixed = np.asarray(uniforms(jax.random.key(3), idx, streams, 6))
    for s in (1, 2, 3):
        rows = np.asarray(streams) == s
        want = u if s == 2 else np.asarray(uniforms(jax.random.key(3), idx, s, 6))
        np.testing.assert_array_equal(mixed[rows], want[rows])
