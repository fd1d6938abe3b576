"""Axis-aligned boxes: robust slab test (single ray; vmap outside) and host-side helpers.

The slab test is conservative in floating point (Ize 2013, "Robust BVH Ray Traversal"): the far
distance (clamped to tmax) is scaled up by 16 ulps so a box touched by a watertight triangle hit, or
holding an exact tie with the current best hit, is never culled.
Zero direction components are replaced by a tiny signed value so no ``0 * inf = nan`` appears.
Empty boxes are stored as ``lo = +inf, hi = -inf`` and never hit.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float


class SlabRay(NamedTuple):
    o: Float[Array, "3"]
    inv_d: Float[Array, "3"]
    neg: Bool[Array, "3"]  # inv_d < 0: the near plane is the box's hi plane


def far_scale(dtype) -> float:
    return float(1.0 + 16.0 * np.finfo(dtype).eps)


def slab_ray(o: Float[Array, "3"], d: Float[Array, "3"]) -> SlabRay:
    tiny = jnp.asarray(np.finfo(d.dtype).tiny ** 0.5, d.dtype)
    safe = jnp.where(jnp.abs(d) < tiny, jnp.where(d < 0, -tiny, tiny), d)
    inv_d = 1.0 / safe
    return SlabRay(o=o, inv_d=inv_d, neg=inv_d < 0)


def intersect_aabb(ray: SlabRay, lo: Float[Array, "3"], hi: Float[Array, "3"], tmax):
    """Entry distance and hit flag for the interval ``[0, tmax]``."""
    near = jnp.where(ray.neg, hi, lo)
    far = jnp.where(ray.neg, lo, hi)
    t0 = (near - ray.o) * ray.inv_d
    t1 = (far - ray.o) * ray.inv_d
    tn = jnp.maximum(jnp.max(t0, axis=-1), 0)
    tf = jnp.minimum(jnp.min(t1, axis=-1), tmax) * far_scale(lo.dtype)
    return tn <= tf, tn


def empty_box(dtype=np.float32) -> np.ndarray:
    return np.array([np.inf] * 3 + [-np.inf] * 3, dtype=dtype)


def intersect_aabb_soa(o, inv_d, lo, hi, tmax, scale):
    """Elementwise (broadcasting) slab test on 3-lists of components; returns ``(hit, t_entry)``.
    Same result as :func:`intersect_aabb`; used by batched traversal to avoid small trailing axes."""
    t0 = [None] * 3
    t1 = [None] * 3
    for c in range(3):
        neg = inv_d[c] < 0
        a = (lo[c] - o[c]) * inv_d[c]
        b = (hi[c] - o[c]) * inv_d[c]
        t0[c] = jnp.where(neg, b, a)
        t1[c] = jnp.where(neg, a, b)
    tn = jnp.maximum(jnp.maximum(t0[0], t0[1]), jnp.maximum(t0[2], 0))
    # the slack also applies to tmax: a box whose entry rounds a few ulps past the current best
    # hit may still hold an exact tie (coplanar faces), which must be tested for the tie-break
    tf = jnp.minimum(jnp.minimum(jnp.minimum(t1[0], t1[1]), t1[2]), tmax) * scale
    return tn <= tf, tn
