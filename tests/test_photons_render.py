"""The ``photon`` integrator renders the Cornell box like the path tracer (low resolution), reports
the maps it skipped, and rejects bad settings by name."""

import dataclasses

import numpy as np
import pytest

import jaxray
from jaxray._errors import SceneError
from jaxray.metrics import relmse
from jaxray.render import make_integrator
from jaxray.scene.description import IntegratorSettings
from jaxray.scene.loading import load_scene


@pytest.fixture(scope="module")
def cornell():
    scene = load_scene("cornell-box")
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=16, height=16))
    ref = jaxray.render(
        scene.replace(integrator=IntegratorSettings(max_depth=12, rr_depth=5)),
        spp=512,
        seed=1,
        spp_per_pass=128,
        progress=False,
    ).image
    return scene, ref


def test_cornell_box_photon_matches_path(cornell):
    scene, ref = cornell
    settings = IntegratorSettings(
        type="photon", max_depth=12, spp_per_pass=8, params=(("global_photons", 20_000),)
    )
    # 8 passes, each with its own 20k-photon global map (measured on this setup against a 4096 spp
    # reference: relMSE 0.007, mean colour within 2%; a 64 spp path render: 0.004).
    result = jaxray.render(scene.replace(integrator=settings), spp=64, seed=2, progress=False)
    err = relmse(result.image, ref)
    assert err < 0.02, err
    # Energy: the mean colour agrees to a few percent (the density estimate's blur is local).
    np.testing.assert_allclose(result.image.mean((0, 1)), ref.mean((0, 1)), rtol=0.04)
    s = result.stats
    assert s["skipped"] == ["caustic_map (scene has no specular surface)"]
    assert s["caustic_stored"] == 0 and s["global_stored"] > 0
    assert s["global_overflow_passes"] == 0 and s["nonfinite_samples"] == 0


def test_photon_settings_are_checked_by_name():
    scene = load_scene("cornell-box")
    with pytest.raises(SceneError, match="indirect"):
        make_integrator(scene, "photon", indirect="nope")
    with pytest.raises(SceneError, match="kernel"):
        make_integrator(scene, "photon", kernel="gauss")
    with pytest.raises(SceneError, match="has no parameter 'photons'"):
        make_integrator(scene, "photon", photons=3)
    with pytest.raises(SceneError, match="alpha"):
        make_integrator(scene, "sppm", alpha=1.5)
