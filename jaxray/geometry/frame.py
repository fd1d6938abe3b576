"""Orthonormal frames and robust ray spawning (single ray; vmap outside)."""

import jax.numpy as jnp
from jaxtyping import Array, Float

# Mitsuba's float32 RayEpsilon (2^-24 * 1500) and ShadowEpsilon: offsets scale with |p|, so scenes
# far from the origin keep a spawn offset above the float spacing of their coordinates.
RAY_EPSILON = 2.0**-24 * 1500.0
SHADOW_EPSILON = RAY_EPSILON * 10.0


def normalize(v: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    n = jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))
    return v / jnp.where(n > 0, n, 1.0)


def coordinate_system(n: Float[Array, "3"]) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Two tangents completing ``n`` to an orthonormal basis (Duff et al. 2017, branchless)."""
    sign = jnp.where(n[2] >= 0, 1.0, -1.0).astype(n.dtype)
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    s = jnp.stack([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])
    t = jnp.stack([b, sign + n[1] * n[1] * a, -n[1]])
    return s, t


def to_local(v, s, t, n):
    return jnp.stack([jnp.dot(v, s), jnp.dot(v, t), jnp.dot(v, n)])


def to_world(v, s, t, n):
    return v[0] * s + v[1] * t + v[2] * n


def offset_origin(p: Float[Array, "3"], n: Float[Array, "3"], d: Float[Array, "3"]):
    """Move ``p`` off its surface (geometric normal ``n``) to the side ``d`` points to."""
    mag = (1.0 + jnp.max(jnp.abs(p))) * RAY_EPSILON
    side = jnp.where(jnp.dot(n, d) >= 0, 1.0, -1.0).astype(p.dtype)
    return p + (side * mag) * n
