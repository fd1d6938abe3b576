"""Integrator names and their classes, imported lazily (scene loading needs the names, not JAX).

Each entry maps a name (the YAML/CLI ``integrator.type``) to ``"module:Class"`` under
``jaxray.integrators``. The class is an ``eqx.Module`` whose static fields are its settings;
``make`` fills them from :class:`~jaxray.scene.description.IntegratorSettings` (``max_depth``,
``rr_depth`` when the class has them, plus ``params``) and rejects unknown parameters by name.

An integrator provides either

- ``radiance(scene, key, sample_index, spp) -> (radiance (N, 3), nonfinite (N,))`` for independent
  camera samples (``render`` batches and shards them), or
- ``render_pass(scene, key, spp) -> (pixel_sum (H, W, 3), nonfinite_count)`` when one pass is more
  than a batch of independent samples (rasterisation, photon maps); ``render`` jits it as is.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib

from .._errors import SceneError

INTEGRATORS: dict[str, str] = {
    "path": "path:PathIntegrator",
    "raycast": "raycast:RaycastIntegrator",
    "zbuffer": "zbuffer:ZBufferIntegrator",
    "whitted": "whitted:WhittedIntegrator",
    "radiosity": "radiosity:RadiosityIntegrator",
    "photon": "photon:PhotonIntegrator",
    "sppm": "sppm:SPPMIntegrator",
    "cone": "cone:ConeIntegrator",
}


def integrator_class(name: str):
    module, cls = INTEGRATORS[name].split(":")
    return getattr(importlib.import_module(f".{module}", __package__), cls)


def make(settings, source: str = "<memory>", **overrides):
    """The integrator named by ``settings.type`` with its settings; ``overrides`` win."""
    name = overrides.pop("type", None) or settings.type
    if name not in INTEGRATORS:
        close = difflib.get_close_matches(name, INTEGRATORS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise SceneError(
            f"{source}: integrator.type is {name!r}{hint}; expected one of {tuple(INTEGRATORS)}"
        )
    cls = integrator_class(name)
    fields = {f.name for f in dataclasses.fields(cls)}
    kw = {k: getattr(settings, k) for k in ("max_depth", "rr_depth") if k in fields}
    kw.update(dict(settings.params))
    kw.update(overrides)
    unknown = sorted(set(kw) - fields)
    if unknown:
        raise SceneError(
            f"{source}: integrator {name!r} has no parameter {unknown[0]!r}; "
            f"its parameters are {sorted(fields)}"
        )
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise SceneError(f"{source}: integrator {name!r}: {e}") from None
