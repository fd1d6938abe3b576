"""Peer renderers for benchmarks. Mitsuba 3's LLVM backend needs LLVM 17+ (LLVM 14-16 crash it);
on Debian that is ``libllvm19``, found through ``DRJIT_LIBLLVM_PATH``."""

from __future__ import annotations

import glob
import os


def import_mitsuba(variant: str = "llvm_ad_rgb"):
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        found = sorted(glob.glob("/usr/lib/*/libLLVM-19.so*") + glob.glob("/usr/lib/llvm-19/lib/libLLVM*.so*"))
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = found[0]
    try:
        import mitsuba as mi
    except ImportError as e:
        raise SystemExit(f"mitsuba is not installed ({e}); pip install -e '.[peers]'") from None
    mi.set_variant(variant)
    return mi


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
