"""Stochastic progressive photon mapping (Hachisuka & Jensen 2009; Knaus & Zwicker 2011's
probabilistic radius reduction, in the form of pbrt-v4's ``SPPMIntegrator``).

Every iteration (one camera sample per pixel):

1. the camera ray is followed through delta bounces to its first non-delta surface, the pixel's
   *visible point*; emission seen on the way and next-event estimation at the visible point go into
   the pixel's direct sum ``Ld``;
2. ``photons_per_pass`` photon paths are traced from the lights (optionally with a fraction
   ``guide`` aimed at the specular surfaces, see :func:`jaxray.photons.tracing.emit_photons`);
   photons with at least one bounce (direct light is the shadow rays' job) are stored and put in
   a sorted hash grid whose cell is the largest current radius;
3. every visible point gathers the photons within its own radius ``r``:
   ``phi = beta_vp * sum_p f(wo, wi_p) Phi_p`` over ``M`` photons (a gather per pixel, no
   scatter-add);
4. per pixel, if ``M > 0``: ``N' = N + alpha M``, ``r' = r sqrt(N' / (N + M))``,
   ``tau' = (tau + phi) r'^2 / r^2``.

After ``n`` iterations the pixel is ``Ld / n + tau / (n pi r^2)`` (photon powers are already
divided by the photons per iteration). As ``n`` grows the radius shrinks and both the bias and the
variance go to zero. The state (``radius``, ``n``, ``tau`` per pixel) is the render's progressive
state: it is carried across passes and saved in checkpoints, so renders resume exactly.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from ..photons.estimate import flux_within
from ..photons.grid import build_grid
from ..photons.maps import scene_diagonal, table_size
from ..photons.tracing import trace_photons
from ..photons.visible import walk
from ..scene.arrays import SceneArrays
from .path import _camera_rays


class SPPMIntegrator(eqx.Module):
    max_depth: int = eqx.field(static=True, default=8)
    photons_per_pass: int = eqx.field(static=True, default=65_536)
    #: Stored-photon capacity per iteration (0: ``photons_per_pass * (max_depth - 1)``, which
    #: cannot overflow); overflowing iterations are counted in the stats. Only photons with at
    #: least one bounce are stored, so scenes where most light paths end after their first
    #: diffuse hit need far less (the grid build sorts ``photon_capacity`` entries).
    photon_capacity: int = eqx.field(static=True, default=0)
    #: Fraction of photons emitted towards the specular surfaces' bounding sphere
    #: (:func:`jaxray.photons.tracing.emit_photons`; 0 = the lights' own distribution). Static:
    #: it selects the emission program.
    guide: float = eqx.field(static=True, default=0.0)
    #: Initial gather radius as a fraction of the scene's bounding-box diagonal.
    initial_radius: float = 0.01
    #: Fraction of new photons kept per iteration (Knaus & Zwicker's alpha; pbrt's 2/3).
    alpha: float = 2.0 / 3.0
    #: Normal test (see :mod:`jaxray.photons.estimate`); -1 disables it.
    normal_cos: float = 0.8
    rr_depth: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        if self.max_depth < 1:
            raise ValueError(f"max_depth is {self.max_depth}; expected >= 1")
        if self.photons_per_pass < 1:
            raise ValueError(f"photons_per_pass is {self.photons_per_pass}; expected >= 1")
        if self.photon_capacity < 0:
            raise ValueError(f"photon_capacity is {self.photon_capacity}; expected >= 0")
        if not self.initial_radius > 0:
            raise ValueError(f"initial_radius is {self.initial_radius}; expected > 0")
        if not 0 < self.alpha < 1:
            raise ValueError(f"alpha is {self.alpha}; expected 0 < alpha < 1")
        if not 0 <= self.guide < 1:
            raise ValueError(f"guide is {self.guide}; expected 0 <= guide < 1")

    def init_state(self, scene: SceneArrays) -> dict:
        p = scene.camera.height * scene.camera.width
        dtype = scene.tri_p.dtype
        r0 = jnp.asarray(self.initial_radius, dtype) * scene_diagonal(scene)
        return {
            "radius": jnp.full((p,), r0, dtype),
            "n": jnp.zeros((p,), dtype),
            "tau": jnp.zeros((p, 3), dtype),
            "photons_stored": jnp.zeros((), jnp.int32),
            "overflow_passes": jnp.zeros((), jnp.int32),
        }

    def resolve(self, mean, state: dict, spp: int):
        h, w = mean.shape[:2]
        r2 = state["radius"] ** 2
        tau = state["tau"] / (spp * jnp.pi * jnp.where(r2 > 0, r2, 1.0))[:, None]
        return mean + jnp.where((r2 > 0)[:, None], tau, 0.0).reshape(h, w, 3)

    def state_stats(self, scene: SceneArrays, state: dict) -> dict:
        r = jax.device_get(state["radius"])
        return {
            "photons_stored": int(state["photons_stored"]),
            "overflow_passes": int(state["overflow_passes"]),
            "radius_mean": float(r.mean()),
            "radius_max": float(r.max()),
            "photons_per_iteration": self.photons_per_pass,
        }

    def render_pass(self, scene: SceneArrays, key, spp: int, state: dict):
        """``spp`` SPPM iterations (one camera sample per pixel each)."""
        cam = scene.camera
        h, w = cam.height, cam.width
        p = h * w
        idx = jnp.arange(p, dtype=jnp.int32)
        capacity = self.photon_capacity or self.photons_per_pass * max(self.max_depth - 1, 1)

        def iteration(j, carry):
            total, bad, state = carry
            k_cam, k_walk, k_ph = jax.random.split(jax.random.fold_in(key, j), 3)
            o, d, tmax = _camera_rays(scene, k_cam, idx, 1)
            vp = walk(
                scene,
                o,
                d,
                tmax,
                jnp.ones((p, 3), o.dtype),
                jnp.ones((p,), bool),
                key=k_walk,
                index=idx,
                max_depth=self.max_depth,
                emission=True,
                direct=True,
            )
            photons = trace_photons(
                scene,
                key=k_ph,
                num_photons=self.photons_per_pass,
                max_depth=self.max_depth,
                capacity=capacity,
                rr_depth=self.rr_depth,
                min_bounces=1,
                guide=self.guide,
            )
            radius = state["radius"]
            cell = jnp.max(jnp.where(vp.found, radius, 0.0))
            grid = build_grid(
                photons.position,
                photons.valid,
                jnp.where(cell > 0, cell, 1.0),
                table_size=table_size(capacity),
            )
            phi, m, _ = flux_within(
                scene,
                photons,
                grid,
                vp.position,
                vp.normal,
                vp.wo,
                vp.material,
                radius=radius,
                normal_cos=self.normal_cos,
            )
            m = jnp.where(vp.found, m, 0).astype(radius.dtype)
            phi = jnp.where(vp.found[:, None], vp.beta * phi, 0.0)
            ok = jnp.all(jnp.isfinite(phi), axis=-1)
            phi = jnp.where(ok[:, None], phi, 0.0)
            m = jnp.where(ok, m, 0.0)
            n = state["n"]
            n_new = n + self.alpha * m
            grow = m > 0
            ratio = jnp.where(grow, n_new / jnp.where(grow, n + m, 1.0), 1.0)
            r_new = radius * jnp.sqrt(ratio)
            tau = (state["tau"] + phi) * ratio[:, None]
            state = dict(
                state,
                radius=jnp.where(grow, r_new, radius),
                n=jnp.where(grow, n_new, n),
                tau=jnp.where(grow[:, None], tau, state["tau"]),
                photons_stored=state["photons_stored"] + jnp.sum(photons.valid),
                overflow_passes=state["overflow_passes"] + photons.overflow.astype(jnp.int32),
            )
            ld = vp.radiance
            finite = jnp.all(jnp.isfinite(ld), axis=-1)
            total = total + jnp.where(finite[:, None], ld, 0.0)
            return total, bad + jnp.sum(~finite) + jnp.sum(~ok), state

        init = (jnp.zeros((p, 3), scene.tri_p.dtype), jnp.zeros((), jnp.int32), state)
        total, bad, state = lax.fori_loop(0, spp, iteration, init)
        return total.reshape(h, w, 3), bad, state
