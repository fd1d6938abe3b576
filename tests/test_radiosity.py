"""Patch radiosity: exact in a closed uniform enclosure, agrees with the path tracer on the
Cornell box at patch resolution, exact form factors, clear errors for unsupported scenes."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxray
from jaxray.integrators.radiosity import RadiosityIntegrator, patch_index, point_form_factor, solve
from jaxray.integrators.raycast import aov_buffers
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import IntegratorSettings, Material

from .helpers import sphere_cavity

#: One compiled solve for the enclosure and reciprocity tests (same cavity, same settings; a
#: jit of a fresh lambda per test compiled it twice, ~11 s CPU each).
_solve = eqx.filter_jit(solve)
FF64 = RadiosityIntegrator(subdivisions=1, samples=64)


def radiosity(**params):
    return IntegratorSettings(type="radiosity", spp_per_pass=1, params=tuple(sorted(params.items())))


def test_parallel_squares_form_factor_is_exact():
    """Point at the centre of a unit-distance plane facing a coaxial square of side 2 (as two
    triangles): F = (2/pi) * [x / sqrt(1 + x^2) atan(1 / sqrt(1 + x^2))]*2 with x = 1 (closed
    form of the point-to-rectangle factor, Howell's catalogue C-11 summed over 4 quadrants)."""
    x, n = jnp.zeros(3), jnp.array([0.0, 0.0, 1.0])
    sq = jnp.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], jnp.float32)
    down = jnp.array([0.0, 0.0, -1.0])
    f = point_form_factor(x, n, sq[jnp.array([0, 2, 1])], down) + point_form_factor(
        x, n, sq[jnp.array([0, 3, 2])], down
    )
    a = b = 1.0
    quadrant = (a / np.sqrt(1 + a * a) * np.arctan(b / np.sqrt(1 + a * a))
                + b / np.sqrt(1 + b * b) * np.arctan(a / np.sqrt(1 + b * b))) / (2 * np.pi)
    assert float(f) == pytest.approx(4 * quadrant, rel=1e-5)
    # Facing away (the square's front points up, away from x), or behind x: nothing.
    assert float(point_form_factor(x, n, sq[jnp.array([0, 1, 2])], -down)) == 0.0
    assert float(point_form_factor(x, -n, sq[jnp.array([0, 2, 1])], down)) == 0.0


def test_closed_uniform_enclosure_is_analytic():
    """Uniformly emitting closed convex cavity of reflectance rho: form-factor rows sum to 1 and
    B = E / (1 - rho) everywhere (all orders of interreflection), here L = 1 / (1 - 0.5) = 2."""
    scene = sphere_cavity(albedo=0.5, subdivisions=1, width=8, height=8)
    arrays, _ = scene_arrays(scene)
    sol = _solve(FF64, arrays, key=jax.random.key(0))
    np.testing.assert_allclose(np.asarray(sol.form_factors).sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(sol.radiance), 2.0, rtol=1e-5)
    img = jaxray.render(scene.replace(integrator=radiosity(subdivisions=2)), spp=1,
                        progress=False).image
    np.testing.assert_allclose(img, 2.0, rtol=1e-4)


def test_reciprocity_of_form_factors():
    """A_i F_ij = A_j F_ji. Without occluders (a convex cavity) the estimate is the exact
    point-to-polygon factor averaged over sample points of patch i, so reciprocity holds up to
    that average's sampling error (64 points per patch)."""
    arrays, _ = scene_arrays(sphere_cavity(albedo=0.5, subdivisions=1, width=8, height=8))
    sol = _solve(FF64, arrays, key=jax.random.key(1))
    F, A = np.asarray(sol.form_factors), np.asarray(sol.area)
    AF = A[:, None] * F
    big = AF > 1e-2 * AF.max()
    rel = np.abs(AF - AF.T)[big] / np.maximum(AF, AF.T)[big]
    # Adjacent patches (kernel singular at the shared edge) have the largest sampling error.
    assert np.median(rel) < 0.03 and rel.max() < 0.5, (np.median(rel), rel.max())


@pytest.fixture(scope="module")
def cbox32():
    s = jaxray.load_scene("cornell-box")
    return s.replace(camera=dataclasses.replace(s.camera, width=32, height=32), accel="brute")


def test_cornell_box_agrees_with_path_tracer_at_patch_resolution(cbox32):
    """4x4 patches per triangle (544 patches), 4 form-factor samples per patch, flat display,
    against the path tracer (max depth 64, 256 spp): the mean over each visible patch's pixels
    agrees with relMSE 0.022 as measured (bound 0.05; the error is the piecewise-constant
    discretisation, largest next to the light and in corners), the image means within 5%."""
    n = 4
    rad = jaxray.render(cbox32.replace(integrator=radiosity(subdivisions=n, jitter=False,
                                                            display="flat")),
                        spp=1, progress=False).image
    pt_scene = cbox32.replace(integrator=IntegratorSettings(type="path", max_depth=64,
                                                            rr_depth=8, spp_per_pass=64))
    pt = jaxray.render(pt_scene, spp=256, progress=False).image
    a = aov_buffers(cbox32)
    prim, uv = np.asarray(a.prim), np.asarray(a.uv)
    pid = jax.vmap(lambda p, q: patch_index(n, p, q)[0])(np.maximum(prim, 0).ravel(),
                                                          uv.reshape(-1, 2))
    pid = np.where(prim >= 0, np.asarray(pid).reshape(prim.shape), -1)
    ref, est = [], []
    for p in np.unique(pid[pid >= 0]):
        m = pid == p
        if m.sum() >= 4:
            ref.append(pt[m].mean(0))
            est.append(rad[m][0])
            np.testing.assert_array_equal(rad[m], np.broadcast_to(rad[m][0], rad[m].shape))
    ref, est = np.array(ref), np.array(est)
    assert len(ref) > 80
    relmse = np.mean((est - ref) ** 2 / (ref**2 + 1e-2))
    assert relmse < 0.05, relmse
    np.testing.assert_allclose(rad.mean((0, 1)), pt.mean((0, 1)), rtol=0.05)


def test_gouraud_display_interpolates_patch_values(cbox32):
    """The interpolated display is finite, non-negative and keeps the flat display's mean. The
    flat render is the path-tracer comparison's (same settings: its compiled program is reused)."""
    flat = jaxray.render(cbox32.replace(integrator=radiosity(subdivisions=4, jitter=False,
                                                             display="flat")),
                         spp=1, progress=False).image
    smooth = jaxray.render(cbox32.replace(integrator=radiosity(subdivisions=4, jitter=False)),
                           spp=1, progress=False).image
    assert np.isfinite(smooth).all()
    assert smooth.min() >= 0 and not np.array_equal(smooth, flat)
    np.testing.assert_allclose(smooth.mean(), flat.mean(), rtol=0.05)


def test_point_lights_are_direct_sources():
    """Point light at the centre of a non-emitting cavity: direct term rho I / (pi R^2) times
    sum_k rho^k (the sphere's uniform-irradiance property), as in the path-tracer test."""
    rho, intensity = 0.5, 2.0
    scene = sphere_cavity(albedo=rho, emission=None, point_intensity=intensity, subdivisions=2,
                          width=8, height=8)
    img = jaxray.render(scene.replace(integrator=radiosity(subdivisions=1)), spp=1,
                        progress=False).image
    expected = rho * intensity / np.pi / (1 - rho)
    assert abs(img.mean() - expected) < 0.03 * expected


def test_non_diffuse_scene_is_rejected(cbox32):
    mats = dict(cbox32.materials)
    mats["box"] = Material("dielectric")
    scene = cbox32.replace(materials=mats, integrator=radiosity())
    with pytest.raises(jaxray.SceneError, match="diffuse"):
        jaxray.render(scene, spp=1, progress=False)
