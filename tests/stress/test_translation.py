"""Translation and scale invariance of whole renders (float32 scenes moved far from the origin or
scaled), light leaks through closed geometry and self-intersection acne.

What is asserted here is what holds today; the full sweep (up to 1e6, and the cases that fail) is
measured by ``experiments/stress.py``. Known limit (measured): ``offset_origin`` spawns rays
``RAY_EPSILON * (1 + max|p|)`` (~8.9e-5 * |p|) off the surface, so geometry thinner than that
(relative to its distance from the origin, with a floor of ~8.9e-5 world units) is tunnelled.
"""

import numpy as np
import pytest

import jaxray

from . import RENDERER, SCALES, SCENE_CASES, lit_plane, rel_mse, run_scene_case

#: (case, what, values) asserted in the default suite.
HOLDS = {
    "cornell": {"translate": (1e2, 1e3, 1e4), "scale": SCALES},
    "furnace": {"translate": (1e2,), "scale": (1e-2, 1e2, 1e4)},
    "closed_box": {"translate": (1e2, 1e3, 1e4), "scale": SCALES},
    "lit_plane": {"translate": (1e2, 1e4, 1e6), "scale": (1e-4, 1e4)},
    "lit_plane_grazing": {"translate": (1e2, 1e4), "scale": (1e-4, 1e4)},
}
PARAMS = [(c, w, v) for c, d in HOLDS.items() for w, vs in d.items() for v in vs]


@pytest.fixture(scope="module")
def references():
    return {}


def _reference(references, name):
    if name not in references:
        references[name] = run_scene_case(SCENE_CASES[name])
    return references[name]


@pytest.mark.parametrize("name", list(SCENE_CASES))
def test_untransformed_case_holds(references, name):
    m = _reference(references, name)
    assert m["ok"], {k: v for k, v in m.items() if k != "_image"}


@pytest.mark.parametrize("name,what,value", PARAMS, ids=[f"{c}-{w}-{v:g}" for c, w, v in PARAMS])
def test_transformed_case_holds(references, name, what, value):
    ref = _reference(references, name)["_image"]
    m = run_scene_case(SCENE_CASES[name], reference=ref, **{what: value})
    assert m["nonfinite_pixels"] == 0 and m["nonfinite_samples"] == 0
    assert m["ok"], {k: v for k, v in m.items() if k != "_image"}


def test_cornell_translation_error_grows_but_stays_finite(references):
    """At 1e6 mm float32 spacing is 0.0625 mm and the spawn offset ~89 mm: the image drifts
    (measured rel. MSE ~2e-3), but nothing becomes NaN/Inf."""
    ref = _reference(references, "cornell")["_image"]
    m = run_scene_case(SCENE_CASES["cornell"], translate=1e6, reference=ref)
    assert m["nonfinite_pixels"] == 0 and m["nonfinite_samples"] == 0
    assert m["rel_mse"] < 1e-2


@pytest.mark.slow  # one extra compile (~10-30 s on a loaded 2-core machine)
def test_harness_matches_jaxray_render():
    """The compile-once harness replays ``jaxray.render``'s pass loop: same image, same seed."""
    scene = lit_plane(8)
    ours, bad = RENDERER.render(scene, spp=8, seed=3)
    theirs = jaxray.render(scene, spp=8, seed=3, spp_per_pass=8, progress=False)
    assert bad == theirs.stats["nonfinite_samples"] == 0
    assert rel_mse(ours, theirs.image) < 1e-12, np.abs(ours - theirs.image).max()
