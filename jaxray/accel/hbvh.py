"""Hybrid bounding-volume hierarchy (HBVH): every node bounds its subtree with an axis-aligned box
AND a bounding sphere, and the build chooses per node which test the traversal applies: the box,
the sphere, or both (the ray must enter the box and the sphere: the node is bounded by their
intersection).

Build (host):

1. the binary BVH's binned-SAH build (``bvh.build_bvh_arrays``) gives the topology, the child boxes
   and the triangles in leaf order;
2. every node gets a bounding sphere, ``sphere=``

   * ``"box"``: the sphere through the box's corners (centre = box centre, radius = half diagonal),
     the thesis's construction. It always contains the box, so it is never tighter: it only pays
     off where its test is cheaper;
   * ``"tight"`` (default): the better of two centres, the box centre and the midpoint of Ritter's
     (1990) approximate diameter (farthest vertex from a vertex, then farthest from that), each
     with the *exact* radius (largest distance to a vertex of the subtree). This is Ritter's first
     pass with an exact radius instead of his sequential growing pass, which does not vectorise
     over the nodes of a level; the sphere is never larger than the ``"box"`` one;

   centres are rounded to the storage precision and radii recomputed against the rounded centre
   and rounded up, so a sphere holds every vertex of its subtree exactly;
3. a cost model picks each node's test. With test costs ``C = (box_cost, sphere_cost,
   box_cost + sphere_cost)`` for (box, sphere, both), ``tri_cost`` per triangle, and the
   probability that a ray hitting the root hits a node estimated from surface areas (SAH:
   ``A / A_root``; half areas ``A_box = xy + yz + zx``, ``A_sphere = 2 pi r^2``, and for "both" the
   smaller of the two, an upper bound on the area of the convex intersection), the expected cost of
   a subtree whose root node uses volume ``m`` is

       f(n, m) = P_m(n) * N_n * tri_cost                                      (leaf)
       f(n, m) = sum_children c  min_m' [ P_m(n) * C[m'] + f(c, m') ]          (inner)

   (an inner node's visit tests both children's volumes). It is solved exactly bottom-up over the
   tree levels for every ``m``; the modes are then read off top-down (the root's box is not tested:
   traversal starts inside it). ``stats["sah_cost"]`` is ``f(root)``; ``stats["bvh_sah_cost"]``
   the same model for the plain BVH (every node its box, tested at ``box_cost``; with the default
   costs it equals the BVH's own ``sah_cost``: 0.5 per box test = 1 per inner-node visit).

With ``cost_model="lanes"`` every mode costs ``box_cost + sphere_cost`` (a SIMD lane evaluates
both volumes whatever the mode, see below), so each node takes its tightest volume (ties go to "both": the box-sphere intersection is never
looser than either, though the area estimate cannot tell).

Default costs: ``box_cost = 0.5``, ``tri_cost = 1`` (the BVH's SAH constants) and ``sphere_cost =
0.5``: the single-ray sphere test below (15 multiplies/adds, one square root, on 4 floats) and the
slab test (12 multiplies/subtracts, 8 min/max, on 6 floats) cost about the same per lane on CPU
(the thesis counts the sphere cheaper; ``sphere_cost`` is a parameter).

Tightness (the thesis): ``tau = volume(B) / sum volume(children)`` per inner node, and the
hierarchy cost ``sum volume(n)`` over all non-empty nodes relative to the root's volume, both for
the chosen volumes (``tightness_mean``, ``hierarchy_cost``; "both" counts the smaller volume, an
upper bound on the intersection's) and for boxes only (``bvh_tightness_mean``,
``bvh_hierarchy_cost``). Nodes whose children have zero volume (flat geometry) are left out of
the mean (``tightness_nodes`` counts the rest).

Layout: like the BVH's 16-column node row (``lo_a, hi_a, lo_b, hi_b``, refs in cols 12-13; see
``bvh.py``) widened to 24 columns: cols 14-15 the two children's modes (int, bit-cast: 0 box,
1 sphere, 2 both), cols 16-19 and 20-23 the children's spheres (centre, radius; an empty child has
radius -1 and mode box). Rows are 96 bytes instead of 64: the sphere costs memory, it never saves
any in this fixed-width layout.

Traversal: the BVH's persistent-lane loop (``_traverse.traverse``) with its binary node phase given
the HBVH child test, which evaluates both volumes for both children and selects by mode, and the
ray direction and ``1/|d|^2`` carried per lane (``lane_extras``) (lanes are SIMD: a lane pays for both tests whatever
the mode, so on CPU/GPU the mode only changes how much is culled, not the per-test cost). The
sphere test is conservative: the hit radius is widened by ``128 eps * (r + |c - o|_1)`` (rounding of
the projection is far below that), so the HBVH finds exactly the hits of the brute-force oracle.
"""

import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from ..geometry.aabb import intersect_aabb_soa
from . import _traverse
from .base import AbstractAccel, Hits
from .bvh import BuildStats, _half_area, _int_for, build_bvh_arrays

MODES = ("box", "sphere", "both")
_SPHERES = ("box", "tight")
_COST_MODELS = ("volumes", "lanes")
_TIE_ORDER = np.array([2, 0, 1])
_BIGI = np.iinfo(np.int64).max


# ------------------------------------------------------------------------------------ host build
def _levels(refs: np.ndarray, n_inner: int) -> list[np.ndarray]:
    """Inner rows grouped by depth (rows are in BFS order: children after parents)."""
    levels, cur = [], np.array([0], np.int64)
    while len(cur):
        levels.append(cur)
        r = refs[cur].reshape(-1)
        cur = np.unique(r[(r >= 0) & (r < n_inner)])
    return levels


def _concat_ranges(start: np.ndarray, count: np.ndarray):
    """Indices ``start[k] .. start[k] + count[k]`` concatenated, with the segment id of each."""
    seg = np.repeat(np.arange(len(start)), count)
    off = np.concatenate([[0], np.cumsum(count)[:-1]])
    return start[seg] + (np.arange(int(count.sum())) - off[seg]), seg, off


def _seg_argmax(x, off, n_seg, seg):
    m = np.maximum.reduceat(x, off)
    idx = np.where(x == m[seg], np.arange(len(x)), _BIGI)
    return np.minimum.reduceat(idx, off)[:n_seg]


def _radius_to(pts, seg, off, center, fdt):
    """Exact radius (rounded up in ``fdt``) of the sphere at ``center`` (already in ``fdt``) that
    holds every point of each segment."""
    d2 = ((pts - center.astype(np.float64)[seg]) ** 2).sum(axis=1)
    r = np.sqrt(np.maximum.reduceat(d2, off))
    return np.nextafter((r * (1 + 4 * np.finfo(fdt).eps)).astype(fdt), fdt(np.inf))


def _tight_spheres(verts: np.ndarray, start: np.ndarray, count: np.ndarray, lo, hi, fdt):
    """Spheres of the triangle ranges ``[start, start + count)`` (all count > 0): better of the box
    centre and Ritter's diameter midpoint, each with its exact radius."""
    rows, seg, off = _concat_ranges(start, count)
    pts = verts[rows].reshape(-1, 3)  # three vertices per triangle row, float64
    seg3 = np.repeat(seg, 3)
    off3 = 3 * off
    k = len(start)
    x0 = pts[off3]
    y = pts[_seg_argmax(((pts - x0[seg3]) ** 2).sum(1), off3, k, seg3)]
    z = pts[_seg_argmax(((pts - y[seg3]) ** 2).sum(1), off3, k, seg3)]
    best_c, best_r = None, None
    for c in (0.5 * (lo + hi), 0.5 * (y + z)):
        c = c.astype(fdt)
        r = _radius_to(pts, seg3, off3, c, fdt)
        if best_c is None:
            best_c, best_r = c, r
        else:
            better = r < best_r
            best_c = np.where(better[:, None], c, best_c)
            best_r = np.where(better, r, best_r)
    return best_c, best_r


def _box_spheres(lo, hi, fdt):
    c = (0.5 * (lo + hi)).astype(fdt)
    cd = c.astype(np.float64)
    ext = np.maximum(np.abs(lo - cd), np.abs(hi - cd))
    r = np.sqrt((ext**2).sum(axis=1))
    return c, np.nextafter((r * (1 + 4 * np.finfo(fdt).eps)).astype(fdt), fdt(np.inf))


def _volume_box(lo, hi):
    e = np.maximum(hi - lo, 0.0)
    e = np.where(np.isfinite(e), e, 0.0)
    return e[..., 0] * e[..., 1] * e[..., 2]


def _choose_modes(levels, refs, empty, leaf_count, P, C, tri_cost, allowed):
    """Exact bottom-up DP of the cost model (module docstring), then modes top-down.
    ``refs``: (n_inner, 2) child rows (-1: leaf or empty); ``P``: (n_inner, 2, 3) hit
    probabilities of each child slot per mode; ``allowed``: (3,) bool. Empty slots use the box
    (never hit, cost of the test only). Returns (modes (n_inner, 2), total cost)."""
    n_inner = refs.shape[0]
    big = np.inf
    f = np.zeros((n_inner, 2, 3))
    Cm = np.where(allowed, C, big)
    only_box = np.array([0.0, big, big])
    for rows in reversed(levels):
        r = refs[rows]  # (k, 2)
        inner = r >= 0
        fs = P[rows] * (leaf_count[rows] * tri_cost)[..., None]  # leaves
        if inner.any():
            j = r[inner]  # child rows, deeper level: f known
            # f(slot, m) = sum_c' min_m' P_m(slot) C[m'] + f(j, c', m')
            pm = P[rows][inner]  # (q, 3) over m
            tot = pm[:, :, None, None] * Cm + f[j][:, None, :, :]  # (q, m, c', m')
            fs[inner] = tot.min(axis=3).sum(axis=2)
        fs = np.where(allowed, fs, big)
        f[rows] = np.where(empty[rows][..., None], only_box, fs)
    modes = np.zeros((n_inner, 2), np.int64)
    parent_p = np.zeros(n_inner)
    parent_p[0] = 1.0
    total = 0.0
    for rows in levels:
        pp = parent_p[rows]
        cost = pp[:, None, None] * Cm[None, None, :] + f[rows]  # (k, 2, 3)
        # ties go to "both" (box and sphere: tighter than either, at equal modelled cost)
        m = _TIE_ORDER[np.argmin(cost[..., _TIE_ORDER], axis=2)]
        modes[rows] = m
        if len(rows) == 1 and rows[0] == 0:
            total = float(np.take_along_axis(cost, m[..., None], 2).sum())
        r = refs[rows]
        inner = r >= 0
        pch = np.take_along_axis(P[rows], m[..., None], 2)[..., 0]
        parent_p[r[inner]] = pch[inner]
    return modes, total


def build_hbvh_arrays(
    vertices,
    faces,
    *,
    leaf_size=4,
    bins=16,
    sphere="tight",
    box_cost=0.5,
    sphere_cost=0.5,
    tri_cost=1.0,
    cost_model="volumes",
):
    """Host build of the HBVH arrays (numpy) and statistics; see the module docstring."""
    t_start = time.perf_counter()
    if sphere not in _SPHERES:
        raise ValueError(
            f"build_accel(kind='hbvh'): sphere must be one of {_SPHERES}, got {sphere!r}"
        )
    for name, v in (("box_cost", box_cost), ("sphere_cost", sphere_cost), ("tri_cost", tri_cost)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"build_accel(kind='hbvh'): {name} must be > 0, got {v!r}")
    arrs = build_bvh_arrays(vertices, faces, leaf_size=leaf_size, bins=bins)
    nodes16, tris = arrs["nodes"], arrs["tris"]
    fdt = nodes16.dtype.type
    idt = _int_for(fdt)
    bstats = arrs["stats"]
    n_rows = nodes16.shape[0]
    n_inner = max(int(bstats["n_inner"]), 1)
    leaf_bits = arrs["leaf_bits"]
    refs = np.ascontiguousarray(nodes16[:n_inner, 12:14]).view(idt).astype(np.int64)
    lo = np.stack([nodes16[:n_inner, 0:3], nodes16[:n_inner, 6:9]], 1).astype(np.float64)
    hi = np.stack([nodes16[:n_inner, 3:6], nodes16[:n_inner, 9:12]], 1).astype(np.float64)
    empty = refs == n_rows
    inner = (refs >= 0) & ~empty
    leaf = refs < 0
    code = np.where(leaf, _traverse.leaf_code(refs, fdt), 0)
    leaf_start = code >> leaf_bits
    leaf_count = np.where(leaf, (code & ((1 << leaf_bits) - 1)) + 1, 0)
    levels = _levels(np.where(inner, refs, n_rows), n_inner)

    # triangle-row range of every child slot: leaves directly, inner nodes bottom-up
    r_start = np.where(leaf, leaf_start, 0)
    r_end = np.where(leaf, leaf_start + leaf_count, 0)
    for rows in reversed(levels):
        r = refs[rows]
        m = inner[rows]
        j = r[m]
        s = r_start[rows]
        e = r_end[rows]
        s[m] = r_start[j].min(axis=1)
        e[m] = r_end[j].max(axis=1)
        r_start[rows], r_end[rows] = s, e
    count = r_end - r_start

    # spheres of the child slots, level by level (slots of one level hold disjoint ranges)
    cen = np.zeros((n_inner, 2, 3), fdt)
    rad = np.full((n_inner, 2), -1.0, fdt)
    if sphere == "box":
        ok = ~empty
        c, r = _box_spheres(lo[ok], hi[ok], fdt)
        cen[ok], rad[ok] = c, r
    else:
        verts = tris[:, :9].astype(np.float64).reshape(-1, 3, 3)
        for rows in levels:
            sl = np.zeros((n_inner, 2), bool)
            sl[rows] = ~empty[rows]
            if not sl.any():
                continue
            c, r = _tight_spheres(verts, r_start[sl], count[sl], lo[sl], hi[sl], fdt)
            cen[sl], rad[sl] = c, r

    # cost model
    root_lo = lo[0].min(axis=0)
    root_hi = hi[0].max(axis=0)
    a_root = float(_half_area(root_lo, root_hi))
    a_root = a_root if a_root > 0 else 1.0
    a_box = np.where(empty, 0.0, _half_area(lo, hi))
    a_sph = np.where(empty, 0.0, 2 * np.pi * rad.astype(np.float64) ** 2)
    A = np.stack([a_box, a_sph, np.minimum(a_box, a_sph)], axis=-1)
    P = A / a_root
    if cost_model not in _COST_MODELS:
        raise ValueError(
            f"build_accel(kind='hbvh'): cost_model must be one of {_COST_MODELS}, got {cost_model!r}"
        )
    if cost_model == "volumes":
        C = np.array([box_cost, sphere_cost, box_cost + sphere_cost], np.float64)
    else:  # "lanes": what the vectorised traversal pays, both tests whatever the mode
        C = np.full(3, box_cost + sphere_cost, np.float64)
    child = np.where(inner, refs, -1)
    modes, cost = _choose_modes(levels, child, empty, leaf_count, P, C, tri_cost, np.ones(3, bool))
    # the plain BVH tests boxes only, at box_cost (in either model)
    c_bvh = np.array([box_cost, box_cost, box_cost], np.float64)
    _, bvh_cost = _choose_modes(
        levels, child, empty, leaf_count, P, c_bvh, tri_cost, np.array([True, False, False])
    )

    # tightness and hierarchy cost (thesis), chosen volumes vs boxes only
    v_box = np.where(empty, 0.0, _volume_box(lo, hi))
    v_sph = np.where(empty, 0.0, 4.0 / 3.0 * np.pi * rad.astype(np.float64) ** 3)
    V = np.stack([v_box, v_sph, np.minimum(v_box, v_sph)], -1)
    v_root = float(_volume_box(root_lo, root_hi))

    def tight(vol):  # vol: (n_inner, 2) volume of each child slot
        parent = np.zeros(n_inner)
        parent[0] = v_root
        for rows in levels:
            r = refs[rows]
            m = inner[rows]
            parent[r[m]] = vol[rows][m]
        den = vol.sum(axis=1)
        use = (den > 0) & (parent > 0)
        tau = parent[use] / den[use]
        hc = float((v_root + vol[~empty].sum()) / v_root) if v_root > 0 else None
        return (float(tau.mean()) if use.any() else None), int(use.sum()), hc

    chosen = np.take_along_axis(V, modes[..., None], 2)[..., 0]
    tau, tau_n, hc = tight(chosen)
    btau, _, bhc = tight(v_box)
    used = modes[~empty]
    stats = dict(bstats)
    stats.update(
        kind="hbvh",
        sphere=sphere,
        cost_model=cost_model,
        box_cost=float(box_cost),
        sphere_cost=float(sphere_cost),
        tri_cost=float(tri_cost),
        sah_cost=float(cost),
        bvh_sah_cost=float(bvh_cost),
        mode_counts={k: int((used == i).sum()) for i, k in enumerate(MODES)},
        tightness_mean=tau,
        tightness_nodes=tau_n,
        hierarchy_cost=hc,
        bvh_tightness_mean=btau,
        bvh_hierarchy_cost=bhc,
    )
    nodes = np.zeros((n_rows, 24), fdt)
    nodes[:, :16] = nodes16
    mode_cols = np.zeros((n_rows, 2), idt)
    mode_cols[:n_inner] = modes
    nodes[:, 14:16] = mode_cols.view(fdt)
    nodes[:, 19] = -1.0
    nodes[:, 23] = -1.0
    nodes[:n_inner, 16:19], nodes[:n_inner, 19] = cen[:, 0], rad[:, 0]
    nodes[:n_inner, 20:23], nodes[:n_inner, 23] = cen[:, 1], rad[:, 1]
    stats["build_time_s"] = time.perf_counter() - t_start
    return {
        "nodes": nodes,
        "tris": tris,
        "leaf_bits": leaf_bits,
        "stack_size": arrs["stack_size"],
        "stats": stats,
    }


# --------------------------------------------------------------------------------------- device
def intersect_sphere_soa(o, d, inv_dd, c, r, tmax, scale, margin):
    """Conservative ray/sphere interval test on 3-lists of components; returns
    ``(hit, t_entry, t_exit)`` (entry clamped to 0). ``inv_dd = 1 / |d|^2``. The radius is widened
    by ``margin * (r + |c - o|_1)``, far above the rounding of the projection, so a sphere holding a
    point the ray reaches is never culled."""
    oc = [c[i] - o[i] for i in range(3)]
    tca = (oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2]) * inv_dd
    p = [oc[i] - tca * d[i] for i in range(3)]
    dist2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    reff = r + margin * (r + jnp.abs(oc[0]) + jnp.abs(oc[1]) + jnp.abs(oc[2]))
    h2 = reff * reff - dist2
    thc = jnp.sqrt(jnp.maximum(h2, 0) * inv_dd)
    t0 = tca - thc
    t1 = tca + thc
    tn = jnp.maximum(t0, 0)
    hit = (r >= 0) & (h2 >= 0) & (t1 >= 0) & (tn <= tmax * scale)
    return hit, tn, t1


class _SphereRay(NamedTuple):
    """Per-lane ray fields the sphere test needs beyond the BVH's (``_traverse`` ``lane_extras``)."""

    d: tuple  # 3 x (P,) direction
    inv_dd: jax.Array  # (P,) 1 / |d|^2 (0 for a zero direction)


def _sphere_ray(o, d) -> _SphereRay:
    dd = jnp.sum(d * d, axis=1)
    inv_dd = jnp.where(dd > 0, 1.0 / jnp.where(dd > 0, dd, 1.0), 0.0)
    return _SphereRay(tuple(d[:, c] for c in range(3)), inv_dd)


def _child_tests(rec, ln, ctx):
    """Hit flags and entry distances of both children of the lanes' nodes, each by its mode
    (``_traverse.binary_node_phase`` child test on the 24-column rows)."""
    margin = float(128 * np.finfo(ctx.nodes.dtype).eps)
    out = []
    for c in range(2):
        b = 6 * c
        hit_b, tn_b = intersect_aabb_soa(
            ln.o,
            ln.inv_d,
            [rec[:, b + i] for i in range(3)],
            [rec[:, b + 3 + i] for i in range(3)],
            ln.tbest,
            ctx.scale,
        )
        s0 = 16 + 4 * c
        hit_s, tn_s, tf_s = intersect_sphere_soa(
            ln.o,
            ln.extra.d,
            ln.extra.inv_dd,
            [rec[:, s0 + i] for i in range(3)],
            rec[:, s0 + 3],
            ln.tbest,
            ctx.scale,
            margin,
        )
        mode = lax.bitcast_convert_type(rec[:, 14 + c], ctx.idt)
        hit_both = hit_b & hit_s & (tn_b <= tf_s * ctx.scale)
        hit = jnp.where(mode == 0, hit_b, jnp.where(mode == 1, hit_s, hit_both))
        tn = jnp.where(mode == 0, tn_b, jnp.where(mode == 1, tn_s, jnp.maximum(tn_b, tn_s)))
        out += [hit, tn]
    return tuple(out)


def _node_phase(ln, ctx):
    return _traverse.binary_node_phase(ln, ctx, _child_tests)


def traverse(acc, origins, directions, tmax=None, active=None, *, any_hit=False, with_count=False):
    """Closest hit (``Hits``) or any hit ((R,) bool): the persistent-lane loop of
    ``_traverse.traverse`` (leaf phase, refill, node phase; see there) with the HBVH node test."""
    return _traverse.traverse(
        acc,
        origins,
        directions,
        tmax,
        active,
        any_hit=any_hit,
        with_count=with_count,
        node_phase=_node_phase,
        lane_extras=_sphere_ray,
    )


class HBVH(AbstractAccel):
    """Hybrid BVH (module docstring). Build with ``build_accel(v, f, kind="hbvh")``. Static
    settings as :class:`~jaxray.accel.bvh.BVH`; ``stats`` a :class:`BuildStats` dict (SAH cost
    with and without spheres, tightness, hierarchy cost, modes used)."""

    nodes: Float[Array, "n_rows 24"]
    tris: Float[Array, "n_tris_padded 10"]
    leaf_size: int = eqx.field(static=True)
    leaf_bits: int = eqx.field(static=True)
    stack_size: int = eqx.field(static=True)
    lanes: int = eqx.field(static=True)
    steps: int = eqx.field(static=True)
    leaf_lanes: int = eqx.field(static=True)
    node_steps: int = eqx.field(static=True)
    stats: BuildStats = eqx.field(static=True)

    @property
    def nbytes(self) -> int:
        return int(self.nodes.nbytes + self.tris.nbytes)

    def intersect(self, origins, directions, tmax, active) -> Hits:
        return traverse(self, origins, directions, tmax, active, any_hit=False)

    def occluded(self, origins, directions, tmax, active):
        return traverse(self, origins, directions, tmax, active, any_hit=True)


def build_hbvh(
    vertices,
    faces,
    *,
    leaf_size=4,
    bins=16,
    sphere="tight",
    box_cost=0.5,
    sphere_cost=0.5,
    tri_cost=1.0,
    cost_model="volumes",
    lanes=2048,
    steps=1,
    leaf_lanes=0,
    node_steps=2,
) -> HBVH:
    """Host build (numpy in) of an :class:`HBVH`; options as ``build_bvh`` plus ``sphere``
    (``"tight"`` | ``"box"``), the cost model's ``box_cost``, ``sphere_cost``, ``tri_cost`` and
    ``cost_model`` (``"volumes"``: each mode costs its tests, the thesis's model; ``"lanes"``: every
    mode costs both tests, as in the vectorised traversal, so the tightest volume wins)."""
    arrs = build_hbvh_arrays(
        vertices,
        faces,
        leaf_size=leaf_size,
        bins=bins,
        sphere=sphere,
        box_cost=box_cost,
        sphere_cost=sphere_cost,
        tri_cost=tri_cost,
        cost_model=cost_model,
    )
    stats = dict(arrs["stats"])
    stats["nbytes"] = int(arrs["nodes"].nbytes + arrs["tris"].nbytes)
    stats["bytes_per_triangle"] = stats["nbytes"] / max(stats["n_triangles"], 1)
    return HBVH(
        nodes=jnp.asarray(arrs["nodes"]),
        tris=jnp.asarray(arrs["tris"]),
        leaf_size=int(leaf_size),
        leaf_bits=int(arrs["leaf_bits"]),
        stack_size=int(arrs["stack_size"]),
        lanes=int(lanes),
        steps=int(steps),
        leaf_lanes=int(leaf_lanes),
        node_steps=int(node_steps),
        stats=BuildStats(stats),
    )
