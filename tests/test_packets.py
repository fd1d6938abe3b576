"""Packet traversal (``intersect(..., coherent=True)``, ``accel/_packet.py``) against the single-ray
loop and the brute-force oracle: closest hit bit-identical (t, prim, uv), any hit identical, with
tmax, inactive rays, ragged last packets, lane refill and float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxray.accel import (
    build_accel,
    intersect,
    intersect_brute,
    intersect_sharded,
    occluded,
    occluded_brute,
)
from jaxray.accel._packet import traverse_packets

from .test_accel import LOWRES, _check_closest, _soup


def _camera(V, width, height=None):
    """Pinhole rays in row-major pixel order fitted to the mesh's box (coherent consecutive rays);
    the view is 1.3x the box, so some rays miss."""
    height = height or width
    lo, hi = V.min(0), V.max(0)
    c, half = (lo + hi) / 2, (hi - lo) / 2
    dist = 3.0 * float(max(half[0], half[1]))
    eye = c + np.array([0.0, 0.0, dist + half[2]])
    xs, ys = np.meshgrid(
        (np.arange(width) + 0.5) / width * 2 - 1, (np.arange(height) + 0.5) / height * 2 - 1
    )
    dc = np.stack([xs * half[0] * 1.3, -ys * half[1] * 1.3, -np.full_like(xs, dist + half[2])], -1)
    d = dc.reshape(-1, 3)
    o = np.broadcast_to(eye, d.shape)
    return o.astype(np.float32), (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module")
def bunny():
    if LOWRES.exists():
        m = trimesh.load(LOWRES, process=False)
    else:  # the suite runs without the data folder
        m = trimesh.creation.icosphere(subdivisions=4)
    V, F = np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int64)
    return V, F, build_accel(V, F, lanes=256)


_packets = jax.jit(
    lambda a, o, d, t, m, any_hit, packet, lanes: traverse_packets(
        a, o, d, t, m, any_hit=any_hit, packet=packet, lanes=lanes
    ),
    static_argnames=("any_hit", "packet", "lanes"),
)
_single_jit = jax.jit(
    lambda a, o, d, t, m, any_hit: (a.occluded if any_hit else a.intersect)(o, d, t, m),
    static_argnames=("any_hit",),
)


def _single(acc, o, d, tmax, active, any_hit):
    """The single-ray loop with array ``tmax``/``active`` always (inf / all active for None) on
    the module's one camera: one compiled program per query kind for every test."""
    n = len(o)
    tm = np.full(n, np.inf, np.float32) if tmax is None else tmax
    act = np.ones(n, bool) if active is None else active
    return _single_jit(acc, o, d, tm, act, any_hit)


def _assert_same_hits(h, ref):
    np.testing.assert_array_equal(np.asarray(h.prim), np.asarray(ref.prim))
    np.testing.assert_array_equal(np.asarray(h.t), np.asarray(ref.t))
    np.testing.assert_array_equal(np.asarray(h.uv), np.asarray(ref.uv))


@pytest.mark.parametrize("packet,lanes", [(3, 5), (16, 2)])
def test_camera_rays_match_single_ray_loop_and_oracle(bunny, packet, lanes):
    """Ragged sizes (37 x 29 pixels, packets of 3 and 16) and tiny lane pools exercise the padding
    packet and the refill; the image has misses, silhouettes and hits."""
    V, F, acc = bunny
    o, d = _camera(V, 37, 29)
    h = _packets(acc, o, d, None, None, False, packet, lanes)
    _assert_same_hits(h, _single(acc, o, d, None, None, False))
    hit = np.asarray(h.prim) >= 0
    assert 0.2 < hit.mean() < 0.95
    _check_closest(V, F, h, intersect_brute(V, F, o, d), o, d)


def test_tmax_and_inactive_rays(bunny):
    V, F, acc = bunny
    o, d = _camera(V, 37, 29)  # the camera above: its compiled loop and oracle
    rng = np.random.default_rng(0)
    ref = intersect_brute(V, F, o, d)
    bt = np.where(np.isfinite(np.asarray(ref.t)), np.asarray(ref.t), 5.0)
    tmax = (bt * rng.uniform(0.9, 1.1, size=len(bt))).astype(np.float32)
    active = rng.random(len(o)) < 0.6
    active[:64] = False  # whole packets without an active ray are skipped
    h = _packets(acc, o, d, tmax, active, False, 8, None)
    _assert_same_hits(h, _single(acc, o, d, tmax, active, False))
    assert (np.asarray(h.prim)[~active] == -1).all()
    occ = _packets(acc, o, d, tmax, active, True, 8, None)
    np.testing.assert_array_equal(
        np.asarray(occ), np.asarray(_single(acc, o, d, tmax, active, True))
    )
    np.testing.assert_array_equal(
        np.asarray(occ), np.asarray(occluded_brute(V, F, o, d, tmax)) & active
    )
    assert 0 < np.asarray(occ).mean() < 0.6


@pytest.mark.parametrize("soup", ["coplanar", "degenerate"])
def test_soups_match_oracle(soup):
    """Adversarial soups (coplanar, degenerate: ties and zero-area faces) with rays from a few eyes
    towards the vertices (coherent in groups of 125)."""
    V, F = _soup(soup, seed=3)
    acc = build_accel(V, F, lanes=128)
    rng = np.random.default_rng(4)
    eyes = (rng.normal(size=(8, 3)) * 6).astype(np.float32)
    o = np.repeat(eyes, 125, axis=0)
    d = (V[rng.integers(0, len(V), len(o))] - o).astype(np.float32)
    h = intersect(acc, o, d, coherent=True)
    _check_closest(V, F, h, intersect_brute(V, F, o, d), o, d)
    tmax = np.float32(rng.uniform(0.2, 1.2))
    np.testing.assert_array_equal(
        np.asarray(occluded(acc, o, d, tmax, coherent=True)),
        np.asarray(occluded_brute(V, F, o, d, jnp.full(len(o), tmax))),
    )


def test_sharded_and_float64(bunny):
    V, F, acc = bunny
    o, d = _camera(V, 37, 29)  # the camera above: its compiled single-ray loop
    h = jax.jit(lambda a, o, d: intersect_sharded(a, o, d, coherent=True))(acc, o, d)
    _assert_same_hits(h, _single(acc, o, d, None, None, False))
    with jax.enable_x64(True):
        acc64 = build_accel(V.astype(np.float64), F, lanes=64)
        o64, d64 = o.astype(np.float64), d.astype(np.float64)
        h64 = intersect(acc64, o64, d64, coherent=True)
        assert h64.t.dtype == jnp.float64
        _assert_same_hits(h64, acc64.intersect(o64, d64, None, None))


def test_wide_bvh_refused_and_empty_batches(bunny):
    V, F, acc = bunny
    o, d = _camera(V, 16)
    wide = build_accel(V, F, kind="bvh4", lanes=64)
    with pytest.raises(ValueError, match="binary"):
        traverse_packets(wide, o, d)
    empty = intersect(acc, o[:0], d[:0], coherent=True)
    assert empty.t.shape == (0,) and empty.prim.shape == (0,)
