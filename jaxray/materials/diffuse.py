import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ..geometry.sampling import square_to_cosine_hemisphere
from .base import AbstractBSDF, BSDFSample, as_bool, as_float


class Diffuse(AbstractBSDF):
    """Lambertian reflector. One-sided like Mitsuba's ``diffuse``: black unless both directions lie
    on the normal's side; ``two_sided`` mirrors the back side onto the front.

    Parameters: ``reflectance`` (RGB in [0, 1]; a scalar is broadcast), ``two_sided`` (bool)."""

    reflectance: Float[Array, "3"]
    two_sided: Bool[Array, ""]

    def __init__(self, reflectance: ArrayLike = 0.5, two_sided: ArrayLike = False):
        self.reflectance = as_float(reflectance, (3,))
        self.two_sided = as_bool(two_sided)

    def _fold(self, wo, wi):
        flip = jnp.where(self.two_sided & (wo[2] < 0), -1.0, 1.0).astype(wo.dtype)
        scale = jnp.stack([1.0, 1.0, flip]).astype(wo.dtype)
        return wo * scale, wi * scale

    def eval(self, wo, wi):
        wo, wi = self._fold(wo, wi)
        ok = (wo[2] > 0) & (wi[2] > 0)
        return jnp.where(ok, self.reflectance * (wi[2] / jnp.pi), 0.0)

    def pdf(self, wo, wi):
        wo, wi = self._fold(wo, wi)
        ok = (wo[2] > 0) & (wi[2] > 0)
        return jnp.where(ok, wi[2] / jnp.pi, 0.0)

    def sample(self, wo, u):
        """Cosine-weighted; uses ``u[:2]`` (extra entries are ignored)."""
        wi = square_to_cosine_hemisphere(u[:2])
        flip = self.two_sided & (wo[2] < 0)
        wi = jnp.where(flip, wi * jnp.array([1.0, 1.0, -1.0], wi.dtype), wi)
        front = jnp.where(self.two_sided, True, wo[2] > 0)
        pdf = jnp.abs(wi[2]) / jnp.pi
        ok = front & (pdf > 0) & (wo[2] != 0)
        return BSDFSample(
            wi=wi,
            pdf=jnp.where(ok, pdf, 0.0),
            weight=jnp.where(ok, self.reflectance, 0.0),
            delta=jnp.asarray(False),
            eta=jnp.ones((), wi.dtype),
        )
