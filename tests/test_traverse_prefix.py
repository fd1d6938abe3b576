"""``_traverse.prefix_count`` (the traversal loop's compaction prefix sums) equals ``cumsum``, and
``active_first`` is the stable active-first permutation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.accel._traverse import active_first, compact_slots, prefix_count


@pytest.mark.parametrize("n", [1, 5, 31, 32, 33, 512, 2049])
@pytest.mark.parametrize("p", [0.0, 0.3, 1.0])
def test_prefix_count_is_cumsum(n, p):
    m = np.random.default_rng(n).random(n) < p
    got = np.asarray(jax.jit(prefix_count)(jnp.asarray(m)))
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, np.cumsum(m))


def test_active_first_and_slots():
    m = np.random.default_rng(0).random(1000) < 0.4
    perm, n = jax.jit(active_first)(jnp.asarray(m))
    want = np.concatenate([np.flatnonzero(m), np.flatnonzero(~m)])
    np.testing.assert_array_equal(np.asarray(perm), want)
    assert int(n) == m.sum()
    slot_lane, taken, k = jax.jit(compact_slots, static_argnums=1)(jnp.asarray(m), 100)
    assert int(k) == 100
    np.testing.assert_array_equal(np.asarray(slot_lane), np.flatnonzero(m)[:100])
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(taken)), np.flatnonzero(m)[:100])
