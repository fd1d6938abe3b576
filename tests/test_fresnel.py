"""Fresnel equations against closed forms and (where installed) Mitsuba 3."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxray.materials.fresnel import (
    fresnel_conductor,
    fresnel_dielectric,
    fresnel_dielectric_polarized,
    reflect,
    refract,
)

ETAS = [1.0 / 1.9, 1.0 / 1.33, 1.0 / 1.1, 1.1, 1.33, 1.5, 2.4]


@pytest.mark.parametrize("eta", ETAS)
def test_normal_incidence(eta):
    for c in (1.0, -1.0):
        f = fresnel_dielectric(c, eta)[0]
        np.testing.assert_allclose(f, ((eta - 1) / (eta + 1)) ** 2, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("eta", ETAS)
def test_brewster_angle(eta):
    """R_p = 0 at Brewster's angle atan(eta); the unpolarised value there is R_s / 2."""
    c = float(np.cos(np.arctan(eta)))
    rs, rp = fresnel_dielectric_polarized(c, eta)
    assert abs(float(rp)) < 1e-6
    s = np.sin(np.arctan(eta))
    ct = np.sqrt(1 - (s / eta) ** 2)
    rs_closed = ((c - eta * ct) / (c + eta * ct)) ** 2
    np.testing.assert_allclose(rs, rs_closed, rtol=1e-4)
    np.testing.assert_allclose(fresnel_dielectric(c, eta)[0], 0.5 * rs_closed, rtol=1e-4)


@pytest.mark.parametrize("eta", [1.1, 1.33, 1.5, 2.4])
def test_total_internal_reflection(eta):
    """From inside (cos < 0, effective eta 1/eta) F = 1 beyond the critical angle asin(1/eta)."""
    crit = np.arcsin(1.0 / eta)
    th = np.linspace(crit + 1e-3, np.pi / 2, 50)
    f, cos_t, _, _ = jax.vmap(lambda c: fresnel_dielectric(c, eta))(jnp.asarray(-np.cos(th)))
    np.testing.assert_array_equal(np.asarray(f), 1.0)
    np.testing.assert_array_equal(np.asarray(cos_t), 0.0)
    below = fresnel_dielectric(-np.cos(crit - 0.05), eta)[0]
    assert float(below) < 1.0


def test_index_matched_is_invisible():
    c = jnp.linspace(-1.0, 1.0, 101)
    f, cos_t, eta_it, _ = jax.vmap(lambda x: fresnel_dielectric(x, 1.0))(c)
    np.testing.assert_array_equal(np.asarray(f), 0.0)
    np.testing.assert_allclose(np.abs(cos_t), np.abs(c), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(eta_it), 1.0)
    assert float(fresnel_conductor(0.7, 1.0, 0.0)) < 1e-7


@pytest.mark.parametrize("eta", ETAS)
def test_transmittance_from_amplitudes_is_one_minus_f(eta):
    """1 - F equals the transmitted power from the Fresnel amplitude transmission coefficients
    (t_s = 2 cos_i / (cos_i + eta cos_t), t_p = 2 cos_i / (eta cos_i + cos_t), power factor
    eta cos_t / cos_i): energy conservation R + T = 1 without TIR."""
    th = np.linspace(0.0, np.pi / 2 - 1e-3, 200)
    ci = np.cos(th)
    s2 = (np.sin(th) / eta) ** 2
    ok = s2 < 1
    ct = np.sqrt(np.maximum(1 - s2, 0))
    ts = 2 * ci / (ci + eta * ct)
    tp = 2 * ci / (eta * ci + ct)
    t = 0.5 * (ts**2 + tp**2) * eta * ct / ci
    f = np.asarray(jax.vmap(lambda c: fresnel_dielectric(c, eta)[0])(jnp.asarray(ci, jnp.float32)))
    np.testing.assert_allclose((1 - f)[ok], t[ok], atol=2e-5)


def test_snell_and_refract():
    eta = 1.5
    wo = jnp.array([0.6, 0.0, 0.8])
    _, cos_t, eta_it, eta_ti = fresnel_dielectric(wo[2], eta)
    wi = refract(wo, cos_t, eta_ti)
    np.testing.assert_allclose(jnp.linalg.norm(wi), 1.0, rtol=1e-6)
    # sin_t = sin_i / eta, on the opposite side, mirrored azimuth.
    np.testing.assert_allclose(wi[0], -0.6 / 1.5, rtol=1e-6)
    assert float(wi[2]) < 0 and float(eta_it) == 1.5
    np.testing.assert_allclose(reflect(wo), [-0.6, 0.0, 0.8])
    # Reversibility: refracting the refracted ray back gives wo.
    _, cos_b, _, eta_b = fresnel_dielectric(wi[2], eta)
    np.testing.assert_allclose(refract(wi, cos_b, eta_b), wo, atol=1e-6)


def test_conductor_k0_equals_dielectric():
    c = jnp.linspace(0.0, 1.0, 64)
    for eta in (1.33, 1.5, 2.4):
        fc = jax.vmap(fresnel_conductor, (0, None, None))(c, eta, 0.0)
        fd = jax.vmap(fresnel_dielectric, (0, None))(c, eta)[0]
        np.testing.assert_allclose(fc, fd, atol=2e-6)


def test_conductor_published_formula():
    """Against the textbook complex-amplitude formula evaluated with numpy complex128."""
    eta, k = np.array([0.143, 0.375, 1.442]), np.array([3.983, 2.386, 1.603])
    n = eta + 1j * k
    for th in np.linspace(0, np.pi / 2, 37):
        ci = np.cos(th)
        ct = np.sqrt(1 - (np.sin(th) / n) ** 2 + 0j)
        rs = (ci - n * ct) / (ci + n * ct)
        rp = (n * ci - ct) / (n * ci + ct)
        ref = 0.5 * (abs(rs) ** 2 + abs(rp) ** 2)
        np.testing.assert_allclose(fresnel_conductor(ci, eta, k), ref, rtol=1e-4, atol=1e-6)


def test_fresnel_is_finite_everywhere():
    c = jnp.concatenate([jnp.linspace(-1, 1, 2001), jnp.array([0.0, -0.0, 1e-30, -1e-30])])
    for eta in (1e-3, 0.5, 1.0, 1.5, 1e3):
        out = jax.vmap(fresnel_dielectric, (0, None))(c, eta)
        assert all(bool(jnp.all(jnp.isfinite(o))) for o in out)
        f = out[0]
        assert bool(jnp.all((f >= 0) & (f <= 1)))
        g = jax.vmap(jax.grad(lambda x, e: fresnel_dielectric(x, e)[0]), (0, None))(c[1:-1], eta)
        assert bool(jnp.all(jnp.isfinite(g))) or eta == 1.0
    for eta, k in ((0.0, 1.0), (1.0, 0.0), (0.2, 3.9), (1e-4, 0.0)):
        f = jax.vmap(fresnel_conductor, (0, None, None))(c, eta, k)
        assert bool(jnp.all(jnp.isfinite(f) & (f >= 0) & (f <= 1 + 1e-6)))


@pytest.mark.mitsuba
def test_against_mitsuba():
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    import drjit as dr

    for eta in ETAS + [1.0]:
        for c in np.linspace(-1, 1, 41):
            f, cos_t, eta_it, eta_ti = mi.fresnel(float(c), float(eta))
            ours = fresnel_dielectric(float(c), eta)
            np.testing.assert_allclose(
                [float(o) for o in ours], [f, cos_t, eta_it, eta_ti], rtol=1e-5, atol=1e-6
            )
    for eta, k in ((0.143, 3.983), (1.6575, 9.22), (0.2, 3.9), (1.5, 0.0)):
        for c in np.linspace(0, 1, 21):
            ref = mi.fresnel_conductor(float(c), dr.scalar.Complex2f(eta, k))
            np.testing.assert_allclose(
                fresnel_conductor(float(c), eta, k), ref, rtol=1e-5, atol=1e-6
            )
