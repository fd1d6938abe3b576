"""Packet traversal of a binary BVH for coherent rays (camera rays, shadow rays to one light).

Wald et al. 2001 ("Interactive rendering with coherent ray tracing") on the persistent-lane loop
of ``_traverse``: ``packet`` consecutive rays share ONE traversal (node ref, stack); a node is
entered when any ray of the packet hits its box, and the triangles of a leaf are tested against
all rays of the packet. Per step, a packet lane does one gather of the node row and ``2 x packet``
box tests as a dense ``(lanes, packet)`` elementwise chain, so the per-lane control work (stack,
compaction, gathers) that bounds the single-ray loop on XLA:CPU is paid once per packet.

The result is exactly the single-ray result: a ray tests every leaf whose box it meets within its
current best hit (the packet visits a superset of each ray's nodes), and extra tests on leaves it
would not have visited can only find true intersections, which the lexicographic ``(t, prim)``
minimum of ``_traverse`` orders the same way. The packet's near child is the one with the smaller
entry distance over its rays.

Consecutive rays must be coherent for this to pay (a ``packet`` of incoherent rays visits the
union of their nodes): callers with camera rays in row-major order use it (``1 x packet`` strips
of the image), others use ``_traverse.traverse``.

Per-ray fields are ``(lanes, packet)`` arrays; per-packet ones ``(lanes,)``. Rays of the padding
packet and inactive rays get ``tmax = -inf``: every box and triangle test fails for them.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..geometry.aabb import far_scale, intersect_aabb_soa, slab_ray
from ..geometry.triangle import ray_frame, triangle_distance_soa
from ._traverse import (
    _finish,
    _lexmin,
    _prepare,
    active_first,
    compact_slots,
    leaf_code,
    materialise,
    new_stack,
    pop,
    push,
)


class _Packets(NamedTuple):
    pid: jax.Array  # (P,) packet index, -1 idle
    cur: jax.Array  # (P,) node ref: >=0 inner, <0 leaf, == n_inner done
    sp: jax.Array  # (P,)
    stack: jax.Array  # (P * (S + 1),) flat (``_traverse.push``)
    o: tuple  # 3 x (P, M)
    inv_d: tuple  # 3 x (P, M)
    k: tuple  # 3 x (P, M)
    s: tuple  # 3 x (P, M)
    tmax: jax.Array  # (P, M)
    tbest: jax.Array  # (P, M); -inf: the ray needs no more tests (inactive, or any hit found)
    prim: jax.Array  # (P, M) original face id, BIG if none
    row: jax.Array  # (P, M) leaf-order triangle row of the best hit


def traverse_packets(
    bvh,
    origins,
    directions,
    tmax=None,
    active=None,
    *,
    any_hit=False,
    packet=8,
    lanes=None,
    with_count=False,
):
    """Closest hit (``Hits``) or any hit ((R,) bool) of rays grouped in packets of ``packet``
    consecutive rays (static); ``lanes`` packets in flight (default ``bvh.lanes // packet``).
    Measured on the bunny's 512^2 camera rays (one thread, CPU time, same run): packets of 8 are
    2.2x the single-ray loop's rays/s, 4 and 16 1.6-1.7x.
    Same results as ``_traverse.traverse``; binary BVH rows only (``bvh.width == 2``)."""
    if getattr(bvh, "width", 2) != 2:
        raise ValueError(f"packet traversal needs a binary BVH, got width {bvh.width}")
    o_all, d_all, tm_all, act = _prepare(bvh, origins, directions, tmax, active)
    dt = o_all.dtype
    idt = jnp.int64 if dt == jnp.float64 else jnp.int32
    R = o_all.shape[0]
    M = int(packet)
    L, S = bvh.leaf_size, bvh.stack_size
    n_inner = bvh.nodes.shape[0]
    DONE = n_inner
    BIG = np.iinfo(np.int32).max
    if R == 0:
        return _traverse_empty(dt, any_hit)
    NP = -(-R // M)
    pad = NP * M - R
    tm_all = jnp.where(act, tm_all, -jnp.inf)
    o_p = jnp.pad(o_all, ((0, pad), (0, 0))).reshape(NP, M, 3)
    d_p = jnp.pad(d_all, ((0, pad), (0, 0)), constant_values=1).reshape(NP, M, 3)
    tm_p = jnp.pad(tm_all, (0, pad), constant_values=-jnp.inf).reshape(NP, M)
    P = int(min(lanes or max(1, bvh.lanes // M), NP))
    # leaf slots: a quarter of the packets (P/2 and P/8 measured slower, coherent bunny rays)
    K = int(min(P, max(1, P // 4)))
    KR = int(min(P, 2 * K))
    leaf_mask = (1 << bvh.leaf_bits) - 1
    nodes, tris = bvh.nodes, bvh.tris
    scale = far_scale(dt)

    # packets with an active ray, compacted to the front of the queue (no cumsum over a constant
    # when every ray is active: XLA would constant-fold it, slowly)
    if active is None and tmax is None:
        n_active = jnp.int32(NP)
        perm = jnp.arange(NP, dtype=jnp.int32)
    else:
        perm, n_active = active_first(jnp.any(tm_p > -jnp.inf, axis=1))

    def node_phase(ln: _Packets):
        is_inner = (ln.cur >= 0) & (ln.cur < n_inner)
        rec = nodes.at[jnp.where(is_inner, ln.cur, 0)].get(mode="promise_in_bounds")  # (P, 16)
        refs = lax.bitcast_convert_type(rec[:, 12:14], idt)
        box = lambda c0: [rec[:, c0 + c, None] for c in range(3)]
        hit_a, tn_a = intersect_aabb_soa(ln.o, ln.inv_d, box(0), box(3), ln.tbest, scale)
        hit_b, tn_b = intersect_aabb_soa(ln.o, ln.inv_d, box(6), box(9), ln.tbest, scale)
        ta = materialise(jnp.where(hit_a, tn_a, jnp.inf))
        tb = materialise(jnp.where(hit_b, tn_b, jnp.inf))
        ea, eb = jnp.min(ta, axis=1), jnp.min(tb, axis=1)
        ha, hb = is_inner & (ea < jnp.inf), is_inner & (eb < jnp.inf)
        a_first = ea <= eb
        both = ha & hb
        near = jnp.where(a_first, refs[:, 0], refs[:, 1])
        far = jnp.where(a_first, refs[:, 1], refs[:, 0])
        nxt = jnp.where(both, near, jnp.where(ha, refs[:, 0], refs[:, 1]))
        none = is_inner & ~(ha | hb)
        ln = push(ln, both, far)._replace(cur=jnp.where(ha | hb, nxt, ln.cur))
        return pop(ln, none, DONE)

    def leaf_phase(ln: _Packets):
        slot_lane, sel, n_sel = compact_slots(ln.cur < 0, K)
        live = jnp.arange(K) < n_sel
        g = lambda a: a.at[slot_lane].get(mode="promise_in_bounds")
        code = jnp.where(live, leaf_code(g(ln.cur), dt), 0)
        start = code >> bvh.leaf_bits
        count = (code & leaf_mask) + 1
        blk = tris.at[start[:, None] + jnp.arange(L)].get(mode="promise_in_bounds")  # (K, L, 10)
        pid = lax.bitcast_convert_type(blk[..., 9], idt)
        o, k, sv = [g(x) for x in ln.o], [g(x) for x in ln.k], [g(x) for x in ln.s]
        tmx, tb = g(ln.tmax), g(ln.tbest)
        back = jnp.where(live, slot_lane, P)
        valid = lambda jj: ((jj < count) & live)[:, None]
        tri = lambda jj: [blk[:, jj, c, None] for c in range(9)]
        if any_hit:
            found = jnp.zeros(tb.shape, bool)
            for jj in range(L):
                ok, t, _, _ = triangle_distance_soa(o, k, sv, tri(jj))
                found = found | (ok & (t < tmx) & (t <= tb) & valid(jj))
            found = materialise(found)
            tb_new = jnp.where(found, -jnp.inf, tb)
            tbest = ln.tbest.at[back].set(tb_new, mode="drop")
            prim = ln.prim.at[back].set(jnp.where(found, 0, g(ln.prim)), mode="drop")
            all_done = (
                jnp.zeros((P,), bool).at[back].set(jnp.all(tb_new == -jnp.inf, axis=1), mode="drop")
            )
            ln = pop(ln._replace(tbest=tbest, prim=prim), sel & ~all_done, DONE)
            return ln._replace(cur=jnp.where(all_done, DONE, ln.cur))
        shape = tb.shape
        tmin = jnp.full(shape, jnp.inf, dt)
        pmin = jnp.full(shape, BIG, idt)
        jmin = jnp.full(shape, L, jnp.int32)
        for jj in range(L):
            ok, t, _, _ = triangle_distance_soa(o, k, sv, tri(jj))
            tv = jnp.where(ok & (t < tmx) & (t <= tb) & valid(jj), t, jnp.inf)
            pj = jnp.where(tv < jnp.inf, pid[:, jj, None], BIG)
            tmin, pmin, jmin = _lexmin((tmin, pmin, jmin), (tv, pj, jnp.full(shape, jj, jnp.int32)))
        jsel = materialise(jmin)  # the winning slot only; the winner is re-tested alone
        hitk = jsel < L

        def pick(a):  # a[i, jsel[i, m]] for (K, L) a, by a select chain
            out = jnp.broadcast_to(a[:, 0, None], shape)
            for jj in range(1, L):
                out = jnp.where(jsel == jj, a[:, jj, None], out)
            return out

        ok, t_sel, _, _ = triangle_distance_soa(o, k, sv, [pick(blk[..., c]) for c in range(9)])
        tmin = materialise(jnp.where(hitk, t_sel, jnp.inf))
        pmin = pick(pid)
        prim_old = g(ln.prim)
        better = hitk & ((tmin < tb) | ((tmin == tb) & (pmin < prim_old)))
        ln = ln._replace(
            tbest=ln.tbest.at[back].set(jnp.where(better, tmin, tb), mode="drop"),
            prim=ln.prim.at[back].set(jnp.where(better, pmin, prim_old), mode="drop"),
            row=ln.row.at[back].set(
                jnp.where(better, (start[:, None] + jsel).astype(idt), g(ln.row)), mode="drop"
            ),
        )
        return pop(ln, sel, DONE)

    def refill(st):
        ln, head, iters, out = st
        fin = ln.cur == DONE
        widx = jnp.where(fin & (ln.pid >= 0), ln.pid, NP)
        if any_hit:
            out = out.at[widx].set(ln.prim == 0, mode="drop")
        else:
            hit = ln.prim != BIG
            res = jnp.stack(
                [
                    lax.bitcast_convert_type(jnp.where(hit, ln.tbest, jnp.inf), idt),
                    jnp.where(hit, ln.prim, -1).astype(idt),
                    ln.row,
                ],
                -1,
            )
            out = out.at[widx].set(res, mode="drop")
        slot_lane, _, n_take = compact_slots(fin, KR, jnp.clip(n_active - head, 0, KR))
        idx = jnp.where(jnp.arange(KR) < n_take, slot_lane, P)
        pid_s = perm.at[jnp.clip(head + jnp.arange(KR), 0, NP - 1)].get(mode="promise_in_bounds")
        o = o_p.at[pid_s].get(mode="promise_in_bounds").reshape(KR * M, 3)
        d = d_p.at[pid_s].get(mode="promise_in_bounds").reshape(KR * M, 3)
        tm = tm_p.at[pid_s].get(mode="promise_in_bounds")
        sl = jax.vmap(slab_ray)(o, d)
        fr = jax.vmap(ray_frame)(o, d)
        put = lambda old, new: old.at[idx].set(new.astype(old.dtype), mode="drop")
        put3 = lambda old, new: tuple(put(old[c], new[:, c].reshape(KR, M)) for c in range(3))
        ln = _Packets(
            pid=put(jnp.where(fin, -1, ln.pid), pid_s),
            cur=put(ln.cur, jnp.zeros((KR,), idt)),
            sp=put(ln.sp, jnp.zeros((KR,), jnp.int32)),
            stack=ln.stack,
            o=put3(ln.o, o),
            inv_d=put3(ln.inv_d, sl.inv_d),
            k=put3(ln.k, fr.k),
            s=put3(ln.s, fr.s),
            tmax=put(ln.tmax, tm),
            tbest=put(ln.tbest, tm),
            prim=put(ln.prim, jnp.full((KR, M), BIG, idt)),
            row=ln.row,
        )
        return ln, head + n_take, iters, out

    def body(st):
        ln, head, iters, out = st
        ln, head, iters, out = refill((leaf_phase(ln), head, iters, out))
        for _ in range(bvh.node_steps):
            ln = node_phase(ln)
        return ln, head, iters + 1, out

    def cond(st):
        ln, head, _, _ = st
        return jnp.any(ln.pid >= 0) | (head < n_active)

    zf = jnp.zeros((P, M), dt)
    lanes0 = _Packets(
        pid=jnp.full((P,), -1, jnp.int32),
        cur=jnp.full((P,), DONE, idt),
        sp=jnp.zeros((P,), jnp.int32),
        stack=new_stack(P, S, idt),
        o=(zf, zf, zf),
        inv_d=(zf + 1, zf + 1, zf + 1),
        k=(jnp.zeros((P, M), jnp.int32),) * 3,
        s=(zf, zf, zf),
        tmax=zf,
        tbest=zf,
        prim=jnp.full((P, M), BIG, idt),
        row=jnp.zeros((P, M), idt),
    )
    if any_hit:
        out0 = jnp.zeros((NP, M), bool)
    else:
        miss = jnp.stack([lax.bitcast_convert_type(jnp.array(jnp.inf, dt), idt), idt(-1), idt(0)])
        out0 = jnp.broadcast_to(miss, (NP, M, 3))
    _, _, iters, out = lax.while_loop(cond, body, (lanes0, jnp.int32(0), jnp.int32(0), out0))
    if any_hit:
        res = out.reshape(-1)[:R]
    else:
        out = out.reshape(NP * M, 3)[:R]
        t = lax.bitcast_convert_type(out[:, 0], dt)
        res = _finish(tris, o_all, d_all, t, out[:, 1].astype(jnp.int32), out[:, 2])
    return (res, iters) if with_count else res


def _traverse_empty(dt, any_hit):
    from .base import Hits

    if any_hit:
        return jnp.zeros((0,), bool)
    return Hits(jnp.zeros((0,), dt), jnp.zeros((0,), jnp.int32), jnp.zeros((0, 2), dt))
