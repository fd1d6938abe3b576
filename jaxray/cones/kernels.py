"""Radially symmetric 2-D photon density kernels with exact normalisation and exact derivatives.

Every kernel is written as a *profile* ``p(u; s)`` of the normalised squared distance
``u = d^2 / r^2`` on the support ``u < 1`` and a *mass* ``m(s) = int_0^1 p(u) du``. Because
``dA = pi r^2 du`` on the tangent plane, ::

    K(d; r, s) = p(d^2 / r^2; s) / (pi r^2 m(s))        (zero for d >= r)

integrates to exactly 1 over the disc of radius ``r`` for every ``r`` and shape parameter ``s``.

Kernels (``KERNELS``):

``box``
    Constant, the classical ``1 / (pi r^2)`` estimator.
``cone``
    Jensen's cone filter ``1 - d / (s r)`` (``s >= 1``, his ``k``), mass ``1 - 2 / (3 s)``.
``epanechnikov``
    ``1 - u`` (mass 1/2), the MSE-optimal kernel of density estimation; consistent with k-NN.
``gaussian``
    The Gaussian cone: a Gaussian ``exp(-s u / 2)`` (``sigma = r / sqrt(s)``) truncated at
    ``r`` and shifted so that it reaches zero there, ``exp(-s u / 2) - exp(-s / 2)``, with its
    exact mass ``(2 / s) (1 - exp(-s / 2)) - exp(-s / 2)``. Continuous at the boundary, so an
    estimate is a continuous function of ``r`` and its pathwise derivative is the derivative.
``gaussian_truncated``
    The plain truncated Gaussian ``exp(-s u / 2)``, exactly normalised by its truncated mass
    ``(2 / s) (1 - exp(-s / 2))``. Unbiased in the mean, but discontinuous at ``d = r``: the
    derivative of an estimate in ``r`` then has a boundary term (photons entering the support)
    that a pathwise gradient misses, so it is not offered for fitting.
``gaussian_naive``
    Pavicic's Gaussian weight as printed in Jensen's book,
    ``alpha (1 - (1 - exp(-beta u / 2)) / (1 - exp(-beta)))`` (alpha 0.918, beta 1.953), used with
    the box normalisation ``1 / (pi r^2)``. Its integral over the disc is 0.531: it underestimates
    radiance by 47 % (Qin et al., TVCG 2014). Kept to report that bias beside the others.

The shape parameter ``s`` is differentiable for ``cone`` and the Gaussians; ``box`` and
``epanechnikov`` ignore it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp

_ALPHA_NAIVE = 0.918
_BETA_NAIVE = 1.953


@dataclasses.dataclass(frozen=True)
class Kernel:
    name: str
    #: p(u, s) on 0 <= u < 1.
    profile: Callable
    #: u * dp/du (finite at u = 0 also for the cone, whose dp/du is not).
    u_dprofile_du: Callable
    #: dp/ds.
    dprofile_ds: Callable
    #: m(s) = int_0^1 p(u, s) du (1 for ``gaussian_naive``, which is not normalised on purpose).
    mass: Callable
    #: dm/ds.
    dmass_ds: Callable
    #: P(u, s) = int_0^u p(v, s) dv on 0 <= u <= 1 (P(1, s) = m(s), except for
    #: ``gaussian_naive``): the kernel's mass within ``d <= sqrt(u) r``, for the boundary
    #: correction (:func:`support_fraction`).
    integral: Callable
    #: Default shape parameter.
    shape: float
    #: Whether the kernel vanishes at d = r (estimates continuous in r; pathwise gradients exact).
    continuous: bool
    #: Whether the shape parameter changes the kernel.
    has_shape: bool


def _zero(u, s):
    return jnp.zeros_like(u * s)


def _one(s):
    return jnp.ones_like(s)


def _zero_s(s):
    return jnp.zeros_like(s)


def _gauss_mass(s):
    e = jnp.exp(-0.5 * s)
    return 2.0 / s * (1.0 - e) - e


def _gauss_dmass(s):
    e = jnp.exp(-0.5 * s)
    return -2.0 / (s * s) * (1.0 - e) + e / s + 0.5 * e


def _trunc_mass(s):
    return 2.0 / s * (1.0 - jnp.exp(-0.5 * s))


def _trunc_dmass(s):
    e = jnp.exp(-0.5 * s)
    return -2.0 / (s * s) * (1.0 - e) + e / s


_NAIVE_DEN = 1.0 - jnp.exp(-_BETA_NAIVE)

KERNELS: dict[str, Kernel] = {
    "box": Kernel(
        "box",
        profile=lambda u, s: jnp.ones_like(u * s),
        u_dprofile_du=_zero,
        dprofile_ds=_zero,
        mass=_one,
        dmass_ds=_zero_s,
        integral=lambda u, s: u * jnp.ones_like(s),
        shape=1.0,
        continuous=False,
        has_shape=False,
    ),
    "cone": Kernel(
        "cone",
        profile=lambda u, s: 1.0 - jnp.sqrt(u) / s,
        u_dprofile_du=lambda u, s: -0.5 * jnp.sqrt(u) / s,
        dprofile_ds=lambda u, s: jnp.sqrt(u) / (s * s),
        mass=lambda s: 1.0 - 2.0 / (3.0 * s),
        dmass_ds=lambda s: 2.0 / (3.0 * s * s),
        integral=lambda u, s: u - 2.0 / 3.0 * u**1.5 / s,  # u**1.5: finite derivative at 0
        shape=1.0,
        continuous=True,
        has_shape=True,
    ),
    "epanechnikov": Kernel(
        "epanechnikov",
        profile=lambda u, s: (1.0 - u) * jnp.ones_like(s),
        u_dprofile_du=lambda u, s: -u * jnp.ones_like(s),
        dprofile_ds=_zero,
        mass=lambda s: 0.5 * jnp.ones_like(s),
        dmass_ds=_zero_s,
        integral=lambda u, s: (u - 0.5 * u * u) * jnp.ones_like(s),
        shape=1.0,
        continuous=True,
        has_shape=False,
    ),
    "gaussian": Kernel(
        "gaussian",
        profile=lambda u, s: jnp.exp(-0.5 * s * u) - jnp.exp(-0.5 * s),
        u_dprofile_du=lambda u, s: -0.5 * s * u * jnp.exp(-0.5 * s * u),
        dprofile_ds=lambda u, s: -0.5 * u * jnp.exp(-0.5 * s * u) + 0.5 * jnp.exp(-0.5 * s),
        mass=_gauss_mass,
        dmass_ds=_gauss_dmass,
        integral=lambda u, s: 2.0 / s * (1.0 - jnp.exp(-0.5 * s * u)) - u * jnp.exp(-0.5 * s),
        shape=4.0,
        continuous=True,
        has_shape=True,
    ),
    "gaussian_truncated": Kernel(
        "gaussian_truncated",
        profile=lambda u, s: jnp.exp(-0.5 * s * u),
        u_dprofile_du=lambda u, s: -0.5 * s * u * jnp.exp(-0.5 * s * u),
        dprofile_ds=lambda u, s: -0.5 * u * jnp.exp(-0.5 * s * u),
        mass=_trunc_mass,
        dmass_ds=_trunc_dmass,
        integral=lambda u, s: 2.0 / s * (1.0 - jnp.exp(-0.5 * s * u)),
        shape=_BETA_NAIVE,
        continuous=False,
        has_shape=True,
    ),
    "gaussian_naive": Kernel(
        "gaussian_naive",
        profile=lambda u, s: _ALPHA_NAIVE
        * (1.0 - (1.0 - jnp.exp(-0.5 * _BETA_NAIVE * u)) / _NAIVE_DEN)
        * jnp.ones_like(s),
        u_dprofile_du=lambda u, s: -_ALPHA_NAIVE
        * 0.5
        * _BETA_NAIVE
        * u
        * jnp.exp(-0.5 * _BETA_NAIVE * u)
        / _NAIVE_DEN
        * jnp.ones_like(s),
        dprofile_ds=_zero,
        mass=_one,
        dmass_ds=_zero_s,
        integral=lambda u, s: _ALPHA_NAIVE
        * (u - (u - 2.0 / _BETA_NAIVE * (1.0 - jnp.exp(-0.5 * _BETA_NAIVE * u))) / _NAIVE_DEN)
        * jnp.ones_like(s),
        shape=_BETA_NAIVE,
        continuous=False,
        has_shape=False,
    ),
}

#: Smallest and largest radius the kernels evaluate (in scene units); radii outside are clamped,
#: so gradients stay finite for r -> 0 and r -> infinity (the clamped side has zero gradient).
R_MIN = 1e-6
R_MAX = 1e12


def get_kernel(name: str) -> Kernel:
    from .._errors import ConfigError

    if name not in KERNELS:
        raise ConfigError(f"kernel is {name!r}; expected one of {sorted(KERNELS)}")
    return KERNELS[name]


def evaluate(kernel: Kernel, d2, r, shape):
    """K(d; r, s) for squared distances ``d2``, with ``r`` clamped to [R_MIN, R_MAX]; zero outside
    the support. Plain jnp (autodiff through it is fine for smooth kernels; the estimators use the
    exact rule in :func:`jaxray.cones.estimate.kernel_sum`)."""
    r = jnp.clip(r, R_MIN, R_MAX)
    r2 = r * r
    u = d2 / r2
    inside = u < 1.0
    us = jnp.where(inside, u, 0.0)
    norm = 1.0 / (jnp.pi * r2 * kernel.mass(shape))
    return jnp.where(inside, kernel.profile(us, shape) * norm, 0.0)


def support_fraction(kernel: Kernel, support, r, shape):
    """The fraction of the kernel's mass that lies on the surface around each point, for the
    boundary correction: near an edge or a corner part of the disc of radius ``r`` is off the
    surface, no photon can land there, and an estimate normalised over the whole disc is biased
    low by exactly this fraction (for a locally constant density). ``support`` (Q, D) holds the
    distance from each point to the surface's edge in ``D`` equally spaced directions of its
    tangent plane (the region is taken star-shaped around the point: in the sector of direction
    ``d`` it reaches ``b_d``), so the fraction is ``(1 / D) sum_d P(min(1, b_d / r)^2) / P(1)``
    with ``P`` the kernel's radial integral. Continuous and differentiable in ``r`` and the
    shape (the kink at ``r = b_d`` has one-sided derivatives); in (0, 1]."""
    rc = jnp.clip(r, R_MIN, R_MAX)[:, None]
    t = jnp.minimum(support / rc, 1.0)
    frac = jnp.mean(kernel.integral(t * t, shape), axis=1) / kernel.integral(
        jnp.ones_like(shape), shape)
    return jnp.clip(frac, SUPPORT_MIN, 1.0)


#: Smallest support fraction the boundary correction divides by (a point in a 90-degree corner
#: keeps 1/4 of the disc; only a point on a sliver of surface would get less).
SUPPORT_MIN = 0.05
