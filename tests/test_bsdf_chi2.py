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
}
ANGLES = [(10.0, 0.3), (50.0, 2.0), (80.0, -1.0)]
PARAMS = [(name, th, ph) for name in CASES for th, ph in ANGLES]
PARAMS.append(("diffuse_two_sided", 130.0, 0.5))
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


def _expected(bsdf, wo):
    """pdf integrated over each (z, phi) cell with Gauss–Legendre (d omega = dz dphi)."""
    dz, dphi = 2.0 / RES_Z, 2 * np.pi / RES_PHI
    zc = -1.0 + dz * (np.arange(RES_Z) + 0.5)
    pc = -np.pi + dphi * (np.arange(RES_PHI) + 0.5)
    z = (zc[:, None] + 0.5 * dz * _nodes[None, :]).reshape(-1)  # (RES_Z*Q,)
    p = (pc[:, None] + 0.5 * dphi * _nodes[None, :]).reshape(-1)
    zz, pp = np.meshgrid(z, p, indexing="ij")
    r = np.sqrt(np.maximum(0.0, 1.0 - zz * zz))
    wi = np.stack([r * np.cos(pp), r * np.sin(pp), zz], -1).reshape(-1, 3).astype(np.float32)
    pdf = np.asarray(_pdf(bsdf, wo, jnp.asarray(wi)), np.float64).reshape(
        RES_Z, QUAD, RES_PHI, QUAD
    )
    w = np.einsum("i,j->ij", _weights, _weights) * (0.25 * dz * dphi)
    return np.einsum("aibj,ij->ab", pdf, w)


def chi2_pvalue(bsdf, wo, key, n=N_SAMPLES):
    u = jax.random.uniform(key, (n, 2), jnp.float32)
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
