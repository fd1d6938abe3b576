"""Smooth dielectric interface (glass/water): exact unpolarised Fresnel, Snell refraction,
total internal reflection. Two-sided by nature: ``wo.z < 0`` means the path arrives from inside.

Transport mode. Radiance is not invariant across a refractive interface: it scales with
``1/eta**2`` (in the direction of light flow). For paths traced from the camera (Mitsuba's
``TransportMode::Radiance``, the default here, ``importance=False``), ``sample`` multiplies
the transmission weight by ``eta_ti**2 = (1/eta_it)**2`` exactly as Mitsuba's ``dielectric``
does; for light/photon paths (``TransportMode::Importance``, ``importance=True``) the weight is
not scaled. ``BSDFSample.eta`` is ``eta_it`` for refraction (1 for reflection), which the path
tracer accumulates for Russian roulette (``max(beta) * eta**2``).
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from .base import AbstractBSDF, BSDFSample, as_bool, as_float, lobe_choice
from .fresnel import fresnel_dielectric, reflect, refract


class SmoothDielectric(AbstractBSDF):
    """Smooth dielectric (Mitsuba's ``dielectric``). Delta lobes: ``eval``/``pdf`` are 0;
    ``sample`` reflects with probability ``F`` (weight ``specular_reflectance``) and refracts
    otherwise (weight ``specular_transmittance``, times ``eta_ti**2`` in radiance mode), ``pdf``
    being the probability of the chosen lobe. The lobe choice uses ``u[2]`` if given, else
    ``u[0]`` (Mitsuba's ``sample1``; reflection when it is ``< F``).

    Parameters: ``eta`` (relative IOR interior/exterior, > 0; 1 = index-matched, invisible),
    ``specular_reflectance`` and ``specular_transmittance`` (RGB in [0, 1]), ``importance``
    (bool, transport mode; False = radiance/camera paths)."""

    eta: Float[Array, ""]
    specular_reflectance: Float[Array, "3"]
    specular_transmittance: Float[Array, "3"]
    importance: Bool[Array, ""]

    def __init__(
        self,
        eta: ArrayLike = 1.5046,
        specular_reflectance: ArrayLike = 1.0,
        specular_transmittance: ArrayLike = 1.0,
        importance: ArrayLike = False,
    ):
        # Default: Mitsuba's bk7 glass over air (1.5046 / 1.000277 ~ 1.5042; we use 1.5046).
        self.eta = as_float(eta)
        self.specular_reflectance = as_float(specular_reflectance, (3,))
        self.specular_transmittance = as_float(specular_transmittance, (3,))
        self.importance = as_bool(importance)

    def eval(self, wo, wi):
        return jnp.zeros(3, wo.dtype)

    def pdf(self, wo, wi):
        return jnp.zeros((), wo.dtype)

    def sample(self, wo, u):
        f, cos_t, eta_it, eta_ti = fresnel_dielectric(wo[2], self.eta)
        refl, _ = lobe_choice(u, f)
        wi = jnp.where(refl, reflect(wo), refract(wo, cos_t, eta_ti))
        pdf = jnp.where(refl, f, 1.0 - f)
        scale = jnp.where(self.importance, 1.0, eta_ti * eta_ti)
        weight = jnp.where(refl, self.specular_reflectance, self.specular_transmittance * scale)
        ok = (pdf > 0) & (wo[2] != 0)
        return BSDFSample(
            wi=wi,
            pdf=jnp.where(ok, pdf, 0.0),
            weight=jnp.where(ok, weight, 0.0),
            delta=jnp.asarray(True),
            eta=jnp.where(refl, 1.0, eta_it).astype(wo.dtype),
        )
