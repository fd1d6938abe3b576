"""Axis-aligned boxes: robust slab test (single ray; vmap outside) and host-side helpers.

The slab test is conservative in floating point (Ize 2013, "Robust BVH Ray Traversal"): the far
distance (clamped to tmax) is scaled up by 16 ulps so a box touched by a watertight triangle hit, or
holding an exact tie with the current best hit, is never culled.

Zero direction components are exact: ``inv_d = 1 / d`` is ``+-inf`` for ``d = +-0``, so along that
axis both plane distances are ``-inf`` or ``+inf`` (the ray is outside the slab: the box is culled)
or of opposite signs (the slab is ``(-inf, inf)``). A ray ON a plane of the box (``lo - o = 0``)
gives ``0 * inf = nan``; that is the one case where the slab is ``(-inf, inf)`` too (``lo <= o <=
hi``), so a nan entry distance is replaced by ``-inf`` and a nan exit distance by ``+inf``: the ray
along a box face touches the box, as a watertight triangle test on that face may hit it.
Empty boxes are stored as ``lo = +inf, hi = -inf`` and never hit (their entry is ``+inf``).
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float


class SlabRay(NamedTuple):
    o: Float[Array, "3"]
    inv_d: Float[Array, "3"]  # 1 / d, +-inf where d = +-0
    neg: Bool[Array, "3"]  # inv_d < 0: the near plane is the box's hi plane


def far_scale(dtype) -> float:
    return float(1.0 + 16.0 * np.finfo(dtype).eps)


def slab_ray(o: Float[Array, "3"], d: Float[Array, "3"]) -> SlabRay:
    inv_d = 1.0 / d  # IEEE: 1 / +-0 = +-inf, the sign of zero picks the slab's near side
    return SlabRay(o=o, inv_d=inv_d, neg=inv_d < 0)


def _entry_exit(neg, inv_d, o, lo, hi):
    """Entry and exit distance of one axis' slab; nan (ray on a plane, ``d = 0``) -> the slab is
    all of ``t``."""
    a = (lo - o) * inv_d
    b = (hi - o) * inv_d
    t0 = jnp.where(neg, b, a)
    t1 = jnp.where(neg, a, b)
    return jnp.where(jnp.isnan(t0), -jnp.inf, t0), jnp.where(jnp.isnan(t1), jnp.inf, t1)


def intersect_aabb(ray: SlabRay, lo: Float[Array, "3"], hi: Float[Array, "3"], tmax):
    """Entry distance and hit flag for the interval ``[0, tmax]``."""
    t0, t1 = _entry_exit(ray.neg, ray.inv_d, ray.o, lo, hi)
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
        t0[c], t1[c] = _entry_exit(inv_d[c] < 0, inv_d[c], o[c], lo[c], hi[c])
    tn = jnp.maximum(jnp.maximum(t0[0], t0[1]), jnp.maximum(t0[2], 0))
    # the slack also applies to tmax: a box whose entry rounds a few ulps past the current best
    # hit may still hold an exact tie (coplanar faces), which must be tested for the tie-break
    tf = jnp.minimum(jnp.minimum(jnp.minimum(t1[0], t1[1]), t1[2]), tmax) * scale
    return tn <= tf, tn
