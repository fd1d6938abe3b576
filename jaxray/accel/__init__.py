"""Ray–triangle acceleration structures.

>>> accel = build_accel(vertices, faces, kind="bvh")          # host, numpy in
>>> hits = intersect(accel, origins, directions)              # jittable, (R, 3) rays
>>> blocked = occluded(accel, origins, directions, tmax)      # (R,) bool

``intersect`` / ``occluded`` run on the current device (use them inside your own ``shard_map`` /
``map_batch``); ``intersect_sharded`` / ``occluded_sharded`` split the rays over all devices with
``jaxray._sharding.map_batch``. Build statistics: ``dict(accel.stats)``; memory: ``accel.nbytes``.
"""

from .._sharding import map_batch
from .base import AbstractAccel as AbstractAccel
from .base import Hits as Hits
from .brute import BruteForce as BruteForce
from .brute import build_brute as build_brute
from .brute import intersect_brute as intersect_brute
from .brute import occluded_brute as occluded_brute
from .bvh import BVH as BVH
from .bvh import build_bvh as build_bvh
from .hbvh import HBVH as HBVH
from .hbvh import build_hbvh as build_hbvh

_BUILDERS = {"bvh": build_bvh, "brute": build_brute, "hbvh": build_hbvh}
#: Names ``build_accel(kind=...)`` and the scene formats' ``accel:`` accept.
ACCEL_KINDS = tuple(sorted(_BUILDERS))


def build_accel(vertices, faces, kind: str = "bvh", **options) -> AbstractAccel:
    """Build an acceleration structure on the host. ``kind="bvh"`` options: ``leaf_size`` (4),
    ``bins`` (16), ``lanes`` (persistent-lane pool size, 2048), ``steps`` (steps per loop iteration, 1).
    ``kind="hbvh"``: the BVH's options plus ``sphere`` ("tight"/"box"), ``cost_model``
    ("volumes"/"lanes"), ``box_cost``, ``sphere_cost``, ``tri_cost`` (see ``accel/hbvh.py``).
    ``kind="brute"``: every ray against every triangle, ``block`` rays at a time (1024); fastest
    for a few dozen triangles.
    """
    if kind not in _BUILDERS:
        raise ValueError(f"build_accel: unknown kind {kind!r}; expected one of {sorted(_BUILDERS)}")
    return _BUILDERS[kind](vertices, faces, **options)


def intersect(accel: AbstractAccel, origins, directions, tmax=None, active=None) -> Hits:
    """Closest hits with ``0 < t < tmax`` (jittable; ``tmax`` None, scalar or (R,); inactive rays
    miss and cost no traversal work). Inputs are treated as constants (``stop_gradient``)."""
    return accel.intersect(origins, directions, tmax, active)


def occluded(accel: AbstractAccel, origins, directions, tmax, active=None):
    """(R,) bool: any hit with ``0 < t < tmax``; False for inactive rays."""
    return accel.occluded(origins, directions, tmax, active)


def _broadcast_rays(origins, directions, tmax, active):
    import jax.numpy as jnp

    R = origins.shape[0]
    tm = (
        jnp.full((R,), jnp.inf, origins.dtype)
        if tmax is None
        else jnp.broadcast_to(jnp.asarray(tmax, origins.dtype), (R,))
    )
    act = None if active is None else jnp.broadcast_to(jnp.asarray(active, bool), (R,))
    return tm, act


def intersect_sharded(accel, origins, directions, tmax=None, active=None) -> Hits:
    """``intersect`` with the rays split over all devices (``map_batch``)."""
    tm, act = _broadcast_rays(origins, directions, tmax, active)
    if act is None:
        return map_batch(
            lambda a, o, d, t: a.intersect(o, d, t, None), accel, origins, directions, tm
        )
    return map_batch(
        lambda a, o, d, t, m: a.intersect(o, d, t, m), accel, origins, directions, tm, act
    )


def occluded_sharded(accel, origins, directions, tmax, active=None):
    """``occluded`` with the rays split over all devices (``map_batch``)."""
    tm, act = _broadcast_rays(origins, directions, tmax, active)
    if act is None:
        return map_batch(
            lambda a, o, d, t: a.occluded(o, d, t, None), accel, origins, directions, tm
        )
    return map_batch(
        lambda a, o, d, t, m: a.occluded(o, d, t, m), accel, origins, directions, tm, act
    )
