"""Brute-force oracle: every ray against every triangle, in chunks of triangles so memory stays
bounded. Same semantics as :func:`jaxray.accel.intersect` / :func:`~jaxray.accel.occluded`
(closest hit, ties broken by the smaller original face index; zero-area faces never hit).
The functions are the test oracle; :class:`BruteForce` is the same test as an acceleration
structure, the fastest choice for scenes of a few dozen triangles."""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int

from ..geometry.triangle import ray_frame, triangle_distance
from .base import AbstractAccel, Hits
from .bvh import _float_dtype, valid_faces


def _inputs(vertices, faces, o, d, tmax):
    vertices = np.asarray(vertices)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    dt = _float_dtype(vertices)
    keep = np.nonzero(valid_faces(vertices, faces))[0]
    tri = vertices.astype(dt)[faces[keep]]
    o = jnp.asarray(o, dt)
    d = jnp.asarray(d, dt)
    R = o.shape[0]
    tm = (
        jnp.full((R,), jnp.inf, dt)
        if tmax is None
        else jnp.broadcast_to(jnp.asarray(tmax, dt), (R,))
    )
    return jnp.asarray(tri), jnp.asarray(keep.astype(np.int32)), o, d, tm


def _chunks(tri, ids, chunk):
    n = tri.shape[0]
    nc = max(1, -(-n // chunk))
    pad = nc * chunk - n
    tri = jnp.concatenate([tri, jnp.zeros((pad, 3, 3), tri.dtype)])  # zero triangles never hit
    ids = jnp.concatenate([ids, jnp.full((pad,), np.iinfo(np.int32).max, jnp.int32)])
    return tri.reshape(nc, chunk, 3, 3), ids.reshape(nc, chunk)


@jax.jit
def _closest(tri_c, ids_c, o, d, tm):
    frames = jax.vmap(ray_frame)(o, d)
    test = jax.vmap(jax.vmap(triangle_distance, (None, 0)), (0, None))  # (R, chunk)

    def body(carry, xs):
        bt, bp, bu, bv = carry
        tri, ids = xs
        ok, t, u, v = test(frames, tri)
        t = jnp.where(ok & (t < tm[:, None]), t, jnp.inf)
        j = jnp.argmin(t, axis=1)  # first minimum = smallest id within the chunk (ids ascend)
        tj = jnp.take_along_axis(t, j[:, None], 1)[:, 0]
        better = tj < bt  # strict: earlier chunks (smaller ids) win ties
        pick = lambda a: jnp.take_along_axis(a, j[:, None], 1)[:, 0]
        return (
            jnp.where(better, tj, bt),
            jnp.where(better, ids[j], bp),
            jnp.where(better, pick(u), bu),
            jnp.where(better, pick(v), bv),
        ), None

    R = o.shape[0]
    init = (
        jnp.full((R,), jnp.inf, o.dtype),
        jnp.full((R,), -1, jnp.int32),
        jnp.zeros((R,), o.dtype),
        jnp.zeros((R,), o.dtype),
    )
    (bt, bp, bu, bv), _ = lax.scan(body, init, (tri_c, ids_c))
    hit = jnp.isfinite(bt)
    return Hits(bt, jnp.where(hit, bp, -1), jnp.where(hit[:, None], jnp.stack([bu, bv], -1), 0))


@jax.jit
def _any(tri_c, o, d, tm):
    frames = jax.vmap(ray_frame)(o, d)
    test = jax.vmap(jax.vmap(triangle_distance, (None, 0)), (0, None))

    def body(acc, tri):
        ok, t, _, _ = test(frames, tri)
        return acc | jnp.any(ok & (t < tm[:, None]), axis=1), None

    acc, _ = lax.scan(body, jnp.zeros(o.shape[0], bool), tri_c)
    return acc


def _chunk_size(R, chunk):
    if chunk is None:
        chunk = max(8, min(4096, (1 << 24) // max(R, 1)))
    return int(chunk)


def intersect_brute(vertices, faces, o, d, tmax=None, *, chunk=None) -> Hits:
    """Closest hit of rays ``(R, 3)`` against all faces (host arrays in; runs a jitted scan)."""
    tri, ids, o, d, tm = _inputs(vertices, faces, o, d, tmax)
    tri_c, ids_c = _chunks(tri, ids, _chunk_size(o.shape[0], chunk))
    return _closest(tri_c, ids_c, o, d, tm)


def occluded_brute(vertices, faces, o, d, tmax, *, chunk=None):
    """Any hit with ``0 < t < tmax`` against all faces."""
    tri, ids, o, d, tm = _inputs(vertices, faces, o, d, tmax)
    tri_c, _ = _chunks(tri, ids, _chunk_size(o.shape[0], chunk))
    return _any(tri_c, o, d, tm)


class BruteForce(AbstractAccel):
    """Every ray against every triangle, as an acceleration structure (``kind="brute"``).

    No hierarchy: rays are processed in blocks of ``block`` (static), each block against all
    triangles in one dense vectorised test. For scenes of a few dozen triangles (the Cornell box)
    this beats any tree on CPU, because a tree traversal step costs about as much as testing
    tens of triangles. Inactive rays are compacted out: the loop stops after the last block that
    holds an active ray.
    """

    tri: Float[Array, "F 3 3"]
    ids: Int[Array, " F"]
    block: int = eqx.field(static=True)
    stats: dict = eqx.field(static=True)

    @property
    def nbytes(self) -> int:
        return int(self.tri.nbytes + self.ids.nbytes)

    def _run(self, origins, directions, tmax, active, any_hit):
        o = lax.stop_gradient(jnp.asarray(origins, self.tri.dtype))
        d = lax.stop_gradient(jnp.asarray(directions, self.tri.dtype))
        R = o.shape[0]
        tm = (
            jnp.full((R,), jnp.inf, o.dtype)
            if tmax is None
            else jnp.broadcast_to(lax.stop_gradient(jnp.asarray(tmax, o.dtype)), (R,))
        )
        act = jnp.ones((R,), bool) if active is None else jnp.broadcast_to(active, (R,))
        B = min(self.block, R)
        n_blocks = -(-R // B)
        perm = jnp.argsort(~act, stable=True)
        perm = jnp.concatenate([perm, jnp.full((n_blocks * B - R,), R, perm.dtype)])
        n_active = jnp.sum(act)
        test = jax.vmap(jax.vmap(triangle_distance, (None, 0)), (0, None))
        tri, ids = self.tri, self.ids

        def block(i, out):
            rid = lax.dynamic_slice(perm, (i * B,), (B,))
            live = (rid < R) & (jnp.arange(B) + i * B < n_active)
            r = jnp.minimum(rid, R - 1)
            ok, t, u, v = test(jax.vmap(ray_frame)(o[r], d[r]), tri)
            ok = ok & (t < tm[r][:, None]) & live[:, None]
            dst = jnp.where(live, rid, R)
            if any_hit:
                return out.at[dst].set(jnp.any(ok, axis=1), mode="drop")
            t = jnp.where(ok, t, jnp.inf)
            j = jnp.argmin(t, axis=1)
            tj = jnp.take_along_axis(t, j[:, None], 1)[:, 0]
            hit = jnp.isfinite(tj)
            pick = lambda a: jnp.take_along_axis(a, j[:, None], 1)[:, 0]
            uv = jnp.where(hit[:, None], jnp.stack([pick(u), pick(v)], -1), 0)
            bt, bp, buv = out
            return (
                bt.at[dst].set(tj, mode="drop"),
                bp.at[dst].set(jnp.where(hit, ids[j], -1), mode="drop"),
                buv.at[dst].set(uv, mode="drop"),
            )

        if any_hit:
            out = jnp.zeros((R,), bool)
        else:
            out = (jnp.full((R,), jnp.inf, o.dtype), jnp.full((R,), -1, jnp.int32),
                   jnp.zeros((R, 2), o.dtype))
        n_live = (n_active + B - 1) // B
        out = lax.fori_loop(0, n_live, block, out)
        return out if any_hit else Hits(*out)

    def intersect(self, origins, directions, tmax=None, active=None) -> Hits:
        return self._run(origins, directions, tmax, active, any_hit=False)

    def occluded(self, origins, directions, tmax, active=None):
        return self._run(origins, directions, tmax, active, any_hit=True)


def build_brute(vertices, faces, *, block: int = 1024) -> BruteForce:
    """Host build of :class:`BruteForce` (drops zero-area faces, like the BVH)."""
    t0 = time.perf_counter()
    vertices = np.asarray(vertices)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    dt = _float_dtype(vertices)
    keep = np.nonzero(valid_faces(vertices, faces))[0]
    if len(keep) == 0:  # one degenerate triangle keeps shapes static; it is never hit
        tri, ids = np.zeros((1, 3, 3), dt), np.full((1,), -1, np.int32)
    else:
        tri, ids = vertices.astype(dt)[faces[keep]], keep.astype(np.int32)
    stats = {"kind": "brute", "num_triangles": len(keep), "build_s": time.perf_counter() - t0}
    return BruteForce(jnp.asarray(tri), jnp.asarray(ids), int(block), stats)
