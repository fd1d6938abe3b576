"""Quadtree adaptive sampling: constant tiles stop at once, nothing stopping = the uniform render
bit for bit, the sample counts add up over the quadtree's leaves, and where tiles stop early their
means agree with a high-spp reference (no bias beyond the noise)."""

import dataclasses

import numpy as np
import pytest

from jaxray._errors import SceneError
from jaxray.adaptive import CONVERGED, render_adaptive
from jaxray.render import render
from jaxray.scene.builtin import builtin_scene

from .helpers import sphere_cavity

_Y = np.array([0.2126, 0.7152, 0.0722])


def _cornell(res):
    sc = builtin_scene("cornell-box")
    return sc.replace(camera=dataclasses.replace(sc.camera, width=res, height=res))


def test_constant_image_stops_after_one_pass():
    # max_depth 1: every camera ray sees the uniform emitter, radiance exactly Le: zero variance
    scene = sphere_cavity(max_depth=1, width=20, height=12)
    res = render_adaptive(scene, threshold=1e-6, spp_max=64, spp_per_pass=4, max_tile=8)
    assert res.stats["passes"] == 1
    assert (res.spp == 4).all() and res.stats["samples"] == 20 * 12 * 4
    assert res.stats["samples_saved"] == pytest.approx(1 - 4 / 64)
    assert all(t[3] == CONVERGED and t[4] == 0 for t in res.tiles)
    np.testing.assert_array_equal(res.image, 1.0)


def test_no_stopping_equals_uniform_render():
    scene = sphere_cavity(albedo=0.7, max_depth=4, width=16, height=12)
    uni = render(scene, spp=8, spp_per_pass=4, seed=3, progress=False)
    res = render_adaptive(scene, threshold=0.0, spp_max=8, spp_per_pass=4, seed=3, max_tile=8)
    assert (res.spp == 8).all() and res.stats["samples_saved"] == 0.0
    np.testing.assert_array_equal(res.image, uni.image)


def _stopped_z(res, ref_mean, ref_var_per_sample):
    """z-scores of the tiles that stopped early (converged before the last pass): tile-mean
    luminance minus the reference's, over the TRUE noise of the stopped estimate (per-sample
    variance from the reference run / the tile's sample count; the tile's own estimate is
    biased low, it is why the tile stopped)."""
    h, w = res.spp.shape
    img_y = res.image @ _Y
    z = []
    for x0, y0, s, state, _stop, _err in res.tiles:
        sl = slice(y0, min(y0 + s, h)), slice(x0, min(x0 + s, w))
        n = res.spp[sl].flat[0]
        if state != CONVERGED or n >= res.stats["spp_max"]:
            continue
        px = res.spp[sl].size
        sigma = np.sqrt((ref_var_per_sample[sl] / n).sum()) / px
        z.append((img_y[sl].mean() - np.mean(ref_mean[sl])) / max(sigma, 1e-9))
    return np.asarray(z)


def test_stopped_tiles_unbiased_furnace():
    # furnace with Russian roulette from the 2nd bounce: noisy, heavy-tailed, known mean
    scene = sphere_cavity(albedo=0.9, max_depth=10, rr_depth=2, width=24, height=24)
    expected = (1 - 0.9**10) / (1 - 0.9)
    # The pilot runs the adaptive render's compiled chunk program (same spp_per_pass and chunk):
    # 16 passes of 4 instead of 2 of 32 spp, the same 64 samples per pixel, one compile fewer.
    pilot = render_adaptive(
        scene, threshold=0.0, spp_max=64, spp_per_pass=4, seed=7, chunk_pixels=576
    )
    var_ps = np.full(pilot.spp.shape, np.mean(pilot.variance * pilot.spp))  # pooled: one value
    res = render_adaptive(
        scene,
        threshold=8e-3,  # per-sample relative variance ~0.2: tiles stop around 25 spp
        spp_max=64,
        spp_per_pass=4,
        min_spp=8,
        max_tile=8,
        min_tile=2,
        seed=1,
        chunk_pixels=576,
    )
    assert 0.1 < res.stats["samples_saved"] < 0.95
    z = _stopped_z(res, np.full(res.spp.shape, expected), var_ps)
    assert len(z) >= 10
    assert np.abs(z).max() < 5.0, z
    assert abs(z.mean()) < 4.0 / np.sqrt(len(z)), (z.mean(), len(z))
    assert abs(res.image.mean() / expected - 1) < 0.02


@pytest.fixture(scope="module")
def cornell():
    scene = _cornell(24)
    ref = render_adaptive(scene, threshold=0.0, spp_max=1024, spp_per_pass=128, seed=99)
    res = render_adaptive(
        scene,
        threshold=4e-3,
        spp_max=128,
        spp_per_pass=8,
        max_tile=8,
        min_tile=2,
        seed=1,
        min_spp=16,
    )
    return scene, ref, res


@pytest.mark.slow
def test_counts_add_up(cornell):
    _scene, _ref, res = cornell
    h, w = res.spp.shape
    cover = np.zeros((h, w), int)
    for x0, y0, s, state, stop, _err in res.tiles:
        sl = slice(y0, min(y0 + s, h)), slice(x0, min(x0 + s, w))
        cover[sl] += 1
        assert (res.spp[sl] == res.spp[sl].flat[0]).all()  # one count per leaf
        if state == CONVERGED:
            assert res.spp[sl].flat[0] == (stop + 1) * 8
    assert (cover == 1).all(), "the leaves must partition the image"
    st = res.stats
    assert st["samples"] == res.spp.sum() == 8 * sum(p["active_pixels"] for p in st["per_pass"])
    assert st["samples_uniform"] == h * w * 128
    assert st["samples_saved"] == pytest.approx(1 - res.spp.sum() / (h * w * 128))
    assert (res.spp >= 16).all() and (res.spp <= 128).all() and (res.spp % 8 == 0).all()
    assert all(p["padded_pixels"] >= p["active_pixels"] for p in st["per_pass"])
    assert np.isfinite(res.image).all() and st["nonfinite_samples"] == 0
    # the test is only meaningful if tiles stopped at different times
    assert 0.2 < st["samples_saved"] < 0.95
    assert len(np.unique(res.spp)) >= 3


@pytest.mark.slow
def test_stopped_tiles_agree_with_reference(cornell):
    _scene, ref, res = cornell
    var_ps = ref.variance * ref.spp
    z = _stopped_z(res, ref.image @ _Y, var_ps)
    assert len(z) >= 8
    assert np.abs(z).max() < 5.0, z
    assert abs(z.mean()) < 4.0 / np.sqrt(len(z)), z.mean()  # no systematic bias
    # the adaptive image's error is of the order its tiles were stopped at
    img_y, ref_y = res.image @ _Y, ref.image @ _Y
    assert ((img_y - ref_y) ** 2 / (ref_y**2 + 1e-2)).mean() < 4 * 4e-3


def test_bad_arguments():
    scene = sphere_cavity(width=8, height=8)
    with pytest.raises(SceneError, match="power of two"):
        render_adaptive(scene, threshold=1e-3, max_tile=12)
    with pytest.raises(SceneError, match="multiple of"):
        render_adaptive(scene, threshold=1e-3, spp_max=10, spp_per_pass=4)
    with pytest.raises(SceneError, match="threshold"):
        render_adaptive(scene, threshold=-1.0)
    with pytest.raises(SceneError, match="min_tile"):
        render_adaptive(scene, threshold=1e-3, min_tile=32, max_tile=16)
