"""Helpers shared by the study scripts in ``experiments/``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from jaxray._errors import ConfigError
from jaxray.metrics import mse, psnr, relmse
from jaxray.scene.description import IntegratorSettings


def read_config(path: Path, defaults: dict) -> dict:
    """The top-level mapping of the YAML file ``path``, every key one of ``defaults``'s (a clear
    :class:`ConfigError` naming the file otherwise)."""
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"{path}: cannot read ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    for key in data:
        if key not in defaults:
            raise ConfigError(f"{path}: unknown key {key!r}; expected one of {sorted(defaults)}")
    return data


def with_integrator(scene, type_: str, max_depth: int, spp_per_pass: int = 1, params=None):
    """``scene`` rendered by integrator ``type_`` (Russian roulette from depth 5 for ``path``)."""
    return scene.replace(
        integrator=IntegratorSettings(
            type=type_,
            max_depth=max_depth,
            rr_depth=5 if type_ == "path" else 1,
            spp_per_pass=spp_per_pass,
            params=tuple(sorted((params or {}).items())),
        )
    )


def error_metrics(img, ref) -> dict:
    return {"mse": mse(img, ref), "psnr": psnr(img, ref), "relmse": relmse(img, ref)}


def _unit(v):
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


def benchmark_rays(V, width: int, n_incoherent: int, seed: int = 0) -> dict:
    """The traversal benchmarks' three ray sets for a mesh with vertices ``V`` (float32 arrays):
    ``coherent``, ``width**2`` pinhole rays looking down -z with the image plane fitted to the
    bounding box; ``incoherent``, origins uniform in the bounding sphere and uniform directions;
    ``shadow``, from those origins to a point light above the mesh (``tmax`` 1e-4 short of it)."""
    rng = np.random.default_rng(seed)
    lo, hi = V.min(0), V.max(0)
    c = (lo + hi) / 2
    r = float(np.linalg.norm(V - c, axis=1).max())
    half = (hi - lo) / 2
    dist = 3.0 * float(max(half[0], half[1]))
    eye = c + np.array([0.0, 0.0, dist + half[2]])
    px = (np.arange(width) + 0.5) / width * 2 - 1
    ys, xs = np.meshgrid(-px, px, indexing="ij")
    dc = np.stack([xs * half[0] * 1.02, ys * half[1] * 1.02, -np.full_like(xs, dist + half[2])], -1)
    coherent = (
        np.broadcast_to(eye, dc.shape).reshape(-1, 3).astype(np.float32),
        _unit(dc.reshape(-1, 3)),
    )
    u = _unit(rng.normal(size=(n_incoherent, 3)))
    o = (c + u * r * rng.random((n_incoherent, 1)) ** (1 / 3)).astype(np.float32)
    incoherent = (o, _unit(rng.normal(size=(n_incoherent, 3))))
    to_l = c + np.array([0.3 * r, 2.0 * r, 1.0 * r]) - o
    shadow = (o, _unit(to_l), (np.linalg.norm(to_l, axis=1) * (1 - 1e-4)).astype(np.float32))
    return {"coherent": coherent, "incoherent": incoherent, "shadow": shadow}
