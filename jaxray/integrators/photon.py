"""Photon mapping with Jensen's decomposition of the radiance leaving the first non-delta surface
seen through the camera's specular chain (Jensen 2001, ch. 9):

- **emission and specular**: the camera ray is followed through delta bounces (recursion in
  wavefront form) and adds every emitter it sees;
- **direct**: next-event estimation with one shadow ray at the visible point;
- **caustics**: the caustic map (photon paths L S+ D), a k-nearest estimate at the visible point.
  Skipped (no caustic map traced) when the scene has no delta surface (``SceneFeatures.has_specular``);
- **indirect diffuse**, ``indirect=``:
  ``"final_gather"`` (default): one BSDF-sampled gather ray per camera sample, followed through
  delta bounces to a non-delta point, where the global map's estimate (every photon: the full
  outgoing radiance) is taken; ``"direct"``: the global map's estimate at the visible point over
  photons with at least one bounce that are not caustic (direct visualisation);
  ``"none"``: no indirect term and no global map.

Every pass traces fresh maps from its own key, so the mean over passes converges to the expected
photon-map image (the density estimates' bias stays: use ``sppm`` for a consistent estimate).
Radii are fractions of the scene's bounding-box diagonal. The integrator is stateful only for its
statistics (photons stored, overflows, what was skipped).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..geometry.frame import coordinate_system, offset_origin, to_local, to_world
from ..photons.estimate import KERNELS, radiance_knn
from ..photons.grid import build_grid
from ..photons.maps import has_specular, scene_diagonal, table_size
from ..photons.tracing import _uniforms, trace_photons
from ..photons.visible import walk
from ..scene.arrays import SceneArrays
from .path import _bsdf, _camera_rays, _dispatch

INDIRECT_MODES = ("final_gather", "direct", "none")


class PhotonIntegrator(eqx.Module):
    max_depth: int = eqx.field(static=True, default=8)
    #: Photon paths emitted per pass for the global and the caustic map.
    global_photons: int = eqx.field(static=True, default=50_000)
    caustic_photons: int = eqx.field(static=True, default=50_000)
    #: Photons per k-nearest estimate.
    global_k: int = eqx.field(static=True, default=64)
    caustic_k: int = eqx.field(static=True, default=32)
    #: Maximum gather radius, as a fraction of the scene's bounding-box diagonal.
    global_radius: float = 0.05
    caustic_radius: float = 0.02
    kernel: str = eqx.field(static=True, default="cone")
    indirect: str = eqx.field(static=True, default="final_gather")
    #: Normal test: photons whose surface normal makes a larger angle than acos(normal_cos) with
    #: the query's are rejected (thin walls, corners).
    normal_cos: float = 0.8
    rr_depth: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        if self.max_depth < 1:
            raise ValueError(f"max_depth is {self.max_depth}; expected >= 1")
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel is {self.kernel!r}; expected one of {KERNELS}")
        if self.indirect not in INDIRECT_MODES:
            raise ValueError(f"indirect is {self.indirect!r}; expected one of {INDIRECT_MODES}")
        for name in ("global_photons", "caustic_photons", "global_k", "caustic_k"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} is {getattr(self, name)}; expected >= 1")
        for name in ("global_radius", "caustic_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} is {getattr(self, name)}; expected > 0")

    # ------------------------------------------------------------------ which maps
    def uses_caustic_map(self, scene: SceneArrays) -> bool:
        return has_specular(scene)

    def uses_global_map(self) -> bool:
        return self.indirect != "none"

    # ------------------------------------------------------------------ stateful-render hooks
    def init_state(self, scene: SceneArrays) -> dict:
        z = jnp.zeros((), jnp.int32)
        return {
            "global_stored": z,
            "caustic_stored": z,
            "global_overflow_passes": z,
            "caustic_overflow_passes": z,
            "knn_overflow": z,
        }

    def state_stats(self, scene: SceneArrays, state: dict) -> dict:
        skipped = []
        if not self.uses_caustic_map(scene):
            skipped.append("caustic_map (scene has no specular surface)")
        if not self.uses_global_map():
            skipped.append("global_map (indirect='none')")
        stats = {k: int(v) for k, v in state.items()}
        stats.update(skipped=skipped, photon_storage="non-delta surfaces only")
        return stats

    def render_pass(self, scene: SceneArrays, key, spp: int, state: dict):
        cam = scene.camera
        h, w = cam.height, cam.width
        n = h * w * spp
        k_cam, k_glob, k_caus, k_walk, k_fg = jax.random.split(key, 5)
        diag = scene_diagonal(scene)
        idx = jnp.arange(n, dtype=jnp.int32)

        o, d, tmax = _camera_rays(scene, k_cam, idx, spp)
        dtype = o.dtype
        vp = walk(
            scene,
            o,
            d,
            tmax,
            jnp.ones((n, 3), dtype),
            jnp.ones((n,), bool),
            key=k_walk,
            index=idx,
            max_depth=self.max_depth,
            emission=True,
            direct=True,
        )
        radiance = vp.radiance
        knn_overflow = jnp.zeros((), jnp.int32)

        if self.uses_caustic_map(scene):
            caustic = trace_photons(
                scene,
                key=k_caus,
                num_photons=self.caustic_photons,
                max_depth=self.max_depth,
                rr_depth=self.rr_depth,
                store="caustic",
            )
            r = self.caustic_radius * diag
            grid = build_grid(
                caustic.position, caustic.valid, r, table_size=table_size(caustic.valid.shape[0])
            )
            lc, over = radiance_knn(
                scene,
                caustic,
                grid,
                vp.position,
                vp.normal,
                vp.wo,
                vp.material,
                max_radius=r,
                k=self.caustic_k,
                kernel=self.kernel,
                normal_cos=self.normal_cos,
            )
            radiance = radiance + jnp.where(vp.found[:, None], vp.beta * lc, 0.0)
            knn_overflow = knn_overflow + jnp.sum(over & vp.found)
            state = dict(
                state,
                caustic_stored=state["caustic_stored"] + jnp.sum(caustic.valid),
                caustic_overflow_passes=state["caustic_overflow_passes"]
                + caustic.overflow.astype(jnp.int32),
            )

        if self.uses_global_map():
            glob = trace_photons(
                scene,
                key=k_glob,
                num_photons=self.global_photons,
                max_depth=self.max_depth,
                rr_depth=self.rr_depth,
                store="all",
            )
            r = self.global_radius * diag
            grid = build_grid(
                glob.position, glob.valid, r, table_size=table_size(glob.valid.shape[0])
            )
            if self.indirect == "direct":
                q, select, beta, found = vp, (glob.bounces >= 1) & ~glob.caustic, vp.beta, vp.found
            else:
                q, beta = self._final_gather(scene, vp, k_fg, idx)
                select, found = None, q.found
            lg, over = radiance_knn(
                scene,
                glob,
                grid,
                q.position,
                q.normal,
                q.wo,
                q.material,
                max_radius=r,
                k=self.global_k,
                kernel=self.kernel,
                normal_cos=self.normal_cos,
                select=select,
            )
            radiance = radiance + jnp.where(found[:, None], beta * lg, 0.0)
            knn_overflow = knn_overflow + jnp.sum(over & found)
            state = dict(
                state,
                global_stored=state["global_stored"] + jnp.sum(glob.valid),
                global_overflow_passes=state["global_overflow_passes"]
                + glob.overflow.astype(jnp.int32),
            )

        state = dict(state, knn_overflow=state["knn_overflow"] + knn_overflow)
        finite = jnp.all(jnp.isfinite(radiance), axis=-1)
        radiance = jnp.where(finite[:, None], radiance, 0.0)
        pixel_sum = radiance.reshape(h * w, spp, 3).sum(axis=1).reshape(h, w, 3)
        return pixel_sum, jnp.sum(~finite), state

    def _final_gather(self, scene: SceneArrays, vp, key, idx):
        """One BSDF-sampled gather ray from each visible point, followed through delta bounces.
        Returns (the non-delta points it reaches, throughput from the camera to them)."""
        u = _uniforms(key, idx, 0, 3)

        def sample(p, ng, wo, mat, u):
            s, t = coordinate_system(ng)
            kind, tables = _bsdf(scene, mat)
            bs = _dispatch(kind, tables, "sample", to_local(wo, s, t, ng), u)
            wi = to_world(bs.wi, s, t, ng)
            return offset_origin(p, ng, wi), wi, bs.weight, bs.pdf > 0

        o, d, weight, ok = jax.vmap(sample)(vp.position, vp.normal, vp.wo, vp.material, u)
        active = vp.found & ok
        beta = vp.beta * weight
        n = o.shape[0]
        g = walk(
            scene,
            o,
            d,
            jnp.full((n,), jnp.inf, o.dtype),
            beta,
            active,
            key=key,
            index=idx,
            max_depth=self.max_depth,
            emission=False,
            direct=False,
        )
        return g, g.beta
