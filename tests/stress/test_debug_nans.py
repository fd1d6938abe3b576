"""Renders under ``jax_debug_nans`` (restored afterwards): no FloatingPointError, and pathological
lights (zero-area emissive triangle and needle, point lights exactly on a wall, inside a solid
block, on a box edge and on a block corner) give 0 non-finite samples and pixels.

``jax_debug_nans`` checks the outputs of every jitted call; NaNs inside the integrator are counted
by the integrator itself (``nonfinite_samples``, samples replaced by 0), which is asserted too."""

import contextlib

import jax
import numpy as np
import pytest

import jaxray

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


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason=(
        "jaxray/accel/bvh.py node layout: leaf references ~x are stored as int32 bit-cast into the "
        "float node rows (cols 12-13); for x < 2^23 those patterns are float NaNs (0xFF800001.. "
        "0xFFFFFFFF), so jnp.asarray(nodes) in build_bvh raises under jax_debug_nans (seen when "
        "the test file runs alone; traversal itself runs clean). Fix, verified on a copy (debug_nans "
        "build, tests/test_accel.py, tests/test_wide_bvh.py pass): leaf refs ~(x + 2^nmant), every "
        "decode ~ref - 2^nmant (_traverse leaf phase, hbvh.py host decode and traversal, "
        "tests/test_hbvh.py helper); patch handed to the lead"
    ),
)
def test_accel_arrays_hold_no_nan_patterns():
    """Under ``jax_debug_nans`` every float array moved to the device is checked, so no float
    array of an accel may hold a NaN bit pattern (integer payloads included). Checked on the
    host arrays: whether the device transfer is checked depends on JAX's dispatch caches, which
    makes a build under debug_nans order-dependent in a test session."""
    from jaxray.scene import shapes as shp

    v, f = shp.sphere(subdivisions=2)
    for kind in ("bvh", "bvh4"):
        acc = jaxray.build_accel(v, f, kind=kind)
        for name in ("nodes", "tris"):
            assert not np.isnan(np.asarray(getattr(acc, name))).any(), (kind, name)


@pytest.mark.slow
def test_cornell_box_under_debug_nans():
    r = Renderer()
    scene = cornell(8)
    arrays = r.arrays(scene)
    with debug_nans():
        img, bad = r.render(scene, spp=8, arrays=arrays)
    assert bad == 0 and nonfinite_pixels(img) == 0
