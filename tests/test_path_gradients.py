"""Reverse-mode gradients of path-traced radiance w.r.t. diffuse reflectance (the BSDF table leaf
replaced by a traced input with ``eqx.tree_at``; traversal is under ``stop_gradient``).

With a fixed seed the paths do not depend on the reflectance (cosine sampling, and no Russian
roulette before the last bounce), so the mean radiance of the pass is a smooth polynomial in it
and a central finite difference is an oracle for the gradient. The gradients are computed under
``jax_debug_nans``: lanes whose results are discarded (missed rays, invalid light samples) must
not feed NaN/inf into the backward pass (0 * NaN)."""

import contextlib
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxray
from jaxray.render import make_integrator
from jaxray.scene.arrays import scene_arrays

WIDTH, SPP = 8, 2


@contextlib.contextmanager
def debug_nans():
    prev = jax.config.jax_debug_nans
    jax.config.update("jax_debug_nans", True)
    try:
        yield
    finally:
        jax.config.update("jax_debug_nans", prev)


def _setup(max_depth: int, rr_depth: int, lanes: int | None = None):
    scene = jaxray.load_scene("cornell-box")
    scene = scene.replace(
        camera=dataclasses.replace(scene.camera, width=WIDTH, height=WIDTH),
        accel="brute",
        integrator=dataclasses.replace(scene.integrator, max_depth=max_depth, rr_depth=rr_depth,
                                       params=(("lanes", lanes),)),
    )
    arrays, _ = scene_arrays(scene)  # outside debug_nans (see tests/stress/test_debug_nans.py)
    (table,) = arrays.bsdf_tables
    assert type(table).__name__ == "Diffuse"
    integ = make_integrator(scene)
    idx = jnp.arange(WIDTH * WIDTH * SPP, dtype=jnp.int32)
    key = jax.random.key(7)

    def mean_radiance(reflectance):
        a = eqx.tree_at(lambda s: s.bsdf_tables[0].reflectance, arrays, reflectance)
        radiance, bad = integ.radiance(a, key, idx, SPP)
        return jnp.mean(radiance), jnp.sum(bad)

    return table.reflectance, mean_radiance


@pytest.fixture(scope="module", params=[None, 16], ids=["lanes-auto", "lanes-16"])
def smooth_case(request):
    """max_depth 5 with roulette from depth 5: no roulette decision before the last bounce. With
    16 persistent lanes the 128 samples are traced 16 at a time (lanes refilled as paths end)."""
    return _setup(max_depth=5, rr_depth=5, lanes=request.param)


@pytest.fixture(scope="module")
def smooth_gradient(smooth_case):
    """Mean radiance, non-finite count and reverse-mode gradient, computed once under
    ``jax_debug_nans``, and the compiled program (value and gradient) that computed them: the
    two tests below use it and compile nothing else."""
    r0, f = smooth_case
    value_and_grad = jax.jit(jax.value_and_grad(f, has_aux=True))
    with debug_nans():
        (value, bad), grad = value_and_grad(r0)
    return value, bad, np.asarray(grad), value_and_grad


def test_gradient_is_finite_under_debug_nans(smooth_gradient):
    value, bad, grad, _ = smooth_gradient
    assert int(bad) == 0 and np.isfinite(float(value)) and float(value) > 0
    assert np.all(np.isfinite(grad))
    # the box and the walls reflect visible light: positive gradient for each of their channels
    assert np.all(grad[:4] > 0)


def test_gradient_matches_central_finite_difference(smooth_case, smooth_gradient):
    # The values come from the fixture's compiled value-and-gradient program (under debug_nans,
    # as it was compiled): a vmapped forward program of its own cost 9.5 / 11.0 CPU-s (16 / auto
    # lanes, one thread; now 0.1 / 0.7).
    r0, _ = smooth_case
    grad, value_and_grad = smooth_gradient[2], smooth_gradient[3]
    h = 1e-3
    eye = jnp.eye(r0.size, dtype=r0.dtype).reshape(r0.size, *r0.shape) * h
    with debug_nans():
        value = lambda e: np.float64(value_and_grad(r0 + e)[0][0])
        fd = np.array([(value(e) - value(-e)) / (2 * h) for e in eye]).reshape(r0.shape)
    np.testing.assert_allclose(grad, fd, rtol=0.02, atol=0.01 * np.abs(fd).max())


@pytest.mark.parametrize("lanes", [None, 16])
def test_gradient_with_russian_roulette_is_finite_under_debug_nans(lanes):
    """Roulette from depth 2 (beta / q enters the gradient, many paths end early): still no NaN
    anywhere in the backward pass, also when 16 persistent lanes take over the samples of paths
    that ended (the gradient flows through the refills and the radiance scatter)."""
    r0, f = _setup(max_depth=7, rr_depth=2, lanes=lanes)
    with debug_nans():
        grad = np.asarray(jax.jit(jax.grad(lambda r: f(r)[0]))(r0))
    assert np.all(np.isfinite(grad)) and np.all(grad[:4] > 0)


def test_mis_weight_where_the_squares_overflow():
    """The power heuristic a^2 / (a^2 + b^2) stays exact (not inf / inf) for pdfs whose squares
    overflow float32 (grazing emitters), and is 0 when both pdfs are 0."""
    from jaxray.integrators.path import _mis

    a = jnp.array([1e20, 1e19, 1e30, 0.0, 0.0, 3.0, 1e25], jnp.float32)
    b = jnp.array([1e19, 1e20, 0.0, 1e30, 0.0, 4.0, 1e25], jnp.float32)
    want = np.array([1 / 1.01, 0.01 / 1.01, 1.0, 0.0, 0.0, 9 / 25, 0.5])
    np.testing.assert_allclose(np.asarray(jax.jit(_mis)(a, b)), want, rtol=1e-6)
    # and its gradient is finite everywhere, both pdfs 0 included
    da, db = jax.jit(jax.vmap(jax.grad(_mis, argnums=(0, 1))))(a, b)
    assert np.all(np.isfinite(np.asarray(da))) and np.all(np.isfinite(np.asarray(db)))
