"""Persistent-lane ("refill") BVH traversal.

A plain ``vmap`` of a per-ray ``while_loop`` runs every lane as long as the slowest ray. Here a
fixed pool of ``lanes`` (static) runs ONE ``lax.while_loop``; every step

1. **leaf phase**: lanes sitting at a leaf are compacted (prefix sum + scatter) into ``K`` slots
   (``leaf_lanes``, default lanes/8; measured: only ~5-15% of lanes are at a leaf in a step) and test
   their ``leaf_size`` triangles (unrolled, watertight; each slot's leaf one contiguous
   ``(leaf_size, 10)`` block of ``tris``, one gather index per slot); then they pop their stack
   on their K slots (``pop_slots``). Lanes beyond ``K`` keep their leaf; when they would fill
   half the slots, a second leaf phase tests them in the same step.
2. **refill**: finished lanes write their result (one row scatter by ray id) and up to ``2K`` of
   them take the next rays from the queue (prefix sum). The queue holds only the active rays
   (stable O(R) compaction), so inactive rays cost no traversal work. For closest hits a lane's
   13 ray fields are one row of a (P, 13) array, written by one scatter here and read by one
   gather in the leaf phase (``_ray_put``).
3. **node phase** (``node_steps`` times, default 2): lanes at an inner node gather its 64-byte row
   (both children's boxes + refs), test both boxes; both hit -> go near, push far; one -> go there;
   none -> pop.

The lanes' stacks are ONE flat ``(P * (S + 1),)`` array (lane ``i``'s entries at
``i * (S + 1) + [0, S]``): a push is one unconditional 1-D scatter at every lane's ``sp`` (lanes
that do not push write above their top, never read), a pop one 1-D gather whose result is
materialised (``push``, ``pop``).

When the queue is empty and at most a quarter of the lanes still hold a ray, those lanes are
compacted into a pool a quarter the size, which runs the same steps to the end (the drain).

What XLA:CPU taught us (profiled with ``jax.profiler``; see ``experiments/bench_traversal.py``):

* gathers cost ~1 ns per gathered element, so work that only a few lanes need (leaf tests, ray
  setup) is compacted first;
* an elementwise chain with several consumers is re-fused into *each* consumer (no multi-output
  fusion): the leaf test therefore produces a single value (the winning slot, materialised by a
  scatter) and the winner is re-tested once; the node decision is one small int, also scattered;
* reductions over a fused producer run as scalar code (6x slower than an unrolled elementwise
  chain), hence unrolled leaf tests; products are rounded explicitly (see ``geometry.triangle``) so
  the test is bit-identical in every program (BVH == brute-force oracle, ties included).

Wide nodes (``BVH.width`` 4 or 8, rows from ``bvh.collapse_wide``) replace the node phase by one
that tests all children's boxes, sorts the hits by entry distance (sorting network) and pushes
the rest farthest first. Measured on the bunny (one thread, CPU time, same run): bvh4 0.7-0.85x and
bvh8 ~0.4x the binary BVH's rays/s. The loop's iteration count is set by the leaf phase (at most
``K`` leaf visits per step, and a wide tree has the same leaves), so fewer node visits do not
shorten it, while every node phase costs more per lane. They are kept as structures for the
study and for accelerators, where the trade may differ.

Other structures with the same leaf and stack layout reuse the loop through two hooks:
``node_phase(ln, ctx)`` replaces the node phase (``binary_node_phase`` with another
``child_test`` covers any two-child node test, e.g. the HBVH's box/sphere nodes), and
``lane_extras(o, d)`` adds per-lane ray fields (``ln.extra``) set at refill.

Shapes are static; the number of active rays is dynamic. Never differentiate through this
(integer ``while_loop`` code): inputs pass through ``stop_gradient``.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..geometry.aabb import far_scale, intersect_aabb_soa, slab_ray
from ..geometry.triangle import ray_frame, triangle_distance_soa
from .base import Hits


def leaf_bias(dtype) -> int:
    """Offset of the leaf payloads in leaf references. Integer references are bit-cast into float
    node rows, and a plain ``~code`` for ``code < 2^nmant`` is a float NaN pattern (all-ones
    exponent, nonzero mantissa), which ``jax_debug_nans`` rejects when the rows reach the device.
    Biased, ``~(code + 2^nmant)`` is a finite negative float's pattern for every ``code``."""
    return 1 << int(np.finfo(dtype).nmant)


def leaf_ref(code, dtype):
    """Leaf reference (< 0) of the leaf payload ``code = start << leaf_bits | (count - 1)``, for
    refs bit-cast into ``dtype`` rows (numpy or jax integers)."""
    return ~(code + leaf_bias(dtype))


def leaf_code(ref, dtype):
    """The payload ``start << leaf_bits | (count - 1)`` of a leaf reference (inverse of
    ``leaf_ref``)."""
    return ~ref - leaf_bias(dtype)


class _Lanes(NamedTuple):
    rid: jax.Array  # (P,) ray index, -1 idle
    cur: jax.Array  # (P,) node ref: >=0 inner, <0 leaf, == n_inner done
    sp: jax.Array  # (P,)
    stack: jax.Array  # (P * (S + 1),) flat: lane i's entries at i * (S + 1) + [0, S]; see ``push``
    # the ray fields set at refill: o (0-2), inv_d (3-5), the frame's axis permutation k as
    # floats (6-8), its shear s (9-11), tmax (12); see ``_ray_put`` / ``_ray_slots`` for the
    # two layouts
    ray: Any
    tbest: jax.Array  # (P,)
    prim: jax.Array  # (P,)  original face id, BIG if none
    row: jax.Array  # (P,) leaf-order triangle row of the best hit
    extra: Any  # pytree of (P, ...) per-lane fields from ``lane_extras`` (``()`` without)

    @property
    def o(self):  # 3 x (P,)
        return (_ray_field(self.ray, 0), _ray_field(self.ray, 1), _ray_field(self.ray, 2))

    @property
    def inv_d(self):  # 3 x (P,)
        return (_ray_field(self.ray, 3), _ray_field(self.ray, 4), _ray_field(self.ray, 5))

    @property
    def k(self):  # 3 x (P,) float: 0., 1., 2.
        return (_ray_field(self.ray, 6), _ray_field(self.ray, 7), _ray_field(self.ray, 8))

    @property
    def s(self):  # 3 x (P,)
        return (_ray_field(self.ray, 9), _ray_field(self.ray, 10), _ray_field(self.ray, 11))

    @property
    def tmax(self):  # (P,)
        return _ray_field(self.ray, 12)


def _ray_field(ray, c: int):
    return ray[c] if isinstance(ray, tuple) else ray[:, c]


def _ray_put(ray, idx, new):
    """The lanes' ray fields with the (KR, 13) ``new`` rows written at lanes ``idx`` (dropped
    past the end). Closest hit: ``ray`` is one (P, 13) array, written by ONE row scatter and read
    by ONE row gather in the leaf phase (a scatter or gather costs per index more than per
    value). Any hit: 13 (P,) arrays, one scatter each. Measured on the bunny-in-box path's rays
    (one thread, CPU time, same run, against 13 (P,) arrays for both): closest hit 0.78-0.84x
    the time per query; for any hit the (P, 13) layout made the leaf's triangle-test fusion ~5x
    slower (7.5 -> 36 us per leaf phase of 512 slots, profiled) and the queries 1.16-1.26x the
    time (1.02-1.10x with the slot rows transposed into a fresh buffer), so shadow rays keep
    the separate fields."""
    if isinstance(ray, tuple):
        return tuple(r.at[idx].set(new[:, c], mode="drop") for c, r in enumerate(ray))
    return ray.at[idx].set(new, mode="drop")


def _ray_slots(ray, slot_lane):
    """The 13 ray fields (K,) of the lanes ``slot_lane``."""
    g = lambda a: a.at[slot_lane].get(mode="promise_in_bounds")
    if isinstance(ray, tuple):
        return [g(r) for r in ray]
    rows = g(ray)  # (K, 13): one gather
    return [rows[:, c] for c in range(13)]


class NodeCtx(NamedTuple):
    """What a node phase needs besides the lanes (all static but ``nodes``/``lane_ix``)."""

    nodes: jax.Array  # (n_rows, C) node rows
    n_inner: int  # inner rows; a ref == n_inner is DONE
    lane_ix: jax.Array  # (P,) arange
    stack_size: int
    width: int  # children per row (``bvh.width``; 2 for binary rows)
    idt: Any  # int dtype of refs (bit-cast from the float rows)
    scale: float  # far_scale(nodes.dtype): conservative slab/interval exit factor


class _State(NamedTuple):
    lanes: _Lanes
    head: jax.Array  # () next queue position
    iters: jax.Array  # () loop iterations so far
    out: jax.Array  # (R,) bool (any hit) or (R, 3) int: t (bit-cast), prim, leaf-order row


def _prepare(bvh, origins, directions, tmax, active):
    dt = bvh.nodes.dtype
    o = lax.stop_gradient(jnp.asarray(origins, dt))
    d = lax.stop_gradient(jnp.asarray(directions, dt))
    if o.ndim != 2 or o.shape[-1] != 3 or d.shape != o.shape:
        raise ValueError(
            f"intersect: origins and directions must both be (R, 3), got {o.shape} and {d.shape}"
        )
    R = o.shape[0]
    if tmax is None:
        tm = jnp.full((R,), jnp.inf, dt)
    else:
        tm = jnp.broadcast_to(lax.stop_gradient(jnp.asarray(tmax, dt)), (R,))
    act = (
        jnp.ones((R,), bool)
        if active is None
        else jnp.broadcast_to(jnp.asarray(active, bool), (R,))
    )
    return o, d, tm, act


def traverse(
    bvh,
    origins,
    directions,
    tmax=None,
    active=None,
    *,
    any_hit=False,
    with_count=False,
    node_phase: Callable | None = None,
    lane_extras: Callable | None = None,
):
    """Closest hit (``Hits``) or any hit ((R,) bool). ``with_count`` also returns the number of
    while-loop iterations (for profiling).

    ``node_phase(ln, ctx: NodeCtx) -> ln`` replaces the node phase (default: ``binary_node_phase``,
    or ``wide_node_phase`` when ``bvh.width > 2``); it must only move lanes at an inner node
    (``0 <= cur < n_inner``). ``lane_extras(o, d) -> pytree`` of per-ray arrays with the leading
    dimension of the (K, 3) ``o``/``d`` it gets at refill: stored per lane in ``ln.extra``."""
    o_all, d_all, tm_all, act = _prepare(bvh, origins, directions, tmax, active)
    dt = o_all.dtype
    idt = jnp.int64 if dt == jnp.float64 else jnp.int32
    R = o_all.shape[0]
    L, S = bvh.leaf_size, bvh.stack_size
    n_inner = bvh.nodes.shape[0]
    DONE = n_inner
    BIG = np.iinfo(np.int32).max
    if R == 0:
        if any_hit:
            return jnp.zeros((0,), bool)
        return Hits(jnp.zeros((0,), dt), jnp.zeros((0,), jnp.int32), jnp.zeros((0, 2), dt))
    P = int(min(bvh.lanes, R))
    K = int(min(P, bvh.leaf_lanes or max(1, P // 8)))
    # refill slots: twice the leaf slots. Rays finish at ~K per step, so K refill slots left
    # ~35% of the lanes idle (measured, incoherent rays); 2K: +12% (incoherent) and +20%
    # (shadow) rays/s, 4K: slower again (one thread, CPU time, same run)
    KR = int(min(P, 2 * K))
    # the drain: once the queue is empty and at most P2 lanes still hold a ray, they move to a
    # pool of P2 lanes (a step costs ~ its lane count, idle lanes included). Measured on 131k
    # bunny rays (one device's share; one thread, CPU time, same run): +4-7% incoherent, +3-9%
    # shadow rays/s with P/4; P/2, P/8 and P/16 gained less
    P2 = P // 4 if P >= 256 else P
    leaf_mask = (1 << bvh.leaf_bits) - 1
    nodes, tris = bvh.nodes, bvh.tris

    # the active rays, in order, at the front of the queue
    if active is None:  # (no cumsum over a constant: XLA would constant-fold it, slowly)
        n_active = jnp.int32(R)
        perm = jnp.arange(R, dtype=jnp.int32)
    else:
        perm, n_active = active_first(act)

    def leaf_phase(ln: _Lanes, K: int):
        # Only a few lanes sit at a leaf in any step (measured ~5-15%), and gathers cost ~1 ns per
        # element on XLA:CPU, so leaf lanes are compacted into K slots (static) first; lanes that
        # do not get a slot keep their leaf for the next step.
        P = ln.rid.shape[0]
        slot_lane, _, n_sel, n_leaf = compact_slots_total(ln.cur < 0, K)
        live = jnp.arange(K) < n_sel
        g = lambda a: a.at[slot_lane].get(mode="promise_in_bounds")
        cur = g(ln.cur)
        code = jnp.where(live, leaf_code(cur, dt), 0)
        start = code >> bvh.leaf_bits
        count = (code & leaf_mask) + 1
        # one (L, 10) block per slot: ``tris`` has leaf_size spare rows at the end
        blk = jax.vmap(lambda r: lax.dynamic_slice(tris, (r, 0), (L, tris.shape[1])))(start)
        pid = lax.bitcast_convert_type(blk[..., 9], idt)
        ray = _ray_slots(ln.ray, slot_lane)
        o, k, sv, tmx = ray[0:3], ray[6:9], ray[9:12], ray[12]
        back = jnp.where(live, slot_lane, P)  # scatter index back to lanes
        # The L tests are unrolled as elementwise (K,) chains: XLA:CPU runs reduces over a fused
        # producer as scalar code (measured 6.7x slower than the unrolled form).
        if any_hit:
            found_k = jnp.zeros((K,), bool)
            for jj in range(L):
                ok, t, _, _ = triangle_distance_soa(o, k, sv, [blk[:, jj, c] for c in range(9)])
                found_k = found_k | (ok & (t < tmx) & (jj < count) & live)
            found_k = materialise(found_k)  # two consumers: the L tests run once
            ln = ln._replace(prim=ln.prim.at[jnp.where(found_k, back, P)].set(0, mode="drop"))
            ln, cur_k = pop_slots(ln, slot_lane, back, DONE, found_k)
            return ln, n_leaf - n_sel + jnp.sum((cur_k < 0) & live, dtype=jnp.int32)
        tb = g(ln.tbest)
        tmin = jnp.full((K,), jnp.inf, dt)
        pmin = jnp.full((K,), BIG, idt)
        jmin = jnp.full((K,), L, jnp.int32)
        for jj in range(L):
            ok, t, _, _ = triangle_distance_soa(o, k, sv, [blk[:, jj, c] for c in range(9)])
            tv = jnp.where(ok & (t < tmx) & (t <= tb) & (jj < count) & live, t, jnp.inf)
            pj = jnp.where(tv < jnp.inf, pid[:, jj], BIG)  # a miss never wins a tie
            tmin, pmin, jmin = _lexmin((tmin, pmin, jmin), (tv, pj, jnp.full((K,), jj, jnp.int32)))
        # XLA:CPU fuses an elementwise chain into EACH of its consumers (no multi-output fusion):
        # with three outputs the L tests ran 4-6 times. So the chain yields one int (the winning
        # slot, L = none), materialised by a scatter (its single consumer); the winner is then
        # re-tested alone to get t (bit-identical: same function, same inputs).
        jsel = jnp.full((K + 1,), L, jnp.int32).at[jnp.arange(K)].set(jmin)[:K]
        hitk = jsel < L
        pick = lambda a: _select_slot(a, jsel, L)
        ok, t_sel, _, _ = triangle_distance_soa(o, k, sv, [pick(blk[..., c]) for c in range(9)])
        tmin = (
            jnp.full((K + 1,), jnp.inf, dt)
            .at[jnp.arange(K)]
            .set(jnp.where(hitk, t_sel, jnp.inf))[:K]
        )
        pmin = pick(pid)
        rmin = (start + jsel).astype(idt)
        better = hitk & ((tmin < tb) | ((tmin == tb) & (pmin < g(ln.prim))))
        bidx = jnp.where(better, back, P)
        ln = ln._replace(
            tbest=ln.tbest.at[bidx].set(tmin, mode="drop"),
            prim=ln.prim.at[bidx].set(pmin, mode="drop"),
            row=ln.row.at[bidx].set(rmin, mode="drop"),
        )
        ln, cur_k = pop_slots(ln, slot_lane, back, DONE)
        # lanes left at a leaf: those without a slot and those that popped onto one (a K-sum)
        return ln, n_leaf - n_sel + jnp.sum((cur_k < 0) & live, dtype=jnp.int32)

    def refill(st: _State, KR: int):
        ln = st.lanes
        P = ln.rid.shape[0]
        fin = ln.cur == DONE
        write = fin & (ln.rid >= 0)
        widx = jnp.where(write, ln.rid, R)
        if any_hit:
            out = st.out.at[widx].set(ln.prim == 0, mode="drop")
        else:  # one row scatter (t bit-cast, prim, row): a scatter costs per index, not per value
            hit = ln.prim != BIG
            res = jnp.stack(
                [
                    lax.bitcast_convert_type(jnp.where(hit, ln.tbest, jnp.inf), idt),
                    jnp.where(hit, ln.prim, -1).astype(idt),
                    ln.row,
                ],
                -1,
            )
            out = st.out.at[widx].set(res, mode="drop")
        # new rays for at most KR finished lanes per step (compacted: the gathers and ray setup
        # run on KR slots, not on every lane); the others stay idle until the next step
        slot_lane, _, n_take = compact_slots(fin, KR, jnp.clip(n_active - st.head, 0, KR))
        live = jnp.arange(KR) < n_take
        idx = jnp.where(live, slot_lane, P)
        rid_s = perm.at[jnp.clip(st.head + jnp.arange(KR), 0, R - 1)].get(mode="promise_in_bounds")
        o = o_all.at[rid_s].get(mode="promise_in_bounds")
        d = d_all.at[rid_s].get(mode="promise_in_bounds")
        tm = tm_all.at[rid_s].get(mode="promise_in_bounds")
        sl = jax.vmap(slab_ray)(o, d)
        fr = jax.vmap(ray_frame)(o, d)
        put = lambda old, new: old.at[idx].set(new.astype(old.dtype), mode="drop")
        new_ray = jnp.concatenate(
            [o, sl.inv_d, fr.k.astype(dt), fr.s, tm[:, None]], axis=1
        )  # (KR, 13)
        extra = ln.extra if lane_extras is None else jax.tree.map(put, ln.extra, lane_extras(o, d))
        ln = _Lanes(
            rid=put(jnp.where(fin, -1, ln.rid), rid_s),
            cur=put(ln.cur, jnp.zeros((KR,), idt)),
            sp=put(ln.sp, jnp.zeros((KR,), jnp.int32)),
            stack=ln.stack,
            ray=_ray_put(ln.ray, idx, new_ray),
            tbest=put(ln.tbest, tm),
            prim=put(ln.prim, jnp.full((KR,), BIG, idt)),
            row=ln.row,
            extra=extra,
        )
        return _State(ln, st.head + n_take, st.iters, out)

    W = getattr(bvh, "width", 2)
    if node_phase is None:
        node_phase = binary_node_phase if W == 2 else wide_node_phase

    def body(st, K, KR):
        ctx = NodeCtx(nodes, n_inner, jnp.arange(st.lanes.rid.shape[0]), S, W, idt, far_scale(dt))
        for _ in range(bvh.steps):
            # a second leaf phase when the lanes still waiting at a leaf would fill at least half
            # its slots: scenes differ in leaf visits per node visit (a path's rays in the bunny's
            # Cornell box wait at leaves far more often than rays in the bunny's bounding
            # sphere), and a leaf phase costs ~ its slots whether filled or not. Measured (one
            # thread, CPU time, quiet machine): the box path's rays +38% closest-hit, +34% shadow
            # rays/s; bench_traversal's bunny rays within +-5% (K = lanes/4 instead: box +32%,
            # bunny -11%).
            # A while loop, so the leaf test is compiled once.
            def again(c, K=K):
                i, _, waiting = c
                return (i == 0) | ((i == 1) & (waiting >= (K + 1) // 2))

            lanes = lax.while_loop(
                again,
                lambda c, K=K: (c[0] + 1, *leaf_phase(c[1], K)),
                (jnp.int32(0), st.lanes, jnp.int32(0)),
            )[1]
            st = st._replace(lanes=lanes)
            st = refill(st, KR)
            for _ in range(bvh.node_steps):
                st = st._replace(lanes=node_phase(st.lanes, ctx))
        return st._replace(iters=st.iters + 1)

    def n_live(st):
        return jnp.sum(st.lanes.rid >= 0, dtype=jnp.int32)

    zf = jnp.zeros((P,), dt)
    ray0 = jnp.zeros((P, 13), dt).at[:, 3:6].set(1)  # idle lanes: inv_d 1 keeps them finite
    lanes0 = _Lanes(
        rid=jnp.full((P,), -1, jnp.int32),
        cur=jnp.full((P,), DONE, idt),
        sp=jnp.zeros((P,), jnp.int32),
        stack=new_stack(P, S, idt),
        ray=ray0 if not any_hit else tuple(ray0[:, c] for c in range(13)),
        tbest=zf,
        prim=jnp.full((P,), BIG, idt),
        row=jnp.zeros((P,), idt),
        extra=(),
    )
    if lane_extras is not None:  # idle lanes' values are never used: ones keep them finite
        shapes = jax.eval_shape(lane_extras, jnp.zeros((P, 3), dt), jnp.ones((P, 3), dt))
        lanes0 = lanes0._replace(extra=jax.tree.map(lambda a: jnp.ones(a.shape, a.dtype), shapes))
    if any_hit:
        out0 = jnp.zeros((R,), bool)
    else:  # a miss, which inactive rays keep (t = inf bit-cast, prim -1, row 0)
        miss = jnp.stack([lax.bitcast_convert_type(jnp.array(jnp.inf, dt), idt), idt(-1), idt(0)])
        out0 = jnp.broadcast_to(miss, (R, 3))
    st = _State(lanes0, jnp.int32(0), jnp.int32(0), out0)
    drain = P2 if P2 < P else 0  # live lanes left to the drain
    st = lax.while_loop(
        lambda st: (st.head < n_active) | (n_live(st) > drain), lambda st: body(st, K, KR), st
    )
    if P2 < P:  # the drain: the (<= P2) live lanes, compacted, in a pool of P2
        src, _, n_keep = compact_slots(st.lanes.rid >= 0, P2)
        idle = jnp.arange(P2) >= n_keep
        rows = st.lanes._replace(stack=st.lanes.stack.reshape(P, S + 1))
        ln = jax.tree.map(lambda a: a.at[src].get(mode="promise_in_bounds"), rows)
        ln = ln._replace(stack=ln.stack.reshape(-1))
        ln = ln._replace(rid=jnp.where(idle, -1, ln.rid), cur=jnp.where(idle, DONE, ln.cur))
        K2 = max(1, K * P2 // P)
        st = lax.while_loop(
            lambda st: n_live(st) > 0, lambda st: body(st, K2, 1), st._replace(lanes=ln)
        )
    if any_hit:
        out = st.out
    else:
        t = lax.bitcast_convert_type(st.out[:, 0], dt)
        out = _finish(tris, o_all, d_all, t, st.out[:, 1].astype(jnp.int32), st.out[:, 2])
    return (out, st.iters) if with_count else out


def compact_slots(mask, n_slots: int, limit=None):
    """The first lanes of ``mask`` in ``n_slots`` slots (a prefix sum and one scatter):
    ``(slot_lane, taken, n)``, the lane of each slot (0 past ``n``), the lanes that got one, and
    ``n = min(mask.sum(), limit)`` (``limit`` defaults to ``n_slots``)."""
    return compact_slots_total(mask, n_slots, limit)[:3]


def compact_slots_total(mask, n_slots: int, limit=None):
    """``compact_slots`` and ``mask.sum()``, read off the prefix sum (a reduction over the lanes
    runs as scalar code on XLA:CPU)."""
    rank = prefix_count(mask) - 1
    total = rank[-1] + 1
    n = jnp.minimum(total, n_slots if limit is None else limit)
    taken = mask & (rank < n)
    lanes = jnp.arange(mask.shape[0], dtype=jnp.int32)
    slot_lane = (
        jnp.zeros((n_slots,), jnp.int32).at[jnp.where(taken, rank, n_slots)].set(lanes, mode="drop")
    )
    return slot_lane, taken, n, total


def prefix_count(mask):
    """``jnp.cumsum(mask)`` (int32) of a 1-D bool ``mask`` from its bits packed into uint32 words:
    per word a population count, a prefix sum over the (32x fewer) words, and per entry the
    count of the set bits at or below it in its word. XLA:CPU lowers a cumsum to chains of
    ``reduce-window`` ops (7.3 us for 2,048 lanes in the traversal loop, profiled), and the
    compactions run 2-3 per loop step. Measured on the bunny-in-box path's rays (one thread, CPU
    time, same run, against ``jnp.cumsum``): 0.94-0.97x the time of every closest-hit and shadow
    query; without the two materialisations 1.2-1.4x (XLA re-fuses the packing into each
    consumer); a float32 matmul prefix (blocks of 32 times a triangular matrix) 0.97-1.06x."""
    n = mask.shape[0]
    m = -(-n // 32)
    bits = jnp.pad(mask, (0, 32 * m - n)).reshape(m, 32).astype(jnp.uint32)
    words = bits << jnp.arange(32, dtype=jnp.uint32)
    while words.shape[1] > 1:  # OR-fold the halves: 5 elementwise steps
        h = words.shape[1] // 2
        words = words[:, :h] | words[:, h:]
    words = materialise(words[:, 0])
    counts = lax.population_count(words).astype(jnp.int32)
    before = jnp.cumsum(counts) - counts  # set bits in the words before
    low = (jnp.uint32(2) << jnp.arange(32, dtype=jnp.uint32)) - jnp.uint32(1)  # bits <= j
    within = lax.population_count(words[:, None] & low[None, :]).astype(jnp.int32)
    return materialise((before[:, None] + within).reshape(-1)[:n])


def materialise(x):
    """``x`` written to memory: a scatter into a fresh buffer is a fusion boundary, so XLA:CPU
    computes ``x`` once instead of fusing its producer into each of its consumers."""
    n = x.shape[0]
    return jnp.zeros((n + 1,) + x.shape[1:], x.dtype).at[jnp.arange(n)].set(x)[:n]


def active_first(act):
    """Stable permutation that puts the ``act`` entries first, and their count (prefix sums and one
    scatter, O(R))."""
    a32 = act.astype(jnp.int32)
    n_active = jnp.sum(a32, dtype=jnp.int32)
    before = prefix_count(act) - 1  # active entries up to and including each one, minus 1
    pos = jnp.where(act, before, n_active + jnp.arange(act.shape[0], dtype=jnp.int32) - before - 1)
    R = act.shape[0]
    return jnp.zeros((R,), jnp.int32).at[pos].set(jnp.arange(R, dtype=jnp.int32)), n_active


def new_stack(P: int, S: int, idt):
    """An empty stack for ``P`` lanes of depth ``S``: one flat (P * (S + 1),) array (see ``push``)."""
    return jnp.zeros((P * (S + 1),), idt)


def push(ln, mask, value):
    """Lanes in ``mask`` push ``value``. Every lane writes ``value`` at its slot ``sp`` (one 1-D
    scatter with in-bounds, unique indices, no masking): lanes not in ``mask`` write above their
    top, which is never read (a pop reads below ``sp``), and the spare column S keeps the write of
    a full lane in its own row. No lane pushes onto a full stack: the build measures the tree's
    depth and sizes the stack depth + 2 (binary; the wide BVH depth (W - 1) + 2), more than a
    descent can hold."""
    P = ln.sp.shape[0]
    S1 = ln.stack.shape[0] // P
    idx = jnp.arange(P, dtype=jnp.int32) * S1 + ln.sp
    stack = ln.stack.at[idx].set(value, mode="promise_in_bounds", unique_indices=True)
    return ln._replace(stack=stack, sp=ln.sp + mask.astype(jnp.int32))


def pop(ln, mask, done):
    """Lanes in ``mask`` continue at their stack top, or are ``done`` when the stack is empty.
    The gathered top is materialised: fused into the node phase's select chain, the gather made
    that chain ~5x slower (16 -> 3 us per node phase, profiled); with the flat stack, 0.93x the
    time of closest-hit and shadow queries (bunny, one thread, CPU time, same run; the flat
    stack alone: 1.0x)."""
    P = ln.sp.shape[0]
    S1 = ln.stack.shape[0] // P
    has = ln.sp > 0
    idx = jnp.arange(P, dtype=jnp.int32) * S1 + jnp.maximum(ln.sp - 1, 0)
    top = materialise(ln.stack.at[idx].get(mode="promise_in_bounds"))
    cur = jnp.where(mask, jnp.where(has, top, done), ln.cur)
    return ln._replace(cur=cur, sp=jnp.where(mask & has, ln.sp - 1, ln.sp))


def pop_slots(ln, slot_lane, back, done, finished=None):
    """``pop`` of the K lanes ``slot_lane`` (written back at ``back``; P = dropped): the leaf
    phase's lanes pop on their K slots (two K-gathers and two K-scatters) instead of every lane
    (a P-gather and P-wide selects). ``finished`` (K,) slots are ``done`` at once."""
    P = ln.sp.shape[0]
    S1 = ln.stack.shape[0] // P
    sp = ln.sp.at[slot_lane].get(mode="promise_in_bounds")
    top = ln.stack.at[slot_lane * S1 + jnp.maximum(sp - 1, 0)].get(mode="promise_in_bounds")
    has = sp > 0 if finished is None else (sp > 0) & ~finished
    cur = jnp.where(has, top, done)
    ln = ln._replace(
        cur=ln.cur.at[back].set(cur, mode="drop"),
        sp=ln.sp.at[back].set(jnp.maximum(sp - 1, 0), mode="drop"),
    )
    return ln, cur


def box_children(rec, ln: _Lanes, ctx: NodeCtx):
    """Slab tests of the two child boxes of the BVH's 16-column rows (``lo_a, hi_a, lo_b, hi_b``):
    ``(hit_a, t_entry_a, hit_b, t_entry_b)``."""
    box = lambda c0: [rec[:, c0 + c] for c in range(3)]
    hit_a, tn_a = intersect_aabb_soa(ln.o, ln.inv_d, box(0), box(3), ln.tbest, ctx.scale)
    hit_b, tn_b = intersect_aabb_soa(ln.o, ln.inv_d, box(6), box(9), ln.tbest, ctx.scale)
    return hit_a, tn_a, hit_b, tn_b


def binary_node_phase(ln: _Lanes, ctx: NodeCtx, child_test=box_children):
    """Lanes at an inner node gather its row and test both children (``child_test(rec, ln, ctx)``,
    refs in cols 12-13): both hit -> go near, push far; one -> go there; none -> pop."""
    n_inner, lane_ix, idt = ctx.n_inner, ctx.lane_ix, ctx.idt
    P = lane_ix.shape[0]
    is_inner = (ln.cur >= 0) & (ln.cur < n_inner)
    nidx = jnp.where(is_inner, ln.cur, 0)
    # one contiguous row per lane; the BVH's cols 14-15 are padding and are not gathered
    # (measured 0.94-0.97x the time of its closest-hit and shadow queries)
    C = 14 if child_test is box_children else ctx.nodes.shape[1]
    dims = lax.GatherDimensionNumbers(
        offset_dims=(1,), collapsed_slice_dims=(0,), start_index_map=(0,)
    )
    rec = lax.gather(
        ctx.nodes, nidx[:, None], dims, (1, C), mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS
    )
    refs = lax.bitcast_convert_type(rec[:, 12:14], idt)
    hit_a, tn_a, hit_b, tn_b = child_test(rec, ln, ctx)
    # one decision per lane (0 none, 1 a, 2 b, 3 both a first, 4 both b first), materialised
    # by a scatter so the child tests are not re-fused into every consumer
    code = jnp.where(
        hit_a & hit_b,
        jnp.where(tn_a <= tn_b, 3, 4),
        jnp.where(hit_a, 1, jnp.where(hit_b, 2, 0)),
    )
    code = jnp.where(is_inner, code, 0).astype(jnp.int32)
    code = jnp.zeros((P + 1,), jnp.int32).at[lane_ix].set(code)[:P]
    go_b = (code == 2) | (code == 4)
    nxt = jnp.where(go_b, refs[:, 1], refs[:, 0])
    far = jnp.where(go_b, refs[:, 0], refs[:, 1])  # pushed when both were hit
    ln = push(ln, code >= 3, far)._replace(cur=jnp.where(code > 0, nxt, ln.cur))
    return pop(ln, is_inner & (code == 0), n_inner)


def wide_node_phase(ln: _Lanes, ctx: NodeCtx):
    """``BVH.width`` (4 or 8) children per row: test all W boxes as one elementwise chain per
    child, materialise the W entry distances (inf = miss) by one scatter, then order the hits by a
    sorting network: go to the nearest, push the others farthest first (so the nearest pops
    next)."""
    n_inner, lane_ix, S, idt, nodes = ctx.n_inner, ctx.lane_ix, ctx.stack_size, ctx.idt, ctx.nodes
    P = lane_ix.shape[0]
    W = ctx.width
    dt = nodes.dtype
    is_inner = (ln.cur >= 0) & (ln.cur < n_inner)
    nidx = jnp.where(is_inner, ln.cur, 0)
    rec = nodes.at[nidx].get(mode="promise_in_bounds")  # (P, 8W)
    refs = lax.bitcast_convert_type(rec[:, 6 * W : 7 * W], idt)
    keys = []
    for j in range(W):
        lo = [rec[:, c * W + j] for c in range(3)]
        hi = [rec[:, (3 + c) * W + j] for c in range(3)]
        hit, tn = intersect_aabb_soa(ln.o, ln.inv_d, lo, hi, ln.tbest, ctx.scale)
        keys.append(jnp.where(hit & is_inner, tn, jnp.inf))
    keys = jnp.zeros((P + 1, W), dt).at[lane_ix].set(jnp.stack(keys, -1))[:P]
    ks = [keys[:, j] for j in range(W)]
    rs = [refs[:, j] for j in range(W)]
    for a, b in _SORT_NETWORKS[W]:
        swap = ks[b] < ks[a]
        ks[a], ks[b] = jnp.where(swap, ks[b], ks[a]), jnp.where(swap, ks[a], ks[b])
        rs[a], rs[b] = jnp.where(swap, rs[b], rs[a]), jnp.where(swap, rs[a], rs[b])
    n_hit = sum((k < jnp.inf).astype(jnp.int32) for k in ks)
    # push sorted children n_hit-1 .. 1 at sp, sp+1, ... (entry i holds child n_hit-1-i) in
    # one scatter; entries past n_hit-1 go to the out-of-range column S + 1 and are dropped
    pushed_refs, col = [], []
    for i in range(W - 1):
        child = rs[W - 1]
        for j in range(W - 2, 0, -1):
            child = jnp.where(n_hit - 1 - i == j, rs[j], child)
        pushed_refs.append(child)
        col.append(jnp.where(is_inner & (i < n_hit - 1), ln.sp + i, S + 1))
    S1 = ln.stack.shape[0] // P  # the flat stack as (P, S + 1) rows; column S + 1 is dropped
    stack = ln.stack.reshape(P, S1).at[lane_ix[:, None], jnp.stack(col, -1)]
    stack = stack.set(jnp.stack(pushed_refs, -1), mode="drop").reshape(-1)
    pushed = jnp.where(is_inner, jnp.maximum(n_hit - 1, 0), 0)
    none = is_inner & (n_hit == 0)
    ln = ln._replace(
        stack=stack,
        sp=ln.sp + pushed,
        cur=jnp.where(is_inner & ~none, rs[0], ln.cur),
    )
    return pop(ln, none, n_inner)


#: Optimal sorting networks (compare-exchange pairs) for the wide node's children.
_SORT_NETWORKS = {
    4: [(0, 1), (2, 3), (0, 2), (1, 3), (1, 2)],
    8: [(0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7), (0, 1), (2, 3),
        (4, 5), (6, 7), (2, 4), (3, 5), (1, 4), (3, 6), (1, 2), (3, 4), (5, 6)],
}


def _finish(tris, o, d, t, prim, row):
    """Barycentrics of the final hits: one watertight test per ray on its hit triangle (the same
    function as during traversal, so ``t``/``prim`` are exactly those found)."""
    hit = prim >= 0
    blk = tris.at[jnp.where(hit, row, 0)].get(mode="promise_in_bounds")  # (R, 10)
    fr = jax.vmap(ray_frame)(o, d)
    col = lambda a: [a[:, c] for c in range(3)]
    _, _, u, v = triangle_distance_soa(
        col(fr.o), col(fr.k), col(fr.s), [blk[:, c] for c in range(9)]
    )
    uv = jnp.where(hit[:, None], jnp.stack([u, v], -1), 0)
    return Hits(t, prim, uv.astype(t.dtype))


def _select_slot(a, j, L):
    """``a[i, j[i]]`` for (K, L) ``a`` by a select chain (no gather)."""
    out = a[:, 0]
    for jj in range(1, L):
        out = jnp.where(j == jj, a[:, jj], out)
    return out


def _lexmin(a, b):
    """Lexicographic min on (t, prim) carrying a payload; associative and commutative."""
    ta, pa, ra = a
    tb, pb, rb = b
    take_a = (ta < tb) | ((ta == tb) & (pa <= pb))
    return (jnp.where(take_a, ta, tb), jnp.where(take_a, pa, pb), jnp.where(take_a, ra, rb))
