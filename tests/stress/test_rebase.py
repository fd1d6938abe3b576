"""World-origin rebasing (``scene_arrays(..., origin="bounds")``, the default): positions are made
relative to the centre of the scene's bounds in float64 before the float32 cast, so a scene moved
by T renders as the unmoved one. The raw world-coordinate sweep (what rebasing switches off) is
``test_translation.py``; the far-apart cases are what rebasing cannot fix."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxray
from jaxray.integrators.raycast import aov_buffers
from jaxray.scene.arrays import rebase_origin, scene_arrays

from . import (
    FAR_CASES,
    RENDERER,
    SCALES,
    SCENE_CASES,
    closed_box_light_outside,
    cornell,
    furnace,
    run_far_case,
    run_scene_case,
    transform_scene,
)

TRANSLATIONS = (1e2, 1e4, 1e5, 1e6)
PARAMS = [(c, "translate", t) for c in SCENE_CASES for t in TRANSLATIONS] + [
    (c, "scale", s) for c in SCENE_CASES for s in SCALES if s != 1.0
]


@pytest.fixture(scope="module")
def references():
    return {}


def _reference(references, name):
    if name not in references:
        references[name] = run_scene_case(SCENE_CASES[name])
    return references[name]


def _leaves_but_origin(arrays):
    """Every leaf of the arrays but ``origin`` (the only one a translation may change)."""
    return jax.tree_util.tree_leaves(eqx.tree_at(lambda a: a.origin, arrays, jnp.zeros(3)))


@pytest.mark.parametrize("build", [cornell, furnace, closed_box_light_outside])
@pytest.mark.parametrize("t", [1e5, 1e6])
def test_translated_arrays_are_bit_identical(build, t):
    """Every device array of the scene moved by ``t * (1, 1, 1)`` (vertices, normals, areas,
    camera, lights, the accel's nodes) is bit-identical to the unmoved scene's; only ``origin``
    differs, by the translation. So every integrator renders the same image."""
    scene = build()
    a = RENDERER.arrays(scene)
    b = RENDERER.arrays(transform_scene(scene, translate=t))
    for x, y in zip(_leaves_but_origin(a), _leaves_but_origin(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_allclose(np.asarray(b.origin) - np.asarray(a.origin), t, rtol=1e-6)


@pytest.mark.parametrize("name,what,value", PARAMS, ids=[f"{c}-{w}-{v:g}" for c, w, v in PARAMS])
def test_rebased_case_holds(references, name, what, value):
    """Every scene case, translated up to 1e6 or scaled, rebased: the case's invariant holds (0
    leaking pixels, furnace within 1 %, no acne); translated renders equal the untranslated one
    (measured bit-identical), scaled ones match it to float32 rounding. (The furnace scaled by
    1e-4 holds since spawn offsets scale with the hit triangle, ``offset_origin``'s ``extent``:
    the absolute floor 1/65536 was 15 % of its radius and gained +2.1 %.)"""
    ref = _reference(references, name)
    assert ref["ok"], {k: v for k, v in ref.items() if k != "_image"}
    m = run_scene_case(SCENE_CASES[name], reference=ref["_image"], **{what: value})
    assert m["nonfinite_pixels"] == 0 and m["nonfinite_samples"] == 0
    assert m["ok"], {k: v for k, v in m.items() if k != "_image"}
    bound = 1e-12 if what == "translate" else 1e-4
    assert m["rel_mse_vs_untransformed"] <= bound, m["rel_mse_vs_untransformed"]


def test_rebased_positions_and_origins():
    """``tri_p``, the camera and point lights are the world positions minus the origin, rounded
    once; ``origin`` options: bounds centre, camera position, an explicit point, None."""
    scene = transform_scene(closed_box_light_outside(), translate=3e5)
    v = np.concatenate([np.asarray(s.vertices, np.float64) for s in scene.shapes])
    _, f = scene.triangles()
    centre = 0.5 * (v.min(0) + v.max(0))
    eye = np.asarray(scene.camera.to_world)[:3, 3]
    np.testing.assert_array_equal(rebase_origin(scene), centre)
    np.testing.assert_array_equal(rebase_origin(scene, "camera"), eye)
    np.testing.assert_array_equal(rebase_origin(scene, (1, 2, 3)), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(rebase_origin(scene, None), np.zeros(3))
    for origin, o in (("bounds", centre), ("camera", eye), (None, np.zeros(3))):
        arrays, stats = scene_arrays(scene, origin=origin)
        assert stats["origin"] == tuple(o)
        np.testing.assert_array_equal(np.asarray(arrays.tri_p), (v - o).astype(np.float32)[f])
        np.testing.assert_array_equal(
            np.asarray(arrays.camera.to_world)[:3, 3], (eye - o).astype(np.float32)
        )
        light = np.asarray(scene.point_lights[0].position)
        np.testing.assert_array_equal(
            np.asarray(arrays.point_position)[0], (light - o).astype(np.float32)
        )
        np.testing.assert_array_equal(np.asarray(arrays.origin), o.astype(np.float32))


def test_bad_origin_and_built_accel_are_refused():
    scene = closed_box_light_outside()
    with pytest.raises(ValueError, match="origin is 'centre'; expected 'bounds', 'camera'"):
        scene_arrays(scene, origin="centre")
    with pytest.raises(ValueError, match="finite point"):
        scene_arrays(scene, origin=(0.0, np.nan, 0.0))
    v, f = scene.triangles()
    acc = jaxray.build_accel(v, f)
    with pytest.raises(ValueError, match="built accel and origin='bounds'; pass a builder"):
        scene_arrays(scene, accel=acc)
    arrays, _ = scene_arrays(scene, accel=acc, origin=None)  # world coordinates: consistent
    assert arrays.accel is acc


def test_aov_positions_are_world_coordinates():
    """``aov_buffers(...).position`` adds the origin back: the Cornell box moved by 1e5 reports
    the unmoved positions plus 1e5 (to the float32 spacing at 1e5, 0.0078), and hits the same
    faces."""
    scene = cornell()
    a = aov_buffers(scene)
    b = aov_buffers(transform_scene(scene, translate=1e5))
    np.testing.assert_array_equal(np.asarray(a.prim), np.asarray(b.prim))
    hit = np.asarray(a.prim) >= 0
    pa, pb = np.asarray(a.position, np.float64), np.asarray(b.position, np.float64)
    np.testing.assert_allclose(pb[hit] - 1e5, pa[hit], atol=2 * np.spacing(np.float32(1.1e5)))
    np.testing.assert_array_equal(np.asarray(a.depth), np.asarray(b.depth))


@pytest.mark.parametrize("d", [1e4, 1e6])
def test_far_apart_box_is_closed_rebased_on_the_camera(d):
    """A closed box (camera inside) ``d`` from a second object: rebased on the camera, the box
    is at the origin and stays closed."""
    m = run_far_case(FAR_CASES["far_apart_box"], d, "camera")
    assert m["ok"], m


@pytest.mark.xfail(
    strict=True,
    reason=(
        "LIMIT of rebasing on the bounds centre: it lies half-way between the two parts, so the "
        "closed box stays 5e5 from the arrays' origin and leaks (measured 64 of 64 pixels at "
        "1e6, 1 at 1e5; raw world coordinates the same); origin='camera' fixes this view"
    ),
)
def test_far_apart_box_rebased_on_the_bounds_at_1e6():
    m = run_far_case(FAR_CASES["far_apart_box"], 1e6, "bounds")
    assert m["ok"], m


def test_far_lamp_housing_blocks_light_at_1e4():
    """A closed housing 1 unit around a point light 1e4 from the lit plane: no light escapes
    (shadow rays to a point light end at the light, not SHADOW_EPSILON of the segment short)."""
    m = run_far_case(FAR_CASES["far_lamp"], 1e4, "bounds")
    assert m["ok"], m
