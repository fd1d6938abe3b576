"""Microfacet normal distributions and the Torrance–Sparrow reflector.

Distributions are final Modules with one array leaf ``alpha`` (isotropic roughness, the RMS slope
for Beckmann, the Trowbridge–Reitz width for GGX; clamped to >= 1e-4 inside like Mitsuba, so
``alpha -> 0`` stays finite). Formulas follow Mitsuba 3's ``MicrofacetDistribution`` so that
``eval`` agrees with Mitsuba's ``roughconductor``:

* ``Beckmann``: ``D(m) = exp(-tan^2 / a^2) / (pi a^2 cos^4)``, Smith ``G1`` by Walter et al.'s
  rational approximation; sampled proportionally to ``D(m) cos theta_m`` (all normals).
* ``GGX``: ``D(m) = 1 / (pi a^2 (x^2/a^2 + y^2/a^2 + z^2)^2)``, exact Smith ``G1``; sampled from
  the distribution of *visible* normals (Heitz 2018), density ``G1(wo) max(0, wo.m) D(m) / wo.z``.

The sampling strategy is a property of the class (no per-instance flag), so a table of materials
of one distribution class stacks leaf-wise.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from .base import AbstractBSDF, BSDFSample, as_bool, as_float, safe_div, side_scale
from .fresnel import _safe_sqrt, fresnel_conductor, reflect_about

ALPHA_MIN = 1e-4


def half_vector(wo, wi):
    """normalize(wo + wi) and whether it exists (wo != -wi)."""
    h = wo + wi
    ln = jnp.sqrt(jnp.sum(h * h))
    return h / jnp.where(ln > 0, ln, 1.0), ln > 0


class AbstractMicrofacetDistribution(eqx.Module):
    alpha: eqx.AbstractVar[Float[Array, ""]]
    sample_visible: ClassVar[bool]

    def _a(self):
        return jnp.maximum(self.alpha, ALPHA_MIN)

    @abc.abstractmethod
    def D(self, m: Float[Array, "3"]) -> Float[Array, ""]:
        """Normal distribution (projected area normalised: integral of D(m) m.z dm = 1)."""

    @abc.abstractmethod
    def G1(self, v: Float[Array, "3"], m: Float[Array, "3"]) -> Float[Array, ""]:
        """Smith masking of direction ``v`` for microfacet ``m``; 0 on the wrong side."""

    @abc.abstractmethod
    def sample(self, wo: Float[Array, "3"], u: Float[Array, "2"]) -> Float[Array, "3"]:
        """Draw a microfacet normal (upper hemisphere) for the outgoing direction ``wo``."""

    @abc.abstractmethod
    def pdf(self, wo: Float[Array, "3"], m: Float[Array, "3"]) -> Float[Array, ""]:
        """Solid-angle density of ``sample(wo, .)`` producing ``m``."""

    def _g1_guard(self, v, m, g):
        g = jnp.where(v[0] * v[0] + v[1] * v[1] == 0, 1.0, g)
        return jnp.where(jnp.dot(v, m) * v[2] <= 0, 0.0, g)

    def _tan2_alpha2(self, v):
        a = self._a()
        xy = (a * v[0]) ** 2 + (a * v[1]) ** 2
        return safe_div(xy, v[2] * v[2]), xy


class Beckmann(AbstractMicrofacetDistribution):
    """Beckmann–Spizzichino distribution; ``alpha`` = RMS slope (> 0)."""

    #: Class constant (not a field): ``sample`` draws all normals, like Mitsuba's
    #: ``sample_visible=False``.
    sample_visible: ClassVar[bool] = False
    alpha: Float[Array, ""]

    def __init__(self, alpha: ArrayLike = 0.1):
        self.alpha = as_float(alpha)

    def D(self, m):
        a = self._a()
        # Below cos = 1e-4 the exponential underflows for any alpha <= 1e3; evaluating there at a
        # stand-in cosine keeps gradients finite (1/cos^8 would overflow float32).
        live = m[2] > 1e-4
        c = jnp.where(live, m[2], 1.0)
        c2 = c * c
        e = ((m[0] / a) ** 2 + (m[1] / a) ** 2) / c2
        d = jnp.exp(-e) / (jnp.pi * a * a * c2 * c2)
        return jnp.where(live & (d * c > 1e-20), d, 0.0)

    def G1(self, v, m):
        t2a2, _xy = self._tan2_alpha2(v)
        big = t2a2 <= 1.0 / (1.6 * 1.6)
        x = jnp.where(t2a2 > 0, t2a2, 1.0)
        a = 1.0 / jnp.sqrt(x)
        g = (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
        g = jnp.where(big, 1.0, g)
        g = jnp.where(jnp.isinf(t2a2) | (v[2] == 0), 0.0, g)
        return self._g1_guard(v, m, g)

    def sample(self, wo, u):
        a = self._a()
        tan_t = a * _safe_sqrt(-jnp.log1p(-jnp.minimum(u[0], 1.0 - 1e-7)))
        cos_t = 1.0 / jnp.sqrt(1.0 + tan_t * tan_t)
        sin_t = tan_t * cos_t
        phi = 2.0 * jnp.pi * u[1]
        return jnp.stack([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t])

    def pdf(self, wo, m):
        return self.D(m) * jnp.maximum(m[2], 0.0)


class GGX(AbstractMicrofacetDistribution):
    """Trowbridge–Reitz (GGX) distribution with visible-normal sampling; ``alpha`` > 0."""

    #: Class constant (not a field): ``sample`` draws visible normals.
    sample_visible: ClassVar[bool] = True
    alpha: Float[Array, ""]

    def __init__(self, alpha: ArrayLike = 0.1):
        self.alpha = as_float(alpha)

    def D(self, m):
        a = self._a()
        q = (m[0] / a) ** 2 + (m[1] / a) ** 2 + m[2] * m[2]
        d = safe_div(1.0, jnp.pi * a * a * q * q)
        return jnp.where((m[2] > 0) & (d * m[2] > 1e-20), d, 0.0)

    def G1(self, v, m):
        t2a2, _ = self._tan2_alpha2(v)
        g = 2.0 / (1.0 + jnp.sqrt(1.0 + t2a2))
        g = jnp.where(v[2] == 0, 0.0, g)
        return self._g1_guard(v, m, g)

    def sample(self, wo, u):
        a = self._a()
        # Heitz 2018, "Sampling the GGX distribution of visible normals"; wo on the upper side.
        v = jnp.stack([a * wo[0], a * wo[1], jnp.maximum(wo[2], 0.0)])
        lv2 = jnp.sum(v * v)
        lv = jnp.sqrt(jnp.where(lv2 > 0, lv2, 1.0))
        v = jnp.where(lv2 > 0, v / lv, jnp.array([0.0, 0.0, 1.0], wo.dtype))
        lensq = v[0] * v[0] + v[1] * v[1]
        inv = jnp.where(lensq > 0, 1.0 / jnp.sqrt(jnp.where(lensq > 0, lensq, 1.0)), 0.0)
        t1 = jnp.where(
            lensq > 0,
            jnp.stack([-v[1] * inv, v[0] * inv, 0.0 * inv]),
            jnp.array([1.0, 0.0, 0.0], wo.dtype),
        )
        t2 = jnp.cross(v, t1)
        r = jnp.sqrt(u[0])
        phi = 2.0 * jnp.pi * u[1]
        p1 = r * jnp.cos(phi)
        p2 = r * jnp.sin(phi)
        s = 0.5 * (1.0 + v[2])
        p2 = (1.0 - s) * _safe_sqrt(1.0 - p1 * p1) + s * p2
        nh = p1 * t1 + p2 * t2 + _safe_sqrt(1.0 - p1 * p1 - p2 * p2) * v
        m = jnp.stack([a * nh[0], a * nh[1], jnp.maximum(nh[2], 1e-7)])
        return m / jnp.sqrt(jnp.sum(m * m))

    def pdf(self, wo, m):
        return safe_div(self.G1(wo, m) * jnp.maximum(jnp.dot(wo, m), 0.0) * self.D(m), wo[2])


def sample_microfacet_reflection(dist, two_sided, wo, u, value) -> BSDFSample:
    """Reflection off a microfacet normal drawn from ``dist``; ``value(wo, wi, m)`` is the
    model's f * cos(theta_i) in the (possibly mirrored) front frame. Shared by every microfacet
    reflection model."""
    s = side_scale(two_sided, wo)
    wo_f = wo * s
    m = dist.sample(wo_f, u[:2])
    wi = reflect_about(wo_f, m)
    woh = jnp.dot(wo_f, m)
    pdf = safe_div(dist.pdf(wo_f, m), 4.0 * woh)
    ok = (wo_f[2] > 0) & (wi[2] > 0) & (woh > 0) & (pdf > 0)
    weight = safe_div(value(wo_f, wi, m), pdf)
    return BSDFSample(
        wi=wi * s,
        pdf=jnp.where(ok, pdf, 0.0),
        weight=jnp.where(ok, weight, 0.0),
        delta=jnp.asarray(False),
        eta=jnp.ones((), wi.dtype),
    )


def _microfacet_reflection_pdf(dist, wo, wi):
    h, okh = half_vector(wo, wi)
    ok = (wo[2] > 0) & (wi[2] > 0) & okh & (jnp.dot(wo, h) > 0)
    return jnp.where(ok, safe_div(dist.pdf(wo, h), 4.0 * jnp.dot(wo, h)), 0.0)


class TorranceSparrow(AbstractBSDF):
    """Torrance–Sparrow (Cook–Torrance) specular reflector as in the thesis:
    ``f = ks F(wo.h) D(h) G / (4 cos_o cos_i)`` with the Beckmann distribution and the V-cavity
    masking–shadowing term ``G = min(1, 2 h.z wo.z / (wo.h), 2 h.z wi.z / (wi.h))``; ``F`` is the
    exact conductor Fresnel term of ``eta + i k`` (``k = 0``: a dielectric such as a varnish).
    Sampled from Beckmann ``D(m) cos theta_m``. Reciprocal; one-sided unless ``two_sided``.

    Parameters: ``alpha`` (Beckmann RMS slope > 0), ``eta`` and ``k`` (RGB, ``eta > 0``,
    ``k >= 0``), ``specular`` (RGB scale ``ks`` in [0, 1]), ``two_sided``."""

    distribution: Beckmann
    eta: Float[Array, "3"]
    k: Float[Array, "3"]
    specular: Float[Array, "3"]
    two_sided: Bool[Array, ""]

    def __init__(self, alpha=0.2, eta=1.5, k=0.0, specular=1.0, two_sided=False):
        self.distribution = Beckmann(alpha)
        self.eta = as_float(eta, (3,))
        self.k = as_float(k, (3,))
        self.specular = as_float(specular, (3,))
        self.two_sided = as_bool(two_sided)

    def _fg(self, wo, wi, h):
        """F * G * D / (4 cos_o): eval without the cos_i / cos_i."""
        woh = jnp.dot(wo, h)
        g = jnp.minimum(
            1.0, jnp.minimum(safe_div(2.0 * h[2] * wo[2], woh), safe_div(2.0 * h[2] * wi[2], woh))
        )
        g = jnp.where(woh > 0, g, 0.0)
        f = fresnel_conductor(woh, self.eta, self.k)
        return self.specular * f * safe_div(self.distribution.D(h) * g, 4.0 * wo[2])

    def eval(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        h, okh = half_vector(wo, wi)
        ok = (wo[2] > 0) & (wi[2] > 0) & okh
        return jnp.where(ok, self._fg(wo, wi, h), 0.0)

    def pdf(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        return _microfacet_reflection_pdf(self.distribution, wo * s, wi * s)

    def sample(self, wo, u):
        return sample_microfacet_reflection(self.distribution, self.two_sided, wo, u, self._fg)
