"""Persistent-lane ("refill") BVH traversal.

A plain ``vmap`` of a per-ray ``while_loop`` runs every lane as long as the slowest ray. Here a
fixed pool of ``lanes`` (static) runs ONE ``lax.while_loop``; in every step each lane

1. tests its current leaf block (if it is at a leaf) and pops the stack,
2. if its ray is finished (or the lane is idle) writes the result and takes the next ray index from
   the queue (prefix sum over finished lanes; the queue holds only the active rays, compacted by a
   stable argsort so inactive rays cost no traversal work),
3. visits its current inner node: both child boxes are in the node row; hit both -> go near, push
   far; hit one -> go there; none -> pop.

So a lane does up to one node visit and one leaf test per step, and a finished ray is replaced
within the same step. Shapes are static; the number of active rays is dynamic. The per-lane
geometric tests are the single-ray ``geometry`` functions, vmapped over lanes.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..geometry.aabb import SlabRay, intersect_aabb, slab_ray
from ..geometry.triangle import RayFrame, ray_frame, triangle_distance
from .base import Hits


class _Lanes(NamedTuple):
    rid: jax.Array  # (P,) ray index, -1 idle
    cur: jax.Array  # (P,) node ref: >=0 inner, <0 leaf, == n_inner done
    sp: jax.Array  # (P,)
    stack: jax.Array  # (P, S)
    o: jax.Array  # (P, 3)
    inv_d: jax.Array  # (P, 3)
    k: jax.Array  # (P, 3)
    s: jax.Array  # (P, 3)
    tmax: jax.Array  # (P,)
    tbest: jax.Array  # (P,)
    prim: jax.Array  # (P,)  original face id, BIG if none
    u: jax.Array
    v: jax.Array


class _State(NamedTuple):
    lanes: _Lanes
    head: jax.Array  # () next queue position
    out_t: jax.Array
    out_prim: jax.Array
    out_uv: jax.Array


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
    act = jnp.ones((R,), bool) if active is None else jnp.broadcast_to(jnp.asarray(active, bool), (R,))
    return o, d, tm, act


def traverse(bvh, origins, directions, tmax=None, active=None, *, any_hit=False):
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
    lane_ix = jnp.arange(P)
    leaf_mask = (1 << bvh.leaf_bits) - 1
    nodes, tris = bvh.nodes, bvh.tris

    perm = jnp.argsort(~act, stable=True).astype(jnp.int32)
    n_active = jnp.sum(act, dtype=jnp.int32)

    def leaf_phase(ln: _Lanes):
        is_leaf = ln.cur < 0
        code = jnp.where(is_leaf, ~ln.cur, 0)
        start = code >> bvh.leaf_bits
        count = (code & leaf_mask) + 1
        blk = jax.vmap(lambda s0: lax.dynamic_slice(tris, (s0, 0), (L, 10)))(start)  # (P, L, 10)
        verts = blk[..., :9].reshape(P, L, 3, 3)
        pid = lax.bitcast_convert_type(blk[..., 9], idt)
        frame = RayFrame(o=ln.o, k=ln.k, s=ln.s)
        ok, t, u, v = jax.vmap(jax.vmap(triangle_distance, (None, 0)), (0, 0))(frame, verts)
        valid = ok & (t < ln.tmax[:, None]) & (jnp.arange(L) < count[:, None]) & is_leaf[:, None]
        if any_hit:
            found = jnp.any(valid, axis=1)
            prim = jnp.where(found, 0, ln.prim)
            ln = ln._replace(prim=prim)
            ln = _pop(ln, is_leaf & ~found)
            return ln._replace(cur=jnp.where(found, DONE, ln.cur))
        valid = valid & (t <= ln.tbest[:, None])
        tc = jnp.where(valid, t, jnp.inf)
        tmin = jnp.min(tc, axis=1)
        cand = valid & (tc == tmin[:, None])
        pmin = jnp.min(jnp.where(cand, pid, BIG), axis=1)
        j = jnp.argmax(cand & (pid == pmin[:, None]), axis=1)
        better = jnp.any(valid, axis=1) & ((tmin < ln.tbest) | ((tmin == ln.tbest) & (pmin < ln.prim)))
        uj = jnp.take_along_axis(u, j[:, None], 1)[:, 0]
        vj = jnp.take_along_axis(v, j[:, None], 1)[:, 0]
        ln = ln._replace(
            tbest=jnp.where(better, tmin, ln.tbest),
            prim=jnp.where(better, pmin, ln.prim),
            u=jnp.where(better, uj, ln.u),
            v=jnp.where(better, vj, ln.v),
        )
        return _pop(ln, is_leaf)

    def _pop(ln: _Lanes, mask):
        has = ln.sp > 0
        top = jnp.take_along_axis(ln.stack, jnp.maximum(ln.sp - 1, 0)[:, None], 1)[:, 0]
        cur = jnp.where(mask, jnp.where(has, top, DONE), ln.cur)
        return ln._replace(cur=cur, sp=jnp.where(mask & has, ln.sp - 1, ln.sp))

    def refill(st: _State):
        ln = st.lanes
        fin = ln.cur == DONE
        write = fin & (ln.rid >= 0)
        widx = jnp.where(write, ln.rid, R)
        if any_hit:
            out_t = st.out_t.at[widx].set(ln.prim == 0, mode="drop")
            out_prim, out_uv = st.out_prim, st.out_uv
        else:
            hit = ln.prim != BIG
            out_t = st.out_t.at[widx].set(jnp.where(hit, ln.tbest, jnp.inf), mode="drop")
            out_prim = st.out_prim.at[widx].set(jnp.where(hit, ln.prim, -1).astype(jnp.int32), mode="drop")
            uv = jnp.where(hit[:, None], jnp.stack([ln.u, ln.v], -1), 0)
            out_uv = st.out_uv.at[widx].set(uv, mode="drop")
        fin_i = fin.astype(jnp.int32)
        q = st.head + jnp.cumsum(fin_i) - 1
        take = fin & (q < n_active)
        rid_new = perm.at[jnp.clip(q, 0, R - 1)].get(mode="promise_in_bounds")
        o = o_all.at[rid_new].get(mode="promise_in_bounds")
        d = d_all.at[rid_new].get(mode="promise_in_bounds")
        tm = tm_all.at[rid_new].get(mode="promise_in_bounds")
        sl = jax.vmap(slab_ray)(o, d)
        fr = jax.vmap(ray_frame)(o, d)
        t2 = take[:, None]
        ln = _Lanes(
            rid=jnp.where(take, rid_new, jnp.where(fin, -1, ln.rid)),
            cur=jnp.where(take, 0, ln.cur).astype(idt),
            sp=jnp.where(take, 0, ln.sp),
            stack=ln.stack,
            o=jnp.where(t2, o, ln.o),
            inv_d=jnp.where(t2, sl.inv_d, ln.inv_d),
            k=jnp.where(t2, fr.k, ln.k),
            s=jnp.where(t2, fr.s, ln.s),
            tmax=jnp.where(take, tm, ln.tmax),
            tbest=jnp.where(take, tm, ln.tbest),
            prim=jnp.where(take, BIG, ln.prim).astype(idt),
            u=ln.u,
            v=ln.v,
        )
        return _State(ln, st.head + jnp.sum(fin_i), out_t, out_prim, out_uv)

    def node_phase(ln: _Lanes):
        is_inner = (ln.cur >= 0) & (ln.cur < n_inner)
        rec = nodes.at[jnp.where(is_inner, ln.cur, 0)].get(mode="promise_in_bounds")  # (P, 16)
        refs = lax.bitcast_convert_type(rec[:, 12:14], idt)
        sl = SlabRay(o=ln.o, inv_d=ln.inv_d, neg=ln.inv_d < 0)
        tlim = ln.tbest
        hit_a, tn_a = intersect_aabb(sl, rec[:, 0:3], rec[:, 3:6], tlim)
        hit_b, tn_b = intersect_aabb(sl, rec[:, 6:9], rec[:, 9:12], tlim)
        a_first = tn_a <= tn_b
        near = jnp.where(a_first, refs[:, 0], refs[:, 1])
        far = jnp.where(a_first, refs[:, 1], refs[:, 0])
        both = hit_a & hit_b
        push = is_inner & both
        stack = ln.stack.at[lane_ix, jnp.where(push, ln.sp, S)].set(far, mode="drop")
        one = jnp.where(hit_a, refs[:, 0], refs[:, 1])
        nxt = jnp.where(both, near, one)
        none = is_inner & ~(hit_a | hit_b)
        ln = ln._replace(
            stack=stack, sp=ln.sp + push, cur=jnp.where(is_inner & ~none, nxt, ln.cur)
        )
        return _pop(ln, none)

    def step(st: _State):
        st = st._replace(lanes=leaf_phase(st.lanes))
        st = refill(st)
        return st._replace(lanes=node_phase(st.lanes))

    def body(st):
        for _ in range(bvh.steps):
            st = step(st)
        return st

    def cond(st):
        return jnp.any(st.lanes.rid >= 0) | (st.head < n_active)

    zf = jnp.zeros((P,), dt)
    lanes0 = _Lanes(
        rid=jnp.full((P,), -1, jnp.int32),
        cur=jnp.full((P,), DONE, idt),
        sp=jnp.zeros((P,), jnp.int32),
        stack=jnp.zeros((P, S), idt),
        o=jnp.zeros((P, 3), dt),
        inv_d=jnp.ones((P, 3), dt),
        k=jnp.zeros((P, 3), jnp.int32),
        s=jnp.zeros((P, 3), dt),
        tmax=zf,
        tbest=zf,
        prim=jnp.full((P,), BIG, idt),
        u=zf,
        v=zf,
    )
    if any_hit:
        out0 = (jnp.zeros((R,), bool), jnp.zeros((0,), jnp.int32), jnp.zeros((0, 2), dt))
    else:
        out0 = (jnp.full((R,), jnp.inf, dt), jnp.full((R,), -1, jnp.int32), jnp.zeros((R, 2), dt))
    st = lax.while_loop(cond, body, _State(lanes0, jnp.int32(0), *out0))
    if any_hit:
        return st.out_t
    return Hits(st.out_t, st.out_prim, st.out_uv)
