"""Path tracing over non-diffuse BSDFs: exact furnaces for delta lobes, kind tables, features."""

import dataclasses

import numpy as np
import pytest
import trimesh

import jaxray
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import Material, Shape

from .helpers import sphere_cavity


def _with_inner_object(scene, material: Material, kind="sphere", size=0.3, center=(0.0, 0.0, 0.6)):
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=size)
    else:  # a cube turned off the axes
        mesh = trimesh.creation.box(extents=(size, size, size))
        mesh.apply_transform(trimesh.transformations.euler_matrix(0.4, 0.7, 0.1))
    inner = Shape(
        name="inner",
        vertices=np.asarray(mesh.vertices + np.asarray(center), np.float32),
        faces=np.asarray(mesh.faces, np.int32),
        material="inner",
    )
    return scene.replace(
        shapes=scene.shapes + (inner,), materials={**scene.materials, "inner": material}
    ).validate()


@pytest.mark.parametrize(
    "material, kind",
    [
        (Material("mirror", reflectance=(1.0, 1.0, 1.0)), "sphere"),
        (Material("dielectric", params=(("eta", 1.5),)), "cube"),
        # a cube, as the glass: the same scene structure, so the two share one compiled program
        (Material("dielectric", params=(("eta", 1.0),)), "cube"),
    ],
    ids=["mirror", "glass", "index-matched"],
)
def test_lossless_delta_object_in_furnace_is_invisible(material, kind):
    """In a uniformly emitting black cavity a lossless mirror or dielectric leaves the radiance
    field uniform: every pixel sees exactly Le (radiance scaling by eta^2 cancels on exit).

    Glass is a cube: inside a tessellated sphere, rays refracted at the silhouette meet facets
    near the critical angle and circle by total internal reflection for more segments than any
    max depth (measured: mean 0.989 at depth 24, 0.997 at 96); a cube's paths are short."""
    base = sphere_cavity(albedo=0.0, emission=1.0, max_depth=24, rr_depth=100, width=24, height=24)
    scene = _with_inner_object(base, material, kind)
    result = jaxray.render(scene, spp=16, progress=False)
    assert result.stats["nonfinite_samples"] == 0
    img = result.image
    assert np.isfinite(img).all()
    np.testing.assert_allclose(img.mean(), 1.0, rtol=2e-3)
    # A few paths are cut by max_depth: in the cube, a ray whose direction meets one face pair
    # just under the critical angle (cos 0.746 vs 0.745) leaves with probability 0.24 per hit
    # (traced: 24 segments, all inside). Measured: 4 of 9216 samples.
    assert np.mean(np.abs(img - 1.0) > 0.05) < 0.02


def test_absorbing_glass_is_darker_and_finite():
    # 24x24 as the furnace test above: the glass cube's compiled program is reused
    base = sphere_cavity(albedo=0.0, emission=1.0, max_depth=24, rr_depth=100, width=24, height=24)
    glass = Material("dielectric", params=(("eta", 1.5), ("specular_transmittance", (0.5, 0.5, 0.5))))
    img = jaxray.render(_with_inner_object(base, glass, "cube"), spp=16, progress=False).image
    assert np.isfinite(img).all()
    assert img.min() < 0.9 and img.max() <= 1.0 + 1e-3


def test_one_kind_compiles_one_table_and_mixed_scenes_one_per_kind():
    scene = jaxray.load_scene("cornell-box")
    arrays, stats = scene_arrays(scene)
    assert len(arrays.bsdf_tables) == 1 and stats["bsdf_kinds"] == ["Diffuse"]
    gold = Material("roughconductor", params=(("alpha", 0.2), ("material", "Au")))
    glass = Material("dielectric", params=(("eta", 1.5),))
    mixed = scene.replace(materials={**scene.materials, "box": gold, "white": glass})
    arrays, stats = scene_arrays(mixed)
    assert sorted(stats["bsdf_kinds"]) == ["Diffuse", "RoughConductor", "SmoothDielectric"]
    assert mixed.features.has_specular and mixed.features.has_transmission
    assert not scene.features.has_specular


def test_mixed_materials_cornell_box_is_finite():
    scene = jaxray.load_scene("cornell-box")
    gold = Material("roughconductor", params=(("alpha", 0.05), ("material", "Au")))
    glass = Material("dielectric", params=(("eta", 1.5),))
    scene = scene.replace(
        materials={**scene.materials, "box": gold, "red": glass},
        camera=dataclasses.replace(scene.camera, width=20, height=20),
    )
    result = jaxray.render(scene, spp=8, progress=False)
    assert result.stats["nonfinite_samples"] == 0
    assert np.isfinite(result.image).all() and result.image.mean() > 0
