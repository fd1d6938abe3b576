"""Node and triangle tests per ray, counted on the host, for every tree structure.

The device traversals (``_traverse.traverse``, ``kdtree.traverse_tree``) have no counters: a
per-lane counter would add state and scatters to every loop step of the programs that are timed.
This module replays the same algorithms on the host, one ray at a time in float64, over the same
flattened arrays:

* BVH (binary and wide rows) and HBVH: depth-first, nearest child first (children ordered by entry
  distance), child volumes culled against the closest hit found so far. HBVH children are tested
  by their mode (box, sphere, or both: the ray must enter both, entry the later one).
* kd-tree and BSP: front-to-back over the split plane with the ray-parameter interval ``[t0, t1]``
  (a ray parallel to the plane visits the side(s) its origin is on); octree: its 8 octants' slab
  intervals in the device's front-to-back order (octant ``k ^ m``, ``m`` the direction's sign
  bits). Popped nodes entering beyond the best hit are skipped without a test (the BVHs' stacks
  hold no distances: a popped BVH node is always visited).

Any-hit stops at the first hit. Triangles are tested with float64 Möller–Trumbore, read through
the face ids stored in the leaves, so the counts do not depend on how the device stores them.
The counts are those of the device kernels up to float32 rounding (conservative error bounds and
entry distances, which can reorder children with equal entry distances). Used by the structures
study on a sample of rays (a Python loop: ~10^3-10^4 rays/s).
"""

from __future__ import annotations

import math

import numpy as np

from ._traverse import leaf_code

#: Count keys of :func:`traversal_counts` (each an (R,) int64 array per ray).
COUNT_KEYS = ("inner", "box", "sphere", "plane", "leaf", "tri")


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


def _slab_interval(o, inv_d, lo, hi, tmax):
    """``(near, far)`` of one box clipped to ``[0, tmax]`` (near > far: missed)."""
    with np.errstate(invalid="ignore"):
        t0 = (lo - o) * inv_d
        t1 = (hi - o) * inv_d
    t0 = np.where(np.isnan(t0), -np.inf, t0)
    t1 = np.where(np.isnan(t1), np.inf, t1)
    return max(float(np.minimum(t0, t1).max()), 0.0), min(float(np.maximum(t0, t1).min()), tmax)


def _sphere(o, d, dd, c, r, tmax):
    """Entry and exit of the ray into the sphere ``(c, r)`` (entry clamped to 0; ``(inf, -inf)``
    on a miss, for a negative radius (an empty child) or an entry beyond ``tmax``)."""
    if r < 0 or dd <= 0:
        return math.inf, -math.inf
    oc = c - o
    tca = float(oc @ d) / dd
    p = oc - tca * d
    h2 = r * r - float(p @ p)
    if h2 < 0:
        return math.inf, -math.inf
    thc = math.sqrt(h2 / dd)
    t0, t1 = max(tca - thc, 0.0), tca + thc
    if t1 < 0 or t0 > tmax:
        return math.inf, -math.inf
    return t0, t1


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


def _structure(accel) -> str:
    from .bsp import BSP
    from .bvh import BVH
    from .hbvh import HBVH
    from .kdtree import KDTree
    from .octree import Octree

    for cls, name in ((BVH, "bvh"), (HBVH, "hbvh"), (KDTree, "kdtree"), (BSP, "bsp"),
                      (Octree, "octree")):  # fmt: skip
        if isinstance(accel, cls):
            return name
    raise TypeError(
        f"traversal_counts: expected a BVH, HBVH, KDTree, BSP or Octree, got {type(accel).__name__}"
    )


def traversal_counts(accel, vertices, faces, origins, directions, tmax=None, *, any_hit=False):
    """Per-ray counts of the traversal of ``accel`` (``bvh``/``bvh4``/``bvh8``, ``hbvh``,
    ``kdtree``, ``bsp`` or ``octree``, built from ``vertices``/``faces``), each an (R,) int64
    array:

    * ``"inner"``: inner-node visits (node records read);
    * ``"box"``: child box tests (BVH: ``width`` per visit; HBVH: children in box or both mode;
      octree: its 8 octants per visit), ``"sphere"``: HBVH child sphere tests (sphere or both
      mode), ``"plane"``: split-plane tests (kd-tree, BSP: one per visit);
    * ``"leaf"``: leaf visits, ``"tri"``: triangle tests;

    and ``"t"``, the closest hit found (inf on a miss; any-hit: the first hit found), which checks
    the replay against an oracle."""
    kind = _structure(accel)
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
    counts = {k: np.zeros(R, np.int64) for k in COUNT_KEYS}
    counts["t"] = np.full(R, np.inf)
    nodes64 = nodes.astype(np.float64)
    cull_on_pop = kind not in ("bvh", "hbvh")  # the BVHs' stacks hold refs only
    if kind in ("bvh", "hbvh"):
        width = getattr(accel, "width", 2)
        if width == 2:
            lo_cols, hi_cols, ref_cols = [[0, 1, 2], [6, 7, 8]], [[3, 4, 5], [9, 10, 11]], [12, 13]
        else:
            lo_cols = [[c * width + j for c in range(3)] for j in range(width)]
            hi_cols = [[(3 + c) * width + j for c in range(3)] for j in range(width)]
            ref_cols = list(range(6 * width, 7 * width))
        lo_cols, hi_cols = np.asarray(lo_cols), np.asarray(hi_cols)
        refs_all = _int_view(np.ascontiguousarray(nodes[:, ref_cols])).astype(np.int64)
        lo_all, hi_all = nodes64[:, lo_cols], nodes64[:, hi_cols]
        if kind == "hbvh":
            modes_all = _int_view(np.ascontiguousarray(nodes[:, 14:16])).astype(np.int64)
            cen_all = nodes64[:, [[16, 17, 18], [20, 21, 22]]]
            rad_all = nodes64[:, [19, 23]]
    else:
        bounds = np.asarray(accel.bounds, np.float64)
        root = int(_int_view(np.asarray(accel.root))[0])
        if kind == "kdtree":
            axis_all = _int_view(np.ascontiguousarray(nodes[:, 1])).astype(np.int64)
            refs_all = _int_view(np.ascontiguousarray(nodes[:, 2:4])).astype(np.int64)
        elif kind == "bsp":
            refs_all = _int_view(np.ascontiguousarray(nodes[:, 4:6])).astype(np.int64)
        else:
            refs_all = _int_view(np.ascontiguousarray(nodes[:, 4:12])).astype(np.int64)
            bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], np.float64)

    def leaf(ref, o, d, tbest):
        code = int(leaf_code(np.int64(ref), dtype))
        start, count = code >> leaf_bits, (code & ((1 << leaf_bits) - 1)) + 1
        f = F[pid[start : start + count]]
        t = _triangles(o, d, V[f[:, 0]], V[f[:, 1]], V[f[:, 2]])
        t = t[t < tbest]
        return count, (float(t.min()) if t.size else None)

    for r in range(R):
        o, d = O[r], D[r]
        with np.errstate(divide="ignore"):
            inv_d = 1.0 / d
        dd = float(d @ d)
        tbest = TM[r]
        c = dict.fromkeys(COUNT_KEYS, 0)
        if kind in ("bvh", "hbvh"):
            stack = [(0, 0.0)]
        else:
            t0, t1 = _slab_interval(o, inv_d, bounds[0], bounds[1], tbest)
            stack = [(root, t0, t1)] if t0 <= t1 and root != n_rows else []
        while stack:
            entry = stack.pop()
            ref, t0 = entry[0], entry[1]
            if ref >= n_rows or (cull_on_pop and t0 > tbest):  # empty child / beyond the best hit
                continue
            if ref < 0:
                count, t = leaf(ref, o, d, tbest)
                c["leaf"] += 1
                c["tri"] += count
                if t is not None:
                    tbest = t
                    if any_hit:
                        break
                continue
            c["inner"] += 1
            refs = refs_all[ref]
            if kind == "bvh":
                ent = _slab(o, inv_d, lo_all[ref], hi_all[ref], tbest)
                c["box"] += len(refs)
                kids = [(int(x), float(e)) for x, e in zip(refs, ent, strict=True)
                        if math.isfinite(e)]  # fmt: skip
                kids.sort(key=lambda k: k[1])
            elif kind == "hbvh":
                ent_b = _slab(o, inv_d, lo_all[ref], hi_all[ref], tbest)
                kids = []
                for j in range(2):
                    m = modes_all[ref, j]
                    c["box"] += m != 1
                    c["sphere"] += m != 0
                    sn, sf = _sphere(o, d, dd, cen_all[ref, j], rad_all[ref, j], tbest)
                    if m == 0:
                        e = ent_b[j]
                    elif m == 1:
                        e = sn if sn <= sf else math.inf
                    else:
                        e = max(ent_b[j], sn) if sn <= sf and ent_b[j] <= sf else math.inf
                    if math.isfinite(e):
                        kids.append((int(refs[j]), float(e)))
                kids.sort(key=lambda k: k[1])
            elif kind == "octree":
                row = nodes64[ref]
                m = int(d[0] < 0) | int(d[1] < 0) << 1 | int(d[2] < 0) << 2
                c["box"] += 8
                kids = []
                for k in range(8):
                    idx = k ^ m
                    lo = row[:3] + row[3] * bits[idx]
                    near, far = _slab_interval(o, inv_d, lo, lo + row[3], tbest)
                    if near <= far:
                        kids.append((int(refs[idx]), near))
            else:
                t1 = entry[2]
                row = nodes64[ref]
                if kind == "kdtree":
                    a = axis_all[ref]
                    num, den = row[0] - o[a], d[a]
                else:
                    num, den = row[3] - float(row[:3] @ o), float(row[:3] @ d)
                c["plane"] += 1
                below, above = int(refs[0]), int(refs[1])
                if den == 0:  # parallel: the side(s) the origin lies on
                    kids = [(below, t0, t1)] * (num >= 0) + [(above, t0, t1)] * (num <= 0)
                else:
                    tc = num / den
                    near, far = (below, above) if den > 0 else (above, below)
                    kids = [(near, t0, min(t1, tc)), (far, max(t0, tc), t1)]
                    kids = [k for k in kids if k[1] <= k[2]]
            stack.extend(reversed(kids))  # the nearest (first) child is popped first
        for k in COUNT_KEYS:
            counts[k][r] = c[k]
        if tbest < TM[r]:
            counts["t"][r] = tbest
    return counts
