"""Whitted ray tracing: mirror images, Fresnel-weighted glass against closed forms, total internal
reflection, and finiteness under jax_debug_nans at grazing angles."""

import contextlib

import jax
import numpy as np
import pytest

import jaxray
from jaxray.render import render
from jaxray.scene import shapes as shp
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape


def quad(corners):
    """Two triangles (0, 1, 2), (0, 2, 3); front by the winding."""
    return np.asarray(corners, np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def box(lo, hi):
    v, f = shp.cube()  # [-1, 1]^3, fronts outward
    lo, hi = np.asarray(lo), np.asarray(hi)
    return ((np.asarray(v) + 1) / 2 * (hi - lo) + lo).astype(np.float32), np.asarray(f, np.int32)


def whitted(max_depth, jitter=True):
    return IntegratorSettings(type="whitted", max_depth=max_depth, spp_per_pass=4,
                              params=(("jitter", jitter),))


def scene_of(shapes, materials, camera, lights=(), integrator=None, spp=4):
    return Scene(
        shapes=tuple(Shape(name, v, f, mat, emission) for name, (v, f), mat, emission in shapes),
        materials=materials,
        camera=camera,
        point_lights=tuple(lights),
        integrator=integrator,
        spp=spp,
        accel="brute",
        source="<whitted test>",
    ).validate()


def image(scene):
    r = render(scene, progress=False)
    assert r.stats["nonfinite_samples"] == 0
    return r.image


def fresnel(cos_i, eta):
    """Unpolarised Fresnel reflectance, light from the side of relative IOR ``eta`` (closed form)."""
    sin_t2 = (1 - cos_i**2) / eta**2
    if sin_t2 >= 1:
        return 1.0
    cos_t = np.sqrt(1 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs**2 + rp**2)


def test_mirror_shows_the_directly_viewed_scene():
    """A camera in front of a plane mirror sees, left-right reversed and times the mirror's
    reflectance, what its mirror-image camera sees of the same objects without the mirror."""
    shapes = [
        ("red", box((-0.8, -0.3, 2.6), (-0.2, 0.3, 3.2)), "red", None),
        ("blue", box((0.2, 0.0, 2.5), (0.7, 0.5, 3.0)), "blue", None),
    ]
    materials = {
        "red": Material(reflectance=(0.8, 0.1, 0.1)),
        "blue": Material(reflectance=(0.1, 0.2, 0.9)),
        "mirror": Material("mirror", reflectance=(0.9, 0.9, 0.9)),
    }
    light = PointLight((0.3, 1.5, 1.5), (6.0, 6.0, 6.0))

    def camera(z, target_z):
        return Camera(to_world=shp.lookat((0, 0, z), (0, 0, target_z), (0, 1, 0)), fov=50.0,
                      width=32, height=32, near_clip=0.01, far_clip=100.0)

    mirror = quad([(-6, -6, 0), (6, -6, 0), (6, 6, 0), (-6, 6, 0)])  # front +z
    # The direct view has a mirror too, behind its camera, where no ray of the image reaches it:
    # the same scene structure as the mirrored one, so its render and the one-bounce-short one
    # below share one compiled program.
    behind = quad([(-6, -6, -2), (6, -6, -2), (6, 6, -2), (-6, 6, -2)])  # front +z, z < camera's
    # One ray through each pixel centre: the left-right flip maps pixel centres onto each other.
    direct = image(scene_of(shapes + [("mirror", behind, "mirror", None)], materials,
                            camera(-1.0, 0.0), [light], whitted(2, False), spp=1))
    mirrored = image(scene_of(shapes + [("mirror", mirror, "mirror", None)], materials,
                              camera(1.0, 0.0), [light], whitted(3, False), spp=1))
    expected = 0.9 * direct[:, ::-1]
    lit = expected.max(-1) > 0.01
    assert lit.sum() > 60
    # Equal up to rounding, except on a silhouette where a reflected ray grazes an edge.
    close = np.all(np.abs(mirrored - expected) <= 1e-6 + 1e-4 * expected, -1)
    assert close.mean() > 0.98, close.mean()
    assert np.abs(mirrored - expected).mean() < 1e-3 * expected.mean()
    # One bounce short, the mirror shows nothing lit (only direct light of what it reflects
    # would need a third segment).
    short = image(scene_of(shapes + [("mirror", mirror, "mirror", None)], materials,
                           camera(1.0, 0.0), [light], whitted(2, False), spp=1))
    assert short.max() == 0


@pytest.mark.parametrize("max_depth, terms", [(5, 2)])
def test_glass_slab_transmittance_is_fresnel_closed_form(max_depth, terms):
    """An emitter seen through a parallel glass slab at 50 degrees: Le (1 - F)^2 sum_k F^(2k)
    over the internal round trips the ray tree reaches (two levels each), F the closed-form
    Fresnel reflectance; the 1/eta^2 radiance scalings of entering and leaving cancel."""
    eta, theta, le = 1.5, np.radians(50.0), 2.0
    # The rays travel along +x near y = 0 from x = 0 to about 2.4. The quads' diagonals are kept
    # away from that strip: a ray spawned off a face near the edge shared with a coplanar
    # neighbour can re-hit the neighbour at t ~ 1e-6 when the faces are large compared with the
    # spawn offset (which scales with |p|, not with the triangle), adding a spurious bounce.
    x0, x1, y0, y1 = -1.0, 5.0, -20.0, 3.0
    top = quad([(x0, y0, 1), (x1, y0, 1), (x1, y1, 1), (x0, y1, 1)])  # front +z
    bottom = quad([(x0, y0, 0), (x0, y1, 0), (x1, y1, 0), (x1, y0, 0)])  # front -z
    emitter = quad([(x0, y0, -0.5), (x1, y0, -0.5), (x1, y1, -0.5), (x0, y1, -0.5)])
    origin = (-3 * np.sin(theta), 0.0, 3 * np.cos(theta) + 1)
    cam = Camera(type="orthographic", to_world=shp.lookat(origin, (0, 0, 1), (0, 1, 0)),
                 scale=0.05, width=4, height=4, near_clip=0.01, far_clip=100.0)
    scene = scene_of(
        [("top", top, "glass", None), ("bottom", bottom, "glass", None),
         ("emitter", emitter, "black", (le,) * 3)],
        {"glass": Material("dielectric", params=(("eta", eta),)),
         "black": Material(reflectance=0.0)},
        cam, integrator=whitted(max_depth), spp=1,
    )
    f = fresnel(np.cos(theta), eta)
    expected = le * (1 - f) ** 2 * sum(f ** (2 * k) for k in range(terms))
    np.testing.assert_allclose(image(scene), expected, rtol=2e-5)
    # Depth 2 does not reach the emitter through two interfaces.
    assert image(scene.replace(integrator=whitted(2))).max() == 0


@pytest.mark.parametrize("theta_deg", [60.0, 30.0])
def test_total_internal_reflection(theta_deg):
    """Camera inside glass looking at the glass-air interface: beyond the critical angle
    (41.8 degrees for eta 1.5) all light is reflected (F = 1, no refracted ray); below it the
    reflected image of an emitter inside the glass has the closed-form weight F."""
    eta, le = 1.5, 3.0
    theta = np.radians(theta_deg)
    big = 20.0
    top = quad([(-big, -big, 1), (big, -big, 1), (big, big, 1), (-big, big, 1)])
    x_e = 0.75 * np.tan(theta)  # the ray reflected at z = 1 reaches x_e at z = 0.75
    emitter = quad([(x_e, -big, 0.55), (x_e, -big, 0.95), (x_e, big, 0.95), (x_e, big, 0.55)])
    # A second glass quad far below, out of every ray's way, and max depth 5 (the emitter is
    # black: its branch ends there, deeper levels add nothing): the glass slab's scene structure,
    # so both tests share one compiled program.
    far = quad([(-big, -big, -30), (-big, big, -30), (big, big, -30), (big, -big, -30)])
    start = np.array([0.0, 0.0, 0.5])
    target = start + np.array([np.sin(theta), 0.0, np.cos(theta)])
    cam = Camera(type="orthographic", to_world=shp.lookat(tuple(start), tuple(target), (0, 1, 0)),
                 scale=0.005, width=4, height=4, near_clip=0.001, far_clip=100.0)
    scene = scene_of(
        [("top", top, "glass", None), ("far", far, "glass", None),
         ("emitter", emitter, "black", (le,) * 3)],
        {"glass": Material("dielectric", params=(("eta", eta),)),
         "black": Material(reflectance=0.0)},
        cam, integrator=whitted(5), spp=1,
    )
    img = image(scene)
    f = fresnel(np.cos(theta), 1.0 / eta)  # from inside: relative IOR 1/eta
    if theta_deg > 41.9:
        assert f == 1.0
    np.testing.assert_allclose(img, le * f, rtol=2e-5)


@contextlib.contextmanager
def debug_nans():
    prev = jax.config.jax_debug_nans
    jax.config.update("jax_debug_nans", True)
    try:
        yield
    finally:
        jax.config.update("jax_debug_nans", prev)


def test_grazing_scene_is_finite_under_debug_nans():
    """Camera and light at grazing angles over a floor with a glass block, a mirror wall and a
    rough-gold block: no NaN/Inf anywhere (jax_debug_nans) and no non-finite sample."""
    floor = quad([(-5, 0, -5), (-5, 0, 5), (5, 0, 5), (5, 0, -5)])  # front +y
    wall = quad([(-5, 0, 4), (-5, 3, 4), (5, 3, 4), (5, 0, 4)])  # front -z
    lamp = quad([(-4.9, 0.02, -3), (-4.9, 0.02, 3), (-4.9, 0.08, 3), (-4.9, 0.08, -3)])
    cam = Camera(to_world=shp.lookat((0, 0.01, -4.5), (0, 0.0, 4), (0, 1, 0)), fov=60.0,
                 width=16, height=16, near_clip=0.001, far_clip=100.0)
    scene = scene_of(
        [("floor", floor, "white", None), ("wall", wall, "mirror", None),
         ("glass", box((-1, 0, 0), (0, 0.5, 1)), "glass", None),
         ("gold", box((0.5, 0, 0.5), (1.5, 0.4, 1.5)), "gold", None),
         ("lamp", lamp, "white", (5.0, 5.0, 5.0))],
        {"white": Material(reflectance=0.7), "mirror": Material("mirror"),
         "glass": Material("dielectric", params=(("eta", 1.5),)),
         "gold": Material("roughconductor", params=(("alpha", 0.2), ("material", "Au")))},
        cam, [PointLight((4.0, 0.005, 0.0), (10.0,) * 3)], whitted(4), spp=2,
    )
    arrays, _ = scene_arrays(scene)
    with debug_nans():
        r = render(scene, arrays=arrays, progress=False)
    assert r.stats["nonfinite_samples"] == 0
    assert np.isfinite(r.image).all() and r.image.max() > 0


def test_max_depth_is_checked():
    with pytest.raises(jaxray.SceneError, match="max_depth"):
        jaxray.render(jaxray.load_scene("cornell-box").replace(integrator=whitted(13)), spp=1,
                      progress=False)
