"""Chi-square goodness-of-fit of every non-delta BSDF's ``sample`` against its ``pdf``
(Mitsuba's ``chi2`` test: histogram of sampled directions on a (cos theta, phi) grid against the
pdf integrated over each cell, low-expectation cells pooled, one cell for invalid samples,
significance 0.01 divided by the number of tests)."""

import zlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxray.materials import (
    GGX,
    Beckmann,
    BlinnPhong,
    Diffuse,
    OrenNayar,
    Phong,
    RoughConductor,
    RoughDielectric,
    TorranceSparrow,
)

N_SAMPLES = 400_000
RES_Z, RES_PHI, QUAD = 20, 40, 8
MIN_EXPECTED = 5.0

CASES = {
    "diffuse": Diffuse(0.7),
    "diffuse_two_sided": Diffuse(0.7, two_sided=True),
    "oren_nayar": OrenNayar(0.8, sigma=0.6),
    "phong_5": Phong(0.9, exponent=5.0),
    "phong_40": Phong(0.9, exponent=40.0),
    "blinn_phong_10": BlinnPhong(0.9, exponent=10.0),
    "blinn_phong_100": BlinnPhong(0.9, exponent=100.0),
    "torrance_sparrow_0.2": TorranceSparrow(alpha=0.2, eta=1.5),
    "torrance_sparrow_0.6": TorranceSparrow(alpha=0.6, eta=0.2, k=3.0),
    "ggx_0.15": RoughConductor(GGX(0.15), eta=0.2, k=3.9),
    "ggx_0.6": RoughConductor(GGX(0.6), eta=0.2, k=3.9),
    "beckmann_0.2": RoughConductor(Beckmann(0.2), eta=1.5, k=0.5),
    "beckmann_0.7": RoughConductor(Beckmann(0.7), eta=1.5, k=0.5),
    "rough_dielectric_ggx_0.2": RoughDielectric(GGX(0.2), eta=1.5),
    "rough_dielectric_ggx_0.6": RoughDielectric(GGX(0.6), eta=1.33),
    "rough_dielectric_beckmann_0.3": RoughDielectric(Beckmann(0.3), eta=1.5),
}
ANGLES = [(10.0, 0.3), (50.0, 2.0), (80.0, -1.0)]
PARAMS = [(name, th, ph) for name in CASES for th, ph in ANGLES]
PARAMS.append(("diffuse_two_sided", 130.0, 0.5))
# Dielectrics from inside (including beyond the critical angle for eta = 1.5: 41.8 deg).
PARAMS += [(n, th, 0.7) for n in CASES if n.startswith("rough_dielectric") for th in (150.0, 120.0)]
SIGNIFICANCE = 0.01 / len(PARAMS)

_nodes, _weights = np.polynomial.legendre.leggauss(QUAD)


def _direction(theta_deg, phi):
    t = np.radians(theta_deg)
    return jnp.array([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)], jnp.float32)


@eqx.filter_jit
def _sample(bsdf, wo, u):
    s = jax.vmap(bsdf.sample, (None, 0))(wo, u)
    return s.wi, s.pdf


@eqx.filter_jit
def _pdf(bsdf, wo, wi):
    return jax.vmap(bsdf.pdf, (None, 0))(wo, wi)


def _cell_integrals(bsdf, wo, z0, p0, sub):
    """Integral of the pdf over cells [z0, z0 + dz] x [p0, p0 + dphi] (arrays of lower corners),
    each split into sub x sub parts with QUAD x QUAD Gauss–Legendre points (d omega = dz dphi)."""
    dz, dphi = 2.0 / RES_Z / sub, 2 * np.pi / RES_PHI / sub
    k = np.arange(sub)
    tz = (k[:, None] + 0.5 + 0.5 * _nodes[None, :]).reshape(-1) * dz  # (sub*Q,)
    tp = (k[:, None] + 0.5 + 0.5 * _nodes[None, :]).reshape(-1) * dphi
    wq = np.tile(_weights, sub)
    z = z0[:, None, None] + tz[None, :, None]
    p = p0[:, None, None] + tp[None, None, :]
    z, p = np.broadcast_arrays(z, p)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    wi = np.stack([r * np.cos(p), r * np.sin(p), z], -1).reshape(-1, 3).astype(np.float32)
    pdf = np.asarray(_pdf(bsdf, wo, jnp.asarray(wi)), np.float64).reshape(z.shape)
    return np.einsum("cij,i,j->c", pdf, wq, wq) * (0.25 * dz * dphi)


def _expected(bsdf, wo):
    """pdf integrated over each (z, phi) cell; cells where a 2x2 composite rule disagrees with
    the plain rule (a kink or a discontinuity inside, e.g. the edge of a refraction lobe) are
    integrated again with a 16x16 composite rule."""
    zc, pc = np.meshgrid(
        -1.0 + 2.0 / RES_Z * np.arange(RES_Z),
        -np.pi + 2 * np.pi / RES_PHI * np.arange(RES_PHI),
        indexing="ij",
    )
    z0, p0 = zc.ravel(), pc.ravel()
    coarse = _cell_integrals(bsdf, wo, z0, p0, 1)
    fine = _cell_integrals(bsdf, wo, z0, p0, 2)
    bad = np.abs(fine - coarse) > 1e-4 * np.maximum(fine, 1e-3)
    if bad.any():
        fine[bad] = _cell_integrals(bsdf, wo, z0[bad], p0[bad], 16)
    return fine.reshape(RES_Z, RES_PHI)


def chi2_pvalue(bsdf, wo, key, n=N_SAMPLES, dims=3):
    u = jax.random.uniform(key, (n, dims), jnp.float32)
    wi, pdf = (np.asarray(a, np.float64) for a in _sample(bsdf, wo, u))
    valid = pdf > 0
    assert np.all(np.isfinite(wi[valid]))
    z = np.clip(wi[valid, 2], -1.0, 1.0)
    phi = np.arctan2(wi[valid, 1], wi[valid, 0])
    obs, _, _ = np.histogram2d(z, phi, bins=[RES_Z, RES_PHI], range=[[-1, 1], [-np.pi, np.pi]])
    exp = _expected(bsdf, wo) * n
    total = exp.sum()
    assert total <= n * 1.01, f"pdf integrates to {total / n} > 1"
    obs = np.append(obs.ravel(), n - valid.sum())
    exp = np.append(exp.ravel(), max(n - total, 0.0))
    # Pool low-expectation cells (Mitsuba: sort by expectation, merge until >= MIN_EXPECTED).
    zero = exp <= 0
    assert obs[zero].sum() == 0 or obs[zero].sum() < 1e-5 * n, "samples where the pdf is zero"
    order = np.argsort(exp)
    obs, exp = obs[order], exp[order]
    cells_o, cells_e, po, pe = [], [], 0.0, 0.0
    for o, e in zip(obs, exp):
        if e <= 0:
            continue
        if e < MIN_EXPECTED or pe > 0 and pe < MIN_EXPECTED:
            po, pe = po + o, pe + e
            if pe >= MIN_EXPECTED:
                cells_o.append(po), cells_e.append(pe)
                po, pe = 0.0, 0.0
        else:
            cells_o.append(o), cells_e.append(e)
    if pe > 0:
        if cells_e:
            cells_o[-1] += po
            cells_e[-1] += pe
        else:
            cells_o.append(po), cells_e.append(pe)
    cells_o, cells_e = np.array(cells_o), np.array(cells_e)
    stat = np.sum((cells_o - cells_e) ** 2 / cells_e)
    dof = len(cells_e) - 1
    return float(stats.chi2.sf(stat, dof)), stat, dof


@pytest.mark.parametrize("name,theta,phi", PARAMS)
def test_sample_matches_pdf(name, theta, phi):
    bsdf = CASES[name]
    wo = _direction(theta, phi)
    key = jax.random.fold_in(jax.random.key(7), zlib.crc32(f"{name}{theta}".encode()))
    p, stat, dof = chi2_pvalue(bsdf, wo, key)
    assert p > SIGNIFICANCE, f"{name} at theta={theta}: chi2={stat:.1f}, dof={dof}, p={p:.2e}"


def test_chi2_detects_a_wrong_pdf():
    """The test has power: Phong sampled with exponent 40 but judged against exponent 30."""

    class Mismatch(eqx.Module):
        a: Phong
        b: Phong

        def sample(self, wo, u):
            return self.a.sample(wo, u)

        def pdf(self, wo, wi):
            return self.b.pdf(wo, wi)

    wo = _direction(30.0, 0.1)
    p, _, _ = chi2_pvalue(
        Mismatch(Phong(exponent=40.0), Phong(exponent=30.0)), wo, jax.random.key(3)
    )
    assert p < 1e-6


@pytest.mark.parametrize("theta", [30.0, 140.0])
def test_rough_dielectric_with_two_uniforms(theta):
    """With 2 uniforms (what the path integrator passes) the lobe choice comes from the low bits
    of u[1]; the sampled distribution still matches the pdf."""
    bsdf = CASES["rough_dielectric_ggx_0.2"]
    p, stat, dof = chi2_pvalue(bsdf, _direction(theta, 0.4), jax.random.key(11), dims=2)
    assert p > SIGNIFICANCE, f"chi2={stat:.1f}, dof={dof}, p={p:.2e}"
