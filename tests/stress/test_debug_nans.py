"""Renders under ``jax_debug_nans`` (restored afterwards): no FloatingPointError, and pathological
lights (zero-area emissive triangle and needle, point lights exactly on a wall, inside a solid
block, on a box edge and on a block corner) give 0 non-finite samples and pixels.

``jax_debug_nans`` checks the outputs of every jitted call; NaNs inside the integrator are counted
by the integrator itself (``nonfinite_samples``, samples replaced by 0), which is asserted too."""

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxray
from jaxray.accel import ACCEL_KINDS

from . import Renderer, cornell, nonfinite_pixels, pathological_lights, pathological_materials


@contextlib.contextmanager
def debug_nans():
    prev = jax.config.jax_debug_nans
    jax.config.update("jax_debug_nans", True)
    try:
        yield
    finally:
        jax.config.update("jax_debug_nans", prev)


def test_pathological_lights_are_finite_under_debug_nans():
    r = Renderer()
    scene = pathological_lights()
    arrays = r.arrays(scene)  # built outside: see test_build_accel_under_debug_nans
    with debug_nans():
        img, bad = r.render(scene, spp=8, arrays=arrays)
    assert bad == 0
    assert nonfinite_pixels(img) == 0
    assert np.all(img >= 0) and img.max() > 0


def test_pathological_materials_are_finite_under_debug_nans():
    """Total internal reflection, IOR exactly 1, roughness 1e-4 (dielectric and conductor), a
    smooth conductor, rays parallel to a plane and at ~0.6 degrees to one, zero-area and needle
    triangles, in one closed lit box: 0 non-finite samples and pixels, and light arrives."""
    r = Renderer()
    scene = pathological_materials()
    arrays = r.arrays(scene)
    with debug_nans():
        img, bad = r.render(scene, spp=8, arrays=arrays)
    assert bad == 0
    assert nonfinite_pixels(img) == 0
    assert np.all(img >= 0) and img.mean() > 0.01


def _float_leaves(acc):
    return [
        np.asarray(x)
        for x in jax.tree.leaves(acc)
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)
    ]


@pytest.mark.parametrize("kind", [k for k in ACCEL_KINDS if k != "auto"])
def test_accel_arrays_hold_no_nan_patterns(kind):
    """Under ``jax_debug_nans`` every float array moved to the device is checked, so no float
    array of an accel may hold a NaN bit pattern (integer payloads bit-cast into node rows
    included: leaf references are biased past the NaN patterns, ``_traverse.leaf_ref``). Checked
    on the host arrays: whether the device transfer is checked depends on JAX's dispatch caches,
    which makes a build under debug_nans order-dependent in a test session. The sphere has 1280
    faces, so every structure has many leaves (payloads 0 .. ~2^13, all NaN patterns unbiased)."""
    from jaxray.scene import shapes as shp

    v, f = shp.sphere(subdivisions=3)
    acc = jaxray.build_accel(v, f, kind=kind)
    leaves = _float_leaves(acc)
    assert leaves
    for a in leaves:
        assert not np.isnan(a).any(), (kind, a.shape)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ACCEL_KINDS)
def test_build_and_intersect_under_debug_nans(kind):
    """Build, closest hit and any hit, op by op (no jit: every primitive's output is checked,
    the traversal loop's carried state included) under ``jax_debug_nans``; hits agree with the
    brute-force oracle."""
    from jaxray.scene import shapes as shp

    v, f = shp.sphere(subdivisions=2)
    rng = np.random.default_rng(3)
    o = rng.uniform(-2, 2, (64, 3)).astype(np.float32)
    d = (rng.uniform(-1, 1, (64, 3)) - 0.25 * o).astype(np.float32)
    tm = np.full(64, 3.0, np.float32)
    with debug_nans():
        acc = jaxray.build_accel(v, f, kind=kind)
        h = jaxray.accel.intersect(acc, o, d)
        occ = jaxray.accel.occluded(acc, o, d, tm)
        jax.block_until_ready((h, occ))
    ref = jaxray.accel.intersect_brute(v, f, o, d)
    np.testing.assert_array_equal(np.asarray(h.prim), np.asarray(ref.prim))
    np.testing.assert_array_equal(np.asarray(h.t), np.asarray(ref.t))
    assert (np.asarray(h.prim) >= 0).sum() > 10
    np.testing.assert_array_equal(
        np.asarray(occ), np.asarray(jaxray.accel.occluded_brute(v, f, o, d, tm))
    )


@pytest.mark.slow
def test_cornell_box_under_debug_nans():
    r = Renderer()
    scene = cornell(8)
    arrays = r.arrays(scene)
    with debug_nans():
        img, bad = r.render(scene, spp=8, arrays=arrays)
    assert bad == 0 and nonfinite_pixels(img) == 0
