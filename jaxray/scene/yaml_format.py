"""The jaxray YAML scene format (reference: ``docs/scene-format.md``) and its dict form.

Every error is a :class:`SceneError` whose message reads ``<file>[:<line>]: <field path>: <problem>``,
e.g. ``scene.yaml:14: shapes[2].material: 'wite' is not defined; did you mean 'white'? ...``.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .._errors import SceneError
from ..accel import ACCEL_KINDS
from ..emitters.point import FALLOFFS
from ..integrators.registry import INTEGRATORS, integrator_class
from . import shapes as shp
from .description import (
    CAMERA_TYPES,
    FOV_AXES,
    MATERIAL_TYPES,
    Camera,
    IntegratorSettings,
    Material,
    PointLight,
    Scene,
    Shape,
)
from .mesh import load_mesh, validate_mesh

SHAPE_TYPES = ("mesh", "rectangle", "cube", "sphere")
LIGHT_TYPES = ("point", "spot")
TRANSFORM_OPS = ("translate", "scale", "rotate", "matrix", "lookat")
DATA_PREFIX = "data:"
_FMAX = float(np.finfo(np.float32).max)

_TOP_KEYS = ("description", "spp", "accel", "integrator", "camera", "materials", "shapes", "lights")
_SHAPE_COMMON = ("type", "name", "material", "emitter", "to_world", "flip_normals")
_SHAPE_KEYS = {
    "mesh": _SHAPE_COMMON + ("file", "vertices", "faces", "repair"),
    "rectangle": _SHAPE_COMMON,
    "cube": _SHAPE_COMMON,
    "sphere": _SHAPE_COMMON + ("center", "radius", "subdivisions"),
}
_CAMERA_KEYS = {
    "perspective": ("type", "origin", "target", "up", "to_world", "fov", "fov_axis", "width",
                    "height", "near_clip", "far_clip"),
    "orthographic": ("type", "origin", "target", "up", "to_world", "scale", "width", "height",
                     "near_clip", "far_clip"),
}  # fmt: skip


# ---------------------------------------------------------------------------------- line-aware YAML
class _Map(dict):
    line: int | None = None
    key_lines: dict


class _Seq(list):
    line: int | None = None
    item_lines: list


class _Loader(yaml.SafeLoader):
    """SafeLoader whose mappings/sequences remember source lines and reject duplicate keys."""


def _construct_mapping(loader: _Loader, node: yaml.MappingNode) -> _Map:
    m = _Map()
    m.line = node.start_mark.line + 1
    m.key_lines = {}
    explicit: dict = {}  # keys written in this mapping (not merged in with <<): no duplicates
    for k_node, _ in node.value:
        if k_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(k_node, deep=True)
        if not isinstance(key, (str, int, float, bool)) or key is None:
            raise yaml.constructor.ConstructorError(
                None, None, f"mapping key {key!r} is not a plain scalar", k_node.start_mark
            )
        if key in explicit:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"duplicate key {key!r} (first on line {explicit[key]})",
                k_node.start_mark,
            )
        explicit[key] = k_node.start_mark.line + 1
    loader.flatten_mapping(node)  # merged pairs first, explicit ones after (they win)
    for k_node, v_node in node.value:
        key = loader.construct_object(k_node, deep=True)
        m[key] = loader.construct_object(v_node, deep=True)
        m.key_lines[key] = k_node.start_mark.line + 1
    return m


def _construct_sequence(loader: _Loader, node: yaml.SequenceNode) -> _Seq:
    s = _Seq(loader.construct_object(c, deep=True) for c in node.value)
    s.line = node.start_mark.line + 1
    s.item_lines = [c.start_mark.line + 1 for c in node.value]
    return s


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file with line bookkeeping; malformed YAML raises SceneError with the line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(f"{path}: scene file does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"{path}: cannot read scene file: {e}") from None
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        what = getattr(e, "problem", None) or str(e)
        ctx = getattr(e, "context", None)
        detail = f"{ctx}, {what}" if ctx else what
        cmark = getattr(e, "context_mark", None)
        if cmark is not None and mark is not None and cmark.line != mark.line:
            detail += f" (the construct started on line {cmark.line + 1})"
        raise SceneError(f"{path}{line}: malformed YAML: {detail}") from None


# ---------------------------------------------------------------------------------- field context
class _At:
    """A field path inside a file, used to build error messages and look up source lines."""

    def __init__(self, file: str, path: str = "", line: int | None = None):
        self.file, self.path, self.line = file, path, line

    def key(self, parent: Any, k: str) -> _At:
        line = getattr(parent, "key_lines", {}).get(k, getattr(parent, "line", None))
        return _At(self.file, f"{self.path}.{k}" if self.path else k, line or self.line)

    def index(self, parent: Any, i: int) -> _At:
        lines = getattr(parent, "item_lines", None)
        line = lines[i] if lines and i < len(lines) else getattr(parent, "line", None)
        return _At(self.file, f"{self.path}[{i}]", line or self.line)

    def prefix(self) -> str:
        """``file[:line][: path]``, the start of every message about this field."""
        loc = f"{self.file}:{self.line}" if self.line else self.file
        return f"{loc}: {self.path}" if self.path else loc

    def error(self, msg: str) -> SceneError:
        return SceneError(f"{self.prefix()}: {msg}")


def _show(x: Any) -> str:
    s = repr(x) if isinstance(x, str) else repr(_plain(x))
    return s if len(s) <= 80 else s[:77] + "..."


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_plain(v) for v in x]
    return x


def _suggest(word: str, options) -> str:
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}? " if close else ""


def _mapping(x: Any, at: _At, what: str = "a mapping") -> Mapping:
    if not isinstance(x, Mapping):
        raise at.error(f"expected {what}, got {_show(x)}")
    return x


def _check_keys(d: Mapping, allowed, at: _At, *, required=()) -> None:
    for k in d:
        if k not in allowed:
            raise at.key(d, k).error(
                f"unknown key {k!r}; {_suggest(k, allowed)}valid keys: {', '.join(allowed)}"
            )
    for k in required:
        if k not in d:
            raise at.error(f"missing required key {k!r}")


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _num(x: Any, at: _At, *, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    if not _is_num(x):
        raise at.error(f"expected a number, got {_show(x)}")
    v = float(x)
    if not (np.isfinite(v) and abs(v) <= _FMAX):
        raise at.error(f"expected a finite number (|x| <= {_FMAX:.3g}, float32), got {x}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise at.error(f"is {x}; expected {'>' if lo_open else '>='} {lo}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise at.error(f"is {x}; expected {'<' if hi_open else '<='} {hi}")
    return v


def _int(x: Any, at: _At, *, lo: int | None = None) -> int:
    if isinstance(x, bool) or not (isinstance(x, int) or (isinstance(x, float) and x.is_integer())):
        raise at.error(f"expected an integer, got {_show(x)}")
    v = int(x)
    if lo is not None and v < lo:
        raise at.error(f"is {v}; expected an integer >= {lo}")
    return v


def _bool(x: Any, at: _At) -> bool:
    if not isinstance(x, bool):
        raise at.error(f"expected true or false, got {_show(x)}")
    return x


def _str(x: Any, at: _At) -> str:
    if not isinstance(x, str) or not x:
        raise at.error(f"expected a non-empty string, got {_show(x)}")
    return x


def _choice(x: Any, options, at: _At) -> str:
    s = _str(x, at)
    if s not in options:
        raise at.error(
            f"{s!r} is not supported; {_suggest(s, options)}expected one of {', '.join(options)}"
        )
    return s


def _vec3(
    x: Any, at: _At, *, lo: float | None = None, hi: float | None = None, allow_scalar: bool = False
) -> tuple[float, float, float]:
    if allow_scalar and _is_num(x):
        x = [x, x, x]
    if not (isinstance(x, (list, tuple)) and len(x) == 3 and all(_is_num(c) for c in x)):
        extra = " (or one number)" if allow_scalar else ""
        raise at.error(f"expected a list of 3 numbers{extra}, got {_show(x)}")
    v = tuple(float(c) for c in x)
    if not all(np.isfinite(c) and abs(c) <= _FMAX for c in v):
        raise at.error(f"expected finite numbers (|x| <= {_FMAX:.3g}, float32), got {list(x)}")
    if lo is not None and min(v) < lo:
        raise at.error(f"is {list(x)}; expected every component >= {lo}")
    if hi is not None and max(v) > hi:
        raise at.error(f"is {list(x)}; expected every component <= {hi}")
    return v  # type: ignore[return-value]


# ---------------------------------------------------------------------------------- transforms
def parse_transform(x: Any, at: _At) -> np.ndarray:
    """A list of one-key mappings, composed in the order listed (first = applied first)."""
    try:
        with np.errstate(over="raise", invalid="raise"):
            return _parse_transform(x, at)
    except FloatingPointError:
        raise at.error("transform overflows float64 (values too large)") from None


def _parse_transform(x: Any, at: _At) -> np.ndarray:
    if isinstance(x, Mapping):
        x = [x]
    if not isinstance(x, list):
        raise at.error(
            f"expected a list of transforms ({', '.join(TRANSFORM_OPS)}), got {_show(x)}"
        )
    mats = []
    for i, item in enumerate(x):
        a = at.index(x, i)
        item = _mapping(item, a, "a one-key mapping such as {translate: [x, y, z]}")
        if len(item) != 1:
            raise a.error(
                f"has keys {list(item)}; expected exactly one of {', '.join(TRANSFORM_OPS)} per list item"
            )
        ((op, val),) = item.items()
        if op not in TRANSFORM_OPS:
            raise a.error(
                f"unknown transform {op!r}; {_suggest(op, TRANSFORM_OPS)}expected one of "
                f"{', '.join(TRANSFORM_OPS)}"
            )
        b = a.key(item, op)
        if op == "translate":
            mats.append(shp.translate(_vec3(val, b)))
        elif op == "scale":
            s = _vec3(val, b, allow_scalar=True)
            if 0.0 in s:
                raise b.error(f"is {_show(val)}; a zero scale factor collapses the shape")
            mats.append(shp.scale(s))
        elif op == "rotate":
            r = _mapping(val, b, "{axis: [x, y, z], angle: degrees}")
            _check_keys(r, ("axis", "angle"), b, required=("axis", "angle"))
            axis = _vec3(r["axis"], b.key(r, "axis"))
            if not any(axis):
                raise b.key(r, "axis").error("axis has zero length")
            mats.append(shp.rotate(axis, _num(r["angle"], b.key(r, "angle"))))
        elif op == "matrix":
            m = np.asarray(_plain(val), dtype=object)
            ok = m.shape in ((4, 4), (16,), (3, 3), (9,)) and all(_is_num(c) for c in m.ravel())
            if not ok:
                raise b.error(
                    f"expected a 4x4 matrix (4 rows of 4 numbers, or 16 numbers, row-major), "
                    f"got {_show(val)}"
                )
            m = m.astype(np.float64)
            if m.size == 9:
                m4 = np.eye(4)
                m4[:3, :3] = m.reshape(3, 3)
                m = m4
            mats.append(m.reshape(4, 4))
        else:  # lookat
            la = _mapping(val, b, "{origin: [..], target: [..], up: [..]}")
            _check_keys(la, ("origin", "target", "up"), b, required=("origin", "target"))
            mats.append(_lookat(la, b))
    m = shp.compose(mats)
    if not np.isfinite(m).all() or abs(np.linalg.det(m[:3, :3])) < 1e-300:
        raise at.error("transform is singular or not finite")
    return m


def _lookat(d: Mapping, at: _At) -> np.ndarray:
    o = _vec3(d["origin"], at.key(d, "origin"))
    t = _vec3(d["target"], at.key(d, "target"))
    u = _vec3(d.get("up", [0, 1, 0]), at.key(d, "up"))
    try:
        with np.errstate(over="raise", invalid="raise"):
            return shp.lookat(o, t, u)
    except SceneError as e:
        raise at.error(str(e)) from None
    except FloatingPointError:
        raise at.error("look-at overflows (coordinates too large)") from None


# ---------------------------------------------------------------------------------- sections
def _material(d: Any, at: _At) -> Material:
    """A material mapping: ``type`` (a ``jaxray.materials`` registry name, default diffuse) and that
    type's parameters, each checked by the registry (range, kind) and reported at its own key."""
    from ..materials.registry import make, parameter_names

    d = _mapping(d, at, "a material mapping {type: diffuse, reflectance: [r, g, b]}")
    typ = d.get("type", "diffuse")
    if typ not in MATERIAL_TYPES:
        raise at.key(d, "type").error(
            f"unknown material type {_show(typ)}; {_suggest(str(typ), MATERIAL_TYPES)}"
            f"expected one of {', '.join(MATERIAL_TYPES)}"
        )
    names = parameter_names(typ)
    _check_keys(d, ("type", *names), at)
    params = {}
    for name in names:
        if name not in d:
            continue
        value = _plain(d[name])
        if name == "two_sided":
            value = _bool(value, at.key(d, name))
        elif name == "reflectance":
            value = _vec3(value, at.key(d, name), lo=0.0, hi=1.0, allow_scalar=True)
        try:
            make(typ, **{name: value})
        except ValueError as e:
            raise at.key(d, name).error(str(e)) from None
        params[name] = value
    try:
        make(typ, **params)
    except ValueError as e:
        raise at.error(str(e)) from None
    refl = params.pop("reflectance", (0.5, 0.5, 0.5))
    two = params.pop("two_sided", False)
    return Material(type=typ, reflectance=tuple(refl), two_sided=two,
                    params=tuple(sorted((k, _freeze(v)) for k, v in params.items())))


def _freeze(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def _emitter(d: Any, at: _At) -> tuple[float, float, float]:
    d = _mapping(d, at, "an emitter mapping {radiance: [r, g, b]}")
    _check_keys(d, ("type", "radiance"), at, required=("radiance",))
    if "type" in d:
        _choice(d["type"], ("area",), at.key(d, "type"))
    return _vec3(d["radiance"], at.key(d, "radiance"), lo=0.0, allow_scalar=True)


def _resolve_file(s: str, at: _At, base_dir: Path, data_dir) -> Path:
    if s.startswith(DATA_PREFIX):
        from ..data import data_root

        rel = s[len(DATA_PREFIX) :].lstrip("/")
        try:
            return data_root(data_dir) / rel
        except SceneError as e:
            raise at.error(str(e)) from None
    p = Path(os.path.expanduser(s))
    return p if p.is_absolute() else base_dir / p


def _shape(d: Any, at: _At, i: int, materials: dict, base_dir: Path, data_dir, names: set) -> Shape:
    d = _mapping(d, at, "a shape mapping {type: ..., material: ...}")
    if "type" not in d:
        raise at.error(f"missing required key 'type'; expected one of {', '.join(SHAPE_TYPES)}")
    typ = _choice(d["type"], SHAPE_TYPES, at.key(d, "type"))
    _check_keys(d, _SHAPE_KEYS[typ], at, required=("material",))

    # geometry in object space
    if typ == "mesh":
        has_file = "file" in d
        has_inline = "vertices" in d or "faces" in d
        if has_file == has_inline:
            raise at.error("a mesh needs either 'file' or both 'vertices' and 'faces' (not both)")
        repair = _bool(d.get("repair", False), at.key(d, "repair"))
        if has_file:
            fat = at.key(d, "file")
            path = _resolve_file(_str(d["file"], fat), fat, base_dir, data_dir)
            mesh = load_mesh(path, repair=repair, where=fat.prefix())
            default_name = path.stem
        else:
            for k in ("vertices", "faces"):
                if k not in d:
                    raise at.error(f"inline mesh is missing {k!r}")
            mesh = validate_mesh(
                _plain(d["vertices"]), _plain(d["faces"]), where=at.prefix(), repair=repair
            )
            default_name = f"mesh{i}"
        v, f = mesh.vertices, mesh.faces
    elif typ == "rectangle":
        (v, f), default_name = shp.rectangle(), f"rectangle{i}"
    elif typ == "cube":
        (v, f), default_name = shp.cube(), f"cube{i}"
    else:
        c = _vec3(d.get("center", [0, 0, 0]), at.key(d, "center"))
        r = _num(d.get("radius", 1.0), at.key(d, "radius"), lo=0.0, lo_open=True)
        n = _int(d.get("subdivisions", 3), at.key(d, "subdivisions"), lo=0)
        if n > 7:
            raise at.key(d, "subdivisions").error(f"is {n}; expected <= 7 (20 * 4**7 triangles)")
        (v, f), default_name = shp.sphere(c, r, n), f"sphere{i}"

    if "to_world" in d:
        m = parse_transform(d["to_world"], at.key(d, "to_world"))
        v = shp.transform_points(m, v)
        if not np.isfinite(v).all():
            raise at.key(d, "to_world").error("transformed vertices are not finite")
    if _bool(d.get("flip_normals", False), at.key(d, "flip_normals")):
        f = f[:, ::-1].copy()

    # material: a name from `materials`, or an inline material mapping
    mat_at = at.key(d, "material")
    mref = d["material"]
    if isinstance(mref, Mapping):
        mat_name = f"shapes[{i}].material"
        materials[mat_name] = _material(mref, mat_at)
    elif isinstance(mref, str):
        if mref not in materials:
            raise mat_at.error(
                f"{mref!r} is not defined; {_suggest(mref, materials)}"
                f"defined materials: {', '.join(sorted(materials)) or '(none)'}"
            )
        mat_name = mref
    else:
        raise mat_at.error(f"expected a material name or a material mapping, got {_show(mref)}")

    emission = _emitter(d["emitter"], at.key(d, "emitter")) if "emitter" in d else None
    name = _str(d["name"], at.key(d, "name")) if "name" in d else default_name
    if name in names:
        if "name" in d:
            raise at.key(d, "name").error(
                f"shape name {name!r} is used twice; expected unique names"
            )
        k = 1
        while f"{name}.{k}" in names:
            k += 1
        name = f"{name}.{k}"
    names.add(name)
    return Shape(
        name=name,
        vertices=np.ascontiguousarray(v, np.float32),
        faces=np.ascontiguousarray(f, np.int32),
        material=mat_name,
        emission=emission,
    )


def _camera(d: Any, at: _At) -> Camera:
    d = _mapping(d, at, "a camera mapping")
    typ = _choice(d.get("type", "perspective"), CAMERA_TYPES, at.key(d, "type"))
    _check_keys(d, _CAMERA_KEYS[typ], at)
    has_look = any(k in d for k in ("origin", "target", "up"))
    if has_look and "to_world" in d:
        raise at.error("give either origin/target/up or to_world, not both")
    if has_look:
        _check_keys(d, _CAMERA_KEYS[typ], at, required=("origin", "target"))
        to_world = _lookat(d, at)
    elif "to_world" in d:
        to_world = parse_transform(d["to_world"], at.key(d, "to_world"))
    else:
        raise at.error("missing the camera placement: give origin and target (and up), or to_world")
    kw: dict[str, Any] = {"type": typ, "to_world": to_world}
    kw["width"] = _int(d.get("width", Camera.width), at.key(d, "width"), lo=1)
    kw["height"] = _int(d.get("height", Camera.height), at.key(d, "height"), lo=1)
    kw["near_clip"] = _num(
        d.get("near_clip", Camera.near_clip), at.key(d, "near_clip"), lo=0.0, lo_open=True
    )
    kw["far_clip"] = _num(
        d.get("far_clip", Camera.far_clip), at.key(d, "far_clip"), lo=kw["near_clip"], lo_open=True
    )
    if typ == "perspective":
        kw["fov"] = _num(
            d.get("fov", Camera.fov), at.key(d, "fov"), lo=0.0, hi=180.0, lo_open=True, hi_open=True
        )
        kw["fov_axis"] = _choice(
            d.get("fov_axis", Camera.fov_axis), FOV_AXES, at.key(d, "fov_axis")
        )
    else:
        kw["scale"] = _num(d.get("scale", Camera.scale), at.key(d, "scale"), lo=0.0, lo_open=True)
    return Camera(**kw)


def _integrator(d: Any, at: _At) -> IntegratorSettings:
    """``type``, ``max_depth``, ``rr_depth``, ``spp_per_pass``; any other key is a parameter of
    the named integrator (checked against its fields when the integrator is made)."""
    d = _mapping(d, at, "an integrator mapping {type: path, max_depth: ...}")
    dflt = IntegratorSettings()
    typ = _choice(d.get("type", dflt.type), tuple(INTEGRATORS), at.key(d, "type"))
    cls = integrator_class(typ)
    common = ("type", "max_depth", "rr_depth", "spp_per_pass")
    own = tuple(
        f.name for f in dataclasses.fields(cls) if f.name not in common and not f.name.startswith("_")
    )
    _check_keys(d, common + own, at)
    params = []
    for k in sorted(set(d) - set(common)):
        v = d[k]
        if isinstance(v, list):
            v = tuple(v)
        if not isinstance(v, (bool, int, float, str, tuple)) or v is None:
            raise at.key(d, k).error("expected a number, string, boolean or list")
        params.append((k, v))
    return IntegratorSettings(
        type=typ,
        max_depth=_int(d.get("max_depth", dflt.max_depth), at.key(d, "max_depth"), lo=1),
        rr_depth=_int(d.get("rr_depth", dflt.rr_depth), at.key(d, "rr_depth"), lo=1),
        spp_per_pass=_int(
            d.get("spp_per_pass", dflt.spp_per_pass), at.key(d, "spp_per_pass"), lo=1
        ),
        params=tuple(params),
    )


def _light(d: Any, at: _At) -> PointLight:
    d = _mapping(d, at, "a light mapping {type: point, position: [..], intensity: [..]}")
    typ = _choice(d.get("type", "point"), LIGHT_TYPES, at.key(d, "type"))
    if typ == "point":
        _check_keys(d, ("type", "position", "intensity"), at, required=("position", "intensity"))
        return PointLight(
            position=_vec3(d["position"], at.key(d, "position")),
            intensity=_vec3(d["intensity"], at.key(d, "intensity"), lo=0.0, allow_scalar=True),
        )
    keys = ("type", "position", "target", "direction", "intensity", "cutoff_angle", "beam_width",
            "falloff")
    _check_keys(d, keys, at, required=("position", "intensity"))
    position = _vec3(d["position"], at.key(d, "position"))
    if ("target" in d) == ("direction" in d):
        raise at.error("a spot light needs exactly one of 'target' (a point) or 'direction'")
    if "target" in d:
        target = _vec3(d["target"], at.key(d, "target"))
        direction = tuple(t - p for t, p in zip(target, position))
        where = at.key(d, "target")
    else:
        direction = _vec3(d["direction"], at.key(d, "direction"))
        where = at.key(d, "direction")
    if not any(c != 0 for c in direction):
        raise where.error("gives a zero direction; expected the cone's axis (target != position)")
    # Mitsuba 3's defaults: cutoff 20 degrees, beam width 3/4 of the cutoff.
    cutoff = _num(d.get("cutoff_angle", 20.0), at.key(d, "cutoff_angle"), lo=0.0, hi=180.0,
                  lo_open=True)
    beam = _num(d.get("beam_width", 0.75 * cutoff), at.key(d, "beam_width"), lo=0.0)
    if beam > cutoff:
        raise at.key(d, "beam_width").error(
            f"is {beam}; expected beam_width <= cutoff_angle ({cutoff}) degrees"
        )
    return PointLight(
        position=position,
        intensity=_vec3(d["intensity"], at.key(d, "intensity"), lo=0.0, allow_scalar=True),
        direction=direction,  # type: ignore[arg-type]
        cutoff_angle=cutoff,
        beam_width=beam,
        falloff=_choice(d.get("falloff", "linear"), FALLOFFS, at.key(d, "falloff")),
    )


def _list(x: Any, at: _At, what: str) -> list:
    if not isinstance(x, list):
        raise at.error(f"expected a list of {what}, got {_show(x)}")
    return x


# ---------------------------------------------------------------------------------- entry points
def parse_scene_dict(
    data: Any,
    *,
    source: str = "<dict>",
    base_dir: str | os.PathLike | None = None,
    data_dir: str | os.PathLike | None = None,
) -> Scene:
    """Build and validate a :class:`Scene` from the YAML structure (already parsed)."""
    root = _At(source, "", getattr(data, "line", None))
    if data is None:
        raise root.error(
            "scene file is empty; expected a mapping with camera, materials and shapes"
        )
    data = _mapping(data, root, "a mapping at the top level (camera:, materials:, shapes:, ...)")
    _check_keys(data, _TOP_KEYS, root, required=("camera", "shapes"))
    base = Path(base_dir) if base_dir is not None else Path.cwd()

    if "description" in data:
        _str(data["description"], root.key(data, "description"))

    materials: dict[str, Material] = {}
    mat_at = root.key(data, "materials")
    mats = _mapping(
        data.get("materials", {}) or {}, mat_at, "a mapping of material name to material"
    )
    for name, m in mats.items():
        if not isinstance(name, str):
            raise mat_at.key(mats, name).error(f"material name {name!r} is not a string")
        materials[name] = _material(m, mat_at.key(mats, name))

    sh_at = root.key(data, "shapes")
    shape_list = _list(data["shapes"], sh_at, "shapes")
    if not shape_list:
        raise sh_at.error("is empty; expected at least one shape")
    names: set[str] = set()
    shapes = tuple(
        _shape(s, sh_at.index(shape_list, i), i, materials, base, data_dir, names)
        for i, s in enumerate(shape_list)
    )

    lt_at = root.key(data, "lights")
    lights_list = _list(data.get("lights", []) or [], lt_at, "lights")
    lights = tuple(_light(x, lt_at.index(lights_list, i)) for i, x in enumerate(lights_list))

    camera = _camera(data["camera"], root.key(data, "camera"))
    integrator = (
        _integrator(data["integrator"], root.key(data, "integrator"))
        if "integrator" in data
        else IntegratorSettings()
    )
    spp = _int(data.get("spp", 64), root.key(data, "spp"))
    if spp <= 0:
        raise root.key(data, "spp").error(
            f"is {spp}; expected a positive number of samples per pixel"
        )
    accel = _choice(data.get("accel", "auto"), ACCEL_KINDS, root.key(data, "accel"))

    scene = Scene(
        shapes=shapes,
        materials=materials,
        camera=camera,
        point_lights=lights,
        integrator=integrator,
        accel=accel,
        spp=spp,
        source=source,
    )
    return scene.validate()


def load_yaml(path: str | os.PathLike, *, data_dir: str | os.PathLike | None = None) -> Scene:
    """Load a YAML scene file; relative mesh paths resolve against the file's folder."""
    path = Path(path)
    data = read_yaml(path)
    return parse_scene_dict(data, source=str(path), base_dir=path.parent, data_dir=data_dir)
