"""Repeated renders of one scene structure reuse the compiled pass; results are unchanged."""

import dataclasses

import numpy as np

import jaxray
from jaxray.render import clear_compile_cache


def test_second_render_reuses_the_compiled_pass():
    scene = jaxray.load_scene("cornell-box")
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=16, height=16))
    clear_compile_cache()
    a = jaxray.render(scene, spp=4, seed=3, progress=False)
    b = jaxray.render(scene, spp=8, seed=3, progress=False)  # same pass shape, more passes
    c = jaxray.render(scene, spp=4, seed=3, progress=False)
    assert not a.stats["compile_cached"]
    assert b.stats["compile_cached"] and c.stats["compile_cached"]
    np.testing.assert_array_equal(a.image, c.image)
    # another structure (max depth) compiles anew
    deeper = scene.replace(integrator=dataclasses.replace(scene.integrator, max_depth=3))
    assert not jaxray.render(deeper, spp=4, progress=False).stats["compile_cached"]
