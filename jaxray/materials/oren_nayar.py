import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ..geometry.sampling import square_to_cosine_hemisphere
from .base import AbstractBSDF, BSDFSample, as_bool, as_float, safe_div, side_scale


class OrenNayar(AbstractBSDF):
    """Oren–Nayar rough diffuse reflector, the "qualitative" model (Oren & Nayar 1994, eq. 30;
    as in pbrt-v3's ``OrenNayar``): ``f = R/pi * (A + B * max(0, cos(phi_i - phi_o)) *
    sin(alpha) * tan(beta))`` with ``alpha = max(theta_i, theta_o)``, ``beta = min(...)``,
    ``A = 1 - s/(2 (s + 0.33))``, ``B = 0.45 s / (s + 0.09)``, ``s = sigma**2``.
    ``sigma = 0`` is Lambertian. Sampled cosine-weighted; one-sided unless ``two_sided``.

    Parameters: ``reflectance`` (RGB in [0, 1]), ``sigma`` (standard deviation of the facet slope
    angle in radians, >= 0; pbrt takes degrees), ``two_sided`` (bool)."""

    reflectance: Float[Array, "3"]
    sigma: Float[Array, ""]
    two_sided: Bool[Array, ""]

    def __init__(self, reflectance: ArrayLike = 0.5, sigma: ArrayLike = 0.3, two_sided=False):
        self.reflectance = as_float(reflectance, (3,))
        self.sigma = as_float(sigma)
        self.two_sided = as_bool(two_sided)

    def _f(self, wo, wi):
        s2 = self.sigma * self.sigma
        a = 1.0 - s2 / (2.0 * (s2 + 0.33))
        b = 0.45 * s2 / (s2 + 0.09)
        sin_o = jnp.sqrt(jnp.maximum(0.0, wo[0] * wo[0] + wo[1] * wo[1]))
        sin_i = jnp.sqrt(jnp.maximum(0.0, wi[0] * wi[0] + wi[1] * wi[1]))
        cos_dphi = safe_div(wo[0] * wi[0] + wo[1] * wi[1], sin_o * sin_i)
        max_cos = jnp.clip(cos_dphi, 0.0, 1.0)
        i_larger = wi[2] < wo[2]  # theta_i > theta_o
        sin_alpha = jnp.where(i_larger, sin_i, sin_o)
        tan_beta = jnp.where(i_larger, safe_div(sin_o, wo[2]), safe_div(sin_i, wi[2]))
        return self.reflectance / jnp.pi * (a + b * max_cos * sin_alpha * tan_beta)

    def eval(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        ok = (wo[2] > 0) & (wi[2] > 0)
        return jnp.where(ok, self._f(wo, wi) * wi[2], 0.0)

    def pdf(self, wo, wi):
        s = side_scale(self.two_sided, wo)
        wo, wi = wo * s, wi * s
        ok = (wo[2] > 0) & (wi[2] > 0)
        return jnp.where(ok, wi[2] / jnp.pi, 0.0)

    def sample(self, wo, u):
        s = side_scale(self.two_sided, wo)
        wo_f = wo * s
        wi = square_to_cosine_hemisphere(u[:2])
        ok = (wo_f[2] > 0) & (wi[2] > 0)
        weight = self._f(wo_f, wi) * jnp.pi  # f cos / (cos / pi)
        return BSDFSample(
            wi=wi * s,
            pdf=jnp.where(ok, wi[2] / jnp.pi, 0.0),
            weight=jnp.where(ok, weight, 0.0),
            delta=jnp.asarray(False),
            eta=jnp.ones((), wi.dtype),
        )
