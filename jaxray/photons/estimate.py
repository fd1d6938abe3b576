"""Photon density estimation: reflected radiance ``L(x, wo) = sum_p K(|x - x_p|; r) f(x, wo, wi_p)
Phi_p`` over the photons near ``x`` (Jensen 2001, ch. 7), with kernels normalised to integrate to
one over the disc of radius ``r``:

- ``box``: ``K = 1 / (pi r^2)``;
- ``cone`` (Jensen's cone filter with ``k = 1``): ``K = 3 (1 - d / r) / (pi r^2)``, since
  ``int_disc (1 - d / r) dA = pi r^2 / 3``.

Two gathers: k-nearest (``r`` = distance to the ``k``-th nearest accepted photon, or the maximum
search radius when fewer are found; Jensen's estimate) and fixed radius (every photon within ``r``).
Photons pass the *normal test* only when their surface normal is within ``acos(normal_cos)`` of the
query's: this keeps photons on the other side of a thin wall (opposite normal) or on a
perpendicular neighbouring surface out of the estimate. The BSDF is evaluated per photon, so glossy
and one-sided surfaces are estimated correctly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..geometry.frame import coordinate_system, to_local
from ..integrators.path import _bsdf, _dispatch
from ..scene.arrays import SceneArrays
from .grid import HashGrid, accumulate, gather
from .record import Photons

KERNELS = ("box", "cone")


def kernel_weight(
    kernel: str, d2: Float[Array, "*b"], r2: Float[Array, "*b"]
) -> Float[Array, "*b"]:
    """Kernel value at squared distance ``d2`` for radius ``sqrt(r2)``; zero outside. Integrates to
    one over the disc."""
    ok = (d2 < r2) & (r2 > 0)
    safe_r2 = jnp.where(r2 > 0, r2, 1.0)
    area = jnp.pi * safe_r2
    if kernel == "box":
        w = 1.0 / area
    elif kernel == "cone":
        w = 3.0 * (1.0 - jnp.sqrt(jnp.where(ok, d2 / safe_r2, 0.0))) / area
    else:
        raise ValueError(f"kernel is {kernel!r}; expected one of {KERNELS}")
    return jnp.where(ok, w, 0.0)


def bsdf_value(
    scene: SceneArrays,
    mat: Int[Array, ""],
    n: Float[Array, 3],
    wo: Float[Array, 3],
    wi: Float[Array, "C 3"],
) -> Float[Array, "C 3"]:
    """``f(x, wo, wi)`` (without the cosine) of material ``mat`` with normal ``n`` for a chunk of
    photon directions ``wi``."""
    s, t = coordinate_system(n)
    kind, tables = _bsdf(scene, mat)
    wo_l = to_local(wo, s, t, n)

    def one(w):
        wi_l = to_local(w, s, t, n)
        f = _dispatch(kind, tables, "eval", wo_l, wi_l)
        c = jnp.abs(wi_l[2])
        return jnp.where(c > 1e-6, f / jnp.where(c > 1e-6, c, 1.0), 0.0)

    return jax.vmap(one)(wi)


def _accepted(photons: Photons, select, n, idx, normal_cos):
    ok = photons.valid[idx] & (jnp.sum(photons.normal[idx] * n, axis=-1) >= normal_cos)
    return ok if select is None else ok & select[idx]


def radiance_knn(
    scene: SceneArrays,
    photons: Photons,
    grid: HashGrid,
    x: Float[Array, "Q 3"],
    n: Float[Array, "Q 3"],
    wo: Float[Array, "Q 3"],
    mat: Int[Array, " Q"],
    *,
    max_radius: Float[Array, ""] | float,
    k: int,
    kernel: str = "cone",
    normal_cos: float = 0.8,
    select: Bool[Array, " M"] | None = None,
    reach: int = 1,
) -> tuple[Float[Array, "Q 3"], Bool[Array, " Q"]]:
    """Jensen's k-nearest radiance estimate (photons selected by ``select`` that pass the normal
    test). Returns (radiance, whether more than ``k`` photons were within ``max_radius``)."""
    nb = gather(
        grid,
        x,
        max_radius,
        k=k,
        reach=reach,
        accept=lambda q_n, idx: _accepted(photons, select, q_n, idx, normal_cos),
        query_data=n,
    )
    r_max2 = jnp.broadcast_to(jnp.asarray(max_radius, x.dtype) ** 2, x.shape[:1])
    r2 = jnp.where(nb.count >= k, nb.dist2[:, k - 1], r_max2)
    # Photons exactly at the k-th distance would get zero weight with a strict test: widen by one
    # ulp-scale factor so the k-th photon counts (box kernel) or weighs ~0 (cone kernel).
    r2 = r2 * (1.0 + 1e-6)

    def one(idx, d2, r2, n, wo, mat):
        real = idx < photons.valid.shape[0]
        i = jnp.where(real, idx, 0)
        f = bsdf_value(scene, mat, n, wo, photons.wi[i])
        w = kernel_weight(kernel, jnp.where(real, d2, jnp.inf), r2)
        return jnp.sum(jnp.where(real[:, None], w[:, None] * f * photons.power[i], 0.0), axis=0)

    radiance = jax.vmap(one)(nb.idx, nb.dist2, r2, n, wo, mat)
    return radiance, nb.overflow


def radiance_radius(
    scene: SceneArrays,
    photons: Photons,
    grid: HashGrid,
    x: Float[Array, "Q 3"],
    n: Float[Array, "Q 3"],
    wo: Float[Array, "Q 3"],
    mat: Int[Array, " Q"],
    *,
    radius: Float[Array, "*Q"] | float,
    kernel: str = "box",
    normal_cos: float = 0.8,
    select: Bool[Array, " M"] | None = None,
    reach: int = 1,
) -> tuple[Float[Array, "Q 3"], Int[Array, " Q"]]:
    """Fixed-radius radiance estimate over every accepted photon within ``radius`` (scalar or per
    query). Returns (radiance, number of accepted photons)."""
    flux, count, _ = flux_within(
        scene,
        photons,
        grid,
        x,
        n,
        wo,
        mat,
        radius=radius,
        kernel=kernel,
        normal_cos=normal_cos,
        select=select,
        reach=reach,
    )
    return flux, count


def flux_within(
    scene: SceneArrays,
    photons: Photons,
    grid: HashGrid,
    x: Float[Array, "Q 3"],
    n: Float[Array, "Q 3"],
    wo: Float[Array, "Q 3"],
    mat: Int[Array, " Q"],
    *,
    radius: Float[Array, "*Q"] | float,
    kernel: str | None = None,
    normal_cos: float = 0.8,
    select: Bool[Array, " M"] | None = None,
    reach: int = 1,
) -> tuple[Float[Array, "Q 3"], Int[Array, " Q"], Int[Array, " Q"]]:
    """``sum_p K f Phi_p`` over the accepted photons within ``radius`` (``kernel=None``: no kernel,
    the plain ``sum_p f Phi_p`` that SPPM accumulates). Returns (sum, accepted photons, all
    photons within the radius)."""
    radii = jnp.broadcast_to(jnp.asarray(radius, x.dtype), x.shape[:1])

    def contribution(qd, idx, d2):
        n, wo, mat, r = qd
        ok = _accepted(photons, select, n, idx, normal_cos)
        f = bsdf_value(scene, mat, n, wo, photons.wi[idx]) * photons.power[idx]
        if kernel is not None:
            f = f * kernel_weight(kernel, d2, jnp.broadcast_to(r * r, d2.shape))[:, None]
        return jnp.where(ok[:, None], f, 0.0), ok.astype(jnp.int32)

    (flux, accepted), count = accumulate(
        grid, x, radii, contribution, query_data=(n, wo, mat, radii), reach=reach
    )
    return flux, accepted, count
