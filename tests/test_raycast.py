"""Ray casting: AOVs against the brute-force oracle, direct shading against analytic values."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxray
from jaxray.accel import intersect_brute
from jaxray.integrators.raycast import aov_buffers, camera_rays
from jaxray.scene import shapes as shp
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape


def raycast(mode, **params):
    items = tuple(sorted({"mode": mode, "jitter": False, **params}.items()))
    return IntegratorSettings(type="raycast", params=items)


def grid_plane(n: int, half: float = 1.0, z: float = 0.0):
    """The square [-half, half]^2 at height ``z``, front +z, as an n x n grid of quads."""
    xs = np.linspace(-half, half, n + 1)
    vx, vy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([vx.ravel(), vy.ravel(), np.full(vx.size, z)], -1).astype(np.float32)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    a, b, c, d = i, i + (n + 1), i + (n + 2), i + 1
    f = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    return v, f.astype(np.int32)


def top_camera(res=24, scale=1.0, height=5.0):
    to_world = shp.lookat((0.0, 0.0, height), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    return Camera(type="orthographic", to_world=to_world, scale=scale, width=res, height=res,
                  near_clip=0.1, far_clip=100.0)


def plane_scene(integrator, *, n=1, light=(0.3, -0.2, 2.0), intensity=5.0, occluder=False,
                res=24, albedo=0.6):
    v, f = grid_plane(n)
    shapes = [Shape("plane", v, f, "white")]
    if occluder:
        ov, of = grid_plane(1, half=0.25, z=1.0)
        shapes.append(Shape("occluder", ov, of, "white"))
    return Scene(
        shapes=tuple(shapes),
        materials={"white": Material(reflectance=(albedo,) * 3)},
        camera=top_camera(res),
        point_lights=(PointLight(position=light, intensity=(intensity,) * 3),),
        integrator=integrator,
        spp=1,
        accel="brute",
        source="<plane>",
    ).validate()


def lambert(points, light, intensity, albedo):
    """Radiance of a Lambertian z = 0 plane lit by a point light: rho/pi * I cos(theta) / r^2."""
    w = np.asarray(light) - points
    r2 = np.sum(w * w, -1)
    return albedo / np.pi * intensity * (w[..., 2] / np.sqrt(r2)) / r2


def render(scene, spp=1):
    r = jaxray.render(scene, spp=spp, progress=False)
    assert r.stats["nonfinite_samples"] == 0
    return r.image


@pytest.fixture(scope="module")
def cbox():
    s = jaxray.load_scene("cornell-box")
    return s.replace(camera=dataclasses.replace(s.camera, width=24, height=24))


def test_depth_and_prim_match_brute_force_oracle(cbox):
    arrays, _ = scene_arrays(cbox)
    a = aov_buffers(arrays)
    o, d, tmax = camera_rays(arrays, jax.random.key(0), jnp.arange(24 * 24), 1, jitter=False)
    v = np.asarray(arrays.tri_p).reshape(-1, 3)  # the arrays' (rebased) frame, as the rays
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    oracle = intersect_brute(v, f, np.asarray(o), np.asarray(d), np.asarray(tmax))
    prim = np.asarray(oracle.prim).reshape(24, 24)
    np.testing.assert_array_equal(np.asarray(a.prim), prim)
    eye = np.asarray(arrays.camera.to_world)[:3, 3]
    t = np.asarray(oracle.t).reshape(24, 24)
    offset = np.sum((np.asarray(o) - eye) * np.asarray(d), -1).reshape(24, 24)
    expected = np.where(prim >= 0, t + offset, 0.0)
    np.testing.assert_allclose(np.asarray(a.depth), expected, rtol=1e-5)
    # The image channels of the integrator's modes carry the same buffers.
    depth_img = render(cbox.replace(integrator=raycast("depth")))
    prim_img = render(cbox.replace(integrator=raycast("prim")))
    for c in range(3):
        np.testing.assert_allclose(depth_img[..., c], expected, rtol=1e-5)
        np.testing.assert_array_equal(prim_img[..., c], prim.astype(np.float32))


def test_normal_and_albedo_aovs(cbox):
    a = aov_buffers(cbox)
    prim = np.asarray(a.prim)
    arrays, _ = scene_arrays(cbox)
    ng = np.asarray(arrays.tri_n)[np.maximum(prim, 0)]
    # Shading normals are unit vectors; the box's quads are (nearly: the red wall is not quite
    # planar) flat, so they are within a degree of the face normals, and equal to them in the
    # faces' own AOV.
    ns = np.asarray(a.normal)[prim >= 0]
    np.testing.assert_allclose(np.linalg.norm(ns, axis=-1), 1.0, rtol=1e-5)
    assert np.all(np.sum(ns * ng[prim >= 0], -1) > np.cos(np.radians(1.0)))
    np.testing.assert_allclose(np.asarray(a.geometric_normal)[prim >= 0], ng[prim >= 0])
    mat = np.asarray(arrays.tri_material)[np.maximum(prim, 0)]
    names = [n for n in cbox.materials if n in {s.material for s in cbox.shapes}]
    refl = np.array([cbox.materials[n].reflectance for n in names])
    np.testing.assert_allclose(np.asarray(a.albedo)[prim >= 0], refl[mat][prim >= 0], rtol=1e-5)
    img = render(cbox.replace(integrator=raycast("albedo")))
    np.testing.assert_allclose(img, np.asarray(a.albedo), rtol=1e-5)


@pytest.mark.parametrize("mode", ["flat", "phong", "gouraud"])
def test_point_lit_diffuse_plane_is_analytic(mode):
    """One quad (2 triangles): flat and Phong are exact per pixel; Gouraud interpolates the
    vertex values linearly, so it is exact only at the vertices and is checked in the next
    test."""
    light, inten, rho = (0.3, -0.2, 2.0), 5.0, 0.6
    scene = plane_scene(raycast(mode), light=light, intensity=inten, albedo=rho)
    img = render(scene)
    p = np.asarray(aov_buffers(scene).position)
    expected = lambert(p, light, inten, rho)
    if mode == "gouraud":
        assert np.all(np.abs(img[..., 0] - expected) < 0.5 * expected)
    else:
        np.testing.assert_allclose(img[..., 0], expected, rtol=2e-5)


def test_gouraud_equals_phong_on_a_flat_surface():
    """On a flat surface the interpolated normal is the face normal: Phong equals flat exactly.
    Under a distant light the shading is constant across a face and Gouraud equals Phong. The
    plane of the test above (one quad, same resolution): its three compiled programs are reused
    (a 2x2 grid compiled three more)."""
    far = {"light": (0.0, 0.0, 1e4), "intensity": 1e8}
    imgs = {m: render(plane_scene(raycast(m), **far)) for m in ("flat", "phong", "gouraud")}
    np.testing.assert_allclose(imgs["phong"], imgs["flat"], rtol=1e-6)
    np.testing.assert_allclose(imgs["gouraud"], imgs["phong"], rtol=1e-4)


@pytest.mark.slow
def test_gouraud_converges_to_phong_at_second_order():
    """Under a near light, Gouraud's linear interpolation of vertex colours converges to Phong
    at O(h^2): halving the faces' size divides the error by about 4."""
    errors = []
    for n in (2, 4, 8):
        g = render(plane_scene(raycast("gouraud"), n=n))
        ph = render(plane_scene(raycast("phong"), n=n))
        errors.append(np.max(np.abs(g - ph) / ph))
    assert errors[0] / errors[1] > 3 and errors[1] / errors[2] > 3, errors
    assert errors[2] < 0.02


def test_blinn_phong_highlight_is_energy_normalised_lobe():
    """Light straight above the plane centre: with specular k_s the centre pixel gains exactly
    k_s (e + 8) / (8 pi) * cos^e(theta_h) * E."""
    light, inten = (0.0, 0.0, 2.0), 4.0
    ks, e = 0.25, 16.0
    base = render(plane_scene(raycast("phong"), light=light, intensity=inten, res=25))
    spec = render(plane_scene(raycast("phong", specular=ks, exponent=e), light=light,
                              intensity=inten, res=25))
    # Centre pixel: hit point (0, 0, 0); orthographic view along -z, so n.h = 1.
    gain = spec[12, 12, 0] - base[12, 12, 0]
    assert gain == pytest.approx(ks * (e + 8) / (8 * np.pi) * inten / 4.0, rel=1e-4)


def test_hard_shadow_is_exact():
    """A square occluder at z = 1 under a point light at height 2 casts the square's central
    projection on the plane; every visible plane pixel is 0 inside it and the analytic Lambert
    value outside it (pixels within 1e-3 of the shadow edge excluded)."""
    light, inten, rho = (0.2, 0.1, 2.0), 5.0, 0.6
    scene = plane_scene(raycast("flat"), light=light, intensity=inten, occluder=True, res=32,
                        albedo=rho)
    img = render(scene)[..., 0]
    a = aov_buffers(scene)
    on_plane = np.asarray(a.prim) < 2  # faces 0, 1 are the plane, 2, 3 the occluder
    p = np.asarray(a.position)
    # Shadow of [-0.25, 0.25]^2 at z = 1 from a light at z = 2: p = 2 q - light.
    lo = 2 * np.array([-0.25, -0.25]) - np.array(light[:2])
    hi = 2 * np.array([0.25, 0.25]) - np.array(light[:2])
    margin = np.minimum(np.abs(p[..., :2] - lo), np.abs(p[..., :2] - hi)).min(-1)
    inside = np.all((p[..., :2] > lo) & (p[..., :2] < hi), -1)
    clear = on_plane & (margin > 1e-3)
    assert np.sum(clear & inside) > 20 and np.sum(clear & ~inside) > 100
    assert np.all(img[clear & inside] == 0)
    expected = lambert(p, light, inten, rho)
    np.testing.assert_allclose(img[clear & ~inside], expected[clear & ~inside], rtol=2e-5)
    # Without shadow rays the shadowed pixels are lit.
    unshadowed = render(plane_scene(raycast("flat", shadows=False), light=light, intensity=inten,
                                    occluder=True, res=32, albedo=rho))[..., 0]
    np.testing.assert_allclose(unshadowed[clear], expected[clear], rtol=2e-5)


def test_area_lights_shade_the_cornell_box(cbox):
    """Area-light faces act as point sources at their centroids with a Lambertian emitter's
    intensity: finite, non-negative, the light itself shows its radiance."""
    scene = cbox.replace(integrator=raycast("phong", specular=0.3))
    img = render(scene)
    assert np.isfinite(img).all() and img.min() >= 0 and img.mean() > 0
    prim = np.asarray(aov_buffers(cbox).prim)
    lum = (prim >= 0) & (prim < 2)  # the luminaire is the first shape
    np.testing.assert_allclose(img[lum], np.broadcast_to((18.387, 10.9873, 2.75357),
                                                         img[lum].shape), rtol=1e-5)


def test_bad_mode_is_a_scene_error(cbox):
    with pytest.raises(jaxray.SceneError, match="mode"):
        jaxray.render(cbox.replace(integrator=raycast("shiny")), spp=1, progress=False)


@pytest.mark.parametrize("integrator", ["raycast", "zbuffer"])
def test_grazing_scene_is_finite_under_debug_nans(integrator):
    """Camera nearly in the plane, light 0.05 degrees above it, a highlight with a huge exponent
    and a miss-heavy image: no NaN/Inf (jax_debug_nans) and no non-finite sample."""
    v, f = grid_plane(4, half=5.0)
    to_world = shp.lookat((0.0, -5.0, 1e-3), (0.0, 5.0, 0.0), (0.0, 0.0, 1.0))
    scene = Scene(
        shapes=(Shape("plane", v, f, "white"),),
        materials={"white": Material(reflectance=(0.6,) * 3)},
        camera=Camera(to_world=to_world, fov=60.0, width=16, height=16, near_clip=1e-4,
                      far_clip=100.0),
        point_lights=(PointLight((0.0, 5.0, 5.0 * np.tan(np.radians(0.05))), (4.0,) * 3),),
        integrator=IntegratorSettings(type=integrator, params=(("exponent", 1e5), ("mode", "phong"),
                                                               ("specular", 1.0))),
        spp=2,
        accel="brute",
        source="<grazing>",
    ).validate()
    arrays, _ = scene_arrays(scene)
    prev = jax.config.jax_debug_nans
    jax.config.update("jax_debug_nans", True)
    try:
        r = jaxray.render(scene, arrays=arrays, progress=False)
    finally:
        jax.config.update("jax_debug_nans", prev)
    assert r.stats["nonfinite_samples"] == 0
    assert np.isfinite(r.image).all() and r.image.max() > 0
