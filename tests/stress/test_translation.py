"""Translation and scale invariance of whole renders in RAW world coordinates (``scene_arrays(...,
origin=None)``: float32 scenes moved far from the origin or scaled, no rebasing), light leaks
through closed geometry and self-intersection acne. This measures the spawn offsets themselves;
the default, rebased arrays are tested in ``test_rebase.py`` (translations there are exact).

What is asserted here is what holds today; the full sweep (up to 1e6, and the cases that fail) is
measured by ``experiments/stress.py``. Spawn offsets are integer-ULP offsets along the geometric
normal (``jaxray.geometry.frame.offset_origin``, Waechter & Binder): 16 float spacings of the point,
so a wall thinner than that is tunnelled; a half-size-1 box far out is 2 / ulp(T) spacings thick
(64 at T = 3e5). Known limits (measured, see the report): from T = 1e5 a few pixels of the closed
box leak (hit points interpolated past a box edge by a float spacing: W&B offsets are normal-only),
and from T ~ 1e5 the radius-1 furnace gains energy (+1.6 % at 1e5, +7 % at 3e5; cause not
investigated: float32 vertices there are ~0.4 % of the radius apart from their float64 positions
that the normals and areas come from). Up to 3e4 it holds because next-event shadow rays aim at the light sample
offset off the emitter (without that offset it lost 1.8 % at 1e4: the shadow ray hit the emitter).
"""

import dataclasses

import numpy as np
import pytest

import jaxray

from . import RENDERER, SCALES, SCENE_CASES, lit_plane, rel_mse, run_scene_case

#: (case, what, values) asserted in the default suite.
HOLDS = {
    "cornell": {"translate": (1e2, 1e4, 1e6), "scale": SCALES},
    "furnace": {"translate": (1e2, 1e3, 1e4, 3e4), "scale": (1e-2, 1e2, 1e4)},
    "closed_box": {"translate": (1e2, 1e4, 3e4), "scale": SCALES},
    "lit_plane": {"translate": (1e2, 1e4, 1e6), "scale": (1e-4, 1e4)},
    "lit_plane_grazing": {"translate": (1e2, 1e4, 1e6), "scale": (1e-4, 1e4)},
}
PARAMS = [(c, w, v) for c, d in HOLDS.items() for w, vs in d.items() for v in vs]


@pytest.fixture(scope="module")
def references():
    return {}


def _reference(references, name):
    if name not in references:
        references[name] = run_scene_case(SCENE_CASES[name], origin=None)
    return references[name]


@pytest.mark.parametrize("name", list(SCENE_CASES))
def test_untransformed_case_holds(references, name):
    m = _reference(references, name)
    assert m["ok"], {k: v for k, v in m.items() if k != "_image"}


@pytest.mark.parametrize("name,what,value", PARAMS, ids=[f"{c}-{w}-{v:g}" for c, w, v in PARAMS])
def test_transformed_case_holds(references, name, what, value):
    ref = _reference(references, name)["_image"]
    m = run_scene_case(SCENE_CASES[name], reference=ref, origin=None, **{what: value})
    assert m["nonfinite_pixels"] == 0 and m["nonfinite_samples"] == 0
    assert m["ok"], {k: v for k, v in m.items() if k != "_image"}


def test_offset_is_a_fixed_number_of_float_spacings():
    """``offset_origin`` moves each component by ``int(16 n_i)`` float spacings of that component
    (to the side ``d`` points to) wherever ``|p_i| >= 1/32``, whatever the magnitude, and by
    ``n_i / 65536`` near zero; the spawned point is on ``d``'s side of the surface plane."""
    import jax
    import jax.numpy as jnp

    from jaxray.geometry.frame import offset_origin

    rng = np.random.default_rng(0)
    n = rng.normal(size=(512, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = rng.normal(size=(512, 3)).astype(np.float32)
    mag = 10.0 ** rng.uniform(-6, 6, (512, 1))
    p = (rng.choice([-1, 1], (512, 3)) * mag * rng.uniform(0.5, 1, (512, 3))).astype(np.float32)
    q = np.asarray(jax.jit(jax.vmap(offset_origin))(jnp.asarray(p), n, d))
    side = np.where(np.sum(n * d, axis=1, keepdims=True) >= 0, 1.0, -1.0)
    k = np.trunc(16.0 * n * side).astype(np.int64)
    ulps = (q.view(np.int32).astype(np.int64) - p.view(np.int32)) * np.sign(p).astype(np.int64)
    big = np.abs(p) >= 1 / 32
    np.testing.assert_array_equal(ulps[big], k[big])
    np.testing.assert_allclose(q[~big], (p + n * side / 65536.0)[~big], rtol=1e-6, atol=1e-12)
    moved = np.sum((q.astype(np.float64) - p) * n, axis=1) * side[:, 0]
    assert np.all(moved > 0)


def test_brute_force_grazing_acne_at_scale_1e4(references):
    """The grazing-lit plane scaled by 1e4 with the brute-force accel (what 'auto' picks for <= 64
    triangles): no acne. It had shown 69-70 of 256 pixels darker than 0.9 of the analytic value:
    rebased, the plane's hit points are small next to its vertices, and a spawn offset relative
    to |p| alone let shadow rays re-hit the plane (now the offset also scales with the
    triangle's extent, ``offset_origin(..., extent)``)."""
    case = SCENE_CASES["lit_plane_grazing"]
    brute = dataclasses.replace(case, build=lambda: case.build().replace(accel="brute"))
    m = run_scene_case(brute, scale=1e4)
    assert m["ok"], {k: v for k, v in m.items() if k != "_image"}


@pytest.mark.slow  # one extra compile (~10-30 s on a loaded 2-core machine)
def test_harness_matches_jaxray_render():
    """The compile-once harness replays ``jaxray.render``'s pass loop: same image, same seed."""
    scene = lit_plane(8)
    ours, bad = RENDERER.render(scene, spp=8, seed=3)
    theirs = jaxray.render(scene, spp=8, seed=3, spp_per_pass=8, progress=False)
    assert bad == theirs.stats["nonfinite_samples"] == 0
    assert rel_mse(ours, theirs.image) < 1e-12, np.abs(ours - theirs.image).max()
