"""Orthonormal frames and robust ray spawning (single ray; vmap outside)."""

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

#: Integer-ULP spawn offsets (Waechter & Binder, "A Fast and Robust Method for Avoiding
#: Self-Intersection", Ray Tracing Gems ch. 6): component ``i`` of a hit point moves
#: ``OFFSET_ULPS * n_i`` units in the last place of that component along the geometric normal
#: ``n``, or ``OFFSET_FLOOR * n_i`` (scaled to the dtype's precision) when ``|p_i| < OFFSET_ORIGIN``
#: (near zero, float spacing is far finer than the error of a point interpolated from vertices of
#: larger magnitude). The offset is a fixed number of float spacings of the point itself, so it is
#: invariant under scaling, and under translation it grows only as fast as the spacing of the
#: coordinates does. W&B use 256 spacings; 16 is enough here (hit points are interpolated from the
#: vertices and the triangle test is watertight: no acne on the stress suite's grazing-lit plane
#: at any translation up to 1e6), and 256 spacings of 1e5 are already 2 units: measured on the
#: half-size-1 closed box, 256 leaks light from translation 1e5 on, 16 stays closed up to 3e4 with
#: a single leaking pixel at 1e5 (``experiments/stress.py``). Those are raw world coordinates:
#: ``scene_arrays`` rebases positions on the centre of the scene's bounds by default, so moving
#: a scene no longer grows its coordinates (``tests/stress/test_rebase.py``); what remains is
#: the magnitude of a scene's own extent. Where the caller passes the hit triangle's ``extent``
#: (every spawn on a triangle but the radiosity patches' and the photon final gather's), the
#: floor is replaced by ``OFFSET_ULPS`` spacings of that extent, so the offset scales with the
#: geometry: the furnace scaled by 1e-4 is exact (``tests/stress/test_rebase.py``).
OFFSET_ULPS = 16.0
OFFSET_ORIGIN = 1.0 / 32.0
OFFSET_FLOOR = 1.0 / 65536.0

#: Shadow rays end at ``1 - SHADOW_EPSILON`` of the (unnormalised) segment to the light sample,
#: so the light's own surface is not counted as an occluder.
SHADOW_EPSILON = 2.0**-24 * 15000.0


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
    return jnp.stack([_dot(v, s), _dot(v, t), _dot(v, n)])


def to_world(v, s, t, n):
    return v[0] * s + v[1] * t + v[2] * n


def offset_origin(
    p: Float[Array, "3"], n: Float[Array, "3"], d: Float[Array, "3"], extent=None
):
    """Move ``p`` off its surface (geometric normal ``n``, any length) to the side ``d`` points
    to, by integer-ULP offsetting (see :data:`OFFSET_ULPS`). Branch-free; exact bit arithmetic on
    the float's integer representation (monotone for floats of one sign), so the result is the
    ``k``-th representable float away from ``p_i`` in the direction ``n_i`` points to.

    ``extent`` (optional; :func:`vertex_extent`): the largest coordinate of the hit triangle's
    vertices relative to ``p``. Without it, components below ``OFFSET_ORIGIN`` move by the
    absolute ``OFFSET_FLOOR`` (right for scenes of unit scale, too far for tiny ones). The error of a point interpolated on a triangle, and of the next triangle test's
    distance to it, scales with the vertices' magnitudes, not with ``|p|`` (pbrt-v4 bounds it by
    ``|b0 p0| + |b1 p1| + |b2 p2|``): on a triangle much larger than ``|p|`` (a big quad near the
    rebased origin) a spawned ray could re-hit its own face at t ~ 1e-6. With ``extent`` the point
    moves at least ``OFFSET_ULPS`` float spacings of ``extent`` along the normal, and no absolute
    floor applies."""
    dt = p.dtype
    it = jnp.int64 if dt == jnp.float64 else jnp.int32
    # float64 points carry 2^-29 of float32's relative error: same offset in ulps, finer floor
    floor = OFFSET_FLOOR * float(np.finfo(dt).eps / np.finfo(np.float32).eps)
    nn = n * lax.rsqrt(jnp.maximum(jnp.sum(n * n), jnp.finfo(dt).tiny))
    nn = jnp.where(_dot(n, d) >= 0, nn, -nn)
    k = (OFFSET_ULPS * nn).astype(it)  # truncation toward 0, as in the reference code
    bits = lax.bitcast_convert_type(p, it)
    moved = lax.bitcast_convert_type(bits + jnp.where(p < 0, -k, k), dt)
    if extent is None:
        return jnp.where(jnp.abs(p) < OFFSET_ORIGIN, p + floor * nn, moved)
    need = OFFSET_ULPS * float(np.finfo(dt).eps) * extent  # along the normal
    have = _dot(moved - p, nn)
    return moved + jnp.maximum(need - have, 0.0) * nn


def vertex_extent(v: Float[Array, "*b 3 3"], p: Float[Array, "*b 3"]) -> Float[Array, "*b"]:
    """``extent`` for :func:`offset_origin`: the largest coordinate of a point's triangle
    vertices ``v`` relative to the point ``p``."""
    return jnp.max(jnp.abs(v - p[..., None, :]), axis=(-2, -1))


def _dot(a, b):
    """3-vector dot product as multiply-adds: under ``vmap`` a ``jnp.dot`` becomes a batched dot
    op that materialises its inputs (measured: shading 20% faster, a path-tracing pass 2.8%)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]
