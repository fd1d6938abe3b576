"""Data-parallel execution of batched kernels over all devices of the default backend."""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P


def devices() -> list:
    return jax.devices()


def _pad_leading(x, multiple: int):
    n = x.shape[0]
    pad = (-n) % multiple
    if pad == 0:
        return x
    widths = [(0, pad)] + [(0, 0)] * (x.ndim - 1)
    return jnp.pad(x, widths, mode="edge")


def _deal(x, n_dev: int):
    """Rows ``d, d + n_dev, d + 2 n_dev, ...`` first for each ``d`` in turn (len divisible)."""
    return jnp.swapaxes(x.reshape((-1, n_dev) + x.shape[1:]), 0, 1).reshape(x.shape)


def _undeal(x, n_dev: int):
    """Inverse of :func:`_deal`."""
    return jnp.swapaxes(x.reshape((n_dev, -1) + x.shape[1:]), 0, 1).reshape(x.shape)


def map_batch(
    fn: Callable[..., Any],
    replicated: Any,
    *batched: Any,
    num_devices: int | None = None,
    interleave: bool = False,
):
    """Run ``fn(replicated, *batched)`` with every leaf of ``batched`` split along axis 0 over devices.

    ``replicated`` (e.g. an acceleration structure) is copied to every device. The batch is padded
    to a multiple of the device count (with copies of the last element) and the output is trimmed,
    so any batch size works. Works inside and outside ``jit``; with one device it calls ``fn``.

    ``interleave``: device ``d`` of ``D`` gets rows ``d, d + D, d + 2D, ...`` instead of the
    ``d``-th contiguous block (the output is put back in row order). For batches whose cost varies
    smoothly along the batch (camera samples in pixel order: the top of a Cornell box image costs
    ~6% more than the bottom), so that every device gets the same share of the work and none
    waits for the other at the end.
    """
    devs = devices()[: num_devices or None]
    n_dev = len(devs)
    if n_dev == 1:
        return fn(replicated, *batched)
    n = jax.tree_util.tree_leaves(batched)[0].shape[0]
    padded = jax.tree_util.tree_map(lambda x: _pad_leading(x, n_dev), batched)
    if interleave:
        padded = jax.tree_util.tree_map(lambda x: _deal(x, n_dev), padded)
    mesh = Mesh(np.array(devs), ("batch",))
    rep_spec = jax.tree_util.tree_map(lambda _: P(), replicated)
    bat_spec = jax.tree_util.tree_map(lambda _: P("batch"), padded)
    out = jax.shard_map(
        fn,
        mesh=mesh,
        in_specs=(rep_spec, *bat_spec),
        out_specs=P("batch"),
        check_vma=False,
    )(replicated, *padded)
    if interleave:
        out = jax.tree_util.tree_map(lambda x: _undeal(x, n_dev), out)
    return jax.tree_util.tree_map(lambda x: x[:n], out)
