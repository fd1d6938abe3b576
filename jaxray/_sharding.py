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


def _deal(x, n_dev: int, block: int = 1):
    """Blocks of ``block`` rows dealt round robin: blocks ``d, d + n_dev, ...`` first for each ``d``
    in turn (length divisible by ``n_dev * block``)."""
    y = x.reshape((-1, n_dev, block) + x.shape[1:])
    return jnp.swapaxes(y, 0, 1).reshape(x.shape)


def _undeal(x, n_dev: int, block: int = 1):
    """Inverse of :func:`_deal`."""
    y = x.reshape((n_dev, -1, block) + x.shape[1:])
    return jnp.swapaxes(y, 0, 1).reshape(x.shape)


def map_batch(
    fn: Callable[..., Any],
    replicated: Any,
    *batched: Any,
    num_devices: int | None = None,
    interleave: bool | int = False,
):
    """Run ``fn(replicated, *batched)`` with every leaf of ``batched`` split along axis 0 over devices.

    ``replicated`` (e.g. an acceleration structure) is copied to every device. The batch is padded
    to a multiple of the device count (with copies of the last element) and the output is trimmed,
    so any batch size works. Works inside and outside ``jit``; with one device it calls ``fn``.

    ``interleave``: device ``d`` of ``D`` gets rows ``d, d + D, d + 2D, ...`` instead of the
    ``d``-th contiguous block (the output is put back in row order). For batches whose cost varies
    smoothly along the batch (camera samples in pixel order: the top of a Cornell box image costs
    ~6% more than the bottom), so that every device gets the same share of the work and none
    waits for the other at the end. An int ``interleave`` deals blocks of that many rows (keeps
    runs of consecutive rows together, e.g. ray packets).
    """
    devs = devices()[: num_devices or None]
    n_dev = len(devs)
    if n_dev == 1:
        return fn(replicated, *batched)
    n = jax.tree_util.tree_leaves(batched)[0].shape[0]
    block = int(interleave)  # True -> rows one by one
    padded = jax.tree_util.tree_map(lambda x: _pad_leading(x, n_dev * max(block, 1)), batched)
    if block:
        padded = jax.tree_util.tree_map(lambda x: _deal(x, n_dev, block), padded)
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
    if block:
        out = jax.tree_util.tree_map(lambda x: _undeal(x, n_dev, block), out)
    return jax.tree_util.tree_map(lambda x: x[:n], out)
