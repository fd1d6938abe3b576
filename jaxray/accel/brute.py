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

from ..geometry.triangle import (
    distance_from_projected,
    project_vertex_soa,
    ray_frame,
    triangle_distance,
)
from ._traverse import materialise
from .base import AbstractAccel, Hits
from .bvh import BuildStats, _float_dtype, valid_faces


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

    No hierarchy: rays are processed in blocks of ``block`` (static). A block first projects every
    vertex of the mesh into each ray's sheared frame (the watertight test's per-vertex work, done
    once per vertex instead of once per triangle corner), then loops over the triangles in chunks
    of ``unroll``; each test is an elementwise chain over the block's rays on the three projected
    corners, as in the BVH's leaf phase (``_traverse.py``): the chain of a chunk yields one int
    per ray (the winning slot), the winner is re-tested alone, so XLA never re-fuses the tests
    into several consumers. Results are bit-identical to the oracle (same projections, same
    edge functions). For scenes of a few dozen triangles (the Cornell box) this beats any tree on
    CPU. Inactive rays are compacted out: the loop stops after the last block that holds an
    active ray. Ties in ``t`` go to the smaller face index, as in the oracle.
    """

    verts: Float[Array, "3 V"]
    faces: Int[Array, "3 F"]  # corner vertex indices; padding triangles are (0, 0, 0): never hit
    ids: Int[Array, " F"]  # original face index, INT32_MAX for padding
    block: int = eqx.field(static=True)
    unroll: int = eqx.field(static=True)
    stats: BuildStats = eqx.field(static=True)

    @property
    def nbytes(self) -> int:
        return int(self.verts.nbytes + self.faces.nbytes + self.ids.nbytes)

    def _run(self, origins, directions, tmax, active, any_hit):
        dt = self.verts.dtype
        o = lax.stop_gradient(jnp.asarray(origins, dt))
        d = lax.stop_gradient(jnp.asarray(directions, dt))
        R = o.shape[0]
        tm = (
            jnp.full((R,), jnp.inf, dt)
            if tmax is None
            else jnp.broadcast_to(lax.stop_gradient(jnp.asarray(tmax, dt)), (R,))
        )
        if R == 0:
            if any_hit:
                return jnp.zeros((0,), bool)
            return Hits(jnp.zeros((0,), dt), jnp.zeros((0,), jnp.int32), jnp.zeros((0, 2), dt))
        act = jnp.ones((R,), bool) if active is None else jnp.broadcast_to(active, (R,))
        B = min(self.block, R)
        U = self.unroll
        n_blocks = -(-R // B)
        n_chunks = self.faces.shape[1] // U
        perm, n_active = _partition(act, n_blocks * B)
        verts, faces, ids = self.verts, self.faces, self.ids
        big = jnp.int32(np.iinfo(np.int32).max)

        def rays(i):
            rid = lax.dynamic_slice(perm, (i * B,), (B,))
            live = (rid < R) & (jnp.arange(B) + i * B < n_active)
            r = jnp.minimum(rid, R - 1)
            fr = jax.vmap(ray_frame)(o[r], d[r])
            ro = [fr.o[None, :, c] for c in range(3)]
            zero = ro[0] - ro[0]
            # every vertex in every ray's frame: 3 x (V, B)
            proj = project_vertex_soa(
                ro, [fr.k[None, :, c] for c in range(3)], [fr.s[None, :, c] for c in range(3)],
                verts[0][:, None], verts[1][:, None], verts[2][:, None], zero,
            )
            return rid, live, proj, zero[0], jnp.where(live, tm[r], -jnp.inf)

        def corners(proj, f):
            """Projected corners of the triangle with vertex ids ``f`` (3 scalars): 3 x 3 x (B,)."""
            return [[lax.dynamic_index_in_dim(p, f[q], keepdims=False) for p in proj]
                    for q in range(3)]

        def any_block(i, out):
            rid, live, proj, zero, rt = rays(i)

            def chunk(c, found):
                fc = lax.dynamic_slice(faces, (0, c * U), (3, U))
                for jj in range(U):
                    ok, t, _, _ = distance_from_projected(*corners(proj, fc[:, jj]), zero)
                    found = found | (ok & (t < rt))
                return found

            found = lax.fori_loop(0, n_chunks, chunk, jnp.zeros((B,), bool))
            return out.at[jnp.where(live, rid, R)].set(found, mode="drop")

        def closest_block(i, out):
            rid, live, proj, zero, rt = rays(i)

            def chunk(c, best):
                tb, pb, jb = best
                fc = lax.dynamic_slice(faces, (0, c * U), (3, U))
                bid = lax.dynamic_slice(ids, (c * U,), (U,))
                tmin = jnp.full((B,), jnp.inf, dt)
                pmin = jnp.full((B,), big)
                jmin = jnp.full((B,), U, jnp.int32)
                cs = [corners(proj, fc[:, jj]) for jj in range(U)]
                for jj in range(U):
                    ok, t, _, _ = distance_from_projected(*cs[jj], zero)
                    tv = jnp.where(ok & (t < rt) & (t <= tb), t, jnp.inf)
                    pj = jnp.where(tv < jnp.inf, bid[jj], big)
                    take = (tv < tmin) | ((tv == tmin) & (pj < pmin))
                    tmin = jnp.where(take, tv, tmin)
                    pmin = jnp.where(take, pj, pmin)
                    jmin = jnp.where(take, jj, jmin)
                # one int per ray leaves the chain (materialised by a scatter); the winner is then
                # re-tested alone: same function, same inputs, so t is bit-identical
                jsel = materialise(jmin)
                hit = jsel < U
                win = [[_select([cs[jj][q][x] for jj in range(U)], jsel) for x in range(3)]
                       for q in range(3)]
                ok, t, _, _ = distance_from_projected(*win, zero)
                # materialised too (a scatter), or each of the three updates below re-selects
                # the winner's corners and recomputes its edge functions
                t = materialise(jnp.where(hit & ok, t, jnp.inf))
                p = jnp.where(hit, _select([bid[jj] for jj in range(U)], jsel), big)
                better = (t < tb) | ((t == tb) & (p < pb))
                return (
                    jnp.where(better, t, tb),
                    jnp.where(better, p, pb),
                    jnp.where(better, c * U + jsel, jb),
                )

            init = (jnp.full((B,), jnp.inf, dt), jnp.full((B,), big), jnp.zeros((B,), jnp.int32))
            tb, pb, jb = lax.fori_loop(0, n_chunks, chunk, init)
            hit = tb < jnp.inf
            f = faces[:, jnp.where(hit, jb, 0)]  # (3, B) corner ids of each ray's winner
            win = [[jnp.take_along_axis(p, f[q][None], 0)[0] for p in proj] for q in range(3)]
            _, _, u, v = distance_from_projected(*win, zero)
            uv = jnp.where(hit[:, None], jnp.stack([u, v], -1), 0)
            dst = jnp.where(live, rid, R)
            bt, bp, buv = out
            return (
                bt.at[dst].set(tb, mode="drop"),
                bp.at[dst].set(jnp.where(hit, pb, -1), mode="drop"),
                buv.at[dst].set(uv.astype(dt), mode="drop"),
            )

        n_live = (n_active + B - 1) // B
        if any_hit:
            return lax.fori_loop(0, n_live, any_block, jnp.zeros((R,), bool))
        out = (jnp.full((R,), jnp.inf, dt), jnp.full((R,), -1, jnp.int32), jnp.zeros((R, 2), dt))
        return Hits(*lax.fori_loop(0, n_live, closest_block, out))

    def intersect(self, origins, directions, tmax=None, active=None) -> Hits:
        return self._run(origins, directions, tmax, active, any_hit=False)

    def occluded(self, origins, directions, tmax, active=None):
        return self._run(origins, directions, tmax, active, any_hit=True)


def _partition(act, size: int):
    """(Indices of the ``True`` entries of ``act`` in order, then of the ``False`` ones, padded
    with ``len(act)`` to ``size``; the number of ``True`` entries). The stable partition
    ``argsort(~act, stable=True)`` by prefix sums and one scatter: XLA:CPU's sort costs ~0.11 us
    per element (measured, one core), ~13x this."""
    R = act.shape[0]
    n_active = jnp.sum(act, dtype=jnp.int32)
    pos = jnp.where(act, jnp.cumsum(act, dtype=jnp.int32) - 1,
                    n_active + jnp.cumsum(~act, dtype=jnp.int32) - 1)
    perm = jnp.full((size,), R, jnp.int32).at[pos].set(
        jnp.arange(R, dtype=jnp.int32), unique_indices=True)
    return perm, n_active


def _select(values, j):
    """``values[j]`` for a list of (B,) arrays or scalars and (B,) indices ``j``, by selects."""
    out = jnp.broadcast_to(values[0], j.shape)
    for jj in range(1, len(values)):
        out = jnp.where(j == jj, values[jj], out)
    return out


def build_brute(vertices, faces, *, block: int = 256, unroll: int = 8) -> BruteForce:
    """Host build of :class:`BruteForce` (drops zero-area faces, like the BVH; keeps one vertex per
    distinct position the remaining faces use: a mesh that repeats a corner for each face, such as
    a box with per-face normals, is projected once per corner, and the projections, hence the hits,
    are the same bits). ``block``: rays per block; ``unroll``: triangles tested per loop iteration
    (the face count is padded to a multiple of it with triangles that never hit)."""
    t0 = time.perf_counter()
    vertices = np.asarray(vertices)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    dt = _float_dtype(vertices)
    if block < 1 or unroll < 1:
        raise ValueError(
            f"build_accel(kind='brute'): block and unroll must be >= 1, got {block}, {unroll}"
        )
    keep = np.nonzero(valid_faces(vertices, faces))[0]
    n = len(keep)
    corners = np.ascontiguousarray(vertices.astype(dt)[faces[keep].reshape(-1)])
    # welded by bit pattern (not by ==, which would merge -0.0 and 0.0)
    bits = corners.view(np.dtype(f"u{corners.itemsize}"))
    _, first, corner = np.unique(bits, axis=0, return_index=True, return_inverse=True)
    used = corners[first]
    verts = np.zeros((3, max(len(used), 1)), dt)
    verts[:, : len(used)] = used.T
    F = max(1, -(-n // unroll)) * unroll
    fc = np.zeros((3, F), np.int32)
    fc[:, :n] = corner.reshape(n, 3).T
    ids = np.full((F,), np.iinfo(np.int32).max, np.int32)
    ids[:n] = keep
    stats = {"kind": "brute", "num_triangles": n, "num_vertices": len(used),
             "build_s": time.perf_counter() - t0}
    return BruteForce(jnp.asarray(verts), jnp.asarray(fc), jnp.asarray(ids), int(block),
                      int(unroll), BuildStats(stats))
