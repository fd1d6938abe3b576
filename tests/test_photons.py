"""Photon tracing and density estimation: power conservation, analytic irradiance, determinism,
overflow, caustic/global storage rules and the normal test."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.photons import build_grid
from jaxray.photons.estimate import kernel_weight, radiance_knn, radiance_radius
from jaxray.photons.maps import has_specular
from jaxray.photons.tracing import emit_photons, trace_photons
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import Camera, Material, PointLight, Scene, Shape
from jaxray.scene.loading import load_scene

from .helpers import sphere_cavity

trace = jax.jit(
    trace_photons,
    static_argnames=(
        "num_photons",
        "max_depth",
        "capacity",
        "rr_depth",
        "store",
        "min_bounces",
        "guide",
    ),
)


emit = jax.jit(emit_photons, static_argnames=("num_photons", "guide"))
by_radius = jax.jit(radiance_radius, static_argnames=("kernel", "reach"))
knn = jax.jit(radiance_knn, static_argnames=("k", "kernel", "reach"))


def _quad(name, z, half, material, up=True, emission=None):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    f = np.array([[0, 1, 2], [0, 2, 3]]) if up else np.array([[0, 2, 1], [0, 3, 2]])
    return Shape(
        name=name,
        vertices=v.astype(np.float32),
        faces=f.astype(np.int32),
        material=material,
        emission=emission,
    )


def _scene(shapes, materials, lights=()):
    return Scene(
        shapes=tuple(shapes),
        materials=materials,
        camera=Camera(width=4, height=4),
        point_lights=tuple(lights),
        accel="brute",
    ).validate()


def test_emitted_power_is_the_lights_power():
    # Grey lights: every photon carries exactly total_power / N. Coloured: exact in luminance.
    area = _quad("lamp", 2.0, 0.5, "m", up=False, emission=(3.0, 3.0, 3.0))
    scene = _scene([area], {"m": Material()}, [PointLight((0, 0, 1), (2.0, 2.0, 2.0))])
    arr, _ = scene_arrays(scene)
    _, d, power = emit(arr, key=jax.random.key(0), num_photons=4096)
    total = np.pi * 1.0 * 3.0 + 4 * np.pi * 2.0
    np.testing.assert_allclose(np.asarray(power).sum(0), total, rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(d), axis=1), 1.0, atol=1e-5)

    area = dataclasses.replace(area, emission=(4.0, 1.0, 0.5))
    scene = _scene([area], {"m": Material()}, [PointLight((0, 0, 1), (0.5, 2.0, 1.0))])
    arr, _ = scene_arrays(scene)
    n = 1 << 15
    _, _, power = emit(arr, key=jax.random.key(1), num_photons=n)
    power = np.asarray(power, np.float64)
    want = np.pi * np.array([4.0, 1.0, 0.5]) + 4 * np.pi * np.array([0.5, 2.0, 1.0])
    luma = np.array([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(power.sum(0) @ luma, want @ luma, rtol=1e-4)
    sigma = power.std(0) * np.sqrt(n)
    assert np.all(np.abs(power.sum(0) - want) < 4 * sigma)


def test_furnace_bounces_carry_albedo_powers():
    # Point light inside a closed diffuse sphere: bounce k stores 4 pi I a^k in expectation
    # (BSDF sampling and Russian roulette are unbiased).
    arr, _ = scene_arrays(sphere_cavity(albedo=0.5, emission=None, point_intensity=2.0))
    ph = trace(arr, key=jax.random.key(3), num_photons=20_000, max_depth=6)
    assert not bool(ph.overflow)
    v, b, p = np.asarray(ph.valid), np.asarray(ph.bounces), np.asarray(ph.power, np.float64)
    assert not np.asarray(ph.caustic)[v].any()
    for k in range(4):
        got = p[v & (b == k), 0].sum()
        np.testing.assert_allclose(got, 4 * np.pi * 2.0 * 0.5**k, rtol=0.03 * 2**k)


def test_same_key_same_photons_and_overflow_reported():
    kw = {"num_photons": 512, "max_depth": 4, "capacity": 600}
    arr, _ = scene_arrays(sphere_cavity(albedo=0.8, emission=None, point_intensity=1.0))
    a = trace(arr, key=jax.random.key(7), **kw)
    b = trace(arr, key=jax.random.key(7), **kw)
    c = trace(arr, key=jax.random.key(8), **kw)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.position), np.asarray(c.position))
    # ~1.5k photons arrive (albedo 0.8, 4 bounces): capacity 600 overflows, the first 600 are
    # kept in (path, bounce) order.
    assert bool(a.overflow) and np.asarray(a.valid).all()
    path_start = np.asarray(a.bounces) == 0
    assert path_start[0] and path_start.sum() < 600
    # Black walls (same array shapes, same compiled program): only the 512 direct photons.
    dark, _ = scene_arrays(sphere_cavity(albedo=0.0, emission=None, point_intensity=1.0))
    d = trace(dark, key=jax.random.key(7), **kw)
    assert not bool(d.overflow) and int(np.asarray(d.valid).sum()) == 512
    assert not np.asarray(d.valid)[512:].any() and not np.asarray(d.power)[512:].any()


@pytest.fixture(scope="module")
def glass_scene():
    scene = load_scene("configs/scenes/caustic-sphere.yaml")
    return scene, scene_arrays(scene)[0]


def test_caustic_map_stores_only_LSpD_photons_on_non_delta_surfaces(glass_scene):
    scene, arr = glass_scene
    assert has_specular(arr) == scene.features.has_specular is True
    assert has_specular(scene_arrays(sphere_cavity())[0]) == sphere_cavity().features.has_specular
    glass = [m for m in scene.materials if scene.materials[m].type == "dielectric"]
    used = [n for n in scene.materials if n in {s.material for s in scene.shapes}]
    glass_index = used.index(glass[0])
    caustic = trace(arr, key=jax.random.key(0), num_photons=4096, max_depth=8, store="caustic")
    glob = trace(arr, key=jax.random.key(0), num_photons=4096, max_depth=8)
    for ph in (caustic, glob):
        v = np.asarray(ph.valid)
        assert not (np.asarray(ph.material)[v] == glass_index).any()
    cv = np.asarray(caustic.valid)
    assert cv.sum() > 50 and np.asarray(caustic.caustic)[cv].all()
    assert (np.asarray(caustic.bounces)[cv] >= 1).all()
    # The global map's caustic photons are the same population (same key: identical).
    gv = np.asarray(glob.valid) & np.asarray(glob.caustic)
    np.testing.assert_allclose(
        np.sort(np.asarray(glob.position)[gv][:, 0]),
        np.sort(np.asarray(caustic.position)[cv][:, 0]),
    )


def test_kernels_integrate_to_one():
    r = 0.7
    x = np.linspace(-r, r, 801)
    xx, yy = np.meshgrid(x, x)
    d2 = jnp.asarray(xx**2 + yy**2)
    da = (x[1] - x[0]) ** 2
    for kernel in ("box", "cone"):
        total = float(jnp.sum(kernel_weight(kernel, d2, jnp.full_like(d2, r * r)))) * da
        np.testing.assert_allclose(total, 1.0, rtol=1e-2)


@pytest.fixture(scope="module")
def lit_plane():
    # Diffuse plane z = 0 (albedo 0.6), point light of intensity 5 at height 1. Sixteen batches
    # of 2^15 photons from one compiled tracer; estimates use the first m batches.
    scene = _scene(
        [_quad("floor", 0.0, 30.0, "m")],
        {"m": Material(reflectance=(0.6,) * 3)},
        [PointLight((0.0, 0.0, 1.0), (5.0, 5.0, 5.0))],
    )
    arr, _ = scene_arrays(scene)
    batches = [
        trace(arr, key=jax.random.key(i), num_photons=1 << 15, max_depth=1) for i in range(16)
    ]
    photons = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x) if x[0].ndim else x[0], *batches)
    rng = np.random.default_rng(0)
    q = np.concatenate([rng.uniform(-0.6, 0.6, (64, 2)), np.zeros((64, 1))], 1).astype(np.float32)
    e = 5.0 * 1.0 / (1.0 + (q[:, :2] ** 2).sum(1)) ** 1.5
    return arr, photons, q, 0.6 * e / np.pi  # radiance of the diffuse plane


def _first_batches(photons, m):
    keep = jnp.arange(photons.valid.shape[0]) < m * (1 << 15)
    return eqx.tree_at(
        lambda p: (p.valid, p.power), photons, (photons.valid & keep, photons.power / m)
    )


@pytest.mark.parametrize("kernel", ["box", "cone"])
def test_irradiance_under_point_light_matches_analytic(lit_plane, kernel):
    arr, photons, q, want = lit_plane
    r = 0.1
    n_q = jnp.tile(jnp.array([[0.0, 0.0, 1.0]]), (len(q), 1))
    mat = jnp.zeros((len(q),), jnp.int32)
    errors = []
    for m in (1, 4, 16):
        ph = _first_batches(photons, m)
        grid = build_grid(ph.position, ph.valid, r, table_size=1 << 20)
        est, _ = by_radius(arr, ph, grid, jnp.asarray(q), n_q, n_q, mat, radius=r, kernel=kernel)
        rel = np.asarray(est)[:, 0] / want - 1.0
        rms = np.sqrt(np.mean(rel**2))
        expected_count = m * (1 << 15) * r * r / 4.0 * np.mean(want / want.max())
        # Poisson noise of the photon count (the cone kernel's weights add ~1.3x), plus the
        # disc-averaging bias of the curved irradiance (< 1%).
        assert rms < 2.0 / np.sqrt(expected_count) + 0.02, (m, rms)
        errors.append(rms)
    assert errors[2] < errors[1] < errors[0]
    # k-nearest: the same analytic value, adaptive radius.
    est, over = knn(
        arr, ph, grid, jnp.asarray(q), n_q, n_q, mat, max_radius=r, k=256, kernel=kernel
    )
    assert np.asarray(over).all()
    rel = np.asarray(est)[:, 0] / want - 1.0
    assert np.sqrt(np.mean(rel**2)) < 2.5 / np.sqrt(256) + 0.02


def test_normal_test_stops_leaks_across_corners():
    # Room corner: floor z = 0 (normal +z) meets the wall x = 0 (normal -x); a point light inside
    # lights both. Floor photons near the corner arrive from directions in the wall's front
    # hemisphere, so the BSDF alone would let them into the wall's estimate; the normal test
    # keeps exactly the wall's own photons.
    floor = Shape(
        name="floor",
        material="w",
        vertices=np.array([[-5, -5, 0], [0, -5, 0], [0, 5, 0], [-5, 5, 0]], np.float32),
        faces=np.array([[0, 1, 2], [0, 2, 3]], np.int32),
    )
    wall = Shape(
        name="wall",
        material="w",
        vertices=np.array([[0, -5, 0], [0, -5, 5], [0, 5, 5], [0, 5, 0]], np.float32),
        faces=np.array([[0, 1, 2], [0, 2, 3]], np.int32),
    )
    scene = _scene([floor, wall], {"w": Material()}, [PointLight((-1.0, 0.0, 1.0), (5.0,) * 3)])
    arr, _ = scene_arrays(scene)
    np.testing.assert_allclose(np.asarray(arr.tri_n)[2:], [[-1, 0, 0]] * 2, atol=1e-6)
    ph = trace(arr, key=jax.random.key(0), num_photons=1 << 15, max_depth=1)
    grid = build_grid(ph.position, ph.valid, 0.1, table_size=1 << 16)
    # Queries in the arrays' frame (scene_arrays rebases positions on SceneArrays.origin).
    q = jnp.asarray(np.array([[0.0, 0.0, 0.02], [0.0, 0.3, 0.05]]) - np.asarray(arr.origin))
    n = jnp.array([[-1.0, 0.0, 0.0]] * 2)
    mat = jnp.zeros((2,), jnp.int32)
    on_wall = np.asarray(ph.normal)[:, 0] < -0.5
    kw = {"radius": 0.1}
    tested, _ = by_radius(arr, ph, grid, q, n, n, mat, **kw)
    own, _ = by_radius(
        arr, ph, grid, q, n, n, mat, normal_cos=-1.0, select=jnp.asarray(on_wall), **kw
    )
    leaked, _ = by_radius(arr, ph, grid, q, n, n, mat, normal_cos=-1.0, **kw)
    np.testing.assert_allclose(np.asarray(tested), np.asarray(own), rtol=1e-6)
    assert (np.asarray(own) > 0).all()
    assert (np.asarray(leaked) > 1.2 * np.asarray(own)).all()


def _mirror_over_floor(light_half=None):
    # A mirror (half-size 0.25) 2 above the light reflects straight down onto a large diffuse
    # floor 1 below it: the caustic (L S D) flux on the floor is the light's flux into the mirror.
    mirror = _quad("mirror", 2.0, 0.25, "mirror", up=False)
    floor = _quad("floor", -1.0, 50.0, "floor")
    mirror_m = Material(type="mirror", reflectance=(1.0, 1.0, 1.0))
    mats = {"mirror": mirror_m, "floor": Material(), "lamp": Material()}
    if light_half is None:
        return _scene([mirror, floor], mats, [PointLight((0, 0, 0), (1.0, 1.0, 1.0))])
    lamp = _quad("lamp", 0.0, light_half, "lamp", emission=(1.0, 1.0, 1.0))
    return _scene([mirror, floor, lamp], mats)


def _caustic_flux(arr, n, guide, key):
    ph = trace(arr, key=jax.random.key(key), num_photons=n, max_depth=2, guide=guide)
    sel = np.asarray(ph.valid & ph.caustic & (ph.bounces == 1))
    return np.asarray(ph.power, np.float64)[sel, 0], sel.sum()


@pytest.mark.parametrize("light", ["point", "area"])
def test_guided_emission_is_unbiased_and_aims_at_specular_surfaces(light):
    # Flux into the mirror: point light I * solid angle; a tiny one-sided area light (L = 1,
    # side 0.02) L A * integral of cos(theta) over the mirror's solid angle, by quadrature.
    a, h = 0.25, 2.0
    if light == "point":
        arr, _ = scene_arrays(_mirror_over_floor())
        want = 4.0 * np.arcsin(a * a / (a * a + h * h))
    else:
        arr, _ = scene_arrays(_mirror_over_floor(light_half=0.01))
        x = (np.arange(2000) + 0.5) / 2000 * 2 * a - a
        xx, yy = np.meshgrid(x, x)
        want = 0.02**2 * np.mean(h * h / (xx**2 + yy**2 + h * h) ** 2) * (2 * a) ** 2
    n = 1 << 14
    plain, plain_count = _caustic_flux(arr, n, 0.0, key=5)
    guided, guided_count = _caustic_flux(arr, n, 0.5, key=5)
    # Unguided, few photons reach the mirror (0.5% for the point light, 2% for the area light);
    # guided, about half of the guided ones (the cone circumscribes the square mirror).
    assert guided_count > 10 * max(plain_count, 1), (guided_count, plain_count)
    np.testing.assert_allclose(guided.sum(), want, rtol=0.03)
    sigma = plain.std() * np.sqrt(n) * np.sqrt(plain_count / n) + 1e-12
    assert abs(plain.sum() - want) < 4 * max(sigma, want / np.sqrt(max(plain_count, 1)))
    # All the lights' power still leaves them (exact for the point light up to noise from the
    # mixture weights; guided photons carry less power each).
    _, d, power = emit(arr, key=jax.random.key(9), num_photons=n, guide=0.5)
    p = np.asarray(power, np.float64)[:, 0]
    total = 4 * np.pi if light == "point" else np.pi * 0.02**2
    assert abs(p.sum() - total) < 4 * p.std() * np.sqrt(n)
    assert np.isfinite(p).all() and (p >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(np.asarray(d), axis=1), 1.0, atol=1e-5)


def test_min_bounces_drops_direct_photons_before_compaction():
    # The furnace test's cavity and tracer settings: its compiled program traces ``every`` (2,048
    # photons at depth 4 compiled a tracer of their own: 18.7 -> 11.4 CPU-s). More than 2^15
    # photons arrive in all, so a capacity of 2^15 holds the indirect ones only if the direct ones
    # are dropped before compaction.
    arr, _ = scene_arrays(sphere_cavity(albedo=0.5, emission=None, point_intensity=1.0))
    kw = {"num_photons": 20_000, "max_depth": 6}
    every = trace(arr, key=jax.random.key(2), **kw)
    indirect = trace(arr, key=jax.random.key(2), min_bounces=1, capacity=1 << 15, **kw)
    v = np.asarray(every.valid) & (np.asarray(every.bounces) >= 1)
    assert not bool(every.overflow) and np.asarray(every.valid).sum() > 1 << 15
    assert not bool(indirect.overflow)
    assert int(np.asarray(indirect.valid).sum()) == int(v.sum())
    assert (np.asarray(indirect.bounces)[np.asarray(indirect.valid)] >= 1).all()
    np.testing.assert_array_equal(
        np.asarray(indirect.position)[np.asarray(indirect.valid)], np.asarray(every.position)[v]
    )
