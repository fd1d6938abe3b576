"""BSDF interface. Every BSDF works on ONE direction pair in the local shading frame (+z = normal);
``wo`` points away from the surface towards the previous vertex, ``wi`` towards the next one."""

import abc

import equinox as eqx
from jaxtyping import Array, Bool, Float


class BSDFSample(eqx.Module):
    wi: Float[Array, "3"]
    pdf: Float[Array, ""]
    #: eval(wo, wi) / pdf, i.e. f * |cos(wi)| / pdf; zero where the sample is invalid.
    weight: Float[Array, "3"]
    delta: Bool[Array, ""]


class AbstractBSDF(eqx.Module):
    @abc.abstractmethod
    def eval(self, wo: Float[Array, "3"], wi: Float[Array, "3"]) -> Float[Array, "3"]:
        """f(wo, wi) * |cos theta_i| (zero for delta lobes)."""

    @abc.abstractmethod
    def pdf(self, wo: Float[Array, "3"], wi: Float[Array, "3"]) -> Float[Array, ""]:
        """Solid-angle density of ``sample`` producing ``wi`` (zero for delta lobes)."""

    @abc.abstractmethod
    def sample(self, wo: Float[Array, "3"], u: Float[Array, "2"]) -> BSDFSample:
        """Draw ``wi`` given two uniform numbers."""
