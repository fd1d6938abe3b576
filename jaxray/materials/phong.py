"""Energy-normalised Phong and Blinn–Phong specular lobes (cos^n), as used in the classic
"modified Phong" BRDF (Lafortune & Willems 1994) and its half-vector variant."""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ..geometry.frame import coordinate_system
from .base import AbstractBSDF, BSDFSample, as_bool, as_float, safe_div, side_scale
from .fresnel import reflect, reflect_about


def _pow(c, n):
    """c**n for c in [0, 1], 0 for c <= 0 (finite, also for n = 0)."""
    pos = c > 0
    return jnp.where(pos, jnp.exp(n * jnp.log(jnp.where(pos, c, 1.0))), jnp.where(n == 0, 1.0, 0.0))


def _sample_cos_power(u, n):
    """Direction about +z with density (n + 1)/(2 pi) cos^n(theta)."""
    cos_t = _pow(jnp.maximum(u[0], 0.0), 1.0 / (n + 1.0))
    cos_t = jnp.where(u[0] > 0, cos_t, 0.0)
    sin_t = jnp.sqrt(jnp.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * jnp.pi * u[1]
    return jnp.stack([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t])


class Phong(AbstractBSDF):
    """Energy-normalised Phong lobe: ``f = ks (n + 2)/(2 pi) max(0, cos alpha)^n`` with ``alpha``
    the angle between ``wi`` and the mirror direction of ``wo``. The albedo is exactly ``ks`` at
    normal incidence and less elsewhere. Reciprocal. Sampled from ``(n + 1)/(2 pi) cos^n alpha``
    about the mirror direction; samples below the surface are invalid (weight 0).

    Parameters: ``specular`` (RGB ``ks`` in [0, 1]), ``exponent`` (``n >= 0``), ``two_sided``."""

    specular: Float[Array, "3"]
    exponent: Float[Array, ""]
    two_sided: Bool[Array, ""]

    def __init__(self, specular: ArrayLike = 0.5, exponent: ArrayLike = 20.0, two_sided=False):
        self.specular = as_float(specular, (3,))
        self.exponent = as_float(exponent)
        self.two_sided = as_bool(two_sided)

    def _lobe(self, wo, wi):
        return _pow(jnp.dot(wi, reflect(wo)), self.exponent)

    def eval(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        ok = (wo[2] > 0) & (wi[2] > 0)
        n = self.exponent
        f = self.specular * ((n + 2.0) / (2.0 * jnp.pi)) * self._lobe(wo, wi)
        return jnp.where(ok, f * wi[2], 0.0)

    def pdf(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        ok = (wo[2] > 0) & (wi[2] > 0)
        n = self.exponent
        return jnp.where(ok, (n + 1.0) / (2.0 * jnp.pi) * self._lobe(wo, wi), 0.0)

    def sample(self, wo, u):
        s = side_scale(self.two_sided, wo)
        wo_f = wo * s
        r = reflect(wo_f)
        t1, t2 = coordinate_system(r)
        loc = _sample_cos_power(u, self.exponent)
        wi = loc[0] * t1 + loc[1] * t2 + loc[2] * r
        n = self.exponent
        pdf = (n + 1.0) / (2.0 * jnp.pi) * _pow(loc[2], n)
        ok = (wo_f[2] > 0) & (wi[2] > 0) & (pdf > 0)
        weight = self.specular * ((n + 2.0) / (n + 1.0) * wi[2])
        return BSDFSample(
            wi=wi * s,
            pdf=jnp.where(ok, pdf, 0.0),
            weight=jnp.where(ok, weight, 0.0),
            delta=jnp.asarray(False),
            eta=jnp.ones((), wi.dtype),
        )


class BlinnPhong(AbstractBSDF):
    """Energy-normalised Blinn–Phong lobe: ``f = ks N(n) cos^n theta_h`` with the half vector
    ``h = normalize(wo + wi)`` and ``N(n) = (n + 2)(n + 4) / (8 pi (2^(-n/2) + n))``, the exact
    normalisation for which the albedo at normal incidence is ``ks`` (Giesen 2009; ``n = 0`` is
    Lambertian). Reciprocal. Sampled by drawing ``h`` from ``(n + 1)/(2 pi) cos^n theta_h`` and
    reflecting ``wo`` about it (density ``/ (4 wo.h)``).

    Parameters: ``specular`` (RGB ``ks`` in [0, 1]), ``exponent`` (``n >= 0``), ``two_sided``."""

    specular: Float[Array, "3"]
    exponent: Float[Array, ""]
    two_sided: Bool[Array, ""]

    def __init__(self, specular: ArrayLike = 0.5, exponent: ArrayLike = 20.0, two_sided=False):
        self.specular = as_float(specular, (3,))
        self.exponent = as_float(exponent)
        self.two_sided = as_bool(two_sided)

    def _norm(self):
        n = self.exponent
        return (n + 2.0) * (n + 4.0) / (8.0 * jnp.pi * (jnp.exp2(-0.5 * n) + n))

    def _half(self, wo, wi):
        h = wo + wi
        ln = jnp.sqrt(jnp.sum(h * h))
        return h / jnp.where(ln > 0, ln, 1.0), ln > 0

    def eval(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        h, okh = self._half(wo, wi)
        ok = (wo[2] > 0) & (wi[2] > 0) & okh
        f = self.specular * (self._norm() * _pow(h[2], self.exponent))
        return jnp.where(ok, f * wi[2], 0.0)

    def _pdf_h(self, h, wo):
        n = self.exponent
        return safe_div((n + 1.0) / (2.0 * jnp.pi) * _pow(h[2], n), 4.0 * jnp.dot(wo, h))

    def pdf(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        h, okh = self._half(wo, wi)
        ok = (wo[2] > 0) & (wi[2] > 0) & okh & (jnp.dot(wo, h) > 0)
        return jnp.where(ok, self._pdf_h(h, wo), 0.0)

    def sample(self, wo, u):
        s = side_scale(self.two_sided, wo)
        wo_f = wo * s
        h = _sample_cos_power(u, self.exponent)
        wi = reflect_about(wo_f, h)
        pdf = self._pdf_h(h, wo_f)
        ok = (wo_f[2] > 0) & (wi[2] > 0) & (jnp.dot(wo_f, h) > 0) & (pdf > 0)
        f = self.specular * (self._norm() * _pow(h[2], self.exponent))
        weight = safe_div(f * wi[2], pdf)
        return BSDFSample(
            wi=wi * s,
            pdf=jnp.where(ok, pdf, 0.0),
            weight=jnp.where(ok, weight, 0.0),
            delta=jnp.asarray(False),
            eta=jnp.ones((), wi.dtype),
        )
