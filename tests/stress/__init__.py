"""Numerical stability stress suite: shared harness (scenes, transforms, a compile-once renderer,
float64 oracles) used by ``tests/stress/test_*.py`` and by ``experiments/stress.py``.

Adding a case: append a :class:`SceneCase` to :data:`SCENE_CASES` (a scene builder plus what must
hold) or a :class:`RayCase` to :data:`RAY_CASES` (triangles + rays + expectations); the parametrized
tests and the report pick every entry up. The translation/scale sweeps use diffuse scenes; every
other BSDF's pathologies (TIR, IOR 1, roughness 1e-4, conductors, grazing) are rendered under
``jax_debug_nans`` by :func:`pathological_materials`: a new material kind gets a sphere there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import numpy as np

import jaxray
from jaxray.scene import shapes as shp
from jaxray.scene.description import (
    Camera,
    IntegratorSettings,
    Material,
    PointLight,
    Scene,
    Shape,
)

# ----------------------------------------------------------------------------- transforms


def transform_scene(scene: Scene, *, translate: float = 0.0, scale: float = 1.0) -> Scene:
    """``x -> scale * x + translate * (1, 1, 1)`` applied to every vertex, point light and the
    camera (eye moved, orientation kept, clip planes scaled). Point intensities are multiplied by
    ``scale**2`` so that, in exact arithmetic, every pixel keeps its radiance. Vertices stay float64
    (exact for these magnitudes): the scene description is the exact moved scene, and what is
    measured is what ``scene_arrays`` makes of it (rounded to float32 in world coordinates without
    rebasing, relative to the rebasing origin with it)."""
    t = np.full(3, float(translate))
    s = float(scale)
    shapes = tuple(
        dataclasses.replace(sh, vertices=np.asarray(sh.vertices, np.float64) * s + t)
        for sh in scene.shapes
    )
    lights = tuple(
        PointLight(
            position=tuple(float(x) for x in np.asarray(pl.position, np.float64) * s + t),
            intensity=tuple(float(x) * s * s for x in pl.intensity),
        )
        for pl in scene.point_lights
    )
    m = np.array(scene.camera.to_world, np.float64)
    m[:3, 3] = m[:3, 3] * s + t
    cam = dataclasses.replace(
        scene.camera,
        to_world=m,
        near_clip=scene.camera.near_clip * s,
        far_clip=scene.camera.far_clip * s,
        scale=scene.camera.scale * s,
    )
    return scene.replace(shapes=shapes, point_lights=lights, camera=cam)


def with_resolution(scene: Scene, width: int, height: int | None = None) -> Scene:
    cam = dataclasses.replace(scene.camera, width=int(width), height=int(height or width))
    return scene.replace(camera=cam)


def with_integrator(scene: Scene, **settings) -> Scene:
    return scene.replace(integrator=dataclasses.replace(scene.integrator, **settings))


# ----------------------------------------------------------------------------- renderer


class Renderer:
    """Renders many scenes of identical array structure with ONE compiled program.

    ``jaxray.render`` builds and compiles a new pass function per call (~7 s on 2 CPU cores); the
    stress sweeps render the same scene translated/scaled many times, so this compiles per array
    structure (tree definition + leaf shapes) and replays ``jaxray.render``'s pass loop. The accel's
    ``stats`` (static, holds the build time) are blanked so they do not force recompiles.
    ``origin`` is ``scene_arrays``'s rebasing origin (None: raw world coordinates).
    ``test_translation.py::test_harness_matches_jaxray_render`` checks it gives the same image.
    """

    def __init__(self):
        self._steps: dict = {}
        self.compiles = 0

    def arrays(self, scene: Scene, origin="bounds"):
        from jaxray.scene.arrays import scene_arrays

        def build(v, f):
            acc = jaxray.build_accel(v, f, kind=scene.accel)
            return dataclasses.replace(acc, stats=()) if dataclasses.is_dataclass(acc) else acc

        arrays, _ = scene_arrays(scene, accel=build, origin=origin)
        return arrays

    def render(
        self, scene: Scene, *, spp: int, seed: int = 0, arrays=None, origin="bounds"
    ) -> tuple[np.ndarray, int]:
        """(image (H, W, 3) float32, number of non-finite samples). ``spp`` must be a multiple of
        the scene's ``spp_per_pass``; keys per pass are ``fold_in(key(seed), pass)`` as in
        ``jaxray.render``."""
        import jax.numpy as jnp

        from jaxray._sharding import map_batch
        from jaxray.render import make_integrator

        arrays = self.arrays(scene, origin) if arrays is None else arrays
        integ = make_integrator(scene)
        spp_pass = int(scene.integrator.spp_per_pass)
        if spp % spp_pass:
            raise ValueError(f"spp {spp} is not a multiple of spp_per_pass {spp_pass}")
        h, w = scene.camera.height, scene.camera.width
        leaves, tdef = jax.tree_util.tree_flatten(arrays)
        key = (integ, spp_pass, h, w, tdef, tuple((x.shape, str(x.dtype)) for x in leaves))
        if key not in self._steps:

            def one_pass(arrays, k):
                idx = jnp.arange(h * w * spp_pass, dtype=jnp.int32)
                kern = lambda rep, i: integ.radiance(rep[0], rep[1], i, spp_pass)
                radiance, bad = map_batch(kern, (arrays, k), idx)
                return radiance.reshape(h, w, spp_pass, 3).sum(axis=2), jnp.sum(bad)

            self._steps[key] = jax.jit(one_pass)
            self.compiles += 1
        step = self._steps[key]
        base = jax.random.key(seed)
        total = jnp.zeros((h, w, 3), jnp.float32)
        bad = 0
        n_pass = int(spp) // spp_pass
        for i in range(n_pass):
            pixel_sum, b = step(arrays, jax.random.fold_in(base, i))
            total = total + pixel_sum
            bad += int(b)
        return np.asarray(total / (n_pass * spp_pass), np.float32), bad


RENDERER = Renderer()

#: ``jaxray.intersect`` / ``occluded`` called eagerly re-trace and re-compile their while-loop on
#: every call; jitted once here, calls with the same shapes (and bucketed accel capacities) share
#: one compiled program.
intersect = jax.jit(jaxray.intersect)
occluded = jax.jit(jaxray.occluded)


def float64_render(scene: Scene, *, spp: int, seed: int = 0) -> tuple[np.ndarray, int]:
    """The same scene in float64 (accel, scene arrays and integrator arithmetic) under
    ``jax.enable_x64``; vertices are the scene's float32 values moved to the same rebasing
    origin in float64, so only arithmetic differs. Raises whatever blocks the float64 path."""
    import jax.numpy as jnp

    from jaxray.scene.arrays import scene_arrays

    with jax.enable_x64(True):
        arrays, _ = scene_arrays(scene, dtype=jnp.float64)
        return Renderer().render(scene, spp=spp, seed=seed, arrays=arrays)


# ----------------------------------------------------------------------------- metrics


def rel_mse(image: np.ndarray, reference: np.ndarray) -> float:
    """``sum (x - y)^2 / sum y^2``: scale-free relative MSE (the figure the report thresholds)."""
    a = np.asarray(image, np.float64)
    b = np.asarray(reference, np.float64)
    return float(np.sum((a - b) ** 2) / max(np.sum(b * b), 1e-300))


def nonfinite_pixels(image: np.ndarray) -> int:
    return int(np.sum(~np.all(np.isfinite(image), axis=-1)))


# ----------------------------------------------------------------------------- scenes


def cornell(width: int = 16, max_depth: int = 4) -> Scene:
    s = with_resolution(jaxray.load_scene("cornell-box"), width)
    return with_integrator(s, max_depth=max_depth, rr_depth=max_depth, spp_per_pass=8)


def furnace(
    width: int = 16, albedo: float = 0.5, max_depth: int = 4, subdivisions: int = 2
) -> Scene:
    """Closed icosphere cavity (radius 1, faces inward), uniform emitter Le = 1 and albedo ``a``:
    every pixel's expectation is ``sum_{k < max_depth} a^k`` (any closed shape)."""
    v, f = shp.sphere(radius=1.0, subdivisions=subdivisions)
    f = f[:, ::-1].copy()
    to_world = np.eye(4)
    return Scene(
        shapes=(Shape("cavity", v, f, "wall", emission=(1.0, 1.0, 1.0)),),
        materials={"wall": Material(reflectance=(albedo,) * 3)},
        camera=Camera(
            to_world=to_world, fov=60.0, width=width, height=width, near_clip=1e-3, far_clip=10.0
        ),
        integrator=IntegratorSettings(max_depth=max_depth, rr_depth=max_depth, spp_per_pass=8),
        spp=8,
        source="<stress furnace>",
    ).validate()


def furnace_value(albedo: float = 0.5, max_depth: int = 4) -> float:
    return float(sum(albedo**k for k in range(max_depth)))


def closed_box_light_outside(width: int = 8, max_depth: int = 3) -> Scene:
    """Camera inside a closed cube [-1, 1]^3 (single-sheet walls, faces inward), a point light and
    an area light (facing the box) outside it: every pixel must be exactly 0."""
    v, f = shp.cube()
    f = f[:, ::-1].copy()  # inward
    lv, lf = shp.rectangle()
    lv = shp.transform_points(shp.compose([shp.scale(0.5), shp.translate((0, 0, -1.2))]), lv)
    return Scene(
        shapes=(
            Shape("box", v, f, "wall"),
            Shape("lamp", lv.astype(np.float32), lf, "wall", emission=(10.0, 10.0, 10.0)),
        ),
        materials={"wall": Material(reflectance=(0.8, 0.8, 0.8), two_sided=True)},
        camera=Camera(
            to_world=shp.lookat((0.1, 0.2, 0.3), (1.0, 0.9, 0.7), (0, 1, 0)),
            fov=90.0,
            width=width,
            height=width,
            near_clip=1e-3,
            far_clip=10.0,
        ),
        point_lights=(PointLight(position=(1.0 + 1e-2, 0.3, -0.2), intensity=(50.0,) * 3),),
        integrator=IntegratorSettings(max_depth=max_depth, rr_depth=max_depth, spp_per_pass=8),
        spp=8,
        source="<stress closed box>",
    ).validate()


#: Plane and light of :func:`lit_plane`.
PLANE_HALF = 1.0
PLANE_LIGHT_HEIGHT = 4.0
PLANE_ALBEDO = 0.5
PLANE_INTENSITY = 1.0


def lit_plane(
    width: int = 16,
    light=(0.0, 0.0, PLANE_LIGHT_HEIGHT),
    intensity=PLANE_INTENSITY,
    accel: str = "bvh",
) -> Scene:
    """Diffuse square z = 0 (half-size 1, front +z) lit head-on by a point light at height 4 and
    seen from above through an orthographic camera (``max_depth=2``: direct light only). Two
    triangles would get the brute-force structure under ``accel: auto``; the sweeps use the BVH
    (``test_translation.py::test_brute_force_grazing_acne_at_scale_1e4`` covers brute)."""
    v, f = shp.rectangle()
    cam = shp.lookat((0, 0, 6.0), (0, 0, 0), (0, 1, 0))
    return Scene(
        shapes=(Shape("plane", v * PLANE_HALF, f, "wall"),),
        materials={"wall": Material(reflectance=(PLANE_ALBEDO,) * 3)},
        camera=Camera(
            type="orthographic",
            to_world=cam,
            scale=0.9 * PLANE_HALF,
            width=width,
            height=width,
            near_clip=1e-3,
            far_clip=10.0,
        ),
        point_lights=(
            PointLight(position=tuple(map(float, light)), intensity=(float(intensity),) * 3),
        ),
        integrator=IntegratorSettings(max_depth=2, rr_depth=2, spp_per_pass=8),
        spp=8,
        accel=accel,
        source="<stress lit plane>",
    ).validate()


#: Grazing variant: light 10 units to the side at height 0.3 (elevation ~1.7 degrees).
GRAZING_LIGHT = (-10.0, 0.0, 0.3)
GRAZING_INTENSITY = 1000.0


def lit_plane_analytic(
    width: int = 16,
    samples: int = 16,
    light=(0.0, 0.0, PLANE_LIGHT_HEIGHT),
    intensity=PLANE_INTENSITY,
) -> np.ndarray:
    """Pixel means of ``albedo / pi * I * cos / r^2`` on :func:`lit_plane` (film positions on a
    ``samples``^2 grid per pixel; the function is smooth, so this is the reference to ~1e-3)."""
    half = 0.9 * PLANE_HALF
    g = (np.arange(samples) + 0.5) / samples
    f = (np.arange(width)[:, None] + g[None, :]).reshape(-1) / width  # film coordinate in [0, 1]
    # Camera at +z looking down -z, up +y: Mitsuba's camera +x (film column 0) is world -x.
    xw = (2.0 * f - 1.0) * half
    yw = (1.0 - 2.0 * f) * half
    X, Y = np.meshgrid(xw, yw)  # rows: film y, columns: film x
    lx, ly, h = light
    r2 = (X - lx) ** 2 + (Y - ly) ** 2 + h * h
    e = intensity * h / r2**1.5
    L = PLANE_ALBEDO / np.pi * e
    L = L.reshape(width, samples, width, samples).mean(axis=(1, 3))
    return np.repeat(L[:, :, None], 3, axis=2)


def pathological_lights(width: int = 8) -> Scene:
    """One scene holding every light pathology: a zero-area emissive triangle, a zero-area emissive
    needle, a point light exactly on a wall, a point light inside a (thick) wall, a point light on a
    triangle edge, all in a closed box. Rendered values must all be finite."""
    v, f = shp.cube()
    f = f[:, ::-1].copy()
    box = Shape("box", v * 2.0, f, "wall")
    inner_v, inner_f = shp.cube()
    block = Shape(
        "block", (inner_v * 0.3 + np.float32([0.5, -1.4, 0.5])).astype(np.float32), inner_f, "wall"
    )
    zero_v = np.float32(
        [[0, 1, 0], [0, 1, 0], [0, 1, 0], [0.2, 1.0, 0], [0.4, 1.0, 0], [0.6, 1, 0]]
    )
    zero_f = np.int32([[0, 1, 2], [3, 4, 5]])  # point triangle, collinear needle
    good_v = np.float32([[-1, 1.9, -1], [1, 1.9, -1], [0, 1.9, 1]])
    good_f = np.int32([[0, 2, 1]])  # faces down
    return Scene(
        shapes=(
            box,
            block,
            Shape("zero_light", zero_v, zero_f, "wall", emission=(5.0, 5.0, 5.0)),
            Shape("lamp", good_v, good_f, "wall", emission=(2.0, 2.0, 2.0)),
        ),
        materials={"wall": Material(reflectance=(0.7, 0.7, 0.7))},
        camera=Camera(
            to_world=shp.lookat((0, 0, -1.5), (0, -0.5, 0), (0, 1, 0)),
            fov=80.0,
            width=width,
            height=width,
            near_clip=1e-3,
            far_clip=10.0,
        ),
        point_lights=(
            PointLight(position=(0.0, -2.0, 0.0), intensity=(3.0,) * 3),  # on the floor
            PointLight(position=(0.5, -1.4, 0.5), intensity=(3.0,) * 3),  # inside the block
            PointLight(position=(2.0, 2.0, 0.0), intensity=(3.0,) * 3),  # on an edge of the box
            PointLight(position=(0.5 + 0.3, -1.4 + 0.3, 0.5 + 0.3), intensity=(3.0,) * 3),  # corner
        ),
        integrator=IntegratorSettings(max_depth=4, rr_depth=2, spp_per_pass=8),
        spp=8,
        source="<stress pathological lights>",
    ).validate()


def pathological_materials(width: int = 12, max_depth: int = 6) -> Scene:
    """Every material pathology in one closed box lit by an area light: a glass sphere (total
    internal reflection inside), a dielectric of IOR exactly 1 (eta = 1: no refraction, Fresnel
    0), rough dielectric and rough conductor spheres of roughness 1e-4 (near-delta microfacet
    lobes), a smooth conductor, a plane seen exactly edge-on (rays parallel to it) and a plane
    at ~0.6 degrees (Fresnel at cos -> 0), a zero-area and a needle triangle on the glass."""
    v, f = shp.cube()
    box = Shape("box", v * 2.0, f[:, ::-1].copy(), "wall")
    lv, lf = shp.rectangle()
    lamp_m = shp.compose([shp.scale(0.6), shp.rotate((1, 0, 0), 90), shp.translate((0, 1.95, 0))])
    lamp = Shape(
        "lamp",
        shp.transform_points(lamp_m, lv).astype(np.float32),
        lf,
        "wall",
        emission=(8.0, 8.0, 8.0),
    )
    spheres = []
    for i, (mat, c) in enumerate(
        [
            ("glass", (-1.0, -1.2, 0.5)),
            ("ior_one", (0.0, -1.2, 0.5)),
            ("rough_glass", (1.0, -1.2, 0.5)),
            ("rough_gold", (-0.5, -0.3, 1.0)),
            ("mirror_al", (0.6, -0.3, 1.0)),
        ]
    ):
        sv, sf = shp.sphere(center=c, radius=0.45, subdivisions=2)
        spheres.append(Shape(f"sphere{i}", sv.astype(np.float32), sf, mat))
    # edge-on plane: the camera looks along it (camera at y = 0.4, plane y = 0.4)
    ev = np.float32([[-1.5, 0.4, -1.0], [1.5, 0.4, -1.0], [1.5, 0.4, 1.8], [-1.5, 0.4, 1.8]])
    edge = Shape("edge_on", ev, np.int32([[0, 1, 2], [0, 2, 3]]), "rough_glass")
    gv = np.float32([[-1.5, 0.42, -1.0], [1.5, 0.42, -1.0], [1.5, 0.45, 1.8], [-1.5, 0.45, 1.8]])
    grazing = Shape("grazing", gv, np.int32([[0, 2, 1], [0, 3, 2]]), "glass")
    dv = np.float32(
        [[0, -1.2, 0.05], [0, -1.2, 0.05], [0, -1.2, 0.05], [-1, -1, 0], [0, -1, 0], [1, -1, 0]]
    )
    degenerate = Shape("degenerate", dv, np.int32([[0, 1, 2], [3, 4, 5]]), "glass")
    return Scene(
        shapes=(box, lamp, *spheres, edge, grazing, degenerate),
        materials={
            "wall": Material(reflectance=(0.7, 0.7, 0.7)),
            "glass": Material(type="dielectric", params=(("eta", 1.5),)),
            "ior_one": Material(type="dielectric", params=(("int_ior", 1.0), ("ext_ior", 1.0))),
            "rough_glass": Material(
                type="roughdielectric", params=(("alpha", 1e-4), ("eta", 1.33))
            ),
            "rough_gold": Material(
                type="roughconductor", params=(("alpha", 1e-4), ("material", "Au"))
            ),
            "mirror_al": Material(type="conductor", params=(("material", "Al"),)),
        },
        camera=Camera(
            to_world=shp.lookat((0, 0.4, -1.9), (0, 0.4, 0.0), (0, 1, 0)),
            fov=80.0,
            width=width,
            height=width,
            near_clip=1e-3,
            far_clip=10.0,
        ),
        integrator=IntegratorSettings(max_depth=max_depth, rr_depth=max_depth, spp_per_pass=8),
        spp=8,
        source="<stress pathological materials>",
    ).validate()


# ----------------------------------------------------------------------------- case registry


@dataclass(frozen=True)
class SceneCase:
    """A scene family rendered under translation/scale: ``check(image, nonfinite, ctx)`` returns
    a dict of measured numbers; ``ok(measure)`` says whether the invariant held."""

    name: str
    build: Callable[[], Scene]
    spp: int
    measure: Callable[[np.ndarray, np.ndarray | None], dict]
    ok: Callable[[dict], bool]
    description: str = ""


def _measure_vs_reference(img, ref):
    return {"rel_mse": rel_mse(img, ref) if ref is not None else 0.0, "mean": float(np.mean(img))}


def _measure_furnace(img, ref):
    target = furnace_value()
    return {
        "rel_err_mean": float(abs(np.mean(img) - target) / target),
        "max_abs_err": float(np.max(np.abs(img - target))),
        "mean": float(np.mean(img)),
        "target": target,
    }


def _measure_leak(img, ref):
    return {"leak_pixels": int(np.sum(np.any(img != 0, axis=-1))), "max": float(np.max(img))}


def _measure_acne(img, ref, **light):
    a = lit_plane_analytic(img.shape[1], **light)
    ratio = img[..., 0] / a[..., 0]
    return {
        "min_ratio": float(ratio.min()),
        "max_ratio": float(ratio.max()),
        "dark_pixels": int(np.sum(ratio < 0.9)),
    }


SCENE_CASES: dict[str, SceneCase] = {
    c.name: c
    for c in (
        SceneCase(
            "cornell",
            cornell,
            8,
            _measure_vs_reference,
            lambda m: m["rel_mse"] <= 1e-3,
            "built-in Cornell box (mm), 16x16, max_depth 4, vs the untransformed render",
        ),
        SceneCase(
            "furnace",
            furnace,
            8,
            _measure_furnace,
            lambda m: m["rel_err_mean"] <= 1e-2,
            "closed emissive sphere cavity: every pixel = sum a^k = 1.875",
        ),
        SceneCase(
            "closed_box",
            closed_box_light_outside,
            8,
            _measure_leak,
            lambda m: m["leak_pixels"] == 0,
            "camera inside a closed cube, point + area light outside: all black",
        ),
        SceneCase(
            "lit_plane",
            lit_plane,
            8,
            _measure_acne,
            lambda m: m["dark_pixels"] == 0 and m["min_ratio"] > 0.97,
            "point-lit diffuse plane vs analytic irradiance (acne = dark pixels)",
        ),
        SceneCase(
            "lit_plane_grazing",
            lambda: lit_plane(light=GRAZING_LIGHT, intensity=GRAZING_INTENSITY),
            8,
            lambda img, ref: _measure_acne(
                img, ref, light=GRAZING_LIGHT, intensity=GRAZING_INTENSITY
            ),
            lambda m: m["dark_pixels"] == 0 and m["min_ratio"] > 0.97,
            "the same plane lit at ~1.7 degrees elevation (acne-prone)",
        ),
    )
}

TRANSLATIONS = (0.0, 1e2, 1e3, 1e4, 1e5, 1e6)
SCALES = (1e-4, 1e-2, 1.0, 1e2, 1e4)


def _difference(img, reference) -> float:
    """Relative MSE vs the untransformed render; MSE where that render is black (closed box)."""
    if reference is None:
        return 0.0
    if not np.any(reference):
        return float(np.mean(np.asarray(img, np.float64) ** 2))
    return rel_mse(img, reference)


def run_scene_case(
    case: SceneCase,
    *,
    translate=0.0,
    scale=1.0,
    reference=None,
    seed=0,
    origin="bounds",
    renderer: Renderer = RENDERER,
) -> dict:
    """Render ``case`` transformed; ``origin``: ``scene_arrays``'s rebasing origin (None: raw)."""
    scene = transform_scene(case.build(), translate=translate, scale=scale)
    img, bad = renderer.render(scene, spp=case.spp, seed=seed, origin=origin)
    m = case.measure(img, reference)
    m.update(
        rel_mse_vs_untransformed=_difference(img, reference),
        translate=translate,
        scale=scale,
        nonfinite_samples=bad,
        nonfinite_pixels=nonfinite_pixels(img),
    )
    m["ok"] = bool(case.ok(m)) and m["nonfinite_pixels"] == 0 and bad == 0
    return m | {"_image": img}


# ----------------------------------------------------------------------------- far-apart parts

#: ``scene_arrays`` origins the far-apart cases are rendered with (report column -> argument).
ORIGINS = {"raw": None, "bounds": "bounds", "camera": "camera"}
FAR_DISTANCES = (1e2, 1e3, 1e4, 1e5, 1e6)


def far_apart_box(distance: float) -> Scene:
    """Two parts ``distance * sqrt(3)`` apart: :func:`closed_box_light_outside` (camera inside a
    closed half-size-1 box, lights outside: every pixel 0) moved to ``distance * (1, 1, 1)``, and
    a second object (a diffuse cube of half-size 1) left at the world origin. The bounds centre
    is half-way, so rebasing on it leaves the box ``distance / 2`` out; rebasing on the camera
    puts the box at the origin."""
    box = transform_scene(closed_box_light_outside(), translate=distance)
    v, f = shp.cube()
    return box.replace(shapes=(*box.shapes, Shape("far_cube", v.astype(np.float64), f, "wall")))


def far_lamp(distance: float, width: int = 8) -> Scene:
    """A light far from what it lights: :func:`lit_plane`'s plane and orthographic view, whose
    only light is a point light at height ``distance`` enclosed in a closed housing (half-size-1
    cube, two-sided diffuse walls, outside the view). Every pixel must be 0 (the intensity,
    ``distance**2``, would light the plane to radiance 0.5 / pi). Precision at the housing does
    not decide this: a shadow ray ends ``SHADOW_EPSILON`` of its length short of the light, and
    beyond ``distance ~ 1 / SHADOW_EPSILON`` (~1.1e3) it ends inside the housing."""
    d = float(distance)
    scene = lit_plane(width)
    hv, hf = shp.cube()
    housing = Shape("housing", hv.astype(np.float64) + np.array([0.0, 0.0, d]), hf, "housing")
    return scene.replace(
        shapes=(*scene.shapes, housing),
        materials={**scene.materials, "housing": Material(reflectance=(0.5,) * 3, two_sided=True)},
        point_lights=(PointLight(position=(0.0, 0.0, d), intensity=(d * d,) * 3),),
    )


@dataclass(frozen=True)
class FarCase:
    """A scene of two parts ``distance`` apart that must render black (``leak_pixels`` 0)."""

    name: str
    build: Callable[[float], Scene]
    spp: int
    description: str = ""


FAR_CASES: dict[str, FarCase] = {
    c.name: c
    for c in (
        FarCase(
            "far_apart_box",
            far_apart_box,
            8,
            "closed box with the camera inside, a second cube distance * sqrt(3) away",
        ),
        FarCase(
            "far_lamp",
            far_lamp,
            8,
            "plane near the camera, its point light in a closed housing distance away",
        ),
    )
}


def run_far_case(
    case: FarCase, distance: float, origin, *, seed: int = 0, renderer: Renderer = RENDERER
) -> dict:
    img, bad = renderer.render(case.build(distance), spp=case.spp, seed=seed, origin=origin)
    m = _measure_leak(img, None)
    m.update(distance=distance, nonfinite_samples=bad, nonfinite_pixels=nonfinite_pixels(img))
    m["ok"] = m["leak_pixels"] == 0 and m["nonfinite_pixels"] == 0 and bad == 0
    return m


# ----------------------------------------------------------------------------- float64 oracles


def ray_triangle_f64(o, d, v0, v1, v2):
    """Float64 numpy Möller–Trumbore for broadcast batches. Returns (t, b1, b2, det) with t = inf
    where the line misses or t <= 0; ``b1, b2`` the barycentrics of v1, v2 (unclipped)."""
    o, d, v0, v1, v2 = (np.asarray(x, np.float64) for x in (o, d, v0, v1, v2))
    e1, e2 = v1 - v0, v2 - v0
    pv = np.cross(d, e2)
    det = np.sum(e1 * pv, axis=-1)
    with np.errstate(all="ignore"):
        inv = 1.0 / det
        tv = o - v0
        b1 = np.sum(tv * pv, axis=-1) * inv
        qv = np.cross(tv, e1)
        b2 = np.sum(d * qv, axis=-1) * inv
        t = np.sum(e2 * qv, axis=-1) * inv
    inside = (det != 0) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
    return np.where(inside, t, np.inf), b1, b2, det


def ray_box_f64(o, d, lo, hi):
    """Float64 slab test on ``[0, inf)``: (hit, t_entry). Zero direction components handled
    exactly (the slab is then either everything or nothing)."""
    o, d, lo, hi = (np.asarray(x, np.float64) for x in (o, d, lo, hi))
    with np.errstate(all="ignore"):
        t0 = (lo - o) / d
        t1 = (hi - o) / d
    zero = d == 0
    inside = (o >= lo) & (o <= hi)
    tn_c = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
    tf_c = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
    tn = np.maximum(np.max(tn_c, axis=-1), 0.0)
    tf = np.min(tf_c, axis=-1)
    return tn <= tf, tn


@dataclass
class RayCase:
    """Triangles + rays + what must hold. ``expect_hit``: (R,) True/False/None (None: either).
    ``oracle64``: compare prims with the float64 brute-force oracle on rays marked decisive."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    tmax: np.ndarray | float | None = None
    expect_hit: list | None = None
    decisive: np.ndarray | None = None  # rays whose float64 answer f32 must reproduce
    notes: str = ""
    extra: dict = field(default_factory=dict)
