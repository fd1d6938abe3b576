"""Mitsuba 3 (llvm_ad_rgb) as the peer column of the traversal benchmark: scene from arrays,
build time, timed ``scene.ray_intersect`` / ``scene.ray_test``."""

import time

import numpy as np


def load():
    import drjit as dr
    from _peers import import_mitsuba

    return import_mitsuba("llvm_ad_rgb"), dr


def build_scene(vertices: np.ndarray, faces: np.ndarray):
    """Mitsuba scene holding one mesh made from the arrays; returns (scene, build seconds).

    The timed part is ``mi.load_dict`` of the scene (which builds Mitsuba's acceleration
    structure); filling the mesh buffers is done before the clock starts.
    """
    mi, dr = load()
    mesh = mi.Mesh(
        "mesh", len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=False
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(
        mi.Point3f(*[np.ascontiguousarray(vertices[:, i], np.float32) for i in range(3)])
    )
    params["faces"] = dr.ravel(
        mi.Vector3u(*[np.ascontiguousarray(faces[:, i], np.uint32) for i in range(3)])
    )
    params.update()
    dr.eval()
    dr.sync_thread()
    t0 = time.perf_counter()
    scene = mi.load_dict({"type": "scene", "mesh": mesh})
    dr.sync_thread()
    return scene, time.perf_counter() - t0


def _rays(o, d, tmax=None):
    mi, dr = load()
    ray = mi.Ray3f(
        o=mi.Point3f(*[np.ascontiguousarray(o[:, i], np.float32) for i in range(3)]),
        d=mi.Vector3f(*[np.ascontiguousarray(d[:, i], np.float32) for i in range(3)]),
    )
    if tmax is not None:
        ray.maxt = mi.Float(np.ascontiguousarray(np.broadcast_to(tmax, (len(o),)), np.float32))
    dr.eval(ray)
    dr.sync_thread()
    return ray


def time_intersect(scene, o, d, reps=3):
    """Best-of-``reps`` seconds for ``scene.ray_intersect`` on the rays (after a warm-up that
    compiles the kernel), plus (t, prim) as numpy. Mitsuba wants unit directions: pass them."""
    _mi, dr = load()
    ray = _rays(o, d)
    best = np.inf
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        si = scene.ray_intersect(ray)
        dr.eval(si.t, si.prim_index)
        dr.sync_thread()
        best = min(best, time.perf_counter() - t0) if _ else np.inf  # first run: warm-up
    t = np.asarray(si.t, np.float32)
    prim = np.asarray(si.prim_index).astype(np.int64)
    valid = np.asarray(si.is_valid())
    return best, np.where(valid, t, np.inf), np.where(valid, prim, -1)


def time_occluded(scene, o, d, tmax, reps=3):
    _mi, dr = load()
    ray = _rays(o, d, tmax)
    best = np.inf
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        hit = scene.ray_test(ray)
        dr.eval(hit)
        dr.sync_thread()
        best = min(best, time.perf_counter() - t0) if _ else np.inf
    return best, np.asarray(hit)


def thread_count():
    _, dr = load()
    try:
        return int(dr.thread_count())
    except AttributeError:  # pragma: no cover - older drjit
        return -1
