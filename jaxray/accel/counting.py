"""Node and triangle tests per ray, counted on the host for BVHs (binary and wide rows).

The device traversal (``_traverse.traverse``) has no counters: a per-lane counter would add state
and scatters to every loop step of the programs that are timed. This module replays the same
algorithm on the host, one ray at a time in float64, over the same flattened arrays: depth-first,
nearest child first (wide rows: children ordered by entry distance), boxes culled against the
closest hit found so far (any-hit: stop at the first hit). Its counts are those of the device
kernel up to float32 rounding of box entry distances, which can reorder children with equal entry
distances. Used by the structures study on a sample of rays (a Python loop: ~10^4 rays/s).
"""

from __future__ import annotations

import numpy as np

from ._traverse import leaf_code


def _int_view(row: np.ndarray) -> np.ndarray:
    return row.view(np.int64 if row.dtype == np.float64 else np.int32)


def _slab(o, inv_d, lo, hi, tmax):
    """Entry distance of the ray into each box (inf where it misses or enters past ``tmax``)."""
    with np.errstate(invalid="ignore"):  # 0 * inf on an axis-parallel ray inside the slab
        t0 = (lo - o) * inv_d
        t1 = (hi - o) * inv_d
    t0 = np.where(np.isnan(t0), -np.inf, t0)
    t1 = np.where(np.isnan(t1), np.inf, t1)
    near = np.maximum(np.minimum(t0, t1).max(-1), 0.0)
    far = np.minimum(np.maximum(t0, t1).min(-1), tmax)
    return np.where(near <= far, near, np.inf)


def _triangles(o, d, v0, v1, v2):
    """Möller–Trumbore distances of one ray to several triangles (inf on a miss)."""
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = dot(e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - v0
        u = dot(s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = dot(e2, q) * inv
    ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf)


def traversal_counts(accel, vertices, faces, origins, directions, tmax=None, *, any_hit=False):
    """Per-ray counts of a BVH traversal: ``{"inner": inner-node visits, "box": child-box tests,
    "leaf": leaf visits, "tri": triangle tests}`` (each an (R,) int array) for ``accel`` (a
    :class:`~jaxray.accel.bvh.BVH`, any ``width``) built from ``vertices``/``faces``, and ``"t"``,
    the closest hit found (inf on a miss; any-hit: the first hit found), which checks the replay.

    Triangles are read through the face ids stored in the leaves, so the counts do not depend on
    how the device stores them."""
    width = getattr(accel, "width", 2)
    nodes = np.asarray(accel.nodes)
    tris = np.asarray(accel.tris)
    dtype = nodes.dtype
    n_rows = nodes.shape[0]
    leaf_bits = accel.leaf_bits
    pid = _int_view(np.ascontiguousarray(tris[:, 9]))
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    O = np.asarray(origins, np.float64)
    D = np.asarray(directions, np.float64)
    R = O.shape[0]
    TM = np.full(R, np.inf) if tmax is None else np.broadcast_to(np.asarray(tmax, np.float64), (R,))
    if width == 2:
        lo_cols, hi_cols, ref_cols = [[0, 1, 2], [6, 7, 8]], [[3, 4, 5], [9, 10, 11]], [12, 13]
    else:
        lo_cols = [[c * width + j for c in range(3)] for j in range(width)]
        hi_cols = [[(3 + c) * width + j for c in range(3)] for j in range(width)]
        ref_cols = list(range(6 * width, 7 * width))
    lo_cols, hi_cols = np.asarray(lo_cols), np.asarray(hi_cols)
    counts = {k: np.zeros(R, np.int64) for k in ("inner", "box", "leaf", "tri")}
    counts["t"] = np.full(R, np.inf)
    for r in range(R):
        o, d = O[r], D[r]
        with np.errstate(divide="ignore"):
            inv_d = 1.0 / d
        tbest = TM[r]
        n_inner = n_box = n_leaf = n_tri = 0
        stack = [0]
        while stack:
            ref = stack.pop()
            if ref >= 0:
                if ref >= n_rows:  # empty child sentinel
                    continue
                row = nodes[ref]
                refs = _int_view(np.ascontiguousarray(row[ref_cols])).astype(np.int64)
                entry = _slab(o, inv_d, row[lo_cols].astype(np.float64),
                              row[hi_cols].astype(np.float64), tbest)
                n_inner += 1
                n_box += width
                hit = np.isfinite(entry)
                order = np.argsort(entry[hit], kind="stable")[::-1]  # farthest pushed first
                stack.extend(int(x) for x in refs[hit][order])
                continue
            code = int(leaf_code(np.int64(ref), dtype))
            start, count = code >> leaf_bits, (code & ((1 << leaf_bits) - 1)) + 1
            f = F[pid[start : start + count]]
            t = _triangles(o, d, V[f[:, 0]], V[f[:, 1]], V[f[:, 2]])
            n_leaf += 1
            n_tri += count
            t = t[t < tbest]
            if t.size:
                tbest = float(t.min())
                if any_hit:
                    break
        for k, n in zip(("inner", "box", "leaf", "tri"), (n_inner, n_box, n_leaf, n_tri), strict=True):
            counts[k][r] = n
        if tbest < TM[r]:
            counts["t"][r] = tbest
    return counts
