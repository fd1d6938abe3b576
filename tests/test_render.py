"""End-to-end properties of the path tracer: analytic furnaces, determinism, device independence."""

import dataclasses

import numpy as np
import pytest

import jaxray
from jaxray.metrics import mse

from .helpers import sphere_cavity

#: The furnace's settings (rr_depth beyond max_depth: no roulette noise). One max_depth for every
#: albedo: max_depth is static, so the three cases (and the seed test below) share one compiled
#: pass (they had depths 6, 3 and 4: three compiles). Depth 6 still pins the bounce count beyond
#: the 1 % tolerance: depth 5 would move the albedo-0.5 mean by -1.6 %, depth 5 / 7 the
#: albedo-0.8 one by -8.9 % / +7.1 %.
FURNACE = {"max_depth": 6, "rr_depth": 100}


@pytest.mark.parametrize("albedo", [0.5, 0.8, 0.0])
def test_emissive_furnace(albedo):
    """Uniformly emitting diffuse cavity (rr_depth beyond max_depth: no roulette noise)."""
    max_depth = FURNACE["max_depth"]
    scene = sphere_cavity(albedo=albedo, **FURNACE)
    result = jaxray.render(scene, spp=16, progress=False)
    expected = sum(albedo**k for k in range(max_depth))
    img = result.image
    assert np.isfinite(img).all()
    # Polygonal cavity, still a closed furnace: the answer is exact, noise is the only error.
    assert abs(img.mean() - expected) < 0.01 * expected
    assert np.abs(img - expected).max() < 0.15 * expected
    assert result.stats["nonfinite_samples"] == 0


def test_emissive_furnace_with_russian_roulette_is_unbiased():
    scene = sphere_cavity(albedo=0.7, max_depth=12, rr_depth=2)
    img = jaxray.render(scene, spp=64, progress=False).image
    expected = sum(0.7**k for k in range(12))
    assert abs(img.mean() - expected) < 0.02 * expected


def test_point_light_in_sphere():
    """Point light at the centre of a non-emitting diffuse sphere: the direct term is
    rho I / (pi R^2) on a true sphere; interreflection multiplies it by sum rho^k (uniform
    irradiance property of the sphere). The icosphere is within 1% of the sphere at this level."""
    rho, intensity, depth = 0.5, 2.0, 5
    scene = sphere_cavity(
        albedo=rho,
        emission=None,
        point_intensity=intensity,
        max_depth=depth,
        rr_depth=100,
        subdivisions=4,
    )
    img = jaxray.render(scene, spp=32, progress=False).image
    expected = rho * intensity / np.pi * sum(rho**k for k in range(depth - 1))
    assert abs(img.mean() - expected) < 0.03 * expected


def test_same_seed_same_image_other_seed_other_image():
    scene = sphere_cavity(albedo=0.6, **FURNACE)  # the furnace's compiled pass
    a = jaxray.render(scene, spp=8, seed=1, progress=False).image
    b = jaxray.render(scene, spp=8, seed=1, progress=False).image
    c = jaxray.render(scene, spp=8, seed=2, progress=False).image
    np.testing.assert_array_equal(a, b)
    assert mse(a, c) > 0


def _small_cbox(accel):
    """12x10 Cornell box, depth 6, roulette from depth 2: the device-count and lane-pool tests'
    scene (its one-device default render is one compiled pass for both)."""
    scene = jaxray.load_scene("cornell-box")
    return scene.replace(
        camera=dataclasses.replace(scene.camera, width=12, height=10),
        accel=accel,
        integrator=dataclasses.replace(scene.integrator, max_depth=6, rr_depth=2),
    )


def test_image_independent_of_device_count():
    import jax

    if len(jax.devices()) < 2:
        pytest.skip("needs 2 host devices (jaxray sets them up unless JAXRAY_HOST_DEVICES=1)")
    scene = _small_cbox("bvh")
    one = jaxray.render(scene, spp=4, spp_per_pass=4, num_devices=1, progress=False)
    two = jaxray.render(scene, spp=4, spp_per_pass=4, num_devices=2, progress=False)
    assert one.stats["devices"] == 1 and two.stats["devices"] == 2
    assert np.isfinite(one.image).all() and one.image.mean() > 0
    np.testing.assert_allclose(one.image, two.image, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("accel", ["brute", "bvh"])
def test_image_independent_of_lane_pool(accel):
    """Path regeneration: a lane whose path ended takes the next sample. Counter-based random
    numbers per (sample, segment) make the image independent of the pool size, so a pool of 7
    lanes (thousands of refills, at every depth; roulette from depth 2 ends paths early) gives
    the image of every sample in flight at once, bit for bit. With the BVH the two pools also
    run traversal with different leaf-test slot counts (``PATH_LEAF_FRACTION`` of the pool: 120
    and 1): the schedule changes, the hits and the image do not."""
    from jaxray.integrators import path
    from jaxray.render import make_integrator
    from jaxray.scene.arrays import scene_arrays

    scene = _small_cbox(accel)
    n = 12 * 10 * 4
    arrays, _ = scene_arrays(scene)
    # The default pool (lanes None) holds every sample at this size: it is the full pool, so
    # one program serves as the reference (a lanes=480 render compiled the same schedule again).
    assert path._pool_size(make_integrator(scene), arrays, n) == n

    def image(lanes):
        s = scene.replace(
            integrator=dataclasses.replace(scene.integrator, params=(("lanes", lanes),))
        )
        return jaxray.render(s, spp=4, spp_per_pass=4, num_devices=1, progress=False).image

    full = image(None)
    assert np.isfinite(full).all() and full.mean() > 0
    np.testing.assert_array_equal(image(7), full)
    if accel == "bvh":
        assert arrays.accel.leaf_lanes == 0  # traversal's choice: the path tracer's fraction
        slots = [path._path_accel(arrays.accel, pool).leaf_lanes for pool in (n, 7)]
        assert slots == [n // path.PATH_LEAF_FRACTION, 1]


def test_path_leaf_slots_follow_the_pool():
    """The path tracer runs the BVH's traversal with its own leaf-slot count (``PATH_LEAF_FRACTION``
    of the lanes traversal runs) where the BVH leaves it to traversal; a BVH with its own setting
    keeps it. That the slot count leaves the image unchanged is
    test_image_independent_of_lane_pool[bvh] (120 vs 1 slots, the same image bit for bit)."""
    from jaxray.integrators import path
    from jaxray.scene.arrays import scene_arrays

    scene = jaxray.load_scene("cornell-box").replace(accel="bvh")
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=12, height=10))
    arrays, _ = scene_arrays(scene)
    assert arrays.accel.leaf_lanes == 0
    lanes = arrays.accel.lanes
    assert path._path_accel(arrays.accel, 10**6).leaf_lanes == lanes // path.PATH_LEAF_FRACTION
    # fewer rays than lanes: a fraction of the lanes traversal runs
    assert path._path_accel(arrays.accel, 400).leaf_lanes == 400 // path.PATH_LEAF_FRACTION
    # a BVH with its own setting keeps it
    own = dataclasses.replace(arrays.accel, leaf_lanes=3)
    assert path._path_accel(own, 10**6).leaf_lanes == 3


@pytest.mark.parametrize("lanes", [0, -3, 2.5, True])
def test_lane_pool_size_is_checked(lanes):
    from jaxray.integrators.path import PathIntegrator

    with pytest.raises(ValueError, match="lanes"):
        PathIntegrator(lanes=lanes)
