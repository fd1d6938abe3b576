"""float32 vs float64. ``jaxray.render`` has no dtype option; the float64 path is
``scene_arrays(scene, accel=build_accel(float64 vertices), dtype=float64)`` under
``jax.enable_x64`` (``tests.stress.float64_render``); ``experiments/stress.py`` reports the
float32-vs-float64 difference."""

import jax
import numpy as np
import pytest

import jaxray
from jaxray.scene import shapes as shp


def test_float64_bvh_traversal_runs():
    """Was blocked by an int32/int64 while-loop carry in ``_traverse.py`` (fixed in 2ab2789)."""
    v, f = shp.cube()
    o = np.array([[0.1, 0.2, 5.0]])
    d = np.array([[0.0, 0.0, -1.0]])
    with jax.enable_x64(True):
        acc = jaxray.build_accel(v.astype(np.float64), f)
        assert acc.nodes.dtype == np.float64
        h = jaxray.intersect(acc, o, d)
        assert np.asarray(h.t).dtype == np.float64
        np.testing.assert_allclose(np.asarray(h.t), 4.0, rtol=1e-15)


@pytest.mark.slow
def test_float64_render_close_to_float32():
    """Cornell box 16x16 in float64 vs float32: the same (float32) random numbers drive both, so
    the images agree sample by sample up to rounding, far below the seed-to-seed noise."""
    from . import RENDERER, cornell, float64_render, rel_mse

    scene = cornell()
    img32, _ = RENDERER.render(scene, spp=8)
    img32b, _ = RENDERER.render(scene, spp=8, seed=1)
    img64, bad = float64_render(scene, spp=8)
    assert bad == 0 and np.all(np.isfinite(img64))
    assert rel_mse(img64, img32) < 1e-6 * rel_mse(img32b, img32)


def test_float64_brute_force_oracle_runs():
    """The oracle (no traversal loop) does run in float64: it is what the degenerate tests use."""
    v, f = shp.cube()
    with jax.enable_x64(True):
        from jaxray.accel import intersect_brute

        h = intersect_brute(
            v.astype(np.float64), f, np.array([[0.1, 0.2, 5.0]]), np.array([[0.0, 0.0, -1.0]])
        )
        assert np.asarray(h.t).dtype == np.float64
        np.testing.assert_allclose(np.asarray(h.t), 4.0, rtol=1e-15)
