"""Ray casting: arbitrary output variables (AOVs) and classic local shading with hard shadows.

``RaycastIntegrator(mode=...)`` traces one primary ray per camera sample and writes, per mode,

=========== ==================================================================================
``depth``   distance from the camera (the eye; the film plane for orthographic cameras) to the
            first hit, in all 3 channels (0 on a miss; Mitsuba's ``depth`` AOV)
``normal``  the shading normal (interpolated vertex normal), xyz in [-1, 1] (0 on a miss)
``albedo``  the BSDF's directional-hemispherical reflectance for light along the normal,
            ``mean_k sample(wo=n, u_k).weight`` over a fixed 8x8 stratified grid (exact for
            Lambertian surfaces), 0 on a miss
``prim``    the index of the face hit (order of ``Scene.triangles()``), -1 on a miss
``flat``    direct shading with the face normal at the hit point
``gouraud`` direct shading computed at the face's three vertices (vertex positions and
            normals), interpolated with the hit's barycentrics; the hard shadow is the hit
            point's own shadow ray
``phong``   direct shading with the interpolated vertex normal at the hit point
=========== ==================================================================================

Direct shading is the local illumination model of classic ray casters, written radiometrically:
``L = Le + sum_lights V * I(-l) / r^2 * (albedo / pi * max(0, n.l)
+ specular * (exponent + 8) / (8 pi) * max(0, n.h)^exponent * [n.l > 0])`` -- a Lambertian term
(the path tracer's direct light for a diffuse surface and a point light) plus an energy-normalised
Blinn-Phong highlight. Lights are the scene's point lights (intensity ``I``) and every emitting
triangle taken as a point source at its centroid with the intensity of a Lambertian emitter,
``I(w) = Le * area * max(0, n_l . w)``. ``V`` is a hard shadow: one shadow ray per light and
shaded point. Shading is two-sided (normals are turned towards the viewer), as in classic ray
casters; ``Le`` is counted on the emitting (front) side only.

AOV modes trace every sample through the pixel centre (values are then exact, not averaged over
the pixel); shading modes jitter the sample inside the pixel (antialiasing). :func:`aov_buffers`
returns every AOV of a scene at once. The shading code (:func:`shade`) is shared with the
rasteriser (``integrators.zbuffer``), which computes the same primary hits by another route.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..accel import Hits, intersect, occluded
from ..camera.generate import generate_ray
from ..emitters.point import falloff
from ..geometry.frame import SHADOW_EPSILON, normalize, offset_origin, vertex_extent
from ..scene.arrays import SceneArrays
from .path import _bsdf, _dispatch

AOV_MODES = ("depth", "normal", "albedo", "prim")
SHADING_MODES = ("flat", "gouraud", "phong")
MODES = AOV_MODES + SHADING_MODES

#: Stratified grid on which the albedo AOV averages BSDF sample weights.
_ALBEDO_GRID = 8


class RaycastIntegrator(eqx.Module):
    """Primary-ray AOVs and direct shading (module docstring). Settings: ``mode`` (one of
    :data:`MODES`, default ``phong``), ``specular`` (Blinn-Phong weight ``k_s`` >= 0, default 0:
    no highlight), ``exponent`` (Blinn-Phong exponent >= 0, default 32), ``shadows`` (trace
    shadow rays, default true), ``jitter`` (shading modes: sample uniformly inside the pixel,
    default true; false: through the pixel centres)."""

    mode: str = eqx.field(static=True, default="phong")
    specular: float = 0.0
    exponent: float = 32.0
    shadows: bool = eqx.field(static=True, default=True)
    jitter: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        check_mode(self.mode, MODES)
        check_shading(self.specular, self.exponent)

    def radiance(
        self, scene: SceneArrays, key: PRNGKeyArray, sample_index: Int[Array, " N"], spp: int
    ) -> tuple[Float[Array, "N 3"], Bool[Array, " N"]]:
        """Value of camera samples ``sample_index`` (sample ``i`` belongs to pixel ``i // spp``):
        the AOV or the shaded radiance, per ``mode``; and the mask of non-finite samples
        (replaced by zero)."""
        o, d, tmax = camera_rays(
            scene, key, sample_index, spp, jitter=self.jitter and self.mode in SHADING_MODES
        )
        hits = intersect(scene.accel, o, d, tmax, coherent=True)  # camera rays, pixel order
        return shade(self, scene, o, d, hits)


def check_mode(mode, modes):
    if mode not in modes:
        raise ValueError(f"mode is {mode!r}; expected one of {modes}")


def check_shading(specular, exponent):
    if not (isinstance(specular, (int, float)) and specular >= 0):
        raise ValueError(f"specular is {specular!r}; expected a number >= 0")
    if not (isinstance(exponent, (int, float)) and 0 <= exponent <= 1e6):
        raise ValueError(f"exponent is {exponent!r}; expected a number in [0, 1e6]")


def camera_rays(scene: SceneArrays, key, sample_index, spp: int, *, jitter: bool):
    """Primary rays of camera samples: pixel ``i // spp``, jittered uniformly inside the pixel
    (random numbers per sample index from ``key``) or through its centre."""
    cam = scene.camera
    pixel = sample_index // spp
    px = (pixel % cam.width).astype(jnp.float32)
    py = (pixel // cam.width).astype(jnp.float32)
    if jitter:
        u = jax.vmap(lambda i: jax.random.uniform(jax.random.fold_in(key, i), (2,)))(sample_index)
    else:
        u = jnp.full((sample_index.shape[0], 2), 0.5, jnp.float32)
    film = jnp.stack([px, py], axis=-1) + u
    return jax.vmap(lambda f: generate_ray(cam, f))(film)


class Surface(eqx.Module):
    """Primary-hit records of a batch of rays, from ``Hits``."""

    hit: Bool[Array, " N"]
    prim: Int[Array, " N"]  # clamped to a valid face on a miss
    p: Float[Array, "N 3"]
    ng: Float[Array, "N 3"]
    #: Interpolated vertex normal (unit; the face normal where the interpolation vanishes).
    ns: Float[Array, "N 3"]
    bary: Float[Array, "N 3"]  # weights of the face's vertices 0, 1, 2


def surface(scene: SceneArrays, hits: Hits) -> Surface:
    hit = hits.prim >= 0
    prim = jnp.maximum(hits.prim, 0)
    v = scene.tri_p[prim]
    u, w = hits.uv[:, 0], hits.uv[:, 1]
    bary = jnp.stack([1.0 - u - w, u, w], axis=-1)
    p = jnp.einsum("nk,nkc->nc", bary, v)
    ng = scene.tri_n[prim]
    ns_raw = jnp.einsum("nk,nkc->nc", bary, scene.tri_vn[prim])
    length2 = jnp.sum(ns_raw * ns_raw, axis=-1, keepdims=True)
    ns = jnp.where(length2 > 1e-12, normalize(ns_raw), ng)
    return Surface(hit=hit, prim=prim, p=p, ng=ng, ns=ns, bary=bary)


def albedo(scene: SceneArrays, mat: Int[Array, " N"]) -> Float[Array, "N 3"]:
    """Directional-hemispherical reflectance for ``wo`` along the normal (the albedo AOV)."""
    g = _ALBEDO_GRID
    s = (
        np.stack(np.meshgrid(np.arange(g), np.arange(g), indexing="ij"), -1).reshape(-1, 2) + 0.5
    ) / g
    grid = jnp.asarray(s, jnp.float32)
    wo = jnp.array([0.0, 0.0, 1.0], jnp.float32)

    def one(m):
        kind, tables = _bsdf(scene, m)
        weights = jax.vmap(lambda u: _dispatch(kind, tables, "sample", wo, u).weight)(grid)
        return jnp.mean(weights, axis=0)

    return jax.vmap(one)(mat)


def point_sources(scene: SceneArrays):
    """Every light as a point source: (position (L, 3), intensity scale (L, 3), emitter normal
    (L, 3), zero for point lights, and the spot cones (L, 6): axis, beam and cutoff half angles,
    falloff kind, or None when the scene has no spot light). Area-light faces first (centroid,
    ``Le * area``, cosine falloff about their normal; a cone of half angle pi), then the point
    and spot lights."""
    tri = scene.light_tri
    pos = [jnp.mean(scene.tri_p[tri], axis=1), scene.point_position]
    inten = [scene.tri_emission[tri] * scene.tri_area[tri][:, None], scene.point_intensity]
    normal = [scene.tri_n[tri], jnp.zeros_like(scene.point_position)]
    out = tuple(jnp.concatenate(x).reshape(-1, 3) for x in (pos, inten, normal))
    if not scene.has_spot_lights:
        return out + (None,)
    dtype = scene.point_axis.dtype
    area_cone = jnp.tile(jnp.asarray([0.0, 0.0, 1.0, jnp.pi, jnp.pi, 0.0], dtype), (len(tri), 1))
    cone = jnp.concatenate(
        [
            scene.point_axis,
            scene.point_beam[:, None],
            scene.point_cutoff[:, None],
            scene.point_falloff[:, None].astype(dtype),
        ],
        axis=1,
    )
    return out + (jnp.concatenate([area_cone, cone]),)


def _local(alb, ks, exponent, p, n, wo, light_p, light_i, light_n, light_cone):
    """Unshadowed Lambert + normalised Blinn-Phong radiance at ``p`` (normal ``n`` facing ``wo``)
    from one point source (``light_cone``: its spot cone, or None), and the unnormalised
    direction to it."""
    wl = light_p - p
    r2 = jnp.sum(wl * wl)
    ok = r2 > 0
    l = wl * lax.rsqrt(jnp.where(ok, r2, 1.0))
    is_area = jnp.any(light_n != 0)
    cos_l = jnp.where(is_area, jnp.maximum(-jnp.dot(light_n, l), 0.0), 1.0)
    if light_cone is not None:
        f = falloff(
            -jnp.dot(light_cone[:3], l),
            light_cone[3],
            light_cone[4],
            light_cone[5].astype(jnp.int32),
        )
        light_i = light_i * f
    irr = light_i * cos_l / jnp.where(ok, r2, 1.0)
    cos_i = jnp.dot(n, l)
    h = normalize(l + wo)
    cos_h = jnp.maximum(jnp.dot(n, h), 0.0)
    spec = ks * (exponent + 8.0) / (8.0 * jnp.pi) * cos_h**exponent
    f = alb / jnp.pi + spec
    value = jnp.where(ok & (cos_i > 0), f * irr * cos_i, 0.0)
    return value, wl


def shade(integ, scene: SceneArrays, o, d, hits: Hits):
    """AOV or direct shading of primary hits ``hits`` of rays ``(o, d)`` per ``integ.mode``;
    returns (values (N, 3), non-finite mask), non-finite values replaced by zero."""
    mode = integ.mode
    s = surface(scene, hits)
    hit = s.hit
    if mode == "depth":
        eye = scene.camera.to_world[:3, 3]
        depth = hits.t + jnp.sum((o - eye) * d, axis=-1)
        out = jnp.where(hit, depth, 0.0)[:, None] * jnp.ones((1, 3), o.dtype)
    elif mode == "prim":
        out = jnp.broadcast_to(hits.prim.astype(o.dtype)[:, None], o.shape)
    elif mode == "normal":
        out = jnp.where(hit[:, None], s.ns, 0.0)
    elif mode == "albedo":
        out = jnp.where(hit[:, None], albedo(scene, scene.tri_material[s.prim]), 0.0)
    else:
        out = _direct(integ, scene, o, d, s)
    finite = jnp.all(jnp.isfinite(out), axis=-1)
    return jnp.where(finite[:, None], out, 0.0), ~finite


def _direct(integ, scene: SceneArrays, o, d, s: Surface):
    n_rays = o.shape[0]
    wo = -d
    cos_o = jnp.sum(s.ng * wo, axis=-1)
    flip = jnp.where(cos_o < 0, -1.0, 1.0)[:, None]
    ng = s.ng * flip
    alb = albedo(scene, scene.tri_material[s.prim])
    ks = jnp.asarray(integ.specular, o.dtype)
    ex = jnp.asarray(integ.exponent, o.dtype)
    emitted = jnp.where((s.hit & (cos_o > 0))[:, None], scene.tri_emission[s.prim], 0.0)
    light_p, light_i, light_n, light_cone = point_sources(scene)
    verts = scene.tri_p[s.prim]  # (N, 3, 3)
    if integ.mode == "gouraud":
        vn = scene.tri_vn[s.prim] * flip[:, :, None]

    def one_light(total, light):
        lp, li, ln, lc = light
        if integ.mode == "gouraud":
            at_vertex = jax.vmap(
                jax.vmap(_local, (None, None, None, 0, 0, None, None, None, None, None)),
                (0, None, None, 0, 0, 0, None, None, None, None),
            )
            vals, _ = at_vertex(alb, ks, ex, verts, vn, wo, lp, li, ln, lc)  # (N, 3 vertices, 3)
            value = jnp.einsum("nk,nkc->nc", s.bary, vals)
            wl = lp - s.p
        else:
            n = ng if integ.mode == "flat" else s.ns * flip
            value, wl = jax.vmap(_local, (0, None, None, 0, 0, 0, None, None, None, None))(
                alb, ks, ex, s.p, n, wo, lp, li, ln, lc
            )
        # No light through the surface: the light must be on the viewer's side of the face.
        lit = s.hit & (jnp.sum(ng * wl, axis=-1) > 0) & jnp.any(value > 0, axis=-1)
        if integ.shadows:
            so = jax.vmap(offset_origin)(s.p, ng, wl, vertex_extent(verts, s.p))
            lit = lit & ~occluded(
                scene.accel,
                so,
                lp - so,
                jnp.full((n_rays,), 1.0 - SHADOW_EPSILON, o.dtype),
                active=lit,
                coherent=True,  # from neighbouring pixels' points to one light
            )
        return total + jnp.where(lit[:, None], value, 0.0), None

    lights = (light_p, light_i, light_n, light_cone)
    total, _ = lax.scan(one_light, jnp.zeros((n_rays, 3), o.dtype), lights)
    return emitted + total


class AOVBuffers(eqx.Module):
    """Every AOV of one image, through the pixel centres (``aov_buffers``)."""

    depth: Float[Array, "H W"]
    t: Float[Array, "H W"]  # distance from the ray origin (on the near plane); inf on a miss
    prim: Int[Array, "H W"]
    uv: Float[Array, "H W 2"]
    position: Float[Array, "H W 3"]  # world coordinates (SceneArrays.origin added back)
    normal: Float[Array, "H W 3"]
    geometric_normal: Float[Array, "H W 3"]
    albedo: Float[Array, "H W 3"]


@eqx.filter_jit
def _aov_buffers(scene: SceneArrays) -> AOVBuffers:
    cam = scene.camera
    h, w = cam.height, cam.width
    idx = jnp.arange(h * w, dtype=jnp.int32)
    o, d, tmax = camera_rays(scene, jax.random.key(0), idx, 1, jitter=False)
    hits = intersect(scene.accel, o, d, tmax, coherent=True)
    return aovs_from_hits(scene, o, d, hits)


def aovs_from_hits(scene: SceneArrays, o, d, hits: Hits) -> AOVBuffers:
    cam = scene.camera
    h, w = cam.height, cam.width
    s = surface(scene, hits)
    hit = s.hit[:, None]
    eye = cam.to_world[:3, 3]
    depth = jnp.where(s.hit, hits.t + jnp.sum((o - eye) * d, axis=-1), 0.0)
    alb = albedo(scene, scene.tri_material[s.prim])
    grid = lambda x: x.reshape((h, w) + x.shape[1:])
    return AOVBuffers(
        depth=grid(depth),
        t=grid(hits.t),
        prim=grid(hits.prim),
        uv=grid(hits.uv),
        position=grid(jnp.where(hit, s.p + scene.origin, 0.0)),  # world, not the arrays' frame
        normal=grid(jnp.where(hit, s.ns, 0.0)),
        geometric_normal=grid(jnp.where(hit, s.ng, 0.0)),
        albedo=grid(jnp.where(hit, alb, 0.0)),
    )


def aov_buffers(scene) -> AOVBuffers:
    """All AOV buffers of ``scene`` (a :class:`~jaxray.scene.Scene` or its ``SceneArrays``) at
    once, one ray through each pixel centre: depth, ray distance ``t``, face index ``prim`` (-1 on
    a miss), barycentrics ``uv``, hit position, shading and geometric normals, albedo."""
    if not isinstance(scene, SceneArrays):
        from ..scene.arrays import scene_arrays

        scene, _ = scene_arrays(scene)
    return _aov_buffers(scene)
