"""Binary BVH: binned-SAH build on the host (vectorised numpy, one pass per tree level over all open
nodes at once) and persistent-lane traversal on the device.

Layout (structure of arrays, flat, sentinel-terminated):

* ``nodes`` (n_rows, 16) float (``n_rows`` >= ``n_inner``, bucketed; padding rows are empty):
  row ``i`` holds the boxes of BOTH children of inner node ``i``
  (``lo_a, hi_a, lo_b, hi_b``, 12 values) and the two child references bit-cast into the float
  row (cols 12, 13), so one gather of one 64-byte row is one node visit ("test both children's
  boxes, push far, go near"). A child reference ``r >= 0`` is an inner node; ``r < 0`` is a leaf
  ``~r - 2^nmant = start << leaf_bits | (count - 1)`` over rows of ``tris`` (``_traverse.leaf_ref``:
  the bias ``2^nmant`` keeps a bit-cast reference a finite float, never a NaN pattern, which
  ``jax_debug_nans`` would reject); ``r == n_rows`` (sentinel) is an empty child with an empty box.
* ``tris`` (>= n_tris + leaf_size, 10) float: triangles pre-gathered in leaf order, ``v0, v1, v2``
  and the original face id bit-cast in col 9; padded by at least one leaf block so a leaf is always
  read as a fixed ``leaf_size`` block (masked by its count).

Faces of exactly zero area (or with non-finite vertices) are dropped at build: they can never be hit.
"""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _traverse
from .base import AbstractAccel, Hits


def _float_dtype(vertices: np.ndarray):
    if jax.config.jax_enable_x64 and vertices.dtype == np.float64:
        return np.float64
    return np.float32


def _int_for(dtype):
    return np.int64 if dtype == np.float64 else np.int32


def valid_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Bool mask of faces with nonzero area and finite vertices (host, float64)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    if tri.shape[0] == 0:
        return np.zeros(0, bool)
    a = tri[:, 1] - tri[:, 0]
    b = tri[:, 2] - tri[:, 0]
    nz = (
        (a[:, 1] * b[:, 2] != a[:, 2] * b[:, 1])
        | (a[:, 2] * b[:, 0] != a[:, 0] * b[:, 2])
        | (a[:, 0] * b[:, 1] != a[:, 1] * b[:, 0])
    )
    return np.isfinite(tri).all(axis=(1, 2)) & nz


def _half_area(lo, hi):
    # float64: float32 extents above ~1.8e19 (and differences above 3.4e38) would overflow
    e = np.maximum(np.asarray(hi, np.float64) - lo, 0.0)
    e = np.where(np.isfinite(e), e, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _capacity(n: int, minimum: int) -> int:
    """Round a row count up to a bucket (>= minimum, at most ~12.5% padding), so meshes of similar
    size give identical array shapes and share compiled traversal code."""
    n = max(int(n), minimum)
    step = max(minimum, 1 << max(0, n.bit_length() - 4))
    return -(-n // step) * step


def _half_area_t(lo, hi):
    """``_half_area`` for boxes stored component-first, ``(3, ...)`` (also in float64)."""
    e = np.maximum(np.asarray(hi, np.float64) - lo, 0)
    e = np.where(np.isfinite(e), e, 0)
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


def _segment_bounds(lo, hi, offsets):
    return np.minimum.reduceat(lo, offsets, axis=0), np.maximum.reduceat(hi, offsets, axis=0)


def build_bvh_arrays(vertices, faces, *, leaf_size=4, bins=16, traversal_cost=1.0):
    """Host build. Returns a dict of numpy arrays and stats."""
    t_start = time.perf_counter()
    vertices = np.asarray(vertices)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    fdt = _float_dtype(vertices)
    if leaf_size < 1 or leaf_size > 64:
        raise ValueError(f"build_accel(kind='bvh'): leaf_size must be in [1, 64], got {leaf_size}")
    if bins < 2:
        raise ValueError(f"build_accel(kind='bvh'): bins must be >= 2, got {bins}")
    leaf_bits = max(1, int(np.ceil(np.log2(leaf_size))))
    keep = np.nonzero(valid_faces(vertices, faces))[0]
    tri = vertices.astype(fdt)[faces[keep]]  # (n, 3, 3)
    n = tri.shape[0]
    max_code = ((n + leaf_size) << leaf_bits) + _traverse.leaf_bias(fdt)
    if n and max_code >= np.iinfo(np.int32).max and fdt == np.float32:
        raise ValueError(f"build_accel(kind='bvh'): too many triangles ({n}) for int32 leaf refs")
    # build math in the storage precision (float32 by default: bounds are exact, SAH is a heuristic)
    tlo = tri.min(axis=1)
    thi = tri.max(axis=1)
    cent = 0.5 * (tlo + thi)

    order = np.arange(n, dtype=np.int64)
    # build nodes, appended level by level: start, count, box; parent -> first child links
    b_start, b_count, b_lo, b_hi, links = [], [], [], [], []
    n_built = 0

    def add_nodes(starts, counts, lo, hi):
        nonlocal n_built
        b_start.append(starts)
        b_count.append(counts)
        b_lo.append(lo)
        b_hi.append(hi)
        ids = n_built + np.arange(len(starts))
        n_built += len(starts)
        return ids

    if n:
        root_lo, root_hi = tlo.min(axis=0), thi.max(axis=0)
    else:
        root_lo, root_hi = np.full(3, np.inf), np.full(3, -np.inf)
    open_ids = add_nodes(np.array([0]), np.array([n]), root_lo[None], root_hi[None])
    open_start, open_count = np.array([0]), np.array([n])
    depth = 0
    while True:
        m = open_count > leaf_size
        open_ids, open_start, open_count = open_ids[m], open_start[m], open_count[m]
        k = len(open_ids)
        if k == 0:
            break
        depth += 1
        # fewer bins once nodes are small (deep levels hold most nodes; 16 bins for 10 triangles
        # only cost time)
        B = int(min(bins, max(4, int(np.median(open_count)) // 2)))
        offsets = np.concatenate([[0], np.cumsum(open_count)[:-1]])
        total = int(open_count.sum())
        seg = np.repeat(np.arange(k, dtype=np.int32), open_count)
        local = np.arange(total) - offsets[seg]
        pos = open_start[seg] + local
        ids = order[pos]
        c = cent[ids]
        lo, hi = tlo[ids], thi[ids]
        lo_t, hi_t = np.ascontiguousarray(lo.T), np.ascontiguousarray(hi.T)
        cmin, cmax = _segment_bounds(c, c, offsets)
        ext = cmax - cmin
        scale = np.where(ext > 0, B / np.where(ext > 0, ext, 1), 0).astype(c.dtype)
        binidx = np.clip(((c - cmin[seg]) * scale[seg]).astype(np.int32), 0, B - 1)  # (total, 3)
        best_cost = np.full(k, np.inf)
        best_axis = np.zeros(k, np.int64)
        best_split = np.zeros(k, np.int64)
        box_l = np.zeros((2, k, 3), lo.dtype)  # child boxes of the best split, from the bins
        box_r = np.zeros((2, k, 3), lo.dtype)
        rows = np.arange(k)
        for a in range(3):
            key = seg * B + binidx[:, a]
            cnt = np.bincount(key, minlength=k * B).reshape(k, B)
            blo = np.full((3, k * B), np.inf, lo.dtype)
            bhi = np.full((3, k * B), -np.inf, lo.dtype)
            for ax in range(3):  # 1-D ufunc.at has a fast path; 2-D is ~50x slower
                np.minimum.at(blo[ax], key, lo_t[ax])
                np.maximum.at(bhi[ax], key, hi_t[ax])
            # (3, k, B) layout: the bin sweeps run along the contiguous last axis
            blo, bhi = blo.reshape(3, k, B), bhi.reshape(3, k, B)
            l_lo = np.minimum.accumulate(blo, axis=2)[..., :-1]
            l_hi = np.maximum.accumulate(bhi, axis=2)[..., :-1]
            r_lo = np.minimum.accumulate(blo[..., ::-1], axis=2)[..., ::-1][..., 1:]
            r_hi = np.maximum.accumulate(bhi[..., ::-1], axis=2)[..., ::-1][..., 1:]
            l_n = np.cumsum(cnt, axis=1)[:, :-1]
            r_n = open_count[:, None] - l_n
            cost = _half_area_t(l_lo, l_hi) * l_n + _half_area_t(r_lo, r_hi) * r_n
            cost = np.where((l_n > 0) & (r_n > 0), cost, np.inf)
            j = np.argmin(cost, axis=1)
            cj = cost[np.arange(k), j]
            better = cj < best_cost
            best_cost = np.where(better, cj, best_cost)
            best_axis = np.where(better, a, best_axis)
            best_split = np.where(better, j, best_split)
            box_l[0][better] = l_lo[:, rows, j].T[better]
            box_l[1][better] = l_hi[:, rows, j].T[better]
            box_r[0][better] = r_lo[:, rows, j].T[better]
            box_r[1][better] = r_hi[:, rows, j].T[better]
        fallback = ~np.isfinite(best_cost)  # all centroids in one bin: split the range in half
        go_left = binidx[np.arange(total), best_axis[seg]] <= best_split[seg]
        go_left = np.where(fallback[seg], local < open_count[seg] // 2, go_left)
        # stable partition inside every segment
        cl = np.cumsum(go_left)
        seg_base = np.concatenate([[0], cl])[offsets]  # lefts before the segment
        lefts_before = cl - go_left - seg_base[seg]
        n_left = np.add.reduceat(go_left.astype(np.int64), offsets)
        new_local = np.where(go_left, lefts_before, n_left[seg] + (local - lefts_before))
        order[open_start[seg] + new_local] = ids
        n_right = open_count - n_left
        ch_lo = np.stack([box_l[0], box_r[0]], axis=1).reshape(-1, 3)
        ch_hi = np.stack([box_l[1], box_r[1]], axis=1).reshape(-1, 3)
        if fallback.any():  # exact boxes of median-split children from the partitioned triangles
            dst = offsets[seg] + new_local
            lo_new = np.empty_like(lo)
            hi_new = np.empty_like(hi)
            lo_new[dst], hi_new[dst] = lo, hi
            ch_off = np.stack([offsets, offsets + n_left], axis=1).reshape(-1)
            f_lo, f_hi = _segment_bounds(lo_new, hi_new, ch_off)
            fb = np.repeat(fallback, 2)
            ch_lo[fb], ch_hi[fb] = f_lo[fb], f_hi[fb]
        ch_start = np.stack([open_start, open_start + n_left], axis=1).reshape(-1)
        ch_count = np.stack([n_left, n_right], axis=1).reshape(-1)
        ch_ids = add_nodes(ch_start, ch_count, ch_lo, ch_hi)
        links.append((open_ids, ch_ids[0::2]))
        open_ids, open_start, open_count = ch_ids, ch_start, ch_count

    left = np.full(n_built, -1, np.int64)
    for parents, first in links:
        left[parents] = first
    right = np.where(left >= 0, left + 1, -1)
    start = np.concatenate(b_start)
    count = np.concatenate(b_count)
    nlo, nhi = np.concatenate(b_lo), np.concatenate(b_hi)
    is_inner = left >= 0
    if n <= leaf_size:  # root is a leaf: wrap it in an inner node with one empty child
        is_inner[0] = True
    inner = np.nonzero(is_inner)[0]  # BFS order; root first
    n_inner = len(inner)
    n_rows = _capacity(n_inner, 64)  # padded row count = the sentinel "no node" index
    inner_index = np.full(len(start), -1, np.int64)
    inner_index[inner] = np.arange(n_inner)
    idt = _int_for(fdt)

    def ref_of(b):
        leaf_ref = _traverse.leaf_ref((start[b] << leaf_bits) | np.maximum(count[b] - 1, 0), fdt)
        r = np.where(left[b] >= 0, inner_index[b], leaf_ref)
        return np.where(count[b] == 0, n_rows, r)

    empty = np.concatenate([np.full(3, np.inf), np.full(3, -np.inf)])
    if n <= leaf_size:
        a_box = np.concatenate([nlo[0], nhi[0]])[None] if n else empty[None]
        b_box = empty[None]
        a_ref = np.array([_traverse.leaf_ref(max(n - 1, 0), fdt) if n else n_rows])
        b_ref = np.array([n_rows])
    else:
        la, rb = left[inner], right[inner]
        a_box = np.concatenate([nlo[la], nhi[la]], axis=1)
        b_box = np.concatenate([nlo[rb], nhi[rb]], axis=1)
        a_ref, b_ref = ref_of(la), ref_of(rb)
    refs = np.stack([a_ref, b_ref, np.zeros_like(a_ref), np.zeros_like(a_ref)], axis=1).astype(idt)
    nodes = np.empty((n_rows, 16), fdt)
    nodes[:] = np.concatenate([empty, empty, np.zeros(4)]).astype(fdt)  # padding rows: empty boxes
    nodes[:, 12:16] = np.array([n_rows, n_rows, 0, 0], idt).view(fdt)
    nodes[:n_inner] = np.concatenate([a_box.astype(fdt), b_box.astype(fdt), refs.view(fdt)], axis=1)

    prim = keep[order].astype(idt)
    tris = np.zeros((_capacity(n + leaf_size, 256), 10), fdt)
    tris[:n, :9] = tri[order].reshape(n, 9)
    tris[:n, 9] = prim.view(fdt)

    # SAH cost (relative to the root surface area; traversal cost per inner node, 1 per triangle)
    root_area = _half_area(root_lo, root_hi)
    area = _half_area(nlo, nhi) / (root_area if root_area > 0 else 1.0)
    leaves = (~is_inner) & (count > 0)
    sah = float(traversal_cost * area[is_inner].sum() + (area[leaves] * count[leaves]).sum())
    stats = {
        "kind": "bvh",
        "n_triangles": int(n),
        "n_dropped_degenerate": int(len(faces) - n),
        "n_nodes": len(start),
        "n_inner": int(n_inner),
        "n_leaves": int(leaves.sum()),
        "max_depth": int(depth),
        "leaf_size": int(leaf_size),
        "bins": int(bins),
        "sah_cost": sah,
        "mean_leaf_fill": float(count[leaves].mean()) if leaves.any() else 0.0,
        "build_time_s": time.perf_counter() - t_start,
    }
    stack = max(16, -(-(depth + 2) // 8) * 8)  # bucketed: fewer distinct compiled shapes
    return {
        "nodes": nodes,
        "tris": tris,
        "leaf_bits": leaf_bits,
        "stack_size": stack,
        "stats": stats,
        # the binary tree in build order (node 0 = root), for collapsing into wide nodes
        "tree": {"left": left, "start": start, "count": count, "lo": nlo, "hi": nhi},
    }


def collapse_wide(tree: dict, width: int, leaf_bits: int, dtype):
    """Collapse the binary tree into ``width``-ary nodes (4 or 8): every wide node takes the
    binary nodes ``log2(width)`` levels below a binary node as its children (a leaf child stays a
    leaf; slots it leaves empty get an empty box and the sentinel), as in Embree's BVH4 built from
    a binary SAH tree.

    Row layout (``8 * width`` floats): ``lo_x[w], lo_y[w], lo_z[w], hi_x[w], hi_y[w], hi_z[w]``
    then the ``width`` child references bit-cast, then padding. References as in the binary
    layout: ``>= 0`` wide node, ``< 0`` leaf ``_traverse.leaf_ref(start << leaf_bits | count - 1)``,
    ``n_rows`` empty. Returns ``(nodes, stack_size, stats)``.
    """
    levels = int(np.log2(width)) if width > 0 else 0
    if width not in (4, 8):
        raise ValueError(f"build_accel: width must be 2, 4 or 8, got {width}")
    left, start, count = tree["left"], tree["start"], tree["count"]
    lo, hi = tree["lo"], tree["hi"]
    EMPTY = -1
    roots = [np.array([0])]
    slot_rows = []  # per wide level: (k, width) binary node ids of the children (EMPTY = none)
    while len(roots[-1]):
        r = roots[-1]
        slots = r[:, None]
        if len(r) == 1 and left[0] < 0 and len(roots) == 1:  # root is a leaf: one leaf child
            slots = np.concatenate([slots, np.full((1, width - 1), EMPTY)], axis=1)
        else:
            for _ in range(levels):
                inner = (slots >= 0) & (left[np.maximum(slots, 0)] >= 0)
                a = np.where(inner, left[np.maximum(slots, 0)], slots)
                b = np.where(inner, left[np.maximum(slots, 0)] + 1, EMPTY)
                slots = np.stack([a, b], axis=2).reshape(len(r), -1)
        slot_rows.append(slots)
        nxt = slots[(slots >= 0) & (left[np.maximum(slots, 0)] >= 0)]
        roots.append(nxt)
    slots = np.concatenate(slot_rows)  # wide node w (BFS order) -> its children
    n_wide = len(slots)
    n_rows = _capacity(n_wide, 64)
    wide_id = np.full(len(left), -1, np.int64)
    wide_id[np.concatenate(roots[:-1])] = np.arange(n_wide)
    c = np.maximum(slots, 0)
    is_empty = (slots < 0) | (count[c] == 0)
    is_inner = ~is_empty & (left[c] >= 0)
    leaf_ref = _traverse.leaf_ref((start[c] << leaf_bits) | np.maximum(count[c] - 1, 0), dtype)
    refs = np.where(is_empty, n_rows, np.where(is_inner, wide_id[c], leaf_ref))
    box_lo = np.where(is_empty[..., None], np.inf, lo[c])  # (n_wide, width, 3)
    box_hi = np.where(is_empty[..., None], -np.inf, hi[c])
    idt = _int_for(dtype)
    nodes = np.zeros((n_rows, 8 * width), dtype)
    nodes[:, : 3 * width] = np.inf
    nodes[:, 3 * width : 6 * width] = -np.inf
    nodes[:, 6 * width : 7 * width] = np.full(width, n_rows, idt).view(dtype)
    nodes[:n_wide, : 3 * width] = box_lo.transpose(0, 2, 1).reshape(n_wide, -1)
    nodes[:n_wide, 3 * width : 6 * width] = box_hi.transpose(0, 2, 1).reshape(n_wide, -1)
    nodes[:n_wide, 6 * width : 7 * width] = refs.astype(idt).view(dtype)
    # stack bound: every wide level pushes at most width - 1 entries
    depth = len(slot_rows)
    stack = max(16, -(-(depth * (width - 1) + 2) // 8) * 8)
    n_children = (~is_empty).sum(axis=1)
    stats = {"n_wide_nodes": int(n_wide), "wide_depth": int(depth),
             "mean_children": float(n_children.mean()) if n_wide else 0.0}
    return nodes, stack, stats


class BuildStats(dict):
    """Host-side build statistics (a dict). Informational only: every instance compares equal and
    hashes alike, so two BVHs with the same array shapes share compiled code under ``jit`` even
    though their statistics differ."""

    def __eq__(self, other):
        return isinstance(other, BuildStats)

    def __ne__(self, other):
        return not self.__eq__(other)

    def __hash__(self):
        return 0


class BVH(AbstractAccel):
    """Binary BVH (see module docstring for the layout). Build with ``build_accel(v, f, "bvh")``.

    Static settings: ``leaf_size``, ``leaf_bits``, ``stack_size`` (max depth + 2, measured at build,
    so the stack can never overflow), ``lanes`` (persistent-lane pool size), ``steps`` (traversal
    steps per while-loop iteration), ``leaf_lanes`` (slots for
    leaf tests per step; 0 = lanes // 8), ``node_steps``
    (inner-node visits per step, 2). ``stats`` is a static tuple of ``(name, value)``: node/leaf
    counts, depth, SAH cost, build time, bytes; a :class:`BuildStats` dict (``bvh.stats["sah_cost"]``),
    excluded from jit cache keys.
    """

    nodes: Float[Array, "n_inner 16"]
    tris: Float[Array, "n_tris_padded 10"]
    leaf_size: int = eqx.field(static=True)
    leaf_bits: int = eqx.field(static=True)
    stack_size: int = eqx.field(static=True)
    lanes: int = eqx.field(static=True)
    steps: int = eqx.field(static=True)
    leaf_lanes: int = eqx.field(static=True)
    node_steps: int = eqx.field(static=True)
    stats: BuildStats = eqx.field(static=True)
    #: children per node: 2 (binary rows of 16 floats) or 4 / 8 (``collapse_wide`` rows)
    width: int = eqx.field(static=True, default=2)

    @property
    def nbytes(self) -> int:
        return int(self.nodes.nbytes + self.tris.nbytes)

    @property
    def n_inner(self) -> int:
        return int(self.nodes.shape[0])

    def intersect(self, origins, directions, tmax, active) -> Hits:
        return _traverse.traverse(self, origins, directions, tmax, active, any_hit=False)

    def occluded(self, origins, directions, tmax, active):
        return _traverse.traverse(self, origins, directions, tmax, active, any_hit=True)


def build_bvh(
    vertices, faces, *, leaf_size=4, bins=16, lanes=2048, steps=1, leaf_lanes=0, node_steps=None,
    width=2,
) -> BVH:
    """Host build (numpy in) of a :class:`BVH`; see ``build_bvh_arrays`` for the options.
    ``width`` 4 or 8 collapses the binary SAH tree into wide nodes (``collapse_wide``), whose
    child boxes are tested together in one node visit. ``node_steps`` defaults to 2 for binary
    nodes and 1 for wide ones (measured best for each)."""
    if node_steps is None:
        node_steps = 2 if width == 2 else 1
    arrs = build_bvh_arrays(vertices, faces, leaf_size=leaf_size, bins=bins)
    stats = dict(arrs["stats"])
    nodes, stack = arrs["nodes"], arrs["stack_size"]
    if width != 2:
        t0 = time.perf_counter()
        nodes, stack, wide = collapse_wide(arrs["tree"], width, arrs["leaf_bits"], nodes.dtype)
        stats.update(wide, kind=f"bvh{width}")
        stats["build_time_s"] += time.perf_counter() - t0
    stats["nbytes"] = int(nodes.nbytes + arrs["tris"].nbytes)
    stats["bytes_per_triangle"] = stats["nbytes"] / max(stats["n_triangles"], 1)
    return BVH(
        nodes=jnp.asarray(nodes),
        tris=jnp.asarray(arrs["tris"]),
        leaf_size=int(leaf_size),
        leaf_bits=int(arrs["leaf_bits"]),
        stack_size=int(stack),
        lanes=int(lanes),
        steps=int(steps),
        leaf_lanes=int(leaf_lanes),
        node_steps=int(node_steps),
        stats=BuildStats(stats),
        width=int(width),
    )
