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


def map_batch(fn: Callable[..., Any], replicated: Any, *batched: Any, num_devices: int | None = None):
    """Run ``fn(replicated, *batched)`` with every leaf of ``batched`` split along axis 0 over devices.

    ``replicated`` (e.g. an acceleration structure) is copied to every device. The batch is padded
    to a multiple of the device count (with copies of the last element) and the output is trimmed,
    so any batch size works. Works inside and outside ``jit``; with one device it calls ``fn``.
    """
    devs = devices()[: num_devices or None]
    n_dev = len(devs)
    if n_dev == 1:
        return fn(replicated, *batched)
    n = jax.tree_util.tree_leaves(batched)[0].shape[0]
    padded = jax.tree_util.tree_map(lambda x: _pad_leading(x, n_dev), batched)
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
    return jax.tree_util.tree_map(lambda x: x[:n], out)
