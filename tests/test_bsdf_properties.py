"""Property tests of every BSDF: finite outputs for any direction (grazing, exactly normal,
below the surface, roughness -> 0, IOR 1), non-negative eval/pdf, sample weight = eval/pdf,
reciprocity, one-sidedness, energy bounds (white furnace), and material tables (stacking)."""

import equinox as eqx
import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxray.materials import (
    GGX,
    Beckmann,
    BlinnPhong,
    Diffuse,
    Mirror,
    OrenNayar,
    Phong,
    RoughConductor,
    RoughDielectric,
    SmoothConductor,
    SmoothDielectric,
    TorranceSparrow,
    make,
)

# name -> (bsdf, well-conditioned: weight == eval/pdf is checked at float32 precision)
SMOOTH = {
    "diffuse": (Diffuse(0.8), True),
    "diffuse_2s": (Diffuse(0.8, two_sided=True), True),
    "oren_nayar_0": (OrenNayar(0.8, 0.0), True),
    "oren_nayar_big": (OrenNayar(1.0, 1.5, two_sided=True), True),
    "phong_0": (Phong(1.0, 0.0), True),
    "phong_20": (Phong(1.0, 20.0), True),
    "phong_huge": (Phong(1.0, 1e5), False),
    "blinn_phong_0": (BlinnPhong(1.0, 0.0), True),
    "blinn_phong_50": (BlinnPhong(1.0, 50.0, two_sided=True), True),
    "blinn_phong_huge": (BlinnPhong(1.0, 1e5), False),
    "ts_0.3": (TorranceSparrow(0.3, 1.5), True),
    "ts_tiny": (TorranceSparrow(1e-7, 0.2, 3.0), False),
    "ts_1": (TorranceSparrow(1.0, 0.0, 1.0, two_sided=True), True),
    "ggx_0": (RoughConductor(GGX(0.0), 0.2, 3.9), False),
    "ggx_0.3": (RoughConductor(GGX(0.3), 0.2, 3.9), True),
    "ggx_1_2s": (RoughConductor(GGX(1.0), two_sided=True), True),
    "beckmann_tiny": (RoughConductor(Beckmann(1e-6), 1.5, 0.0), False),
    "beckmann_0.4": (RoughConductor(Beckmann(0.4), 1.5, 0.0), True),
    "beckmann_2": (RoughConductor(Beckmann(2.0)), True),
}
DELTA = {
    "mirror": Mirror(0.9),
    "mirror_2s": Mirror(0.9, two_sided=True),
    "conductor_au": SmoothConductor.preset("Au"),
    "dielectric": SmoothDielectric(1.5),
    "dielectric_inv": SmoothDielectric(1 / 1.5),
    "dielectric_matched": SmoothDielectric(1.0),
    "dielectric_importance": SmoothDielectric(1.33, importance=True),
}
# name -> (bsdf, well-conditioned); checked with 3 uniforms and with the 2-uniform fallback.
ROUGH_DIELECTRIC = {
    "rd_ggx_0.3": (RoughDielectric(GGX(0.3), 1.5), True),
    "rd_ggx_0.3_inv": (RoughDielectric(GGX(0.3), 1 / 1.33, importance=True), True),
    "rd_beckmann_0.5": (RoughDielectric(Beckmann(0.5), 1.5), True),
    "rd_ggx_tiny": (RoughDielectric(GGX(1e-7), 1.5), False),
    # eta = 1: transmission degenerates to a delta at -wo (finite values only).
    "rd_matched": (RoughDielectric(GGX(0.2), 1.0), False),
}

SPECIAL = np.array(
    [
        [0, 0, 1],
        [0, 0, -1],
        [1, 0, 0],
        [0, 1, 0],
        [0.6, 0, 0.8],
        [-0.6, 0, 0.8],
        [0.6, 0, -0.8],
        [1, 0, 1e-7],
        [1, 0, -1e-7],
        [1e-7, 0, 1],
    ],
    np.float32,
)


def _unit(v):
    v = np.asarray(v, np.float32)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    v = np.where(n > 1e-3, v / np.maximum(n, 1e-30), np.array([0, 0, 1], np.float32))
    # XLA:CPU flushes subnormals in some ops and not in others; a subnormal cosine is grazing.
    return np.where(np.abs(v) < 1e-30, 0.0, v).astype(np.float32)


directions = hnp.arrays(
    np.float32, (24, 3), elements=st.floats(-1, 1, width=32, allow_subnormal=False)
).map(lambda v: np.concatenate([SPECIAL, _unit(v)]))
uniforms = hnp.arrays(
    np.float32, (34, 3), elements=st.floats(0, 1, width=32, exclude_max=True, allow_subnormal=False)
)


@eqx.filter_jit
def _evaluate(bsdf, wo, wi, u):
    """All pairs (wo[i], wi[j]) for eval/pdf; sample(wo[i], u[i])."""
    ev = jax.vmap(lambda a: jax.vmap(lambda b: bsdf.eval(a, b))(wi))(wo)
    ev_rev = jax.vmap(lambda a: jax.vmap(lambda b: bsdf.eval(b, a))(wi))(wo)
    pdf = jax.vmap(lambda a: jax.vmap(lambda b: bsdf.pdf(a, b))(wi))(wo)
    s = jax.vmap(bsdf.sample)(wo, u[:, :2])
    s3 = jax.vmap(bsdf.sample)(wo, u)
    ev_s = jax.vmap(bsdf.eval)(wo, s.wi)
    pdf_s = jax.vmap(bsdf.pdf)(wo, s.wi)
    return ev, ev_rev, pdf, s, s3, ev_s, pdf_s


def _finite(*xs):
    for x in jax.tree.leaves(xs):
        x = np.asarray(x)
        if x.dtype != bool:
            assert np.all(np.isfinite(x)), x


@pytest.mark.parametrize("name", list(SMOOTH))
@settings(max_examples=10, deadline=None)
@given(wo=directions, wi=directions, u=uniforms)
def test_smooth_bsdf_properties(name, wo, wi, u):
    bsdf, conditioned = SMOOTH[name]
    ev, ev_rev, pdf, s, s3, ev_s, pdf_s = (
        jax.tree.map(np.asarray, x) for x in _evaluate(bsdf, wo, wi, u)
    )
    _finite(ev, ev_rev, pdf, s, s3, ev_s, pdf_s)
    assert np.all(ev >= 0) and np.all(pdf >= 0)
    assert np.all(s.pdf >= 0) and np.all(s.weight >= 0) and not np.any(s.delta)
    np.testing.assert_array_equal(s.eta, 1.0)
    ok = s.pdf > 0
    np.testing.assert_allclose(np.linalg.norm(s.wi[ok], axis=-1), 1.0, atol=1e-4)
    # A valid sample lands where eval and pdf say it can.
    assert np.all(pdf_s[ok] > 0) or not conditioned
    if conditioned:
        # (h = normalize(wo + wi) is recomputed: ill-conditioned when wi is nearly -wo.)
        good = ok & (pdf_s > 1e-3) & (np.sum(wo * s.wi, -1) > -0.99)
        np.testing.assert_allclose(pdf_s[good], s.pdf[good], rtol=2e-3)
        np.testing.assert_allclose(
            s.weight[good], ev_s[good] / pdf_s[good][:, None], rtol=3e-3, atol=1e-5
        )
    # Reciprocity of f = eval / |cos wi| (reflection models).
    ci = np.abs(wi[None, :, 2:3])
    co = np.abs(wo[:, None, 2:3])
    both = (ci > 1e-2) & (co > 1e-2)
    if conditioned:
        f = np.where(both, ev / np.maximum(ci, 1e-30), 0)
        f_rev = np.where(both, ev_rev / np.maximum(co, 1e-30), 0)
        np.testing.assert_allclose(f, f_rev, rtol=2e-3, atol=1e-5)
    # One-sided: black from below unless two-sided.
    if not bool(bsdf.two_sided):
        below = wo[:, 2] <= 0
        assert np.all(ev[below] == 0) and np.all(pdf[below] == 0)
        assert np.all(s.weight[below] == 0) and np.all(s.pdf[below] == 0)
    # No transmission for reflection models.
    same_side = np.sign(wo[:, None, 2]) * np.sign(wi[None, :, 2]) > 0
    assert np.all(ev[~same_side] == 0) and np.all(pdf[~same_side] == 0)


@pytest.mark.parametrize("name", list(DELTA))
@settings(max_examples=10, deadline=None)
@given(wo=directions, wi=directions, u=uniforms)
def test_delta_bsdf_properties(name, wo, wi, u):
    bsdf = DELTA[name]
    ev, ev_rev, pdf, s, s3, ev_s, pdf_s = (
        jax.tree.map(np.asarray, x) for x in _evaluate(bsdf, wo, wi, u)
    )
    _finite(ev, ev_rev, pdf, s, s3, ev_s, pdf_s)
    assert np.all(ev == 0) and np.all(pdf == 0) and np.all(ev_s == 0) and np.all(pdf_s == 0)
    assert np.all(s.delta) and np.all(s.pdf >= 0) and np.all(s.pdf <= 1)
    assert np.all(s.weight >= 0)
    ok = s.pdf > 0
    np.testing.assert_allclose(np.linalg.norm(s.wi[ok], axis=-1), 1.0, atol=1e-4)
    refl = np.sign(s.wi[:, 2]) * np.sign(wo[:, 2]) > 0
    np.testing.assert_array_equal(s.eta[refl & ok], 1.0)
    if isinstance(bsdf, SmoothDielectric):
        assert np.all(ok[np.abs(wo[:, 2]) > 1e-30])  # two-sided by nature (subnormals flush)
        eta = float(bsdf.eta)
        tr = ok & ~refl
        expect = np.where(wo[:, 2] > 0, eta, 1 / eta)
        np.testing.assert_allclose(s.eta[tr], expect[tr], rtol=1e-6)
        # Snell: sin_t * eta_t = sin_i * eta_i.
        sin_i = np.linalg.norm(wo[tr, :2], axis=-1)
        sin_t = np.linalg.norm(s.wi[tr, :2], axis=-1)
        np.testing.assert_allclose(sin_t * s.eta[tr], sin_i, atol=1e-5)
    elif not bool(bsdf.two_sided):
        assert np.all(s.weight[wo[:, 2] <= 0] == 0)


def _albedo(bsdf, wo, key, n=200_000):
    u = jax.random.uniform(key, (n, 2))
    w = jax.vmap(bsdf.sample, (None, 0))(wo, u).weight
    return w.mean(0), w.std(0) / np.sqrt(n)


def _albedo_jit(bsdf, wo, key):
    return tuple(np.asarray(x) for x in _albedo_compiled(bsdf, wo, key))


_albedo_compiled = eqx.filter_jit(_albedo)
ANGLES = [0.0, 45.0, 75.0, 89.0]


@pytest.mark.parametrize("name", list(SMOOTH))
def test_white_furnace_bound(name):
    """Albedo E[weight] = integral of f cos <= 1 at every incident angle (specular scale 1)."""
    bsdf, _ = SMOOTH[name]
    for th in ANGLES:
        t = np.radians(th)
        wo = jnp.array([np.sin(t), 0.0, np.cos(t)], jnp.float32)
        a, err = _albedo_jit(bsdf, wo, jax.random.key(int(th)))
        assert np.all(a <= 1.0 + 4 * err + 2e-3), (th, a)


@pytest.mark.parametrize(
    "bsdf", [Diffuse(0.7), Phong(0.7, 15.0), BlinnPhong(0.7, 15.0), BlinnPhong(0.7, 0.0)]
)
def test_albedo_at_normal_incidence_equals_reflectance(bsdf):
    """Lambertian: albedo = reflectance; the energy-normalised Phong lobes reach ks at normal
    incidence. Also checked independently by uniform sphere sampling of eval."""
    wo = jnp.array([0.0, 0.0, 1.0])
    a, err = _albedo_jit(bsdf, wo, jax.random.key(1))
    np.testing.assert_allclose(a, 0.7, atol=4 * err.max() + 1e-3)
    u = jax.random.normal(jax.random.key(2), (400_000, 3))
    wi = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
    ev = jax.vmap(bsdf.eval, (None, 0))(wo, wi) * (4 * np.pi)
    mean, se = float(ev[:, 0].mean()), float(ev[:, 0].std()) / np.sqrt(wi.shape[0])
    assert abs(mean - 0.7) < 5 * se + 1e-3


@pytest.mark.parametrize("eta", [1.5, 1 / 1.5, 1.0, 2.4])
@pytest.mark.parametrize("cos_o", [1.0, 0.5, 0.2, -0.3, -0.9])
def test_dielectric_energy_conservation(eta, cos_o):
    """Importance mode: R + T = 1 (mean weight 1); radiance mode: transmission scaled by
    1/eta_it^2; reflection frequency = Fresnel F (also with only 2 uniforms)."""
    from jaxray.materials import fresnel_dielectric

    wo = jnp.array([np.sqrt(1 - cos_o**2), 0.0, cos_o], jnp.float32)
    n = 200_000
    u = jax.random.uniform(jax.random.key(5), (n, 2))
    f, _, eta_it, _ = (float(x) for x in fresnel_dielectric(cos_o, eta))
    for importance in (True, False):
        b = SmoothDielectric(eta, importance=importance)
        s = jax.vmap(b.sample, (None, 0))(wo, u)
        refl = np.asarray(s.wi[:, 2] * cos_o > 0)
        assert abs(refl.mean() - f) < 5 * np.sqrt(f * (1 - f) / n) + 1e-6
        mean = float(s.weight[:, 0].mean())
        expect = 1.0 if importance else f + (1 - f) / eta_it**2
        np.testing.assert_allclose(mean, expect, rtol=1e-5 if f in (0, 1) else 1e-2)


def test_material_table_stacks_and_gathers():
    """Materials of one class stack leaf-wise and are gathered per ray inside vmap."""
    mats = [RoughConductor(GGX(a), *ior) for a, ior in zip([0.1, 0.5], [(0.2, 3.9), (1.5, 0.0)])]
    table = jax.tree.map(lambda *x: jnp.stack(x), *mats)
    wo = jnp.array([0.3, 0.0, 0.95])
    wo = wo / jnp.linalg.norm(wo)
    wi = jnp.array([[-0.3, 0.1, 0.95]] * 2)
    idx = jnp.array([1, 0])

    def shade(i, w):
        m = jax.tree.map(lambda leaf: leaf[i], table)
        return m.eval(wo, w)

    got = jax.jit(jax.vmap(shade))(idx, wi)
    np.testing.assert_allclose(got[0], mats[1].eval(wo, wi[0]), rtol=1e-6)
    np.testing.assert_allclose(got[1], mats[0].eval(wo, wi[1]), rtol=1e-6)


@pytest.mark.parametrize(
    "type_,params,match",
    [
        ("plastic", {}, "material type is 'plastic'"),
        (
            "diffuse",
            {"reflectance": 1.5},
            r"diffuse.reflectance is 1.5; expected values in \[0.0, 1.0\]",
        ),
        ("diffuse", {"reflectance": [0.1, 0.2]}, "3 numbers"),
        ("diffuse", {"albedo": 0.5}, "diffuse has no parameter 'albedo'"),
        ("diffuse", {"two_sided": 1}, "diffuse.two_sided is 1; expected true or false"),
        ("phong", {"exponent": -1}, "phong.exponent is -1"),
        (
            "roughconductor",
            {"alpha": 0.0},
            r"roughconductor.alpha is 0.0; expected values in \(0.0",
        ),
        ("roughconductor", {"distribution": "phong"}, "expected one of \\['ggx', 'beckmann'\\]"),
        ("conductor", {"material": "Zz"}, "conductor.material"),
        ("conductor", {"material": "Au", "eta": 1.0}, "together"),
        ("dielectric", {"eta": 0.0}, "dielectric.eta is 0.0"),
        ("oren_nayar", {"sigma": float("nan")}, "finite"),
    ],
)
def test_registry_rejects_bad_parameters(type_, params, match):
    with pytest.raises(ValueError, match=match):
        make(type_, **params)


def test_registry_builds_every_type():
    assert isinstance(make("diffuse", reflectance=[0.1, 0.2, 0.3]), Diffuse)
    assert isinstance(make("oren_nayar", sigma=0.3), OrenNayar)
    assert isinstance(make("phong", exponent=10), Phong)
    assert isinstance(make("blinn_phong", specular=0.5), BlinnPhong)
    assert isinstance(make("torrance_sparrow", alpha=0.2, eta=1.5), TorranceSparrow)
    rc = make("roughconductor", distribution="beckmann", alpha=0.2, material="gold")
    assert isinstance(rc.distribution, Beckmann)
    np.testing.assert_allclose(rc.eta, [0.143036, 0.375307, 1.44205], rtol=1e-6)
    assert isinstance(make("conductor", material="Cu"), SmoothConductor)
    d = make("dielectric", int_ior=1.5, ext_ior=1.0)
    np.testing.assert_allclose(d.eta, 1.5)
    assert isinstance(make("mirror"), Mirror)
    rd = make("roughdielectric", distribution="beckmann", alpha=0.3, eta=1.33)
    assert isinstance(rd, RoughDielectric) and isinstance(rd.distribution, Beckmann)


@pytest.mark.parametrize("name", list(ROUGH_DIELECTRIC))
@settings(max_examples=10, deadline=None)
@given(wo=directions, wi=directions, u=uniforms)
def test_rough_dielectric_properties(name, wo, wi, u):
    bsdf, conditioned = ROUGH_DIELECTRIC[name]
    ev, ev_rev, pdf, s2, s3, ev_s, pdf_s = (
        jax.tree.map(np.asarray, x) for x in _evaluate(bsdf, wo, wi, u)
    )
    _finite(ev, ev_rev, pdf, s2, s3, ev_s, pdf_s)
    assert np.all(ev >= 0) and np.all(pdf >= 0)
    for s in (s2, s3):
        assert np.all(s.pdf >= 0) and np.all(s.weight >= 0) and not np.any(s.delta)
        ok = s.pdf > 0
        np.testing.assert_allclose(np.linalg.norm(s.wi[ok], axis=-1), 1.0, atol=1e-4)
        refl = np.sign(s.wi[:, 2]) * np.sign(wo[:, 2]) > 0
        np.testing.assert_array_equal(s.eta[ok & refl], 1.0)
        eta = float(bsdf.eta)
        expect = np.where(wo[:, 2] > 0, eta, 1 / eta)
        np.testing.assert_allclose(s.eta[ok & ~refl], expect[ok & ~refl], rtol=1e-6)
    if conditioned:
        ok = s2.pdf > 0
        ev_s, pdf_s = (np.asarray(x) for x in _eval_pdf(bsdf, wo, s3.wi))
        # (At the extremes of the warp, e.g. u = 1 - 2^-24 giving a grazing microfacet, the
        # recomputed generalised half-vector is too ill-conditioned in float32 to compare.)
        inner = np.all((u[:, :2] > 1e-3) & (u[:, :2] < 1 - 1e-3), axis=-1)
        ok3 = (s3.pdf > 0) & (pdf_s > 1e-3) & inner
        np.testing.assert_allclose(pdf_s[ok3], s3.pdf[ok3], rtol=3e-3)
        np.testing.assert_allclose(
            s3.weight[ok3], ev_s[ok3] / pdf_s[ok3][:, None], rtol=5e-3, atol=1e-5
        )


@eqx.filter_jit
def _eval_pdf(bsdf, wo, wi):
    return jax.vmap(bsdf.eval)(wo, wi), jax.vmap(bsdf.pdf)(wo, wi)


@pytest.mark.parametrize("name", ["rd_ggx_0.3", "rd_beckmann_0.5"])
def test_rough_dielectric_white_furnace(name):
    """Importance mode (no radiance scaling): reflected + transmitted energy <= 1 from both
    sides, close to 1 at normal incidence (single scattering loses a little)."""
    bsdf, _ = ROUGH_DIELECTRIC[name]
    bsdf = eqx.tree_at(lambda b: b.importance, bsdf, jnp.asarray(True))
    for th in [0.0, 45.0, 80.0, 180.0, 150.0, 100.0]:
        t = np.radians(th)
        wo = jnp.array([np.sin(t), 0.0, np.cos(t)], jnp.float32)
        u = jax.random.uniform(jax.random.key(int(th)), (200_000, 3))
        w = np.asarray(jax.vmap(bsdf.sample, (None, 0))(wo, u).weight[:, 0])
        a, err = w.mean(), w.std() / np.sqrt(w.size)
        assert a <= 1.0 + 4 * err + 2e-3, (th, a)
        if th in (0.0, 180.0):
            assert a > 0.85, (th, a)  # single scattering loses some energy


@eqx.filter_jit  # module level: compiled once per BSDF class, shared by its instances
@eqx.filter_grad
def _param_grad(b, wo, wi, u):
    ev = jax.vmap(b.eval)(wo, wi).sum()
    w = jax.vmap(b.sample)(wo, u).weight.sum()
    return ev + w


GRADIENT_CASES = [
    "diffuse_2s",
    "oren_nayar_big",
    "phong_20",
    "blinn_phong_50",
    "ts_0.3",
    "ts_tiny",
    "ggx_0",
    "ggx_0.3",
    "beckmann_tiny",
    "beckmann_0.4",
    "rd_ggx_0.3",
    "rd_beckmann_0.5",
    "rd_matched",
]


@pytest.mark.parametrize("name", GRADIENT_CASES)
def test_parameter_gradients_are_finite(name):
    """d eval / d params and d weight / d params are finite (parameters are array leaves that
    optimisation can address with eqx.tree_at), including at special directions."""
    bsdf = SMOOTH[name][0] if name in SMOOTH else ROUGH_DIELECTRIC[name][0]
    wo = jnp.asarray(
        np.concatenate([SPECIAL, _unit(np.random.default_rng(0).normal(size=(30, 3)))])
    )
    wi = jnp.asarray(
        np.concatenate([SPECIAL[::-1], _unit(np.random.default_rng(1).normal(size=(30, 3)))])
    )
    u = jax.random.uniform(jax.random.key(0), (wo.shape[0], 3))
    g = _param_grad(bsdf, wo, wi, u)
    for leaf in jax.tree.leaves(g):
        assert np.all(np.isfinite(np.asarray(leaf))), (name, g)


def test_beckmann_exact_masking():
    """The exact Smith G1 that Beckmann's visible-normal pdf uses (so the pdf is the sampler's
    density) against its closed form, and Walter's rational approximation (in ``eval``) within
    its 0.32%; 1 at normal incidence, 0 at the horizon and on back-facing microfacets."""
    from scipy.special import erf

    d = Beckmann(0.4)
    theta = np.linspace(0.0, 89.9, 400)
    v = np.stack([np.sin(np.radians(theta)), 0 * theta, np.cos(np.radians(theta))], -1)
    m = jnp.array([0.0, 0.0, 1.0])
    exact = np.asarray(jax.vmap(d._g1_exact, (0, None))(jnp.asarray(v, jnp.float32), m))
    approx = np.asarray(jax.vmap(d.G1, (0, None))(jnp.asarray(v, jnp.float32), m))
    b = 1.0 / (0.4 * np.tan(np.radians(theta[1:])))
    closed = 2.0 / (1.0 + erf(b) + np.exp(-b * b) / (b * np.sqrt(np.pi)))
    np.testing.assert_allclose(exact[1:], closed, rtol=2e-5)
    assert exact[0] == 1.0
    np.testing.assert_allclose(approx, exact, rtol=3.2e-3)
    assert np.max(np.abs(approx / exact - 1)) > 1e-3  # they are different functions
    # 0 at the horizon and for a microfacet facing away from v (back-facing side)
    assert float(d._g1_exact(jnp.array([1.0, 0.0, 0.0]), m)) == 0.0
    away = jnp.array([-0.98, 0.0, 0.2]) / jnp.hypot(0.98, 0.2)
    assert float(d._g1_exact(jnp.array([0.6, 0.0, 0.8]), away)) == 0.0
