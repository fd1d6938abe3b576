"""The cone estimator on the Cornell box: radius fit against a path-traced reference (with a
held-out view and a fresh photon set), the voxel octree cache against direct gathers, and
``integrator: cone`` through ``render``. One photon set and one set of views per module (their
compilation dominates); 16x16 images."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.cones.cache import build_cache, cached_view, lookup, orientation
from jaxray.cones.estimate import (
    CovariateRadius,
    GlobalRadius,
    problem_image,
    radius_covariates,
    view_problem,
)
from jaxray.cones.fit import emitter_free_weights, fit_radius, model_for, mse
from jaxray.integrators.cone import ConeIntegrator
from jaxray.photons.tracing import trace_photons
from jaxray.render import render
from jaxray.scene import load_scene
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import IntegratorSettings
from jaxray.scene.shapes import lookat

pytestmark = pytest.mark.slow

N_PHOTONS = 12000
GATHER = 90.0


def _box(width=16, origin=(278.0, 273.0, -800.0), target=(278.0, 273.0, -799.0)):
    sc = load_scene("cornell-box")
    cam = dataclasses.replace(sc.camera, width=width, height=width,
                              to_world=lookat(origin, target, (0.0, 1.0, 0.0)))
    return sc.replace(camera=cam).validate()


@pytest.fixture(scope="module")
def box():
    views = {"train": _box(), "held_out": _box(origin=(420.0, 330.0, -700.0),
                                               target=(250.0, 230.0, 300.0))}
    arrays = {k: scene_arrays(v)[0] for k, v in views.items()}
    refs = {k: render(v, spp=256, integrator="path", progress=False, seed=11).image
            for k, v in views.items()}
    emitted = {k: render(v.replace(integrator=IntegratorSettings(type="path", max_depth=1)),
                         spp=64, progress=False, seed=11).image for k, v in views.items()}
    trace = jax.jit(lambda a, key: trace_photons(a, key=key, num_photons=N_PHOTONS, max_depth=6))
    problem = jax.jit(lambda a, ph, key: view_problem(a, ph, key=key, spp=4, max_depth=6,
                                                      gather_radius=(GATHER,), k=96))
    photons = trace(arrays["train"], jax.random.key(1))
    fresh = trace(arrays["train"], jax.random.key(2))
    probs = {k: problem(a, photons, jax.random.key(3)) for k, a in arrays.items()}
    probs_fresh = {k: problem(a, fresh, jax.random.key(4)) for k, a in arrays.items()}
    weights = {k: emitter_free_weights(probs[k], emitted[k]) for k in views}
    weights_fresh = {k: emitter_free_weights(probs_fresh[k], emitted[k]) for k in views}
    return {"views": views, "arrays": arrays, "refs": refs, "photons": photons, "probs": probs,
            "probs_fresh": probs_fresh, "weights": weights, "weights_fresh": weights_fresh}


def test_fit_reduces_mse_on_cornell_box_and_held_out(box):
    """LM fit of a global radius on the training view from Mitsuba 0.6's heuristic (5 % of the
    bounding-sphere radius), pixels that see the emitter left out: training MSE drops; on the
    held-out view and on a fresh photon set the fitted radius beats the heuristic one by >= 10 %
    (numbers printed for the report)."""
    diag = float(np.linalg.norm(np.ptp(np.asarray(box["arrays"]["train"].tri_p).reshape(-1, 3), 0)))
    r0 = 0.05 * diag / 2
    probs, refs, wts = box["probs"], box["refs"], box["weights"]
    res = fit_radius([probs["train"]], [refs["train"]], model=model_for("global", 1, r0),
                     max_steps=60, weights=[wts["train"]])
    r = res.params()["radius"]
    assert res.final_mse < res.initial_mse
    assert np.isfinite(r) and 1.0 < r < GATHER
    heur = model_for("global", 1, r0)
    out = {"r0": r0, "r_fit": r, "train": (res.initial_mse, res.final_mse)}
    for name, split, ps, w in (
        ("held_out_view", "held_out", probs, wts),
        ("fresh_photons", "train", box["probs_fresh"], box["weights_fresh"]),
        ("fresh_photons_held_out_view", "held_out", box["probs_fresh"], box["weights_fresh"]),
    ):
        p, rf, ww = [ps[split]], [refs[split]], [w[split]]
        out[name] = (mse(p, rf, heur, "gaussian", 4.0, ww), mse(p, rf, res.model, "gaussian", 4.0, ww))
        assert out[name][1] <= 0.9 * out[name][0], (name, out)
    print(json.dumps(out))


def test_bfgs_agrees_with_lm(box):
    p, ref, w = [box["probs"]["train"]], [box["refs"]["train"]], [box["weights"]["train"]]
    lm = fit_radius(p, ref, model=model_for("global", 1, 30.0), solver="lm", weights=w)
    bfgs = fit_radius(p, ref, model=model_for("global", 1, 30.0), solver="bfgs", weights=w)
    assert bfgs.params()["radius"] == pytest.approx(lm.params()["radius"], rel=0.05)
    assert bfgs.final_mse == pytest.approx(lm.final_mse, rel=0.02)


def test_cache_agrees_with_direct_gathers(box):
    """Cache (depth 6, 3 levels) vs per-view gathers with the same kernel and radius, both views
    from one cache (emitter pixels left out): the images differ by less than 20 % RMS of the mean
    pixel (both carry photon noise, of different patterns), means agree within 10 % (the
    direct gather's disc loses mass past surface edges; the cache's renormalised interpolation
    does not), and the cache's MSE against the path-traced reference is at most 1.3x the direct
    gathers'."""
    r = 30.0
    ph = box["photons"]
    cache = jax.jit(lambda ph: build_cache(ph, ph.valid, radius=r, depth=6, num_levels=3,
                                           capacity=12000, k=96))(ph)
    assert not any(bool(lv.overflow) for lv in cache.levels)
    view = jax.jit(lambda a, c, key: cached_view(a, c, key=key, spp=4, max_depth=6))
    stats = {}
    for name in ("train", "held_out"):
        img_c = np.asarray(view(box["arrays"][name], cache, jax.random.key(3)))
        img_d = np.asarray(problem_image(box["probs"][name], GlobalRadius(jnp.log(r)), "gaussian",
                                         4.0))
        m = box["weights"][name] > 0
        ref = box["refs"][name]
        rel = float(np.sqrt(np.mean((img_c - img_d)[m] ** 2)) / np.mean(img_d[m]))
        mse_c = float(np.mean((img_c - ref)[m] ** 2))
        mse_d = float(np.mean((img_d - ref)[m] ** 2))
        stats[name] = {"rel_rms_diff": rel, "mse_cache": mse_c, "mse_direct": mse_d,
                       "mean_cache": float(img_c[m].mean()), "mean_direct": float(img_d[m].mean()),
                       "mean_reference": float(ref[m].mean())}
        assert rel < 0.20, stats
        assert img_c[m].mean() == pytest.approx(img_d[m].mean(), rel=0.10), stats
        assert mse_c <= 1.3 * mse_d, stats
    print(json.dumps(stats))
    # a point on the back of a lit wall finds no voxel: no leak through it (photon positions are
    # in the arrays' rebased frame: world = array position + origin)
    x = jnp.asarray([[278.0, 273.0, 559.2]]) - box["arrays"]["train"].origin
    E_front, lvl_front = lookup(cache, x, jnp.asarray([[0.0, 0.0, -1.0]]))
    E_back, lvl_back = lookup(cache, x, jnp.asarray([[0.0, 0.0, 1.0]]))
    assert float(E_front.sum()) > 0 and int(lvl_front[0]) == 0
    assert float(E_back.sum()) == 0 and int(lvl_back[0]) == len(cache.levels)
    assert [int(o) for o in orientation(jnp.eye(3) * -1)] == [1, 3, 5]


def test_cone_integrator_renders_close_to_path_tracer(box, tmp_path):
    """``integrator: cone`` through ``render``: with the heuristic radius the image is finite and
    its mean within 5 % of the path-traced reference away from the light; with the fit result as
    ``radius_file`` (same seed, so the same photons and camera samples) its MSE is lower."""
    scene = box["views"]["train"]
    ref = box["refs"]["train"]
    res = fit_radius([box["probs"]["train"]], [ref], model=model_for("global", 1, 24.0),
                     weights=[box["weights"]["train"]])
    fit_file = tmp_path / "fit.json"
    fit_file.write_text(json.dumps(res.to_json()))
    m = box["weights"]["train"] > 0
    errs = []
    for params in ((("num_photons", N_PHOTONS),),
                   (("num_photons", N_PHOTONS), ("radius_file", str(fit_file)))):
        s = scene.replace(integrator=IntegratorSettings(type="cone", max_depth=6, spp_per_pass=2,
                                                        params=params))
        out = render(s, spp=4, progress=False)
        img = out.image
        assert np.all(np.isfinite(img)) and out.stats["nonfinite_samples"] == 0
        errs.append(float(np.mean((img - ref)[m] ** 2)))
        if len(params) == 1:
            assert img[m].mean() == pytest.approx(ref[m].mean(), rel=0.05)
    assert errs[1] < errs[0], errs


def test_cone_integrator_boundary_correction(box):
    """``integrator: cone`` with ``support_directions: 16`` at a large radius (58 mm, 20 % of the
    bounding-sphere radius, where the plain disc loses much of its mass past the box's edges and
    corners): the same photons and camera samples (same seed) give a mean over the emitter-free
    pixels within 3 % of the path-traced reference, closer than without the correction, and a
    lower MSE."""
    scene = box["views"]["train"]
    ref = box["refs"]["train"]
    m = box["weights"]["train"] > 0
    stats = {}
    for d in (0, 16):
        params = (("num_photons", N_PHOTONS), ("radius", 58.0), ("support_directions", d))
        s = scene.replace(integrator=IntegratorSettings(type="cone", max_depth=6, spp_per_pass=2,
                                                        params=params))
        out = render(s, spp=4, progress=False)
        assert np.all(np.isfinite(out.image)) and out.stats["nonfinite_samples"] == 0
        stats[d] = (float(out.image[m].mean() / ref[m].mean()),
                    float(np.mean((out.image - ref)[m] ** 2)))
    assert stats[16][0] == pytest.approx(1.0, abs=0.03), stats
    assert abs(stats[16][0] - 1) < abs(stats[0][0] - 1), stats
    assert stats[16][1] < stats[0][1], stats
    print(json.dumps(stats))


def _fit_to_file(box, model, tmp_path):
    """A radius model (a ``model_for`` name or a model) fitted on the training view (its MSE
    falls), saved as a fit result."""
    res = fit_radius([box["probs"]["train"]], [box["refs"]["train"]],
                     model=model_for(model, 1, 0.0) if isinstance(model, str) else model,
                     weights=[box["weights"]["train"]])
    assert res.final_mse < res.initial_mse
    fit_file = tmp_path / "fit.json"
    fit_file.write_text(json.dumps(res.to_json()))
    return res, fit_file


def _cone_renders(box, variants):
    """For each (name, integrator params) the training view rendered by ``integrator: cone``
    (same seed: the same photons and camera samples), finite: (MSE against the reference over
    emitter-free pixels, mean ratio to the reference)."""
    scene, ref = box["views"]["train"], box["refs"]["train"]
    m = box["weights"]["train"] > 0
    errs = {}
    for name, params in variants:
        s = scene.replace(integrator=IntegratorSettings(
            type="cone", max_depth=6, spp_per_pass=2,
            params=(("num_photons", N_PHOTONS), *params)))
        out = render(s, spp=4, progress=False)
        assert np.all(np.isfinite(out.image)) and out.stats["nonfinite_samples"] == 0
        errs[name] = (float(np.mean((out.image - ref)[m] ** 2)),
                      float(out.image[m].mean() / ref[m].mean()))
    return errs


def test_cone_integrator_renders_with_fitted_curvature_radius(box, tmp_path):
    """``integrator: cone`` with a curvature model fitted on the training view (``radius_file``;
    its pilot from the integrator's own k = 96 neighbour lists within the same gather radius as
    the fit's) renders a finite image with a lower MSE than the heuristic radius (same seed, so
    the same photons and camera samples), and ``radius_model: curvature`` without a file (the
    analytic constants, boundary corrected: its radii reach the gather radius, where the plain
    disc loses mass past the box's edges, measured mean 0.951 of the reference without the
    correction) renders a finite image whose mean is within 5 % of the reference."""
    _, fit_file = _fit_to_file(box, "curvature", tmp_path)
    pilot = (("gather_radius", GATHER), ("pilot_k", 96))
    errs = _cone_renders(box, (
        ("heuristic", ()), ("fitted", (("radius_file", str(fit_file)), *pilot)),
        ("analytic", (("radius_model", "curvature"), ("support_directions", 16), *pilot))))
    assert errs["fitted"][0] < errs["heuristic"][0], errs
    assert errs["analytic"][1] == pytest.approx(1.0, abs=0.05), errs
    print(json.dumps(errs))


def test_cone_integrator_renders_with_fitted_lepski_radius(box, tmp_path):
    """``integrator: cone`` with a Lepski model fitted on the training view (``radius_file``, its
    pilot from the integrator's own k = 96 lists within the fit's gather radius) renders a finite
    image with a lower MSE than the heuristic radius (same seed: the same photons and camera
    samples)."""
    res, fit_file = _fit_to_file(box, "lepski", tmp_path)
    errs = _cone_renders(box, (
        ("heuristic", ()),
        ("fitted", (("radius_file", str(fit_file)), ("gather_radius", GATHER), ("pilot_k", 96)))))
    assert errs["fitted"][0] < errs["heuristic"][0], errs
    print(json.dumps(errs | {"params": res.params()}))


def test_cone_integrator_renders_with_fitted_covariate_radius(box, tmp_path):
    """``integrator: cone`` with the covariate model fitted on the training view
    (``radius_file``: its covariates' standardisation and weights; its pilot from the
    integrator's own k = 96 lists within the fit's gather radius) renders a finite image with a
    lower MSE than the heuristic radius (same seed: the same photons and camera samples); the
    model it renders with gives the fitted model's radii on the training problem (the fit
    moved them off the pilot radius ``h``), and ``radius_model: covariate`` without a file is
    an error."""
    prob = box["probs"]["train"]
    res, fit_file = _fit_to_file(box, CovariateRadius.initial([prob], num_photons=N_PHOTONS),
                                 tmp_path)
    integ = ConeIntegrator(radius_file=str(fit_file), num_photons=N_PHOTONS,
                           gather_radius=GATHER, pilot_k=96)
    (fitted,) = (np.asarray(r) for r in res.model.radii(prob))
    np.testing.assert_allclose(integ.pilot_model().radius_from_gather(0, prob.maps[0],
                                                                      prob.support),
                               fitted, rtol=1e-6)
    h, _ = radius_covariates(prob.maps[0], prob.support)
    assert np.max(np.abs(fitted / np.asarray(h) - 1.0)) > 0.05
    errs = _cone_renders(box, (
        ("heuristic", ()),
        ("fitted", (("radius_file", str(fit_file)), ("gather_radius", GATHER), ("pilot_k", 96)))))
    assert errs["fitted"][0] < errs["heuristic"][0], errs
    with pytest.raises(ValueError, match="radius_file"):
        _cone_renders(box, (("bare", (("radius_model", "covariate"),)),))
    print(json.dumps(errs | {"params": res.params()}))
