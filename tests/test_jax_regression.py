"""Guard against jax/jaxlib 0.10.2's CPU miscompilation of jit(vmap(...)) (jax-ml/jax#39103).

The pattern (a vmapped small mat-vec followed by a reduction) is exactly what per-ray geometry code
does, so a JAX that gets it wrong must never run jaxray silently."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def test_jax_version_is_not_the_miscompiling_release():
    assert jax.__version__ != "0.10.2"


@pytest.mark.parametrize("n", [32_769, 65_537])
def test_jit_of_vmap_matches_eager(n):
    i = jnp.arange(n, dtype=jnp.float32)
    x = jnp.stack((i, jnp.zeros_like(i), jnp.zeros_like(i)), axis=1)
    matrix = jnp.eye(3, dtype=jnp.float32)

    def f(x):
        return jax.vmap(lambda row: jnp.sum((matrix @ row) ** 2))(x)

    eager = np.asarray(f(x))
    jitted = np.asarray(jax.jit(f)(x))
    np.testing.assert_array_equal(jitted, eager)
    assert eager[-1] == np.float32((n - 1) ** 2)


def test_jit_of_vmapped_ray_kernel_matches_eager():
    key = jax.random.key(3)
    o, d = jax.random.normal(key, (2, 40_000, 3))
    rot = jnp.asarray(np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0], jnp.float32)

    def f(o, d):
        return jax.vmap(lambda a, b: jnp.sum((rot @ a) * (rot @ b)) / jnp.sum(b * b))(o, d)

    # Fused multiply-adds change the last bits under jit; the miscompilation changed whole values.
    np.testing.assert_allclose(
        np.asarray(jax.jit(f)(o, d)), np.asarray(f(o, d)), rtol=1e-5, atol=1e-5
    )
