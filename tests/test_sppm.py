"""SPPM: the glass sphere's caustic converges towards a path-traced reference as passes grow, the
radius shrinks by the alpha rule, and an interrupted render resumes to the same image."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxray
from jaxray.integrators.registry import make
from jaxray.metrics import relmse
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import IntegratorSettings
from jaxray.scene.loading import load_scene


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


def _state_after_passes_1_and_2(scene, tmp_path):
    """The SPPM state (dict) after the first and after the second pass of a 2-pass render, read
    from its checkpoints, and the fresh state it started from."""
    arr, _ = scene_arrays(scene)
    fresh = make(scene.integrator).init_state(arr)
    treedef = jax.tree_util.tree_structure(fresh)
    ckpt = tmp_path / "passes.ckpt.npz"

    def read():
        with np.load(ckpt) as z:
            n = len(jax.tree_util.tree_leaves(fresh))
            return int(z["passes"]), jax.tree_util.tree_unflatten(
                treedef, [np.asarray(z[f"state_{i}"]) for i in range(n)]
            )

    class Stop(Exception):
        pass

    def stop(i, image, stats):
        raise Stop

    kw = {"spp": 2, "seed": 7, "progress": False, "checkpoint": ckpt, "checkpoint_every_s": 0.0}
    with pytest.raises(Stop):
        jaxray.render(scene, callback=stop, **kw)  # the checkpoint is saved before the callback
    passes1, s1 = read()
    result = jaxray.render(scene, **kw)
    passes2, s2 = read()
    assert (passes1, passes2) == (1, 2) and result.stats["resumed_from_pass"] == 1
    assert result.stats["nonfinite_samples"] == 0
    return {k: np.asarray(v) for k, v in fresh.items()}, s1, s2


def test_radius_update_follows_alpha_rule(caustic_scene, tmp_path):
    # Per pixel, one pass from N = 0 with M photons in the disc: M > 0 gives N' = alpha M and
    # r'^2 = r0^2 (alpha M) / M; M = 0 leaves N and r as they were. The converging render's
    # scene and settings (alpha the default 2/3): its compiled pass is reused, where a 4x4
    # cavity with alpha 0.6 compiled one of its own (19.8 -> 0.4 CPU-s, one thread).
    scene = _sppm(caustic_scene, **CAUSTIC_SPPM, guide=0.0)
    alpha = make(scene.integrator).alpha
    s0, s1, s2 = _state_after_passes_1_and_2(scene, tmp_path)
    n, r, r0 = s1["n"], s1["radius"], s0["radius"]
    got = n > 0
    assert 0.2 < got.mean() < 1  # pixels with M > 0 and pixels with M = 0 (the background)
    np.testing.assert_allclose((r[got] / r0[got]) ** 2, alpha, rtol=1e-5)
    np.testing.assert_array_equal(r[~got], r0[~got])
    np.testing.assert_allclose(n / alpha, np.round(n / alpha), atol=1e-3)
    # Second pass: r''^2 / r'^2 = (N' + alpha M) / (N' + M), in (alpha, 1) where N', M > 0.
    ratio = (s2["radius"] / r) ** 2
    m = (s2["n"] - n) / alpha
    np.testing.assert_allclose(m, np.round(m), atol=1e-3)
    both = got & (m > 0)
    assert both.sum() >= 10  # measured: 27 of the 256 pixels gather photons in both passes
    some = got | (m > 0)
    n_s, m_s = n[some], m[some]
    np.testing.assert_allclose(ratio[some], (n_s + alpha * m_s) / (n_s + m_s), rtol=1e-4)
    assert ((ratio[both] > alpha) & (ratio[both] < 1)).all()
    np.testing.assert_array_equal(s2["radius"][~some], r0[~some])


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
