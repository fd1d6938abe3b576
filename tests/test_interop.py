"""Export to Mitsuba 3 (``jaxray.interop.to_mitsuba``): the exported measured Cornell box renders
like Mitsuba's own load of ``cbox-rgb.xml`` (same seed), the built-in ``cornell-box`` likewise, the
camera conventions agree with jaxray's own renders, and whatever cannot be exported is listed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jaxray
from jaxray import data as jdata
from jaxray.scene import shapes as shp
from jaxray.scene.description import (
    Camera,
    IntegratorSettings,
    Material,
    PointLight,
    Scene,
    Shape,
)

mi = pytest.importorskip("mitsuba", reason="mitsuba not installed (pip install -e '.[peers]')")
pytestmark = pytest.mark.mitsuba

from jaxray.interop import to_mitsuba

RES, SPP = 16, 64


@pytest.fixture(autouse=True, scope="module")
def _variant():
    mi.set_variant("scalar_rgb")


def _render(d: dict, spp: int = SPP, seed: int = 1) -> np.ndarray:
    return np.asarray(mi.render(mi.load_dict(d), spp=spp, seed=seed))[..., :3]


def _small(scene: Scene, w: int = RES, h: int = RES) -> Scene:
    return scene.replace(camera=dataclasses.replace(scene.camera, width=w, height=h))


@pytest.fixture(scope="module")
def cbox_xml():
    return jdata.require_data("cornell", "mitsuba3_cbox", "cbox-rgb.xml")


@pytest.fixture(scope="module")
def mitsuba_own(cbox_xml) -> np.ndarray:
    mi.set_variant("scalar_rgb")
    return np.asarray(mi.render(mi.load_file(str(cbox_xml), res=RES), spp=SPP, seed=1))[..., :3]


def _assert_same_render(ours: np.ndarray, theirs: np.ndarray) -> None:
    assert ours.shape == theirs.shape
    # Same seed and the same scene: most pixels follow the same paths (Mitsuba merges the XML's
    # meshes and composes transforms in float32, so a few paths diverge).
    np.testing.assert_allclose(ours.mean((0, 1)), theirs.mean((0, 1)), rtol=0.01)
    diff = np.abs(ours - theirs).max(-1)
    assert np.median(diff) < 1e-3 * theirs.max(), np.median(diff)
    assert np.quantile(diff, 0.9) < 1e-2 * theirs.max()


@pytest.mark.data
def test_imported_cbox_exports_to_the_same_image(cbox_xml, mitsuba_own):
    d, unsupported = to_mitsuba(_small(jaxray.load_scene(cbox_xml)))
    assert unsupported == []
    _assert_same_render(_render(d), mitsuba_own)


@pytest.mark.data
def test_builtin_cornell_box_exports_to_the_same_image(mitsuba_own):
    d, unsupported = to_mitsuba(_small(jaxray.load_scene("cornell-box")))
    assert unsupported == []
    _assert_same_render(_render(d), mitsuba_own)


def test_builtin_cornell_box_dict():
    scene = jaxray.load_scene("cornell-box")
    d, unsupported = to_mitsuba(scene)
    assert unsupported == []
    c = scene.camera
    s = d["sensor"]
    assert (s["type"], s["fov"], s["fov_axis"]) == ("perspective", c.fov, c.fov_axis)
    assert (s["near_clip"], s["far_clip"]) == (c.near_clip, c.far_clip)
    np.testing.assert_allclose(np.asarray(s["to_world"].matrix), c.to_world, rtol=1e-6, atol=1e-4)
    assert s["film"] == {"type": "hdrfilm", "width": c.width, "height": c.height,
                         "pixel_format": "rgb", "rfilter": {"type": "box"}}  # fmt: skip
    assert s["sampler"] == {"type": "independent", "sample_count": scene.spp}
    assert d["integrator"] == {"type": "path", "max_depth": scene.integrator.max_depth,
                               "rr_depth": scene.integrator.rr_depth}  # fmt: skip
    meshes = {k: v for k, v in d.items() if isinstance(v, mi.Mesh)}
    assert len(meshes) == len(scene.shapes)
    for shape in scene.shapes:
        mesh = meshes[shape.name]
        assert (mesh.vertex_count(), mesh.face_count()) == shape.vertices.shape[
            :1
        ] + shape.faces.shape[:1]
        params = mi.traverse(mesh)
        np.testing.assert_array_equal(np.asarray(params["faces"]).reshape(-1, 3), shape.faces)
        np.testing.assert_array_equal(
            np.asarray(params["vertex_positions"]).reshape(-1, 3), shape.vertices
        )
        assert (mesh.emitter() is not None) == (shape.emission is not None)
        refl = np.asarray(params["bsdf.reflectance.value"])
        np.testing.assert_allclose(refl, scene.materials[shape.material].reflectance, rtol=1e-6)


def _lamp_scene(camera: Camera, *, two_sided: bool = False, point: bool = False) -> Scene:
    """A lit quad off the image centre (upper left of the view) in front of a grey backdrop."""
    lamp = Shape("lamp", np.array([[0.3, 0.2, 0], [0.9, 0.2, 0], [0.9, 0.6, 0], [0.3, 0.6, 0]], np.float32),
                 np.array([[0, 2, 1], [0, 3, 2]], np.int32), "grey", emission=(4.0, 2.0, 1.0))  # fmt: skip
    back = Shape("back", np.array([[-3, -3, 1], [3, -3, 1], [3, 3, 1], [-3, 3, 1]], np.float32),
                 np.array([[0, 2, 1], [0, 3, 2]], np.int32), "grey")  # fmt: skip
    return Scene(
        shapes=(lamp, back),
        materials={"grey": Material(reflectance=(0.6, 0.5, 0.4), two_sided=two_sided)},
        camera=camera,
        point_lights=(PointLight((0.0, 0.0, -0.5), (0.3, 0.3, 0.3)),) if point else (),
        integrator=IntegratorSettings(max_depth=3, spp_per_pass=16),
        spp=64,
    ).validate()


CAMERAS = {
    "perspective-smaller": {"fov": 50.0, "fov_axis": "smaller"},
    "perspective-x": {"fov": 35.0, "fov_axis": "x"},
    "perspective-diagonal": {"fov": 60.0, "fov_axis": "diagonal"},
    "orthographic": {"type": "orthographic", "scale": 0.8},
}


@pytest.mark.parametrize("kind", sorted(CAMERAS))
@pytest.mark.parametrize("size", [(24, 16), (10, 18)])
def test_camera_rays_agree_with_jaxray(kind, size):
    """Non-square films: the rays of jaxray's camera and of Mitsuba's exported sensor through the
    same film positions coincide (no mirroring, same fov axis, same orthographic extent)."""
    import jax

    from jaxray.camera.generate import generate_ray
    from jaxray.scene.arrays import camera_arrays

    w, h = size
    to_world = shp.lookat([0.5, 1.0, -2.0], [0.0, 0.2, 0.0], [0.1, 1.0, 0.0])
    cam = Camera(
        to_world=to_world, width=w, height=h, near_clip=0.5, far_clip=50.0, **CAMERAS[kind]
    )
    d, unsupported = to_mitsuba(_lamp_scene(cam))
    assert unsupported == []
    sensor = mi.load_dict(d["sensor"])
    film = np.array([[0.5, 0.5], [w - 0.5, 0.5], [0.25, h - 1.0], [w / 2, h / 2], [3.7, 2.2]])
    o, dirs, _ = jax.vmap(generate_ray, (None, 0))(camera_arrays(cam), film)
    for k, (fx, fy) in enumerate(film):
        ray, _ = sensor.sample_ray(
            0.0, 0.5, mi.ScalarPoint2f(fx / w, fy / h), mi.ScalarPoint2f(0.5, 0.5)
        )
        np.testing.assert_allclose(np.asarray(ray.d), dirs[k], atol=1e-5)
        np.testing.assert_allclose(np.asarray(ray.o), o[k], atol=1e-4)


def test_two_sided_and_point_lights_exported():
    cam = Camera(to_world=np.eye(4), width=4, height=4)
    d, unsupported = to_mitsuba(_lamp_scene(cam, two_sided=True, point=True))
    assert unsupported == []
    bsdf = d["lamp"].bsdf()
    assert "TwoSided" in type(bsdf).__name__ or "twosided" in str(bsdf).lower()
    (light,) = [v for v in d.values() if isinstance(v, dict) and v.get("type") == "point"]
    assert light == {"type": "point", "position": [0.0, 0.0, -0.5],
                     "intensity": {"type": "rgb", "value": [0.3, 0.3, 0.3]}}  # fmt: skip
    mi.load_dict(d)


def test_unsupported_parts_are_listed_not_dropped():
    @dataclasses.dataclass(frozen=True)
    class RoughMaterial(Material):  # a field the exporter does not know about
        roughness: float = 0.0

    cam = Camera(to_world=np.eye(4), width=4, height=4)
    scene = _lamp_scene(cam)
    scene = scene.replace(
        materials={"grey": RoughMaterial(type="phong", roughness=0.3)},
        integrator=dataclasses.replace(scene.integrator, type="photon"),
        camera=dataclasses.replace(cam, type="fisheye"),
    )
    d, unsupported = to_mitsuba(scene)
    text = "\n".join(unsupported)
    assert "materials['grey']" in text
    assert "materials['grey']: type 'phong'" in text
    assert "materials['grey'].roughness = 0.3" in text
    assert "integrator.type 'photon'" in text
    assert "camera.type 'fisheye'" in text
    assert len(unsupported) == 4
    mi.load_dict(d)  # still a loadable scene (placeholders), never silently partial
    # a default-valued unknown field is not noise
    plain = _lamp_scene(cam).replace(materials={"grey": RoughMaterial()})
    assert to_mitsuba(plain)[1] == []


def test_names_become_unique_mitsuba_ids():
    cam = Camera(to_world=np.eye(4), width=4, height=4)
    scene = _lamp_scene(cam)
    a, b = scene.shapes
    scene = scene.replace(
        shapes=(dataclasses.replace(a, name="lamp.1/x"), dataclasses.replace(b, name="lamp_1_x"))
    )
    d, _ = to_mitsuba(scene)
    assert {"lamp_1_x", "lamp_1_x_1"} <= set(d)
    assert len(mi.load_dict(d).shapes()) == 2


def test_diffuse_parameters_from_params_are_used():
    cam = Camera(to_world=np.eye(4), width=4, height=4)
    mat = Material("diffuse", params=(("reflectance", (0.2, 0.3, 0.4)), ("two_sided", True)))
    d, unsupported = to_mitsuba(_lamp_scene(cam).replace(materials={"grey": mat}))
    assert unsupported == []
    params = mi.traverse(d["back"])
    np.testing.assert_allclose(np.asarray(params["bsdf.brdf_0.reflectance.value"]), [0.2, 0.3, 0.4])
    oren = Material("oren_nayar", params=(("sigma", 0.3),))
    _, unsupported = to_mitsuba(_lamp_scene(cam).replace(materials={"grey": oren}))
    assert unsupported == [
        "materials['grey']: type 'oren_nayar' has no Mitsuba equivalent; exported as diffuse 0.5"
    ]


def test_exported_specular_materials_render_like_jaxray():
    mi.set_variant("scalar_rgb")
    scene = jaxray.load_scene("cornell-box")
    gold = Material("roughconductor", params=(("alpha", 0.15), ("distribution", "ggx"),
                                              ("material", "Au")))
    glass = Material("dielectric", params=(("eta", 1.5),))
    mirror = Material("mirror", reflectance=(0.9, 0.9, 0.9))
    scene = scene.replace(
        materials={**scene.materials, "box": gold, "red": glass, "green": mirror},
        camera=dataclasses.replace(scene.camera, width=24, height=24),
    )
    d, unsupported = to_mitsuba(scene)
    assert unsupported == []
    ref = np.asarray(mi.render(mi.load_dict(d), spp=2048, seed=1))[..., :3]
    ours = jaxray.render(scene, spp=512, seed=2, progress=False).image
    np.testing.assert_allclose(ours.mean((0, 1)), ref.mean((0, 1)), rtol=0.02)
    oren = scene.replace(materials={**scene.materials, "white": Material("oren_nayar")})
    _, unsupported = to_mitsuba(oren)
    assert any("oren_nayar" in u for u in unsupported)
