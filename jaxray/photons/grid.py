"""Spatial hash grid built by sorting, with bounded k-nearest and fixed-radius queries.

Build (jittable, static capacities): every valid point is assigned the hash bucket of its cell
``floor(p / cell_size)``; the points are sorted by bucket (``argsort``, no scatter) and the start of
every bucket is found with ``searchsorted``, so bucket ``b`` holds sorted points
``cell_start[b]:cell_start[b + 1]``. Invalid points go to an extra bucket ``table_size`` past the end.

Query (one point, ``vmap`` outside): the ``(2 reach + 1)^3`` cells around the query's cell whose box
is within the radius are visited; cells that hash to the same bucket are visited once (a bucket
holds every cell that hashes to it, and each candidate is tested by distance, so hash collisions
cost time but never change the answer). Candidates are streamed in fixed-size chunks through a
``while_loop``: the k-nearest query merges each chunk into a running top-k with ``lax.top_k``, the
fixed-radius query sums a per-neighbour contribution. Both count every point within the radius
exactly, however many there are; only the number *returned* is bounded by ``k``.

Correctness requires ``reach * cell_size >= radius`` (27 cells for ``reach=1`` when
``cell_size >= radius``): points in cells farther out are not visited.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int, PyTree

_PRIMES = (73856093, 19349663, 83492791)
#: Cell coordinates are clamped to this magnitude so that ``floor(p / cell_size)`` fits in int32.
_MAX_CELL = 2**30


class HashGrid(eqx.Module):
    #: The valid points sorted by bucket, then the invalid ones.
    points: Float[Array, "M 3"]
    #: Original index of each sorted point.
    index: Int[Array, " M"]
    #: Bucket ``b`` holds sorted points ``cell_start[b]:cell_start[b + 1]``.
    cell_start: Int[Array, " T1"]
    cell_size: Float[Array, ""]
    table_size: int = eqx.field(static=True)


class Neighbors(eqx.Module):
    #: Indices of the nearest points within the radius, nearest first; ``M`` (one past the end)
    #: in empty slots.
    idx: Int[Array, "Q k"]
    #: Their squared distances; ``inf`` in empty slots.
    dist2: Float[Array, "Q k"]
    #: Number of points within the radius (may exceed ``k``).
    count: Int[Array, " Q"]
    #: ``count > k``: only the ``k`` nearest were returned.
    overflow: Bool[Array, " Q"]


def _cell(p, cell_size):
    c = jnp.floor(p / cell_size)
    return jnp.clip(c, -_MAX_CELL, _MAX_CELL).astype(jnp.int32)


def _hash(cell, table_size: int):
    c = cell.astype(jnp.uint32)
    h = (
        (c[..., 0] * jnp.uint32(_PRIMES[0]))
        ^ (c[..., 1] * jnp.uint32(_PRIMES[1]))
        ^ (c[..., 2] * jnp.uint32(_PRIMES[2]))
    )
    return (h % jnp.uint32(table_size)).astype(jnp.int32)


def build_grid(
    photons_position: Float[Array, "M 3"],
    valid: Bool[Array, " M"],
    cell_size: Float[Array, ""] | float,
    *,
    table_size: int,
) -> HashGrid:
    """Hash grid of the valid points of ``photons_position`` with cells of side ``cell_size``."""
    if table_size < 1:
        raise ValueError(f"table_size is {table_size}; expected >= 1")
    cell_size = jnp.asarray(cell_size, photons_position.dtype)
    bucket = jnp.where(valid, _hash(_cell(photons_position, cell_size), table_size), table_size)
    order = jnp.argsort(bucket, stable=True).astype(jnp.int32)
    sorted_bucket = bucket[order]
    cell_start = jnp.searchsorted(
        sorted_bucket, jnp.arange(table_size + 1, dtype=jnp.int32), side="left"
    ).astype(jnp.int32)
    return HashGrid(
        points=photons_position[order],
        index=order,
        cell_start=cell_start,
        cell_size=cell_size,
        table_size=table_size,
    )


def _offsets(reach: int) -> np.ndarray:
    r = np.arange(-reach, reach + 1)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.int32)


def _fold(grid: HashGrid, q, r2, reach: int, chunk: int, body, carry):
    """Run ``body(carry, idx (chunk,), d2 (chunk,), ok (chunk,))`` over the candidates of one
    query, ``chunk`` at a time; ``ok`` marks real candidates within the radius."""
    cs = grid.cell_size
    offs = jnp.asarray(_offsets(reach))
    cells = _cell(q, cs) + offs
    b = _hash(cells, grid.table_size)
    lo = cells.astype(q.dtype) * cs
    gap = jnp.maximum(jnp.maximum(lo - q, q - (lo + cs)), 0.0)
    near = jnp.sum(gap * gap, axis=-1) <= r2
    n = offs.shape[0]
    earlier = jnp.asarray(np.tril(np.ones((n, n), bool), -1))
    dup = jnp.any((b[:, None] == b[None, :]) & near[None, :] & earlier, axis=1)
    keep = near & ~dup
    start = grid.cell_start[b]
    size = jnp.where(keep, grid.cell_start[b + 1] - start, 0)
    csum = jnp.cumsum(size)
    first = csum - size
    total = csum[-1]
    lane = jnp.arange(chunk, dtype=jnp.int32)

    def step(state):
        c, carry = state
        f = c * chunk + lane
        j = jnp.minimum(jnp.searchsorted(csum, f, side="right"), n - 1)
        real = f < total
        slot = jnp.where(real, start[j] + f - first[j], 0)
        d = grid.points[slot] - q
        d2 = jnp.sum(d * d, axis=-1)
        ok = real & (d2 < r2)
        return c + 1, body(carry, grid.index[slot], d2, ok)

    _, carry = lax.while_loop(lambda s: s[0] * chunk < total, step, (jnp.int32(0), carry))
    return carry


def _radii(radius, q):
    return jnp.broadcast_to(jnp.asarray(radius, q.dtype), q.shape[:1])


def gather(
    grid: HashGrid,
    queries: Float[Array, "Q 3"],
    radius: Float[Array, "*Q"] | float,
    *,
    k: int,
    reach: int = 1,
    chunk: int = 32,
    accept: Callable[[PyTree, Int[Array, " C"]], Bool[Array, " C"]] | None = None,
    query_data: PyTree = None,
) -> Neighbors:
    """The ``k`` nearest points within ``radius`` (a scalar or one per query) of each query.

    ``accept(query_data_i, idx)`` (optional) rejects candidates (e.g. the photon-map normal test);
    rejected points are neither returned nor counted. ``query_data`` is a pytree with a leading
    axis ``Q``.
    """
    if k < 1:
        raise ValueError(f"k is {k}; expected >= 1")
    m = grid.index.shape[0]
    dtype = queries.dtype

    def one(q, r, qd):
        def body(carry, idx, d2, ok):
            best_d2, best_idx, count = carry
            if accept is not None:
                ok = ok & accept(qd, idx)
            d2 = jnp.where(ok, d2, jnp.inf)
            idx = jnp.where(ok, idx, m)
            all_d2 = jnp.concatenate([best_d2, d2])
            all_idx = jnp.concatenate([best_idx, idx])
            neg, pos = lax.top_k(-all_d2, k)
            return -neg, all_idx[pos], count + jnp.sum(ok, dtype=jnp.int32)

        init = (jnp.full((k,), jnp.inf, dtype), jnp.full((k,), m, jnp.int32), jnp.int32(0))
        return _fold(grid, q, r * r, reach, chunk, body, init)

    d2, idx, count = jax.vmap(one)(queries, _radii(radius, queries), query_data)
    return Neighbors(idx=idx, dist2=d2, count=count, overflow=count > k)


def accumulate(
    grid: HashGrid,
    queries: Float[Array, "Q 3"],
    radius: Float[Array, "*Q"] | float,
    contribution: Callable[[PyTree, Int[Array, " C"], Float[Array, " C"]], PyTree],
    *,
    query_data: PyTree = None,
    reach: int = 1,
    chunk: int = 32,
) -> tuple[PyTree, Int[Array, " Q"]]:
    """Sum ``contribution(query_data_i, idx, d2)`` (a pytree of arrays with leading axis ``C``,
    a chunk of candidates) over *all* points within ``radius`` of each query; a contribution may
    be zero to reject a point but it is still counted. Returns (sums with leading axis ``Q``,
    number of points within the radius)."""

    def one(q, r, qd):
        shapes = jax.eval_shape(
            contribution, qd, jnp.zeros((chunk,), jnp.int32), jnp.zeros((chunk,), q.dtype)
        )
        zero = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape[1:], s.dtype), shapes)

        def body(carry, idx, d2, ok):
            acc, count = carry
            c = contribution(qd, jnp.minimum(idx, grid.index.shape[0] - 1), d2)

            def add(a, x):
                mask = ok.reshape(ok.shape + (1,) * (x.ndim - 1))
                return a + jnp.sum(jnp.where(mask, x, 0), axis=0)

            return jax.tree_util.tree_map(add, acc, c), count + jnp.sum(ok, dtype=jnp.int32)

        return _fold(grid, q, r * r, reach, chunk, body, (zero, jnp.int32(0)))

    return jax.vmap(one)(queries, _radii(radius, queries), query_data)
