"""Acceleration-structure interface and the shared hit record.

An accel is an equinox Module of device arrays built on the host (numpy in, padded flat arrays
out) and queried under ``jit``. Queries are batched over rays: traversal uses a persistent-lane
loop (see ``_traverse.py``), which is what makes JAX traversal fast; the per-ray geometric tests it
is made of (``geometry.triangle``, ``geometry.aabb``) are single-ray and vmapped.
"""

import abc
from typing import NamedTuple

import equinox as eqx
from jaxtyping import Array, Bool, Float, Int


class Hits(NamedTuple):
    """Closest hits of a batch of rays.

    ``t``: (R,) distance in units of ``|d|``, ``+inf`` on miss. ``prim``: (R,) int32 original face
    index, ``-1`` on miss. ``uv``: (R, 2) barycentrics with ``p = (1-u-v) v0 + u v1 + v v2``.
    """

    t: Float[Array, " R"]
    prim: Int[Array, " R"]
    uv: Float[Array, "R 2"]


class AbstractAccel(eqx.Module):
    """A ray-triangle acceleration structure.

    Concrete accels carry ``stats`` (a static dict of host-side build statistics that does not take
    part in jit cache keys) and report ``nbytes``, the total bytes of their arrays.
    """

    stats: eqx.AbstractVar[dict]

    @property
    @abc.abstractmethod
    def nbytes(self) -> int: ...

    @abc.abstractmethod
    def intersect(
        self, origins: Float[Array, "R 3"], directions: Float[Array, "R 3"], tmax, active
    ) -> Hits: ...

    @abc.abstractmethod
    def occluded(
        self, origins: Float[Array, "R 3"], directions: Float[Array, "R 3"], tmax, active
    ) -> Bool[Array, " R"]: ...

    def intersect_coherent(self, origins, directions, tmax, active) -> Hits:
        """``intersect`` for rays whose consecutive entries are coherent (camera rays in pixel
        order): same result; structures with a packet traversal override it."""
        return self.intersect(origins, directions, tmax, active)

    def occluded_coherent(self, origins, directions, tmax, active):
        """``occluded`` for coherent consecutive rays (see ``intersect_coherent``)."""
        return self.occluded(origins, directions, tmax, active)
