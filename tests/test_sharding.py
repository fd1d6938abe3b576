"""``map_batch``: rows reach the devices they should, in blocks or dealt round robin, and come back
in order for any batch size."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray._sharding import map_batch


def _two_devices():
    if len(jax.devices()) < 2:
        pytest.skip("needs 2 host devices (jaxray sets them up unless JAXRAY_HOST_DEVICES=1)")
    return 2


def _device_of_row(x):
    """(device index of each row, the rows themselves) under ``map_batch``."""
    return jnp.full(x.shape[:1], jax.lax.axis_index("batch"), jnp.int32), x


@pytest.mark.parametrize("n", [8, 7, 1])
def test_interleave_deals_rows_round_robin(n):
    d = _two_devices()
    x = jnp.arange(n, dtype=jnp.int32) * 10
    dev, back = jax.jit(
        lambda x: map_batch(lambda _, x: _device_of_row(x), None, x, num_devices=d,
                            interleave=True)
    )(x)
    np.testing.assert_array_equal(np.asarray(back), np.asarray(x))
    np.testing.assert_array_equal(np.asarray(dev), np.arange(n) % d)


@pytest.mark.parametrize("n", [8, 7])
def test_blocks_by_default(n):
    d = _two_devices()
    x = jnp.arange(n, dtype=jnp.float32)
    dev, back = map_batch(lambda _, x: _device_of_row(x), None, x, num_devices=d)
    np.testing.assert_array_equal(np.asarray(back), np.asarray(x))
    per_device = -(-n // d)
    np.testing.assert_array_equal(np.asarray(dev), np.arange(n) // per_device)


def test_interleave_keeps_trailing_axes_and_replicated_operand():
    d = _two_devices()
    x = jnp.arange(5 * 3, dtype=jnp.float32).reshape(5, 3)
    out = map_batch(lambda r, x: x * r["scale"] + jnp.arange(3.0), {"scale": jnp.float32(2)}, x,
                    num_devices=d, interleave=True)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(x * 2 + jnp.arange(3.0)))
