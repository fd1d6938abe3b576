"""Device-side scene: the :class:`~jaxray.scene.description.Scene` turned into flat arrays once, on
the host, outside ``jit``. Everything an integrator reads is a leaf of :class:`SceneArrays`; shapes
and counts that set trip counts or branches are static fields.

World-origin rebasing: every position in the arrays (vertices, camera, point lights, and so
everything integrators derive from them: hit points, photons, patches, caches) is relative to
``SceneArrays.origin``, a world point subtracted in float64 on the host before the cast to the
device dtype (:func:`rebase_origin`). float32 spacing grows with magnitude (2^-23 |x|: 0.008 at
1e5, 0.06 at 1e6), so a size-1 object 1e6 from the world origin cannot be represented in world
coordinates, but can relative to a nearby point. pbrt-v4 does the same by rendering in
"camera-world" space (world axes, camera at the origin). The default origin here is the centre
of the geometry's bounding box instead (``origin="bounds"``): it is view-independent, so arrays
of several views of one scene share a frame (``cones.fit`` traces photons in one view's arrays
and gathers them from the others'), and it minimises the largest coordinate magnitude over the
geometry (half the box's extent on each axis), so the float spacing everywhere on the geometry is
that of the same scene centred at the world origin. Its limit is a scene whose parts are far apart: a small object far
from the centre keeps the spacing of its distance to the centre; ``origin="camera"`` (pbrt-v4's
choice) then keeps the geometry near the camera precise, where errors are largest on screen
(``experiments/stress.py``, far-apart case).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..accel import AbstractAccel, build_accel
from ..emitters.point import FALLOFFS
from ..emitters.point import powers as point_powers
from ..materials.base import AbstractBSDF
from .description import Camera, Scene


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


class CameraArrays(eqx.Module):
    to_world: Float[Array, "4 4"]
    #: Tangents of the half field of view along camera x and y (perspective), or the half-extents
    #: of the view in world units (orthographic).
    half_extent: Float[Array, 2]
    near_clip: Float[Array, ""]
    far_clip: Float[Array, ""]
    orthographic: bool = eqx.field(static=True)
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)


def camera_arrays(cam: Camera, dtype=jnp.float32, origin=None) -> CameraArrays:
    """``cam`` as device arrays; its position relative to the float64 world point ``origin``
    (subtracted before the cast to ``dtype``; None: world coordinates)."""
    w, h = cam.width, cam.height
    if cam.type == "orthographic":
        half = (cam.scale * w / h, cam.scale)
    else:
        t = np.tan(np.radians(cam.fov) / 2.0)
        axis = cam.fov_axis
        if axis == "smaller":
            axis = "x" if w <= h else "y"
        elif axis == "larger":
            axis = "y" if w <= h else "x"
        if axis == "x":
            half = (t, t * h / w)
        elif axis == "y":
            half = (t * w / h, t)
        else:  # diagonal
            d = np.hypot(w, h)
            half = (t * w / d, t * h / d)
    to_world = np.array(cam.to_world, np.float64)
    if origin is not None:
        to_world[:3, 3] -= np.asarray(origin, np.float64)
    return CameraArrays(
        to_world=jnp.asarray(to_world, dtype),
        half_extent=jnp.asarray(half, dtype),
        near_clip=jnp.asarray(cam.near_clip, dtype),
        far_clip=jnp.asarray(cam.far_clip, dtype),
        orthographic=cam.type == "orthographic",
        width=w,
        height=h,
    )


class SceneArrays(eqx.Module):
    """Every position here is relative to :attr:`origin` (module docstring)."""

    accel: AbstractAccel
    #: Triangle vertices in original face order (F, 3 vertices, xyz), relative to ``origin``.
    tri_p: Float[Array, "F 3 3"]
    #: Unit geometric normal by the winding (v1-v0) x (v2-v0); zero for degenerate faces.
    tri_n: Float[Array, "F 3"]
    tri_area: Float[Array, " F"]
    #: Per-corner shading normals (F, 3 corners, xyz): area-weighted averages of the normals of
    #: the faces sharing the vertex (within a shape, by vertex index); a face's own normal where
    #: that average vanishes. Used by Gouraud / Phong shading (``integrators.raycast``).
    tri_vn: Float[Array, "F 3 3"]
    tri_material: Int[Array, " F"]
    #: Radiance of the diffuse area emitter on each face's front side (zero if none).
    tri_emission: Float[Array, "F 3"]
    #: Probability that next-event estimation picks this face (zero for non-emitters).
    tri_light_pmf: Float[Array, " F"]
    #: One table per BSDF kind present in the scene (class and parameter structure): the kind's
    #: materials stacked leaf-wise. A scene with one kind compiles no dispatch at all.
    bsdf_tables: tuple[AbstractBSDF, ...]
    #: Per material: which table, and which row of it.
    mat_kind: Int[Array, " M"]
    mat_slot: Int[Array, " M"]
    #: Next-event estimation picks one light from this table: area-light faces first, then points.
    light_tri: Int[Array, " La"]
    light_cdf: Float[Array, " L"]
    #: Point and spot lights (``jaxray.emitters.point``): position, peak intensity (W/sr), unit
    #: cone axis, full-intensity and cutoff half angles (radians; pi for a point light) and the
    #: falloff curve's index in ``emitters.point.FALLOFFS``.
    point_position: Float[Array, "Lp 3"]
    point_intensity: Float[Array, "Lp 3"]
    point_axis: Float[Array, "Lp 3"]
    point_beam: Float[Array, " Lp"]
    point_cutoff: Float[Array, " Lp"]
    point_falloff: Int[Array, " Lp"]
    camera: CameraArrays
    #: The world point at the arrays' origin, rounded to ``dtype`` (zero when not rebased): world
    #: position = array position + origin (outputs that report positions add it back).
    origin: Float[Array, 3]
    num_area_lights: int = eqx.field(static=True)
    num_point_lights: int = eqx.field(static=True)
    #: Whether any point light has a cone (else ``I(w)`` is the constant intensity).
    has_spot_lights: bool = eqx.field(static=True, default=False)


def rebase_origin(scene: Scene, origin="bounds") -> np.ndarray:
    """The float64 world point :func:`scene_arrays` moves to the arrays' origin. ``origin``:
    ``"bounds"`` the centre of the bounding box of the scene's vertices (point lights and the
    camera left out), ``"camera"`` the camera's position, ``None`` the world origin (no
    rebasing), or an explicit point (3 numbers), e.g. one shared by arrays of several scenes."""
    if isinstance(origin, str):
        if origin == "camera":
            return np.array(scene.camera.to_world, np.float64)[:3, 3].copy()
        if origin != "bounds":
            raise ValueError(
                f"{scene.source}: origin is {origin!r}; expected 'bounds', 'camera', None or a "
                "point (3 numbers)"
            )
        v = _vertices64(scene)
        if len(v) == 0:
            return np.zeros(3)
        return 0.5 * (v.min(axis=0) + v.max(axis=0))
    if origin is None:
        return np.zeros(3)
    o = np.asarray(origin, np.float64)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise ValueError(
            f"{scene.source}: origin is {origin!r}; expected 'bounds', 'camera', None or a "
            "finite point (3 numbers)"
        )
    return o


def _vertices64(scene: Scene) -> np.ndarray:
    """All shapes' vertices merged as :meth:`Scene.triangles` does, at their stored precision."""
    if not scene.shapes:
        return np.zeros((0, 3))
    return np.concatenate([np.asarray(s.vertices, np.float64).reshape(-1, 3) for s in scene.shapes])


def scene_arrays(
    scene: Scene,
    *,
    accel: AbstractAccel | Callable[[np.ndarray, np.ndarray], AbstractAccel] | None = None,
    dtype=jnp.float32,
    origin="bounds",
) -> tuple[SceneArrays, dict]:
    """Flatten ``scene`` to device arrays; returns (arrays, host stats including accel build time
    and the rebasing origin).

    ``origin`` (:func:`rebase_origin`): the world point subtracted, in float64, from every
    position before the cast to ``dtype``. ``accel``: None builds ``scene.accel``'s structure;
    a callable ``accel(vertices, faces)`` builds one from the rebased vertices; a built
    structure (it holds positions) only where the origin is the world origin (``origin=None``)."""
    o = rebase_origin(scene, origin)
    _, faces = scene.triangles()
    # Positions relative to the origin, in float64, then rounded once to the device dtype; normals
    # and areas are computed (in float64) from the rounded vertices the accel intersects.
    vertices = (_vertices64(scene) - o).astype(np.dtype(dtype))
    t0 = time.perf_counter()
    if accel is None:
        accel = build_accel(vertices, faces, kind=scene.accel)
    elif not isinstance(accel, AbstractAccel):
        accel = accel(vertices, faces)
    elif np.any(o != 0):
        raise ValueError(
            f"{scene.source}: scene_arrays got a built accel and origin={origin!r}; pass a builder "
            "accel=lambda vertices, faces: build_accel(vertices, faces, ...) (it gets the rebased "
            "vertices) or origin=None"
        )
    build_s = time.perf_counter() - t0

    used = {s.material for s in scene.shapes}
    names = [n for n in scene.materials if n in used]
    mat_index = {n: i for i, n in enumerate(names)}
    tables, mat_kind, mat_slot = _bsdf_tables([scene.materials[n].bsdf() for n in names], dtype)
    tri_material = np.concatenate(
        [np.full(len(s.faces), mat_index[s.material], np.int32) for s in scene.shapes]
    )
    tri_emission = np.concatenate(
        [
            np.broadcast_to(np.asarray(s.emission or (0.0, 0.0, 0.0), np.float64), (len(s.faces), 3))
            for s in scene.shapes
        ]
    )
    p = vertices.astype(np.float64)[faces]  # (F, 3, 3)
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    area = 0.5 * norm
    tri_n = cross / np.where(norm > 0, norm, 1.0)[:, None]
    tri_vn = _vertex_normals(len(vertices), faces, cross, tri_n)

    # Lights are picked in proportion to their power (pi * A * L for a one-sided diffuse emitter,
    # 4 pi I for a point light, emitters.point.powers for a spot light), by luminance.
    emissive = np.nonzero((tri_emission.max(axis=1) > 0) & (area > 0))[0]
    area_power = np.pi * area[emissive] * _luminance(tri_emission[emissive])
    lights = scene.point_lights
    pos = np.array([pl.position for pl in lights], np.float64).reshape(-1, 3) - o
    inten = np.array([pl.intensity for pl in lights], np.float64).reshape(-1, 3)
    axis = np.array([pl.direction for pl in lights], np.float64).reshape(-1, 3)
    axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    beam = np.radians([pl.beam_width for pl in lights]).reshape(-1)
    cutoff = np.radians([pl.cutoff_angle for pl in lights]).reshape(-1)
    kinds = [pl.falloff for pl in lights]
    point_power = _luminance(point_powers(inten, beam, cutoff, kinds))
    power = np.concatenate([area_power, point_power])
    if power.size == 0 or power.sum() <= 0:
        raise ValueError(f"{scene.source}: the scene's lights emit no power")
    pmf = power / power.sum()
    tri_light_pmf = np.zeros(len(faces))
    tri_light_pmf[emissive] = pmf[: len(emissive)]
    cdf = np.cumsum(pmf)
    cdf[-1] = 1.0

    arrays = SceneArrays(
        accel=accel,
        tri_p=jnp.asarray(p, dtype),
        tri_n=jnp.asarray(tri_n, dtype),
        tri_area=jnp.asarray(area, dtype),
        tri_vn=jnp.asarray(tri_vn, dtype),
        tri_material=jnp.asarray(tri_material),
        tri_emission=jnp.asarray(tri_emission, dtype),
        tri_light_pmf=jnp.asarray(tri_light_pmf, dtype),
        bsdf_tables=tables,
        mat_kind=jnp.asarray(mat_kind, jnp.int32),
        mat_slot=jnp.asarray(mat_slot, jnp.int32),
        light_tri=jnp.asarray(emissive.astype(np.int32)),
        light_cdf=jnp.asarray(cdf, dtype),
        point_position=jnp.asarray(pos, dtype),
        point_intensity=jnp.asarray(inten, dtype),
        point_axis=jnp.asarray(axis, dtype),
        point_beam=jnp.asarray(beam, dtype),
        point_cutoff=jnp.asarray(cutoff, dtype),
        point_falloff=jnp.asarray([FALLOFFS.index(k) for k in kinds], jnp.int32).reshape(-1),
        camera=camera_arrays(scene.camera, dtype, o),
        origin=jnp.asarray(o, dtype),
        num_area_lights=len(emissive),
        num_point_lights=len(pos),
        has_spot_lights=any(pl.is_spot for pl in lights),
    )
    stats = {
        "accel_build_s": build_s,
        "num_triangles": len(faces),
        "bsdf_kinds": [type(t).__name__ for t in tables],
        "origin": tuple(float(x) for x in o),
    }
    return arrays, stats


def _vertex_normals(num_vertices: int, faces, cross, tri_n) -> np.ndarray:
    """(F, 3, 3) unit normals at each face corner: the sum of the (area-weighted) face normals
    ``cross`` around each vertex, normalised; the face's own normal where the sum vanishes."""
    acc = np.zeros((num_vertices, 3))
    for c in range(3):
        np.add.at(acc, faces[:, c], cross)
    vn = acc[faces]  # (F, 3, 3)
    length = np.linalg.norm(vn, axis=-1, keepdims=True)
    return np.where(length > 0, vn / np.where(length > 0, length, 1.0), tri_n[:, None, :])


def _bsdf_tables(bsdfs: list[AbstractBSDF], dtype):
    """Group BSDFs by (class, pytree structure) and stack each group's leaves."""
    groups: dict = {}
    kind, slot = [], []
    for b in bsdfs:
        key = jax.tree_util.tree_structure(b)
        members = groups.setdefault(key, [])
        kind.append(list(groups).index(key))
        slot.append(len(members))
        members.append(b)

    def stack(*leaves):
        x = jnp.stack([jnp.asarray(v) for v in leaves])
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    tables = tuple(jax.tree_util.tree_map(stack, *members) for members in groups.values())
    return tables, np.asarray(kind, np.int32), np.asarray(slot, np.int32)
