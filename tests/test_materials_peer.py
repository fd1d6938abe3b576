"""jaxray's path tracer against Mitsuba 3 in noise, not only in expectation: the Cornell box with
a rough gold box and a glass wall, exported with ``jaxray.interop.to_mitsuba``, rendered by both
as many independent passes. Both run the same estimator (pixel sampling, light sampling, MIS,
Russian roulette), so the per-pixel variance at equal spp must agree, and so must the mean images
within that variance. A renderer that sampled something differently (another light-pick or MIS
rule, no NEE on a glossy lobe, a stratified pixel sample, a filter that spreads samples over
neighbours) fails the first check once its noise differs by ~1 dB; one that converged elsewhere
(a bias of ~5%, a missing bounce) fails the second. This is the check that settles a PSNR gap
measured from a few renders (experiments/bench_materials.py), whose spread is ~1 dB per render.

Pixels that see the light directly are left out of the noise comparison: their variance is that
of the pixel sample alone (a coin flip at the light's radiance), the same in both renderers by
construction, and it would drown the integrators' own noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jaxray
from jaxray.scene.description import Material

mi = pytest.importorskip("mitsuba", reason="mitsuba not installed (pip install -e '.[peers]')")
pytestmark = pytest.mark.mitsuba

from jaxray.interop import to_mitsuba

RES, PASSES, SPP_PASS = 32, 64, 4


@pytest.fixture(scope="module")
def scene():
    mi.set_variant("scalar_rgb")
    s = jaxray.load_scene("cornell-box")
    gold = Material("roughconductor", params=(("alpha", 0.15), ("distribution", "ggx"),
                                              ("material", "Au")))  # fmt: skip
    glass = Material("dielectric", params=(("eta", 1.5),))
    return s.replace(
        materials={**s.materials, "box": gold, "red": glass},
        camera=dataclasses.replace(s.camera, width=RES, height=RES),
    )


def _noise(passes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean image and per-pixel variance of one pass, from independent pass images."""
    return passes.mean(0), passes.var(0, ddof=1)


def _summed_variance(passes: np.ndarray, keep: np.ndarray) -> tuple[float, float]:
    """The per-pass variance summed over the ``keep`` pixels, and the jackknife standard error of
    its logarithm (leave one pass out)."""
    total = _noise(passes)[1][keep].sum()
    loo = np.log([_noise(np.delete(passes, i, axis=0))[1][keep].sum() for i in range(len(passes))])
    n = len(passes)
    return total, float(np.sqrt((n - 1) / n * np.sum((loo - loo.mean()) ** 2)))


@pytest.fixture(scope="module")
def jaxray_passes(scene):
    sums = []

    def keep(_i, mean, stats):
        sums.append(np.asarray(mean, np.float64) * stats["spp"])

    jaxray.render(scene, spp=PASSES * SPP_PASS, seed=3, spp_per_pass=SPP_PASS, progress=False,
                  callback=keep)  # fmt: skip
    return np.diff(np.stack(sums), axis=0, prepend=0.0) / SPP_PASS


@pytest.fixture(scope="module")
def mitsuba_passes(scene):
    mi.set_variant("scalar_rgb")
    d, unsupported = to_mitsuba(scene)
    assert unsupported == []
    m = mi.load_dict(d)
    return np.stack([np.asarray(mi.render(m, spp=SPP_PASS, seed=100 + i), np.float64)[..., :3]
                     for i in range(PASSES)])  # fmt: skip


@pytest.fixture(scope="module")
def sees_light(scene):
    """Pixels whose camera rays reach the emitter (max depth 1: emitters seen directly)."""
    mi.set_variant("scalar_rgb")
    direct = scene.replace(integrator=dataclasses.replace(scene.integrator, max_depth=1))
    d, _ = to_mitsuba(direct)
    return np.asarray(mi.render(mi.load_dict(d), spp=64, seed=1))[..., :3].max(-1) > 0


def _lum(x: np.ndarray) -> np.ndarray:
    return x @ np.array([0.2126, 0.7152, 0.0722])


def _sign_test(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Share of the pixels where ``a > b`` (ties left out) and its standard error when each is
    a fair coin flip: the case where both come from the same per-pixel distribution, whatever
    its shape (pixels are sampled independently of each other)."""
    untied = a != b
    n = int(untied.sum())
    return float(np.mean(a[untied] > b[untied])), 0.5 / np.sqrt(n)


def test_noise_agrees_with_mitsuba(jaxray_passes, mitsuba_passes, sees_light):
    assert 0 < sees_light.sum() < 0.1 * sees_light.size
    keep = ~sees_light
    # Pixel by pixel: the log of jaxray's variance over the passes against Mitsuba's. Same
    # per-pixel distributions: each log ratio is symmetric about 0 (whatever the tails), and the
    # pixels are independent, so their mean is 0 within its standard error (~0.22 dB here; a
    # renderer 1 dB noisier everywhere moves it by 1 dB, ~4.5 standard errors).
    vj, vm = _lum(_noise(jaxray_passes)[1])[keep], _lum(_noise(mitsuba_passes)[1])[keep]
    both = (vj > 0) & (vm > 0)
    r = np.log(vj[both] / vm[both])
    se = r.std(ddof=1) / np.sqrt(r.size)
    print(f"jaxray noisier by {4.343 * r.mean():+.3f} dB (s.e. {4.343 * se:.3f}) per pixel")
    assert abs(r.mean()) < 4 * se, (r.mean(), se)
    assert 4.343 * se < 0.25  # resolves a difference of 1 dB
    # The summed variance (what PSNR sees), within its noise: heavy-tailed (glass), so a weak
    # check, but one without any assumption on the tails.
    sj, se_j = _summed_variance(jaxray_passes, keep)
    sm, se_m = _summed_variance(mitsuba_passes, keep)
    se = np.hypot(se_j, se_m)
    print(f"summed noise gap {4.343 * np.log(sm / sj):+.3f} dB, s.e. {4.343 * se:.3f} dB")
    assert abs(np.log(sm / sj)) < 4 * se, (np.log(sm / sj), se)


def test_mean_images_agree_within_noise(jaxray_passes, mitsuba_passes):
    mj, vj = _noise(jaxray_passes)
    mm, vm = _noise(mitsuba_passes)
    # each pixel's mean as likely above the other renderer's as below it (jaxray's image scaled
    # by 1.05 moves the share to ~0.64, 9 standard errors)
    share, se = _sign_test(_lum(mj), _lum(mm))
    print(f"jaxray brighter in {share:.3f} of the pixels (s.e. {se:.3f})")
    assert abs(share - 0.5) < 4 * se, (share, se)
    v = (vj + vm) / PASSES
    ok = v > 0
    z2 = (mj - mm)[ok] ** 2 / v[ok]
    print(f"mean z^2 {z2.mean():.3f} over {ok.sum()} pixel channels")
    # E[z^2] = 1 (slightly more with variances from PASSES passes); a bias comparable to the
    # noise of the mean image doubles it
    assert z2.mean() < 1.25, z2.mean()
    # where neither renderer has any variance, the values are equal
    np.testing.assert_allclose(mj[~ok], mm[~ok], rtol=1e-5)
