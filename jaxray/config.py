"""Experiment configurations: frozen dataclasses and their YAML parsing (reference: docs/experiments.md).

``load_experiment(path)`` reads a ``configs/experiments/*.yaml`` file into an
:class:`ExperimentConfig`. Every error is a :class:`~jaxray.ConfigError` whose message reads
``<file>:<line>: <field path>: <problem>`` (the scene loader's line-tracking helpers, reused).
Only the structure is checked here; :func:`jaxray.experiment.plan` checks the combinations (an
integrator's parameters, a method's sweep) against the registry and names the same lines.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._errors import ConfigError, SceneError
from .accel import ACCEL_KINDS
from .scene.yaml_format import (
    DATA_PREFIX,
    _At,
    _check_keys,
    _choice,
    _int,
    _mapping,
    _str,
    read_yaml,
)

#: Renderers a method can name: jaxray itself, or Mitsuba 3's path tracer as a peer.
RENDERERS = ("jaxray", "mitsuba")
#: ``integrator: "*"`` stands for every registered integrator not named by another method.
ALL_INTEGRATORS = "*"
#: Run fields a method sets and a sweep may vary; ``params.<name>`` addresses integrator parameters.
RUN_FIELDS = ("integrator", "accel", "spp", "seed", "max_depth", "rr_depth", "spp_per_pass")
METRICS = ("mse", "relmse", "psnr", "ssim", "flip")

_TOP_KEYS = ("name", "description", "scene", "film", "spp", "seed", "reference", "methods",
             "sweep", "log_points", "snapshots", "metrics")  # fmt: skip
_REFERENCE_KEYS = ("image", "integrator", "spp", "seed", "max_depth", "rr_depth", "spp_per_pass",
                   "accel", "params", "cache")  # fmt: skip
_METHOD_KEYS = ("name", "renderer", "integrator", "accel", "max_depth", "rr_depth", "spp_per_pass",
                "spp", "seed", "params", "sweep", "exclude")  # fmt: skip
_SCENE_SUFFIXES = (".yaml", ".yml", ".xml", ".pbrt")


@dataclass(frozen=True)
class Sweep:
    """One grid axis: ``field`` (a :data:`RUN_FIELDS` name or ``params.<name>``) and its values."""

    field: str
    values: tuple
    where: str = field(default="", compare=False)


@dataclass(frozen=True)
class Reference:
    """An image file (``image``), or a render of the scene with these settings, cached."""

    image: str | None = None
    integrator: str = "path"
    spp: int = 1024
    seed: int = 7919
    max_depth: int | None = None
    rr_depth: int | None = None
    spp_per_pass: int | None = None
    accel: str | None = None
    params: tuple = ()
    #: Folder of cached reference renders; relative paths are inside the output directory.
    cache: str = "reference"
    where: str = field(default="", compare=False)


@dataclass(frozen=True)
class Method:
    """A renderer + integrator + structure + parameters, swept over ``sweep``. Unset fields
    (None) take the experiment's or the scene's values."""

    name: str
    renderer: str = "jaxray"
    integrator: str | None = None
    accel: str | None = None
    max_depth: int | None = None
    rr_depth: int | None = None
    spp_per_pass: int | None = None
    spp: int | None = None
    seed: int | None = None
    params: tuple = ()
    sweep: tuple[Sweep, ...] = ()
    #: With ``integrator: "*"``: registered integrators to leave out.
    exclude: tuple[str, ...] = ()
    where: str = field(default="", compare=False)


@dataclass(frozen=True)
class ExperimentConfig:
    name: str
    #: Scene file (absolute path) or a name ``jaxray.load_scene`` knows.
    scene: str
    reference: Reference
    methods: tuple[Method, ...]
    description: str = ""
    width: int | None = None
    height: int | None = None
    spp: int | None = None
    seed: int = 0
    sweep: tuple[Sweep, ...] = ()
    #: Progressive passes logged per run (log-spaced pass indices, always the last one).
    log_points: int = 24
    #: Images kept per run for equal-time strips (log-spaced among the logged passes).
    snapshots: int = 8
    metrics: tuple[str, ...] = ("mse", "relmse", "psnr", "ssim", "flip")
    source: str = "<memory>"


def _where(at: _At) -> str:
    return at.prefix()


def _file(s: str, at: _At, base: Path, what: str) -> str:
    """``data:<path>`` (the data folder), an absolute path, or a path relative to the config."""
    if s.startswith(DATA_PREFIX):
        from .data import data_root

        try:
            p = data_root() / s[len(DATA_PREFIX) :].lstrip("/")
        except SceneError as e:
            raise at.error(str(e)) from None
    else:
        p = Path(s) if os.path.isabs(s) else base / s
    if not p.is_file():
        raise at.error(f"{what} {str(p)!r} does not exist")
    return str(p)


def _scene_ref(x: Any, at: _At, base: Path) -> str:
    s = _str(x, at)
    if s.startswith(DATA_PREFIX) or Path(s).suffix.lower() in _SCENE_SUFFIXES:
        return _file(s, at, base, "scene file")
    return s  # a built-in or configs/scenes name, resolved by load_scene


def _sweep(x: Any, at: _At) -> tuple[Sweep, ...]:
    m = _mapping(x, at, "a mapping of field -> list of values")
    axes = []
    for k, vals in m.items():
        a = at.key(m, k)
        name = _str(k, a)
        if name not in RUN_FIELDS and not (name.startswith("params.") and len(name) > 7):
            raise a.error(
                f"cannot sweep {name!r}; sweepable fields: {', '.join(RUN_FIELDS)}, params.<name>"
            )
        if not isinstance(vals, list) or not vals:
            raise a.error(f"expected a non-empty list of values, got {vals!r}")
        plain = tuple(_plain_value(v, a.index(vals, i)) for i, v in enumerate(vals))
        if len(set(map(repr, plain))) != len(plain):
            raise a.error(f"repeated value in {list(plain)!r}")
        axes.append(Sweep(name, plain, _where(a)))
    return tuple(axes)


def _plain_value(v: Any, at: _At):
    if isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, list) and all(isinstance(c, (bool, int, float, str)) for c in v):
        return tuple(v)
    raise at.error(f"expected a number, string or list of numbers, got {v!r}")


def _params(x: Any, at: _At) -> tuple:
    m = _mapping(x, at, "a mapping of parameter -> value")
    return tuple(
        sorted((_str(k, at.key(m, k)), _plain_value(v, at.key(m, k))) for k, v in m.items())
    )


def _run_fields(m, at: _At, out: dict, keys) -> None:
    for k in keys:
        if k in m:
            a = at.key(m, k)
            if k in ("integrator", "accel"):
                out[k] = _str(m[k], a)
            elif k == "seed":
                out[k] = _int(m[k], a, lo=0)
            else:
                out[k] = _int(m[k], a, lo=1)
    if "accel" in out and out["accel"] not in ACCEL_KINDS:
        out["accel"] = _choice(out["accel"], ACCEL_KINDS, at.key(m, "accel"))


def _reference(x: Any, at: _At, base: Path) -> Reference:
    m = _mapping(x, at, "a mapping with 'image' or 'integrator'/'spp'")
    _check_keys(m, _REFERENCE_KEYS, at)
    if "image" in m:
        others = sorted(set(m) - {"image"})
        if others:
            raise at.key(m, others[0]).error("a reference image file takes no render settings")
        a = at.key(m, "image")
        return Reference(image=_file(_str(m["image"], a), a, base, "reference image"),
                         where=_where(at))  # fmt: skip
    kw: dict = {}
    _run_fields(m, at, kw, ("integrator", "spp", "seed", "max_depth", "rr_depth", "spp_per_pass",
                            "accel"))  # fmt: skip
    if "params" in m:
        kw["params"] = _params(m["params"], at.key(m, "params"))
    if "cache" in m:
        kw["cache"] = _str(m["cache"], at.key(m, "cache"))
    return Reference(**kw, where=_where(at))


def _method(x: Any, at: _At) -> Method:
    m = _mapping(x, at, "a mapping with at least 'name'")
    _check_keys(m, _METHOD_KEYS, at, required=("name",))
    kw: dict = {"name": _str(m["name"], at.key(m, "name"))}
    if "renderer" in m:
        kw["renderer"] = _choice(m["renderer"], RENDERERS, at.key(m, "renderer"))
    _run_fields(m, at, kw, ("integrator", "accel", "max_depth", "rr_depth", "spp_per_pass", "spp",
                            "seed"))  # fmt: skip
    if "params" in m:
        kw["params"] = _params(m["params"], at.key(m, "params"))
    if "sweep" in m:
        kw["sweep"] = _sweep(m["sweep"], at.key(m, "sweep"))
    if "exclude" in m:
        a = at.key(m, "exclude")
        if kw.get("integrator") != ALL_INTEGRATORS:
            raise a.error(f"'exclude' applies only with integrator: {ALL_INTEGRATORS!r}")
        if not isinstance(m["exclude"], list):
            raise a.error(f"expected a list of integrator names, got {m['exclude']!r}")
        kw["exclude"] = tuple(_str(v, a.index(m["exclude"], i)) for i, v in enumerate(m["exclude"]))
    if kw.get("renderer") == "mitsuba":
        for k in ("accel", "exclude"):
            if k in m:
                raise at.key(m, k).error(f"the mitsuba renderer takes no {k!r}")
    return Method(**kw, where=_where(at))


def parse_experiment(data: Any, source: str, base_dir: Path) -> ExperimentConfig:
    """An :class:`ExperimentConfig` from the parsed YAML ``data`` (line-tracking mappings from
    :func:`~jaxray.scene.yaml_format.read_yaml`, or plain dicts); relative paths resolve against
    ``base_dir``."""
    try:
        return _parse(data, _At(source), Path(base_dir))
    except SceneError as e:  # the shared helpers raise SceneError; this is a config file
        raise ConfigError(str(e)) from None


def _parse(data: Any, at: _At, base: Path) -> ExperimentConfig:
    if data is None:
        raise at.error("experiment file is empty; expected a mapping with name, scene, methods")
    top = _mapping(data, at)
    _check_keys(top, _TOP_KEYS, at, required=("name", "scene", "reference", "methods"))
    kw: dict = {
        "name": _str(top["name"], at.key(top, "name")),
        "scene": _scene_ref(top["scene"], at.key(top, "scene"), base),
        "reference": _reference(top["reference"], at.key(top, "reference"), base),
        "source": at.file,
    }
    if not all(c.isalnum() or c in "-_." for c in kw["name"]):
        raise at.key(top, "name").error(
            f"{kw['name']!r}: use letters, digits, '-', '_' and '.' only (it names files)"
        )
    if "description" in top:
        kw["description"] = _str(top["description"], at.key(top, "description"))
    if "film" in top:
        a = at.key(top, "film")
        film = _mapping(top["film"], a)
        _check_keys(film, ("width", "height"), a)
        for k in film:
            kw[k] = _int(film[k], a.key(film, k), lo=1)
    for k in ("spp", "log_points", "snapshots"):
        if k in top:
            kw[k] = _int(top[k], at.key(top, k), lo=1)
    if "seed" in top:
        kw["seed"] = _int(top["seed"], at.key(top, "seed"), lo=0)
    if "metrics" in top:
        a = at.key(top, "metrics")
        if not isinstance(top["metrics"], list) or not top["metrics"]:
            raise a.error(f"expected a non-empty list out of {', '.join(METRICS)}")
        kw["metrics"] = tuple(_choice(v, METRICS, a.index(top["metrics"], i))
                              for i, v in enumerate(top["metrics"]))  # fmt: skip
    a = at.key(top, "methods")
    if not isinstance(top["methods"], list) or not top["methods"]:
        raise a.error("expected a non-empty list of methods")
    methods = tuple(_method(v, a.index(top["methods"], i)) for i, v in enumerate(top["methods"]))
    seen: dict[str, int] = {}
    for i, meth in enumerate(methods):
        if meth.name in seen:
            raise a.index(top["methods"], i).error(
                f"method name {meth.name!r} is used twice (also methods[{seen[meth.name]}])"
            )
        seen[meth.name] = i
    kw["methods"] = methods
    if "sweep" in top:
        kw["sweep"] = _sweep(top["sweep"], at.key(top, "sweep"))
    return ExperimentConfig(**kw)


def load_experiment(path: str | os.PathLike) -> ExperimentConfig:
    """Read and check an experiment YAML file (errors: :class:`~jaxray.ConfigError`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: experiment file does not exist")
    try:
        data = read_yaml(path)
    except SceneError as e:
        raise ConfigError(str(e)) from None
    return parse_experiment(data, str(path), path.resolve().parent)
