"""Warping functions from the unit square (single sample; vmap outside)."""

import jax.numpy as jnp


def square_to_cosine_hemisphere(u):
    """Cosine-weighted direction about +z via the concentric disk map; pdf = cos(theta)/pi."""
    a = 2.0 * u[0] - 1.0
    b = 2.0 * u[1] - 1.0
    use_a = jnp.abs(a) > jnp.abs(b)
    safe_a = jnp.where(a == 0, 1.0, a)
    safe_b = jnp.where(b == 0, 1.0, b)
    r = jnp.where(use_a, a, b)
    phi = jnp.where(use_a, (jnp.pi / 4) * (b / safe_a), (jnp.pi / 2) - (jnp.pi / 4) * (a / safe_b))
    x, y = r * jnp.cos(phi), r * jnp.sin(phi)
    z = jnp.sqrt(jnp.maximum(0.0, 1.0 - x * x - y * y))
    return jnp.stack([x, y, z])


def square_to_triangle(u):
    """Uniform barycentrics (b1, b2) on a triangle (Heitz 2019 low-distortion map)."""
    swap = u[1] > u[0]
    b0 = jnp.where(swap, u[0] / 2, u[0] - u[1] / 2)
    b1 = jnp.where(swap, u[1] - u[0] / 2, u[1] / 2)
    # The map returns (b0, b1) with b2 = 1 - b0 - b1; we return weights of v1 and v2.
    return jnp.stack([b1, 1.0 - b0 - b1])
