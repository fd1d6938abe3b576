"""jaxray's BVH against an independent ray tracer, Intel Embree 4 (through ``embreex``, installed
with the ``peers`` extra): closest hits and occlusion on the same rays."""

import os
import pathlib
import sys

import equinox as eqx
import numpy as np
import pytest
import trimesh

from jaxray.accel import build_accel, intersect, occluded

pytest.importorskip("embreex", reason="embreex is not installed (pip install -e '.[peers]')")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
from _peers import embree_intersect, embree_scene

DATA = pathlib.Path(os.environ.get("JAXRAY_DATA", "/work/shared/data"))


def _mesh(name):
    if name == "bumpy-icosphere":
        ico = trimesh.creation.icosphere(subdivisions=4)
        bump = 1 + 0.05 * np.random.default_rng(3).standard_normal((len(ico.vertices), 1))
        return np.asarray(ico.vertices) * bump, np.asarray(ico.faces)
    lowres = DATA / "stanford" / "bunny_npm_lowres.ply"
    if not lowres.exists():
        pytest.skip(f"test mesh {lowres} not found (set JAXRAY_DATA to the data folder)")
    m = trimesh.load(lowres, process=False)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _rays(v, n, rng):
    c = (v.min(0) + v.max(0)) / 2
    r = float(np.linalg.norm(v - c, axis=1).max())
    u = rng.standard_normal((n, 3))
    o = c + 1.5 * r * u / np.linalg.norm(u, axis=1, keepdims=True)
    d = c + 0.5 * r * rng.standard_normal((n, 3)) - o
    return o.astype(np.float32), (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


@pytest.mark.parametrize("name", ["bumpy-icosphere", "bunny"])
def test_bvh_agrees_with_embree(name):
    v, f = _mesh(name)
    v = v.astype(np.float32)
    rng = np.random.default_rng(0)
    o, d = _rays(v, 4000, rng)
    bvh = build_accel(v, f, kind="bvh", lanes=256)
    hits = eqx.filter_jit(intersect)(bvh, o, d)
    t, prim = np.asarray(hits.t), np.asarray(hits.prim)
    scene = embree_scene(v, f)
    et, eprim = embree_intersect(scene, o, d)
    assert 0.2 < np.mean(eprim >= 0) < 0.95
    # Embree's triangle test is not watertight: a ray through a shared edge may hit either face
    # or, rarely, slip through. Allow a handful of such rays, no more.
    assert np.mean((prim >= 0) == (eprim >= 0)) > 0.999, name
    both = (prim >= 0) & (eprim >= 0)
    np.testing.assert_allclose(t[both], et[both], rtol=1e-4, atol=1e-6)
    assert np.mean(prim[both] == eprim[both]) > 0.998
    # occlusion of segments ending before / after Embree's closest hit
    ref = np.where(eprim >= 0, et, 1.0)
    tmax = (ref * rng.uniform(0.5, 1.5, len(ref))).astype(np.float32)
    far = np.abs(tmax / ref - 1) > 1e-3  # away from the hit point itself
    ours = np.asarray(eqx.filter_jit(occluded)(bvh, o, d, tmax))
    theirs = embree_intersect(scene, o, d, tmax, occluded=True)
    assert np.mean(ours[far] == theirs[far]) > 0.999
