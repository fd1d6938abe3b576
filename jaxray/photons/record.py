"""``Photons``: the photons a photon-tracing pass stored, as flat padded arrays.

Slots past the stored count have ``valid == False`` (and zero power), so every consumer masks with
``valid``; ``overflow`` says that more photons arrived than the capacity held (the host may trace
again with a larger capacity). Never silent truncation.
"""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Bool, Float, Int


class Photons(eqx.Module):
    #: Where the photon landed (on a non-delta surface).
    position: Float[Array, "M 3"]
    #: Unit direction towards where the photon came from (minus its travel direction).
    wi: Float[Array, "M 3"]
    #: Flux carried by the photon in W, already divided by the number of emitted photon paths.
    power: Float[Array, "M 3"]
    #: Shading normal of the surface at ``position`` (the side the photon arrived from is
    #: ``sign(dot(wi, normal))``).
    normal: Float[Array, "M 3"]
    valid: Bool[Array, " M"]
    #: Number of photon paths emitted from the lights (the normalisation of ``power``).
    num_emitted: Int[Array, ""]
    #: More photons arrived than the capacity ``M`` holds; the stored ones are the first ``M`` in
    #: (path, bounce) order and their power is still normalised by all emitted paths.
    overflow: Bool[Array, ""]
    #: Number of scattering events before the photon was stored: 0 = direct from the light.
    bounces: Int[Array, " M"]
    #: The photon's path is L S+ D: only delta (specular) scattering between light and surface.
    caustic: Bool[Array, " M"]
    #: Material index of the surface at ``position`` (for BSDF-weighted estimates).
    material: Int[Array, " M"]
