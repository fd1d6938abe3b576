"""``eval_pdf`` equals ``(eval, pdf)`` for every BSDF, and the rough conductor's shared-work forms
(``eval_pdf``, the sample weight ``F G1(wi)``, the pdf ``visible_G1 D / (4 wo.z)``, GGX's ``G1``
without ``tan^2``) equal the textbook expressions they replace, checked in float64 over
directions on both sides, grazing and normal."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
)
from jaxray.materials.conductor import conductor_ior
from jaxray.materials.fresnel import fresnel_conductor
from jaxray.materials.microfacet import ALPHA_MIN, half_vector


def _bsdfs():
    au = conductor_ior("Au")
    return {
        "diffuse": Diffuse(0.8),
        "diffuse_2s": Diffuse(0.8, two_sided=True),
        "oren_nayar": OrenNayar(0.8, 0.5),
        "phong": Phong(1.0, 20.0),
        "blinn_phong_2s": BlinnPhong(1.0, 50.0, two_sided=True),
        "torrance_sparrow": TorranceSparrow(0.3, 1.5),
        "ggx_gold_0.15": RoughConductor(GGX(0.15), *au),
        "ggx_0.3": RoughConductor(GGX(0.3), 0.2, 3.9),
        "ggx_tiny": RoughConductor(GGX(1e-6), 0.2, 3.9),
        "ggx_1_2s": RoughConductor(GGX(1.0), two_sided=True),
        "beckmann_0.4": RoughConductor(Beckmann(0.4), 1.5, 0.0),
        "beckmann_2_2s": RoughConductor(Beckmann(2.0), two_sided=True),
        "rough_dielectric": RoughDielectric(GGX(0.3), 1.5),
        "rough_dielectric_beckmann": RoughDielectric(Beckmann(0.5), 1 / 1.33),
        "mirror": Mirror(0.9),
        "conductor_au": SmoothConductor.preset("Au"),
        "dielectric": SmoothDielectric(1.5),
    }


def _to64(tree):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x,
        tree,
    )


def _directions(n, seed):
    """Unit directions on the sphere plus the special ones: normal, grazing, below."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    special = np.array([[0, 0, 1], [1e-4, 0, 1], [1, 0, 1e-6], [0.6, 0, -0.8], [0, 1, 0]], float)
    v = np.concatenate([special, v])
    return jnp.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True), jnp.float64)


def _pairs(n=300, seed=0):
    wo, wi = _directions(n, seed), _directions(n, seed + 1)
    # half of the pairs on the same side as wo (where smooth lobes are non-zero)
    same = jnp.arange(wo.shape[0]) % 2 == 0
    wi = jnp.where(
        same[:, None], wi.at[:, 2].set(jnp.abs(wi[:, 2]) * jnp.sign(wo[:, 2] + 1e-300)), wi
    )
    return wo, wi


@pytest.mark.parametrize("name", list(_bsdfs()))
def test_eval_pdf_equals_eval_and_pdf(name):
    """The contract for every BSDF. Only RoughDielectric's override is tested here against
    independent code (its own eval and pdf); the others use the default ``(eval, pdf)`` or, the
    rough conductor, define eval and pdf as its parts (checked against the textbook forms in
    ``test_rough_conductor_matches_textbook_forms``): for them this guards future overrides."""
    with jax.enable_x64(True):
        b = _to64(_bsdfs()[name])
        wo, wi = _pairs()
        f, pdf = jax.vmap(b.eval_pdf)(wo, wi)
        f_ref = jax.vmap(b.eval)(wo, wi)
        pdf_ref = jax.vmap(b.pdf)(wo, wi)
        assert f.dtype == jnp.float64
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=0)
        np.testing.assert_allclose(pdf, pdf_ref, rtol=1e-12, atol=0)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(pdf))


def _rough_conductors():
    return {k: v for k, v in _bsdfs().items() if isinstance(v, RoughConductor)}


def _textbook(b, wo, wi):
    """The rough conductor's eval and pdf as written before ``eval_pdf``: ``ks F D G1 G1 /
    (4 cos_o)`` and ``dist.pdf(wo, h) / (4 wo.h)``, in the front frame."""
    flip = jnp.where(b.two_sided & (wo[2] < 0), -1.0, 1.0)
    s = jnp.stack([jnp.ones_like(flip), jnp.ones_like(flip), flip])
    wo, wi = wo * s, wi * s
    h, okh = half_vector(wo, wi)
    d = b.distribution
    ok = (wo[2] > 0) & (wi[2] > 0) & okh
    woh = jnp.dot(wo, h)
    f = b.specular_reflectance * fresnel_conductor(woh, b.eta, b.k)
    value = f * d.D(h) * d.G1(wo, h) * d.G1(wi, h) / jnp.where(ok, 4.0 * wo[2], 1.0)
    pdf = d.pdf(wo, h) / jnp.where(ok & (woh > 0), 4.0 * woh, 1.0)
    return jnp.where(ok, value, 0.0), jnp.where(ok & (woh > 0), pdf, 0.0)


@pytest.mark.parametrize("name", list(_rough_conductors()))
def test_rough_conductor_matches_textbook_forms(name):
    with jax.enable_x64(True):
        b = _to64(_bsdfs()[name])
        wo, wi = _pairs(seed=3)
        f, pdf = jax.vmap(b.eval_pdf)(wo, wi)
        f_ref, pdf_ref = jax.vmap(lambda a, c: _textbook(b, a, c))(wo, wi)
        np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-300)
        np.testing.assert_allclose(pdf, pdf_ref, rtol=1e-10, atol=1e-300)
        assert np.any(f_ref > 0) and np.any(pdf_ref > 0)


@pytest.mark.parametrize("name", list(_rough_conductors()))
def test_rough_conductor_sample_is_eval_over_pdf(name):
    """``sample``'s weight ``F G1(wi) G1(wo) / visible_G1(wo)`` and pdf equal ``eval / pdf``
    and ``pdf`` of the sampled direction (float64, so the identity holds to rounding)."""
    with jax.enable_x64(True):
        b = _to64(_bsdfs()[name])
        wo = _directions(400, 7)
        u = jnp.asarray(np.random.default_rng(8).random((wo.shape[0], 2)), jnp.float64)
        bs = jax.vmap(b.sample)(wo, u)
        f, pdf = jax.vmap(b.eval_pdf)(wo, bs.wi)
        ok = np.asarray(bs.pdf > 0)
        assert ok.sum() > wo.shape[0] // 4
        np.testing.assert_allclose(bs.pdf[ok], pdf[ok], rtol=1e-9)
        np.testing.assert_allclose(bs.weight[ok], f[ok] / pdf[ok][:, None], rtol=1e-9)
        assert np.all(np.asarray(bs.weight)[~ok] == 0)
        assert np.all(np.isfinite(bs.weight)) and np.all(np.isfinite(bs.pdf))


@pytest.mark.parametrize("alpha", [1e-6, 0.15, 0.5, 1.0, 3.0])
def test_ggx_g1_equals_tan_form(alpha):
    """GGX's ``G1 = 2 |cos| / (|cos| + sqrt(cos^2 + alpha^2 sin^2))`` equals the textbook
    ``2 / (1 + sqrt(1 + alpha^2 tan^2))``; 0 at ``cos = 0`` and on the wrong side of ``m``."""
    with jax.enable_x64(True):
        d = GGX(jnp.float64(alpha))
        v = _directions(500, 11)
        m = jnp.asarray([0.1, -0.2, 1.0], jnp.float64)
        m = m / jnp.linalg.norm(m)
        g = jax.vmap(d.G1, (0, None))(v, m)
        a = max(alpha, ALPHA_MIN)  # the clamp inside the distribution
        t2 = (a * a) * (v[:, 0] ** 2 + v[:, 1] ** 2) / jnp.where(v[:, 2] == 0, 1.0, v[:, 2] ** 2)
        ref = 2.0 / (1.0 + jnp.sqrt(1.0 + t2))
        ref = jnp.where((v[:, 2] == 0) | ((v @ m) * v[:, 2] <= 0), 0.0, ref)
        ref = jnp.where(
            v[:, 0] ** 2 + v[:, 1] ** 2 == 0, jnp.where((v @ m) * v[:, 2] <= 0, 0.0, 1.0), ref
        )
        np.testing.assert_allclose(g, ref, rtol=1e-12, atol=1e-300)
        assert float(d.G1(jnp.asarray([1.0, 0.0, 0.0]), m)) == 0.0


def test_ggx_g1_vanishes_at_float32_grazing_angles():
    """float32, ``v.z`` = 1e-30: ``G1 ~ |v.z|`` (the ``tan^2`` form divided by ``z^2``, which
    underflows to 0, and returned 1)."""
    d = GGX(0.2)
    m = jnp.asarray([0.5, 0.0, 0.8660254], jnp.float32)
    for z in (1e-10, 1e-20, 1e-30):
        g = float(d.G1(jnp.asarray([1.0, 0.0, z], jnp.float32), m))
        assert 0.0 < g < 1e3 * z


@pytest.mark.parametrize(
    "dist", [GGX(0.15), GGX(0.8), Beckmann(0.3)], ids=["ggx0.15", "ggx0.8", "beckmann0.3"]
)
def test_visible_reflection_pdf_equals_generic_form(dist):
    """The visible-normal distributions' ``reflection_pdf`` (``visible_G1 D / (4 wo.z)``) equals
    the generic ``pdf(wo, m) / (4 wo.m)`` of the base class, 0 where ``wo.m <= 0``."""
    from jaxray.materials.microfacet import AbstractMicrofacetDistribution

    with jax.enable_x64(True):
        dist = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), dist)
        wo = _directions(400, 3)
        wo = wo[wo[:, 2] > 1e-6]
        ms = _directions(400, 4)
        ms = ms[ms[:, 2] > 1e-3][: wo.shape[0]]
        wo = wo[: ms.shape[0]]
        fast = jax.vmap(dist.reflection_pdf)(wo, ms)
        generic = jax.vmap(lambda a, b: AbstractMicrofacetDistribution.reflection_pdf(dist, a, b))(
            wo, ms
        )
        np.testing.assert_allclose(fast, generic, rtol=1e-10, atol=1e-300)
        assert np.any(np.asarray(fast) > 0) and np.any(np.sum(np.asarray(wo * ms), -1) <= 0)
        assert np.all(np.asarray(fast)[np.sum(np.asarray(wo * ms), -1) <= 0] == 0)
