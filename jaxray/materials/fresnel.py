"""Fresnel equations and the reflect/refract helpers of the local shading frame (+z = normal).

Conventions follow Mitsuba 3 (``mitsuba/render/fresnel.h``) so values agree to float precision:
``eta`` is the relative index of refraction of the interface (inside over outside); a positive
``cos_theta_i`` means the incident direction lies on the outside (+z) half-space.
Single sample; vmap outside. Every function is finite for every finite input (grazing angles,
``eta == 1``, total internal reflection).
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def _safe_sqrt(x):
    """sqrt(max(x, 0)) with finite gradients (also at and below 0)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def fresnel_dielectric_polarized(
    cos_theta_i: Float[ArrayLike, ""], eta: Float[ArrayLike, ""]
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Power reflectances ``(R_s, R_p)`` of a dielectric interface for s- and p-polarised light
    (the unpolarised value is their mean). Both are 1 under total internal reflection, 0 for
    ``eta == 1``; ``R_p`` vanishes at Brewster's angle ``atan(eta)``."""
    cos_theta_i = jnp.asarray(cos_theta_i, float)
    eta = jnp.asarray(eta, float)
    outside = cos_theta_i >= 0
    eta_it = jnp.where(outside, eta, 1.0 / eta)
    eta_ti = 1.0 / eta_it
    cos_t2 = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * eta_ti * eta_ti
    ci = jnp.abs(cos_theta_i)
    ct = _safe_sqrt(cos_t2)
    den_s = ci + eta_it * ct
    den_p = ct + eta_it * ci
    a_s = jnp.where(den_s > 0, (ci - eta_it * ct) / jnp.where(den_s > 0, den_s, 1.0), 1.0)
    a_p = jnp.where(den_p > 0, (ct - eta_it * ci) / jnp.where(den_p > 0, den_p, 1.0), 1.0)
    tir = cos_t2 <= 0
    r_s = jnp.where(tir, 1.0, a_s * a_s)
    r_p = jnp.where(tir, 1.0, a_p * a_p)
    matched = eta == 1
    return jnp.where(matched, 0.0, r_s), jnp.where(matched, 0.0, r_p)


def fresnel_dielectric(
    cos_theta_i: Float[ArrayLike, ""], eta: Float[ArrayLike, ""]
) -> tuple[Float[Array, ""], Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """Unpolarised Fresnel reflectance of a dielectric interface (Mitsuba's ``fresnel``).

    Returns ``(F, cos_theta_t, eta_it, eta_ti)``: the reflectance, the signed cosine of the
    refracted direction (opposite sign to ``cos_theta_i``; 0 under total internal reflection),
    and the relative IORs along (``eta_it``) and against (``eta_ti = 1/eta_it``) the path of
    the refracted ray. ``F = 1`` under total internal reflection, ``F = 0`` for ``eta == 1``,
    ``F = 1`` at exactly grazing incidence (unless ``eta == 1``).
    """
    cos_theta_i = jnp.asarray(cos_theta_i, float)
    eta = jnp.asarray(eta, float)
    outside = cos_theta_i >= 0
    eta_it = jnp.where(outside, eta, 1.0 / eta)
    eta_ti = 1.0 / eta_it
    cos_t2 = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * eta_ti * eta_ti
    ci = jnp.abs(cos_theta_i)
    ct = _safe_sqrt(cos_t2)
    matched = eta == 1
    special = matched | (ci == 0)
    # Lanes whose value is fixed below evaluate the formula at benign stand-in values, so that
    # neither the value nor its gradient can become non-finite.
    fixed = special | (cos_t2 <= 0)
    ci_ = jnp.where(fixed, 0.5, ci)
    ct_ = jnp.where(fixed, 0.5, ct)
    a_s = (ci_ - eta_it * ct_) / (ci_ + eta_it * ct_)
    a_p = (ct_ - eta_it * ci_) / (ct_ + eta_it * ci_)
    r = 0.5 * (a_s * a_s + a_p * a_p)
    r = jnp.where(cos_t2 <= 0, 1.0, r)  # total internal reflection
    r = jnp.where(special, jnp.where(matched, 0.0, 1.0), r)
    cos_theta_t = jnp.where(cos_theta_i >= 0, -ct, ct)
    return r, cos_theta_t, eta_it, eta_ti


def fresnel_conductor(
    cos_theta_i: Float[ArrayLike, ""],
    eta: Float[ArrayLike, "*c"],
    k: Float[ArrayLike, "*c"],
) -> Float[Array, "*c"]:
    """Unpolarised Fresnel reflectance of a conductor with complex relative IOR ``eta + i k``
    (Mitsuba's ``fresnel_conductor``; exact, not the Schlick or "artist" approximation).
    ``eta``/``k`` may be RGB triples. Light is assumed to arrive from outside: ``|cos_theta_i|``
    is used. ``k = 0`` gives the dielectric reflectance from outside."""
    c = jnp.minimum(jnp.abs(jnp.asarray(cos_theta_i, float)), 1.0)
    eta = jnp.asarray(eta, float)
    k = jnp.asarray(k, float)
    c2 = c * c
    s2 = 1.0 - c2
    s4 = s2 * s2
    t1 = eta * eta - k * k - s2
    a2pb2 = _safe_sqrt(t1 * t1 + 4.0 * k * k * eta * eta)
    a = _safe_sqrt(0.5 * (a2pb2 + t1))
    term1 = a2pb2 + c2
    term2 = 2.0 * c * a
    den1 = term1 + term2
    r_s = jnp.where(den1 > 0, (term1 - term2) / jnp.where(den1 > 0, den1, 1.0), 1.0)
    term3 = a2pb2 * c2 + s4
    term4 = term2 * s2
    den2 = term3 + term4
    r_p = r_s * jnp.where(den2 > 0, (term3 - term4) / jnp.where(den2 > 0, den2, 1.0), 1.0)
    return jnp.clip(0.5 * (r_s + r_p), 0.0, 1.0)


def reflect(w: Float[Array, "3"]) -> Float[Array, "3"]:
    """Mirror ``w`` about the +z normal."""
    return w * jnp.array([-1.0, -1.0, 1.0], w.dtype)


def reflect_about(w: Float[Array, "3"], m: Float[Array, "3"]) -> Float[Array, "3"]:
    """Mirror ``w`` about the unit vector ``m`` (a microfacet normal)."""
    return 2.0 * jnp.dot(w, m) * m - w


def refract(
    w: Float[Array, "3"], cos_theta_t: Float[Array, ""], eta_ti: Float[Array, ""]
) -> Float[Array, "3"]:
    """Refract ``w`` through the z = 0 interface given the outputs of :func:`fresnel_dielectric`."""
    return jnp.stack([-eta_ti * w[0], -eta_ti * w[1], cos_theta_t])
