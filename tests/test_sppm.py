"""SPPM: the glass sphere's caustic converges towards a path-traced reference as passes grow, the
radius shrinks by the alpha rule, and an interrupted render resumes to the same image."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxray
from jaxray.integrators.sppm import SPPMIntegrator
from jaxray.metrics import relmse
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import IntegratorSettings
from jaxray.scene.loading import load_scene

from .helpers import sphere_cavity


def _sppm(scene, **params):
    settings = IntegratorSettings(
        type="sppm", max_depth=8, rr_depth=1, spp_per_pass=1, params=tuple(sorted(params.items()))
    )
    return scene.replace(integrator=settings)


@pytest.fixture(scope="module")
def caustic_scene():
    scene = load_scene("configs/scenes/caustic-sphere.yaml")
    return scene.replace(camera=dataclasses.replace(scene.camera, width=16, height=16))


@pytest.fixture(scope="module")
def caustic_ref(caustic_scene):
    return jaxray.render(
        caustic_scene, spp=2048, seed=11, integrator="path", spp_per_pass=256, progress=False
    ).image


def _photon(scene, **params):
    settings = IntegratorSettings(
        type="photon", max_depth=8, spp_per_pass=8, params=tuple(sorted(params.items()))
    )
    return scene.replace(integrator=settings)


@pytest.mark.slow  # ~130 s on the loaded 2-core machine (two photon-integrator compiles)
def test_photon_integrator_caustic_map(caustic_scene, caustic_ref):
    # Jensen's photon mapping on the same scene: the caustic map is traced and used.
    kw = {"global_photons": 20_000, "indirect": "direct"}
    result = jaxray.render(
        _photon(caustic_scene, caustic_photons=20_000, **kw), spp=32, seed=4, progress=False
    )
    assert result.stats["skipped"] == [] and result.stats["caustic_stored"] > 0
    err = relmse(result.image, caustic_ref)
    assert err < 0.1, err
    # The caustic map carries the focused light: with one caustic photon per pass the bright
    # region (the caustic under the sphere) loses most of its light.
    starved = jaxray.render(
        _photon(caustic_scene, caustic_photons=1, **kw), spp=8, seed=4, progress=False
    )
    lum = caustic_ref.mean(-1)
    bright = lum > 2.0 * np.median(lum)
    ref_b = lum[bright].mean()
    got_b = result.image.mean(-1)[bright].mean()
    starved_b = starved.image.mean(-1)[bright].mean()
    assert bright.sum() >= 2 and abs(got_b / ref_b - 1) < 0.3, (got_b, ref_b)
    assert starved_b < 0.75 * got_b, (starved_b, got_b)


#: The converging SPPM render's settings; the interrupted render below reuses its compiled pass.
CAUSTIC_SPPM = {"photons_per_pass": 16_384, "initial_radius": 0.02}


# guide 0.5 is slow (its own SPPM compile, ~27 s CPU of 52 for the pair): SPPM hands ``guide`` to
# the photon emitter only, whose mixture pdf keeps the flux unbiased; that stays covered by
# test_photons.py::test_guided_emission_is_unbiased_and_aims_at_specular_surfaces.
@pytest.mark.parametrize("guide", [0.0, pytest.param(0.5, marks=pytest.mark.slow)])
def test_caustic_converges_towards_path_traced_reference(caustic_scene, caustic_ref, guide):
    # guide 0.5: half the photons aimed at the glass sphere (mixture pdf): the same limit.
    ref = caustic_ref
    errors = {}

    def record(i, image, stats):
        errors[i + 1] = relmse(image, ref)

    scene = _sppm(caustic_scene, **CAUSTIC_SPPM, guide=guide)
    result = jaxray.render(scene, spp=32, seed=3, progress=False, callback=record)
    e = [errors[k] for k in (1, 4, 32)]
    assert e[0] > e[1] > e[2], errors
    assert e[2] < 0.5 * e[0], errors
    assert result.stats["overflow_passes"] == 0 and result.stats["nonfinite_samples"] == 0
    # The radii shrank from their start by the alpha rule, never grew.
    r0 = 0.02 * np.linalg.norm(np.ptp(caustic_scene.triangles()[0], axis=0))
    assert result.stats["radius_max"] <= r0 * (1 + 1e-5)
    assert result.stats["radius_mean"] < 0.9 * r0
    # The caustic under the sphere is brighter than the lit floor around it, in both images.
    img = result.image.mean(-1)
    assert img.max() > 2.0 * np.median(img) and ref.mean(-1).max() > 2.0 * np.median(img)


def test_radius_update_follows_alpha_rule():
    # One pass from N = 0 with M > 0 photons: N' = alpha M and r'^2 = r0^2 (alpha M) / M.
    scene = sphere_cavity(albedo=0.5, emission=None, point_intensity=1.0, width=4, height=4)
    arr, _ = scene_arrays(scene)
    sppm = SPPMIntegrator(photons_per_pass=2048, initial_radius=0.05, alpha=0.6)
    state = sppm.init_state(arr)
    step = jax.jit(lambda a, k, s: sppm.render_pass(a, k, 1, s))
    _, bad, s1 = step(arr, jax.random.key(0), state)
    n, r, r0 = np.asarray(s1["n"]), np.asarray(s1["radius"]), np.asarray(state["radius"])
    assert int(bad) == 0 and (n > 0).all()
    np.testing.assert_allclose((r / r0) ** 2, 0.6, rtol=1e-5)
    np.testing.assert_allclose(n / 0.6, np.round(n / 0.6), atol=1e-3)
    # Second pass: r''^2 / r'^2 = (N' + alpha M) / (N' + M), in (alpha, 1).
    _, _, s2 = step(arr, jax.random.key(1), s1)
    ratio = (np.asarray(s2["radius"]) / r) ** 2
    m = (np.asarray(s2["n"]) - n) / 0.6
    np.testing.assert_allclose(ratio, (n + 0.6 * m) / (n + m), rtol=1e-4)
    assert ((ratio > 0.6) & (ratio < 1)).all()


def test_interrupted_sppm_render_resumes_exactly(caustic_scene, tmp_path):
    # The converging render's scene and settings (guide 0.0): its compiled pass is reused (a
    # 6x6 cavity of its own cost a 22 s CPU compile).
    scene = _sppm(caustic_scene, **CAUSTIC_SPPM, guide=0.0)
    full = jaxray.render(scene, spp=4, seed=5, progress=False)
    ckpt = tmp_path / "sppm.ckpt.npz"

    class Stop(Exception):
        pass

    def stop(i, image, stats):
        if i == 1:
            raise Stop

    with pytest.raises(Stop):
        jaxray.render(
            scene,
            spp=4,
            seed=5,
            progress=False,
            checkpoint=ckpt,
            checkpoint_every_s=0.0,
            callback=stop,
        )
    with np.load(ckpt) as z:
        assert int(z["passes"]) == 2 and any(k.startswith("state_") for k in z.files)
    resumed = jaxray.render(scene, spp=4, seed=5, progress=False, checkpoint=ckpt)
    assert resumed.stats["resumed_from_pass"] == 2
    np.testing.assert_allclose(resumed.image, full.image, rtol=1e-5, atol=1e-7)
    assert resumed.stats["photons_stored"] == full.stats["photons_stored"]
