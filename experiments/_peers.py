"""Peer renderers for benchmarks. Mitsuba 3's LLVM backend needs LLVM 17+ (LLVM 14-16 crash it);
on Debian that is ``libllvm19``, found through ``DRJIT_LIBLLVM_PATH``
(``jaxray.experiment.llvm_library``)."""

from __future__ import annotations

from jaxray._errors import ConfigError
from jaxray.experiment import import_mitsuba as _import_mitsuba


def import_mitsuba(variant: str = "llvm_ad_rgb"):
    """Mitsuba with ``variant`` set, or exit with the reason (not installed, no LLVM 17+)."""
    try:
        return _import_mitsuba(variant)
    except ConfigError as e:
        raise SystemExit(f"{e}; pip install -e '.[peers]' (and Debian's libllvm19)") from None


def embree_scene(vertices, faces):
    """An Embree scene of one triangle mesh, through ``embreex`` (Intel Embree 4 bindings, one
    thread, one ``rtcIntersect1`` per ray: a reference for single-ray traversal, not Embree's
    best packet/stream throughput)."""
    import numpy as np

    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError as e:
        raise SystemExit(f"embreex is not installed ({e}); pip install -e '.[peers]'") from None
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.int32))
    return scene


def embree_intersect(scene, origins, directions, tmax=None, *, occluded: bool = False):
    """Closest hit ``(t, prim)`` (``inf``/-1 on a miss) or, with ``occluded``, a bool per ray;
    ``tmax`` (per ray) bounds the segment."""
    import numpy as np

    o = np.ascontiguousarray(origins, np.float32)
    d = np.ascontiguousarray(directions, np.float32)
    dists = None if tmax is None else np.array(np.broadcast_to(tmax, o.shape[:1]), np.float32)
    if occluded:
        return np.asarray(scene.run(o, d, dists=dists, query="OCCLUDED")) >= 0
    r = scene.run(o, d, dists=dists, output=1)
    prim = np.asarray(r["primID"], np.int64)
    return np.where(prim >= 0, r["tfar"], np.inf), prim
