"""Patch radiosity (Goral et al. 1984; Cohen & Wallace, *Radiosity and Realistic Image Synthesis*).

**Meshing.** Every triangle is split into ``subdivisions**2`` congruent patches (the regular
barycentric grid, static shapes). A patch radiates from the front of its face; the scene must be
Lambertian (``diffuse`` materials only: anything else raises :class:`~jaxray.SceneError`), and
faces are treated as one-sided (a two-sided material's back is not a patch and renders black).

**Form factors** ``F_ij`` (fraction of the energy leaving patch ``i`` that reaches ``j``) are
``(1/S) sum_s F(x_s -> A_j) V(x_s, y_s)``: ``x_s`` (``samples`` points, uniform on patch ``i``,
from ``key``), ``F(x -> A_j)`` the *exact* unoccluded differential-area-to-polygon form factor
(Lambert's contour integral ``1/(2 pi) sum_edges angle_e (n_x . normal_e)``) of patch ``j``
clipped to the half-space above ``x``'s tangent plane, zero unless ``x`` is in front of ``j``,
and ``V`` one visibility ray from ``x_s`` to a point ``y_s`` of patch ``j`` (batched
:func:`jaxray.accel.occluded`). With no occlusion the rows of ``F`` sum to the solid-angle
fraction the patches cover, so a closed convex enclosure has row sums of exactly 1.

**Solve.** In radiance units (``B = pi L`` for Lambertian patches) the radiosity system (3.14),
``(I - diag(rho) F) L = Le + rho / pi * E_point``, is solved per colour channel with
``jnp.linalg.solve`` (LU); ``E_point`` is each patch's mean irradiance from point lights (hard
shadows, the same sample points). Emitted radiance ``Le`` is the face's area emitter.

**Display.** Camera samples look up the radiance of the patch they hit: ``display: flat``
shows patch constants, ``display: gouraud`` (default) interpolates vertex values, each the mean
of the patches of the face around the grid vertex. Interpolation is within each face's grid:
values are not shared across faces, so face edges can show. The solve runs once per
``render_pass``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .._errors import SceneError
from ..accel import intersect, occluded
from ..emitters import point as point_light
from ..geometry.frame import SHADOW_EPSILON, offset_origin
from ..geometry.sampling import square_to_triangle
from ..materials.diffuse import Diffuse
from ..scene.arrays import SceneArrays
from .raycast import camera_rays
from .zbuffer import clip_triangle

DISPLAYS = ("gouraud", "flat")


class RadiosityIntegrator(eqx.Module):
    """Settings (all static): ``subdivisions`` (patches per face edge, default 4),
    ``samples`` (form-factor sample points per patch, default 4), ``display`` (``gouraud`` or
    ``flat``), ``jitter`` (camera samples uniform in the pixel, default true), ``rows`` (form-factor
    rows computed per visibility batch, default 16)."""

    subdivisions: int = eqx.field(static=True, default=4)
    samples: int = eqx.field(static=True, default=4)
    display: str = eqx.field(static=True, default="gouraud")
    jitter: bool = eqx.field(static=True, default=True)
    rows: int = eqx.field(static=True, default=16)

    def __check_init__(self):
        for name in ("subdivisions", "samples", "rows"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 4096):
                raise ValueError(f"{name} is {v!r}; expected an integer in [1, 4096]")
        if self.display not in DISPLAYS:
            raise ValueError(f"display is {self.display!r}; expected one of {DISPLAYS}")

    def render_pass(
        self, scene: SceneArrays, key: PRNGKeyArray, spp: int
    ) -> tuple[Float[Array, "H W 3"], Int[Array, ""]]:
        """Solve for the patch radiances, then sum ``spp`` camera samples per pixel of the
        displayed radiance; returns (pixel sums, number of non-finite samples)."""
        k_ff, k_cam = jax.random.split(key)
        sol = solve(self, scene, key=k_ff)
        cam = scene.camera
        h, w = cam.height, cam.width
        idx = jnp.arange(h * w * spp, dtype=jnp.int32)
        o, d, tmax = camera_rays(scene, k_cam, idx, spp, jitter=self.jitter)
        hits = intersect(scene.accel, o, d, tmax)
        value = display(self, scene, sol.radiance, o, d, hits.prim, hits.uv)
        finite = jnp.all(jnp.isfinite(value), axis=-1)
        value = jnp.where(finite[:, None], value, 0.0)
        return value.reshape(h * w, spp, 3).sum(1).reshape(h, w, 3), jnp.sum(~finite)


class Grid(NamedTuple):
    """Static barycentric-grid templates for ``n`` subdivisions (host numpy arrays)."""

    corner_weights: np.ndarray  # (n^2, 3 corners, 3 face-vertex weights)
    node_patches: np.ndarray  # (nodes, 6) incident patch ids, -1 padded
    node_id: np.ndarray  # (n + 1, n + 1) node index of (i, j), -1 outside
    up_id: np.ndarray  # (n, n) patch of the upward cell (i, j)
    down_id: np.ndarray  # (n, n) patch of the downward cell (i, j), -1 where none


def grid(n: int) -> Grid:
    node_id = -np.ones((n + 1, n + 1), np.int64)
    nodes = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    for k, (i, j) in enumerate(nodes):
        node_id[i, j] = k
    up_id = -np.ones((n, n), np.int64)
    down_id = -np.ones((n, n), np.int64)
    corners = []
    for i in range(n):
        for j in range(n - i):
            up_id[i, j] = len(corners)
            corners.append([(i, j), (i + 1, j), (i, j + 1)])
            if i + j <= n - 2:
                down_id[i, j] = len(corners)
                corners.append([(i + 1, j), (i + 1, j + 1), (i, j + 1)])
    ij = np.asarray(corners, np.float64) / n  # (n^2, 3, 2)
    weights = np.stack([1.0 - ij[..., 0] - ij[..., 1], ij[..., 0], ij[..., 1]], -1)
    node_patches = -np.ones((len(nodes), 6), np.int64)
    count = np.zeros(len(nodes), np.int64)
    for p, cs in enumerate(corners):
        for c in cs:
            k = node_id[c]
            node_patches[k, count[k]] = p
            count[k] += 1
    return Grid(weights, node_patches, node_id, up_id, down_id)


class Solution(eqx.Module):
    """Patches (P = faces * subdivisions^2, face-major) and their radiance."""

    corners: Float[Array, "P 3 3"]
    normal: Float[Array, "P 3"]
    area: Float[Array, " P"]
    reflectance: Float[Array, "P 3"]
    emission: Float[Array, "P 3"]
    form_factors: Float[Array, "P P"]
    radiance: Float[Array, "P 3"]


def _reflectance(scene: SceneArrays) -> Float[Array, "M 3"]:
    """Per material: its Lambertian reflectance; SceneError if any material is not diffuse."""
    others = sorted({type(t).__name__ for t in scene.bsdf_tables if not isinstance(t, Diffuse)})
    if others:
        raise SceneError(
            f"radiosity: the scene has non-Lambertian materials ({', '.join(others)}); "
            "the radiosity integrator handles 'diffuse' materials only"
        )
    (table,) = scene.bsdf_tables
    return table.reflectance[scene.mat_slot]


def point_form_factor(x, n_x, poly_v: Float[Array, "3 3"], poly_n) -> Float[Array, ""]:
    """Unoccluded form factor from the surface element at ``x`` (normal ``n_x``) to the triangle
    ``poly_v`` (front normal ``poly_n``), clipped to the half-space in front of ``x``'s plane;
    zero unless ``x`` lies in front of the triangle."""
    # In front, beyond rounding (a coplanar polygon sees nothing).
    rel = x - poly_v[0]
    front = jnp.dot(poly_n, rel) > 1e-5 * jnp.sqrt(jnp.sum(rel * rel))
    poly, alive = clip_triangle(poly_v, (poly_v - x) @ n_x)
    r = poly - x
    r_next = jnp.roll(r, -1, axis=0)
    c = jnp.cross(r, r_next)
    cn = jnp.sqrt(jnp.sum(c * c, -1))
    angle = jnp.arctan2(cn, jnp.sum(r * r_next, -1))
    gamma = jnp.where(cn[:, None] > 0, c / jnp.where(cn > 0, cn, 1.0)[:, None], 0.0)
    f = jnp.abs(jnp.sum(angle * (gamma @ n_x))) / (2.0 * jnp.pi)
    return jnp.where(front & alive, f, 0.0)


def solve(integ: RadiosityIntegrator, scene: SceneArrays, *, key: PRNGKeyArray) -> Solution:
    """Mesh, form factors, linear solve (module docstring)."""
    n, S = integ.subdivisions, integ.samples
    g = grid(n)
    rho_mat = _reflectance(scene)
    nf = scene.tri_p.shape[0]
    npf = n * n
    P = nf * npf
    dtype = scene.tri_p.dtype
    cw = jnp.asarray(g.corner_weights, dtype)
    corners = jnp.einsum("pkc,fcx->fpkx", cw, scene.tri_p).reshape(P, 3, 3)
    rep = lambda x: jnp.repeat(x, npf, axis=0)
    normal = rep(scene.tri_n)
    area = rep(scene.tri_area) / npf
    rho = rep(rho_mat[scene.tri_material])
    emission = rep(scene.tri_emission)

    # Sample points: S uniform points per patch.
    u = jax.random.uniform(key, (P, S, 2), dtype)
    b = jax.vmap(jax.vmap(square_to_triangle))(u)  # (P, S, 2) weights of corners 1, 2
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    pts = corners[:, None, 0] + b[..., :1] * e1[:, None] + b[..., 1:] * e2[:, None]  # (P, S, 3)

    R = min(integ.rows, P)
    n_blocks = -(-P // R)
    pad = n_blocks * R - P
    row_ids = jnp.concatenate([jnp.arange(P), jnp.full((pad,), P - 1)]).reshape(n_blocks, R)
    # Pair s of (i, j) joins point s of i with point (s + 1) mod S of j (distinct draws).
    pts_j = jnp.roll(pts, -1, axis=1)

    def block(rows):
        x = pts[rows]  # (R, S, 3)
        nx = normal[rows]  # (R, 3)

        def one(xs, nxs, poly, pn):
            return point_form_factor(xs, nxs, poly, pn)

        ff = jax.vmap(  # rows
            jax.vmap(  # samples
                jax.vmap(one, (None, None, 0, 0)),  # patches j
                (0, None, None, None),
            ),
            (0, 0, None, None),
        )(x, nx, corners, normal)  # (R, S, P)
        xo = jnp.broadcast_to(x[:, :, None], ff.shape + (3,))
        yj = jnp.broadcast_to(jnp.swapaxes(pts_j, 0, 1)[None], ff.shape + (3,))  # (R, S, P, 3)
        nxb = jnp.broadcast_to(nx[:, None, None], ff.shape + (3,))
        njb = jnp.broadcast_to(normal[None, None], ff.shape + (3,))
        flat = lambda a: a.reshape((-1,) + a.shape[3:])
        xo, yj, nxb, njb = flat(xo), flat(yj), flat(nxb), flat(njb)
        o = jax.vmap(offset_origin)(xo, nxb, yj - xo)
        t = jax.vmap(offset_origin)(yj, njb, xo - yj)
        active = flat(ff) > 0
        blocked = occluded(scene.accel, o, t - o,
                           jnp.full(o.shape[:1], 1.0 - SHADOW_EPSILON, dtype), active=active)
        vis = jnp.where(blocked, 0.0, 1.0).reshape(ff.shape)
        return jnp.mean(ff * vis, axis=1)  # (R, P)

    F = lax.map(block, row_ids).reshape(n_blocks * R, P)[:P]
    face = jnp.arange(P) // npf  # patches of one face are coplanar: they exchange nothing
    F = jnp.where((face[:, None] != face[None, :]) & (area > 0)[:, None], F, 0.0)

    e_point = _point_irradiance(scene, pts, normal)
    source = emission + rho / jnp.pi * e_point
    eye = jnp.eye(P, dtype=dtype)

    def channel(rho_c, src_c):
        return jnp.linalg.solve(eye - rho_c[:, None] * F, src_c)

    radiance = jax.vmap(channel, in_axes=(1, 1), out_axes=1)(rho, source)
    return Solution(corners, normal, area, rho, emission, F, radiance)


def _point_irradiance(scene: SceneArrays, pts, normal):
    """Mean over each patch's sample points of the irradiance from the point and spot lights (hard
    shadows); zeros without point lights."""
    P, S, _ = pts.shape
    if scene.num_point_lights == 0:
        return jnp.zeros((P, 3), pts.dtype)
    x = pts.reshape(-1, 3)
    nx = jnp.repeat(normal, S, axis=0)

    def one_light(total, j):
        lp = scene.point_position[j]
        wl = lp - x
        r2 = jnp.sum(wl * wl, -1)
        inv_r = lax.rsqrt(jnp.where(r2 > 0, r2, 1.0))
        li = jax.vmap(lambda w: point_light.intensity(scene, j, w))(-wl * inv_r[:, None])
        cos = jnp.sum(nx * wl, -1) * inv_r
        ok = (cos > 0) & (r2 > 0)
        o = jax.vmap(offset_origin)(x, nx, wl)
        blocked = occluded(scene.accel, o, lp - o,
                           jnp.full((x.shape[0],), 1.0 - SHADOW_EPSILON, x.dtype), active=ok)
        e = jnp.where((ok & ~blocked)[:, None], li * (cos / jnp.where(ok, r2, 1.0))[:, None], 0.0)
        return total + e, None

    total, _ = lax.scan(one_light, jnp.zeros((x.shape[0], 3), x.dtype),
                        jnp.arange(scene.num_point_lights))
    return total.reshape(P, S, 3).mean(1)


def patch_index(n: int, prim, uv):
    """(patch id, grid nodes (3,), their weights (3,)) of the hit ``uv`` on face ``prim``:
    the cell of the barycentric grid the point falls in."""
    g = grid(n)
    up_id, down_id, node_id = (jnp.asarray(a, jnp.int32) for a in (g.up_id, g.down_id, g.node_id))
    a, b = uv[0] * n, uv[1] * n
    i = jnp.clip(jnp.floor(a), 0, n - 1).astype(jnp.int32)
    j = jnp.clip(jnp.floor(b), 0, n - 1 - i).astype(jnp.int32)
    fa, fb = a - i, b - j
    down = (fa + fb > 1) & (i + j <= n - 2)
    patch = jnp.where(down, down_id[i, jnp.minimum(j, n - 1)], up_id[i, j])
    i1 = jnp.minimum(i + 1, n)
    j1 = jnp.minimum(j + 1, n)
    nodes_up = jnp.stack([node_id[i, j], node_id[i1, j], node_id[i, j1]])
    nodes_dn = jnp.stack([node_id[i1, j], node_id[i1, j1], node_id[i, j1]])
    w_up = jnp.stack([1.0 - fa - fb, fa, fb])
    w_dn = jnp.stack([1.0 - fb, fa + fb - 1.0, 1.0 - fa])
    nodes = jnp.where(down, nodes_dn, nodes_up)
    weights = jnp.clip(jnp.where(down, w_dn, w_up), 0.0, 1.0)
    return prim * (n * n) + patch, nodes, weights / jnp.sum(weights)


def display(integ: RadiosityIntegrator, scene: SceneArrays, radiance, o, d, prim, uv):
    """Displayed radiance of primary hits (``prim`` -1 on a miss): the patch's (``flat``) or
    the interpolated vertex radiance (``gouraud``); zero on misses and on faces' backs."""
    n = integ.subdivisions
    g = grid(n)
    hit = prim >= 0
    f = jnp.maximum(prim, 0)
    front = jnp.sum(scene.tri_n[f] * d, -1) < 0
    patch, nodes, weights = jax.vmap(lambda p, q: patch_index(n, p, q))(f, uv)
    if integ.display == "flat":
        value = radiance[patch]
    else:
        npf = n * n
        incident = jnp.asarray(g.node_patches, jnp.int32)  # (nodes, 6)
        per_face = radiance.reshape(-1, npf, 3)
        inc = incident[nodes]  # (N, 3, 6)
        vals = per_face[f[:, None, None], jnp.maximum(inc, 0)]  # (N, 3, 6, 3)
        mask = (inc >= 0)[..., None]
        node_val = jnp.sum(jnp.where(mask, vals, 0.0), 2) / jnp.sum(mask, 2)
        value = jnp.einsum("nk,nkc->nc", weights, node_val)
    return jnp.where((hit & front)[:, None], value, 0.0)
