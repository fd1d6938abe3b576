"""BSDF values against Mitsuba 3 (scalar_rgb). Mitsuba's ``si.wi`` is our ``wo`` and its ``wo``
our ``wi``; its ``eval`` includes the cosine foreshortening, as ours does."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.materials import (
    GGX,
    Beckmann,
    Diffuse,
    Mirror,
    RoughConductor,
    SmoothConductor,
    SmoothDielectric,
)

pytestmark = pytest.mark.mitsuba
mi = pytest.importorskip("mitsuba")


@pytest.fixture(scope="module", autouse=True)
def _variant():
    mi.set_variant("scalar_rgb")


def _directions(n, seed, lower=True):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    if not lower:
        v[:, 2] = np.abs(v[:, 2])
    return v.astype(np.float32)


def _si(wo):
    import drjit as dr

    si = dr.zeros(mi.SurfaceInteraction3f)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    si.wi = mi.Vector3f(*map(float, wo))
    return si


def _mitsuba_eval(bsdf, wo, wi, ctx=None):
    ctx = ctx or mi.BSDFContext()
    ev, pdf = [], []
    for a, b in zip(wo, wi):
        si = _si(a)
        w = mi.Vector3f(*map(float, b))
        ev.append(np.array(bsdf.eval(ctx, si, w)))
        pdf.append(float(bsdf.pdf(ctx, si, w)))
    return np.array(ev), np.array(pdf)


def _ours(bsdf, wo, wi):
    ev = jax.vmap(bsdf.eval)(jnp.asarray(wo), jnp.asarray(wi))
    pdf = jax.vmap(bsdf.pdf)(jnp.asarray(wo), jnp.asarray(wi))
    return np.asarray(ev), np.asarray(pdf)


def test_diffuse():
    wo, wi = _directions(300, 0), _directions(300, 1)
    ref = _mitsuba_eval(mi.load_dict({"type": "diffuse", "reflectance": 0.7}), wo, wi)
    ours = _ours(Diffuse(0.7), wo, wi)
    np.testing.assert_allclose(ours[0], ref[0], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ours[1], ref[1], rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
@pytest.mark.parametrize("sample_visible", [True, False])
@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.8])
def test_rough_conductor(distribution, sample_visible, alpha):
    """eval always matches; pdf matches where the sampling strategies agree (ours: both sample
    visible normals). Beckmann's pdf uses the exact Smith G1, Mitsuba's Walter's approximation
    (within 0.32%)."""
    eta, k = (0.2, 0.92, 1.1), (3.9, 2.45, 2.14)
    ref_bsdf = mi.load_dict(
        {
            "type": "roughconductor",
            "distribution": distribution,
            "alpha": alpha,
            "eta": {"type": "rgb", "value": eta},
            "k": {"type": "rgb", "value": k},
            "sample_visible": sample_visible,
        }
    )
    dist = {"ggx": GGX, "beckmann": Beckmann}[distribution](alpha)
    ours_bsdf = RoughConductor(dist, eta, k)
    wo = _directions(200, 2)
    # Directions near the specular lobe as well as random ones.
    wi_rand = _directions(200, 3)
    jitter = _directions(200, 4) * min(alpha, 0.5)
    wi_lobe = wo * np.array([-1, -1, 1], np.float32) + jitter
    wi_lobe /= np.linalg.norm(wi_lobe, axis=-1, keepdims=True)
    wo = np.concatenate([wo, wo])
    wi = np.concatenate([wi_rand, wi_lobe]).astype(np.float32)
    ref = _mitsuba_eval(ref_bsdf, wo, wi)
    ours = _ours(ours_bsdf, wo, wi)
    scale = np.maximum(np.abs(ref[0]), 1.0)
    np.testing.assert_allclose(ours[0] / scale, ref[0] / scale, rtol=2e-4, atol=2e-6)
    if sample_visible:
        s = np.maximum(ref[1], 1.0)
        rtol = 2e-4 if distribution == "ggx" else 3.3e-3
        np.testing.assert_allclose(ours[1] / s, ref[1] / s, rtol=rtol, atol=2e-6)


@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.8])
def test_beckmann_sampling_warp_matches(alpha):
    """Beckmann visible-normal sampling uses the same warp as Mitsuba's (Jakob 2014's slope
    inversion, no normal-incidence special case): same u -> same wi; the weight within the
    0.32% by which Mitsuba's pdf (Walter's G1) differs from ours (exact G1)."""
    ref_bsdf = mi.load_dict(
        {
            "type": "roughconductor",
            "distribution": "beckmann",
            "alpha": alpha,
            "sample_visible": True,
        }
    )
    ours_bsdf = RoughConductor(Beckmann(alpha))
    rng = np.random.default_rng(6)
    wo = _directions(100, 5, lower=False)
    wo[0] = (0.0, 0.0, 1.0)  # normal incidence
    u = rng.random((100, 2)).astype(np.float32)
    ctx = mi.BSDFContext()
    s = jax.vmap(ours_bsdf.sample)(jnp.asarray(wo), jnp.asarray(u))
    for i in range(100):
        bs, w = ref_bsdf.sample(ctx, _si(wo[i]), 0.5, mi.Point2f(*map(float, u[i])))
        if float(bs.pdf) > 0 and float(s.pdf[i]) > 0:
            np.testing.assert_allclose(s.wi[i], np.array(bs.wo), atol=2e-5)
            np.testing.assert_allclose(s.weight[i], np.array(w), rtol=3.3e-3, atol=1e-5)
        else:
            assert float(np.max(np.array(w))) == 0 or float(bs.pdf) == 0
            assert float(s.pdf[i]) == 0 or float(np.max(np.asarray(s.weight[i]))) < 1e-6


@pytest.mark.parametrize("material", ["Au", "Ag", "Cu", "Al"])
def test_smooth_conductor_sample_weight(material):
    ref_bsdf = mi.load_dict({"type": "conductor", "material": material})
    ours = SmoothConductor.preset(material)
    wo = _directions(50, 7)
    ctx = mi.BSDFContext()
    s = jax.vmap(ours.sample)(jnp.asarray(wo), jnp.zeros((50, 2)))
    for i in range(50):
        bs, w = ref_bsdf.sample(ctx, _si(wo[i]), 0.5, mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(s.weight[i], np.array(w), rtol=2e-5, atol=1e-6)
        if float(bs.pdf) > 0:
            np.testing.assert_allclose(s.wi[i], np.array(bs.wo), atol=1e-6)


def test_mirror_is_mitsubas_default_conductor():
    ref_bsdf = mi.load_dict({"type": "conductor"})
    wo = _directions(30, 8)
    s = jax.vmap(Mirror(1.0).sample)(jnp.asarray(wo), jnp.zeros((30, 2)))
    for i in range(30):
        _, w = ref_bsdf.sample(mi.BSDFContext(), _si(wo[i]), 0.5, mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(s.weight[i], np.array(w), atol=1e-6)


@pytest.mark.parametrize("int_ior,ext_ior", [(1.5, 1.0), (1.33, 1.0), (1.0, 1.5), (2.4, 1.2)])
@pytest.mark.parametrize("importance", [False, True])
def test_smooth_dielectric_sample(int_ior, ext_ior, importance):
    """Same lobe choice number -> same direction, pdf (lobe probability), eta and weight."""
    ref_bsdf = mi.load_dict({"type": "dielectric", "int_ior": int_ior, "ext_ior": ext_ior})
    ours = SmoothDielectric(int_ior / ext_ior, importance=importance)
    mode = mi.TransportMode.Importance if importance else mi.TransportMode.Radiance
    ctx = mi.BSDFContext(mode)
    rng = np.random.default_rng(9)
    n = 200
    wo = _directions(n, 10)
    u1 = rng.random(n).astype(np.float32)
    u = np.stack([np.full(n, 0.5), np.full(n, 0.5), u1], -1).astype(np.float32)
    s = jax.vmap(ours.sample)(jnp.asarray(wo), jnp.asarray(u))
    for i in range(n):
        bs, w = ref_bsdf.sample(ctx, _si(wo[i]), float(u1[i]), mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(s.wi[i], np.array(bs.wo), atol=2e-6)
        np.testing.assert_allclose(s.pdf[i], float(bs.pdf), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(s.eta[i], float(bs.eta), rtol=1e-6)
        np.testing.assert_allclose(s.weight[i], np.array(w), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", [0.1, 0.5])
@pytest.mark.parametrize("int_ior,ext_ior", [(1.5, 1.0), (1.0, 1.33)])
@pytest.mark.parametrize("importance", [False, True])
def test_rough_dielectric(distribution, alpha, int_ior, ext_ior, importance):
    """eval and pdf (reflection and transmission, from both sides) against ``roughdielectric``
    with the same sampling strategy (visible normals; Beckmann's pdf within 0.32%: exact Smith
    G1 against Walter's approximation)."""
    from jaxray.materials import RoughDielectric

    ref_bsdf = mi.load_dict(
        {
            "type": "roughdielectric",
            "distribution": distribution,
            "alpha": alpha,
            "int_ior": int_ior,
            "ext_ior": ext_ior,
            "sample_visible": True,
        }
    )
    dist = {"ggx": GGX, "beckmann": Beckmann}[distribution](alpha)
    ours_bsdf = RoughDielectric(dist, int_ior / ext_ior, importance=importance)
    mode = mi.TransportMode.Importance if importance else mi.TransportMode.Radiance
    ctx = mi.BSDFContext(mode)
    wo = _directions(150, 11)
    wi_rand = _directions(150, 12)
    # Near the refracted and reflected directions too.
    jitter = _directions(150, 13) * alpha
    wi_refl = wo * np.array([-1, -1, 1], np.float32) + jitter
    wi_refr = -wo + jitter
    wi = np.concatenate([wi_rand, wi_refl, wi_refr])
    wi = (wi / np.linalg.norm(wi, axis=-1, keepdims=True)).astype(np.float32)
    wo = np.concatenate([wo, wo, wo])
    ref = _mitsuba_eval(ref_bsdf, wo, wi, ctx)
    ours = _ours(ours_bsdf, wo, wi)
    for a, b, rtol in zip(ours, ref, (5e-4, 5e-4 if distribution == "ggx" else 3.3e-3)):
        s = np.maximum(np.abs(b), 1.0)
        np.testing.assert_allclose(a / s, b / s, rtol=rtol, atol=5e-6)
