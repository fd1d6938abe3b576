"""Helpers shared by the study scripts in ``experiments/``."""

from __future__ import annotations

from pathlib import Path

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
