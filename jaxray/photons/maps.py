"""Helpers shared by the photon-mapping integrators: which maps a scene needs, scene scale, grid
sizing."""

from __future__ import annotations

import jax.numpy as jnp

from ..materials.conductor import Mirror, SmoothConductor
from ..materials.dielectric import SmoothDielectric
from ..scene.arrays import SceneArrays

#: BSDF classes with only delta lobes: the material types of ``DELTA_TYPES``, which set
#: ``SceneFeatures.has_specular``.
DELTA_BSDFS = (Mirror, SmoothConductor, SmoothDielectric)


def has_specular(scene: SceneArrays) -> bool:
    """Static: the scene has a delta surface (so L S+ D caustic paths exist). Equals
    ``Scene.features.has_specular`` (the BSDF tables hold exactly the scene's materials)."""
    return any(isinstance(t, DELTA_BSDFS) for t in scene.bsdf_tables)


def scene_diagonal(scene: SceneArrays):
    """Length of the diagonal of the scene's bounding box (traced)."""
    p = scene.tri_p.reshape(-1, 3)
    return jnp.linalg.norm(jnp.max(p, axis=0) - jnp.min(p, axis=0))


def table_size(capacity: int) -> int:
    """Hash-table size for ``capacity`` points: the next power of two >= 2 * capacity."""
    return 1 << max(1, (2 * capacity - 1).bit_length())
