"""Import of the Mitsuba 3 XML subset used by ``cbox-rgb.xml`` (and similar small scenes).

Supported (anything else raises :class:`SceneError` with file, line, element and what is supported):

* ``<scene>`` with ``<include filename>``, ``<default name value>`` and ``$name`` substitution in
  attribute values (``variables=`` overrides defaults, like ``mi.load_file(path, **kwargs)``);
* ``<shape type="obj|ply|rectangle|cube|sphere">`` with ``filename``, ``to_world``, ``flip_normals``,
  sphere ``center``/``radius``, a nested or ``<ref>``-erenced bsdf and area emitter;
* ``<bsdf type="diffuse">`` with ``<rgb|float name="reflectance">``, optionally wrapped in
  ``<bsdf type="twosided">``;
* ``<emitter type="area">`` (``radiance``), ``<emitter type="point">`` (``position`` or
  ``to_world``, ``intensity``) and ``<emitter type="spot">`` (``to_world``: origin and +z axis,
  ``intensity``, ``cutoff_angle``, ``beam_width``);
* ``<sensor type="perspective">`` (``fov``, ``fov_axis``, ``near_clip``, ``far_clip``, ``to_world``;
  ``focus_distance`` is ignored, as Mitsuba's pinhole does) with ``<film type="hdrfilm">`` (width,
  height, ``<rfilter type="box">``) and ``<sampler type="independent">`` (``sample_count`` → spp);
* ``<integrator type="path">`` (``max_depth`` >= 1, ``rr_depth``);
* ``<transform>`` children ``translate``, ``scale``, ``rotate``, ``matrix``, ``lookat``, composed in
  document order (each one applied after the previous), as Mitsuba does.

Mitsuba semantics kept: OBJ polygons are fans and nothing is merged (:mod:`jaxray.scene.mesh`);
defaults for a missing film (768x576), sampler (4 spp), fov (50 mm focal length = 39.5978° along x),
reflectance (0.5), shapes without a bsdf (diffuse 0.5). Relative file names resolve against the folder
of the XML file that names them, then the folder of the top-level scene file.
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.parsers import expat

import numpy as np

from .._errors import SceneError
from . import shapes as shp
from .description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape
from .mesh import load_mesh

log = logging.getLogger("jaxray.scene")

SHAPE_TYPES = ("obj", "ply", "rectangle", "cube", "sphere")
BSDF_TYPES = ("diffuse", "twosided", "conductor", "roughconductor", "dielectric", "roughdielectric")
#: Mitsuba 3's named indices of refraction (``int_ior``/``ext_ior`` given as strings).
IOR_NAMES = {
    "vacuum": 1.0, "helium": 1.00004, "hydrogen": 1.00013, "air": 1.00028,
    "carbon dioxide": 1.00045, "water": 1.3330, "acetone": 1.36, "ethanol": 1.361,
    "carbon tetrachloride": 1.461, "glycerol": 1.4729, "benzene": 1.501, "silicone oil": 1.52045,
    "bromine": 1.661, "water ice": 1.31, "fused quartz": 1.458, "pyrex": 1.470,
    "acrylic glass": 1.49, "polypropylene": 1.49, "bk7": 1.5046, "sodium chloride": 1.544,
    "amber": 1.55, "pet": 1.5750, "diamond": 2.419,
}  # fmt: skip
EMITTER_TYPES = ("area", "point", "spot")
SENSOR_TYPES = ("perspective",)
INTEGRATOR_TYPES = ("path",)
TOP_LEVEL = ("default", "include", "integrator", "sensor", "shape", "bsdf", "emitter")
PROPERTY_TAGS = ("integer", "float", "string", "boolean", "rgb", "point", "vector", "transform")
TRANSFORM_TAGS = ("translate", "scale", "rotate", "matrix", "lookat")
SPHERE_SUBDIVISIONS = 3
DEFAULT_MATERIAL = "mitsuba-default"

_VAR = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


@dataclass
class _Node:
    tag: str
    attrib: dict[str, str]
    file: str
    line: int
    children: list[_Node] = field(default_factory=list)

    def desc(self) -> str:
        extra = "".join(
            f' {k}="{self.attrib[k]}"' for k in ("type", "name", "id") if k in self.attrib
        )
        return f"<{self.tag}{extra}>"

    def error(self, msg: str) -> SceneError:
        return SceneError(f"{self.file}:{self.line}: {self.desc()}: {msg}")

    def get(self, key: str) -> str:
        if key not in self.attrib:
            raise self.error(f"missing attribute {key!r}")
        return self.attrib[key]


def _parse_file(path: Path) -> _Node:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SceneError(f"{path}: XML scene file does not exist") from None
    except OSError as e:
        raise SceneError(f"{path}: cannot read XML scene file: {e.strerror}") from None
    parser = expat.ParserCreate()
    stack: list[_Node] = []
    roots: list[_Node] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        node = _Node(tag, dict(attrs), str(path), parser.CurrentLineNumber)
        (stack[-1].children if stack else roots).append(node)
        stack.append(node)

    def end(tag: str) -> None:
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except expat.ExpatError as e:
        raise SceneError(
            f"{path}:{e.lineno}: malformed XML: {expat.errors.messages[e.code]} (column {e.offset + 1})"
        ) from None
    root = roots[0]
    if root.tag != "scene":
        raise root.error("the root element must be <scene>")
    return root


# ------------------------------------------------------------------------------ include / defaults
class _Expander:
    def __init__(self, root_file: Path, variables: dict[str, Any]):
        self.root_dir = root_file.parent
        self.vars = {k: _var_str(v) for k, v in variables.items()}
        self.given = set(self.vars)
        self.declared: set[str] = set()
        self.referenced: set[str] = set()
        self.stack: list[Path] = []

    def subst(self, node: _Node) -> None:
        for k, v in node.attrib.items():
            if "$" in v:
                node.attrib[k] = _VAR.sub(
                    lambda m, k=k, v=v: self._lookup(node, k, v, m.group(1)), v
                )

    def _lookup(self, node: _Node, attr: str, value: str, name: str) -> str:
        if name not in self.vars:
            raise node.error(
                f"attribute {attr}={value!r} uses undefined variable ${name}; define it with "
                f'<default name="{name}" value="..."/> or pass variables={{\'{name}\': ...}}'
                f" (defined: {', '.join(sorted(self.vars)) or 'none'})"
            )
        self.referenced.add(name)
        return self.vars[name]

    def subst_tree(self, node: _Node) -> None:
        self.subst(node)
        for c in node.children:
            if c.tag in ("default", "include"):
                raise c.error("<default> and <include> are only supported directly inside <scene>")
            self.subst_tree(c)

    def expand(self, path: Path) -> list[_Node]:
        path = path.resolve()
        if path in self.stack:
            chain = " -> ".join(str(p) for p in self.stack + [path])
            raise SceneError(f"{path}: include cycle: {chain}")
        self.stack.append(path)
        root = _parse_file(path)
        out: list[_Node] = []
        for c in root.children:
            if c.tag == "default":
                self.subst(c)
                name, value = c.get("name"), c.get("value")
                self.declared.add(name)
                self.vars.setdefault(name, value)
            elif c.tag == "include":
                self.subst(c)
                inc = _resolve(c, c.get("filename"), self.root_dir)
                out += self.expand(inc)
            elif c.tag in TOP_LEVEL:
                self.subst_tree(c)
                out.append(c)
            else:
                raise c.error(
                    f"unsupported element; supported inside <scene>: "
                    f"{', '.join('<' + t + '>' for t in TOP_LEVEL)}"
                )
        self.stack.pop()
        return out


def _var_str(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _resolve(node: _Node, filename: str, root_dir: Path) -> Path:
    p = Path(os.path.expanduser(filename))
    if p.is_absolute():
        candidates = [p]
    else:
        candidates = [Path(node.file).parent / p, root_dir / p]
    for c in candidates:
        if c.exists():
            return c
    tried = ", ".join(dict.fromkeys(str(c) for c in candidates))
    raise node.error(f"file {filename!r} not found (tried {tried})")


# ------------------------------------------------------------------------------ properties
def _numbers(node: _Node, text: str, what: str) -> list[float]:
    toks = [t for t in re.split(r"[,\s]+", text.strip()) if t]
    try:
        vals = [float(t) for t in toks]
    except ValueError:
        raise node.error(f"{what} {text!r} is not a list of numbers") from None
    if not all(math.isfinite(x) for x in vals):
        raise node.error(f"{what} {text!r} is not finite")
    return vals


def _xyz(node: _Node, default: float, what: str) -> tuple[float, float, float]:
    if "value" in node.attrib:
        vals = _numbers(node, node.attrib["value"], what)
        if len(vals) == 1 and what == "scale":
            vals = vals * 3
        if len(vals) != 3:
            raise node.error(f"{what} value {node.attrib['value']!r}; expected 3 numbers")
        return tuple(vals)  # type: ignore[return-value]
    out = []
    for k in ("x", "y", "z"):
        vals = _numbers(node, node.attrib[k], k) if k in node.attrib else [default]
        if len(vals) != 1:
            raise node.error(f"{k}={node.attrib[k]!r}; expected one number")
        out.append(vals[0])
    return tuple(out)  # type: ignore[return-value]


def _check_attrs(node: _Node, allowed: tuple[str, ...]) -> None:
    for k in node.attrib:
        if k not in allowed:
            raise node.error(
                f"unsupported attribute {k!r}; supported: {', '.join(allowed) or 'none'}"
            )


def _transform(node: _Node) -> np.ndarray:
    mats = []
    for c in node.children:
        if c.tag == "translate":
            _check_attrs(c, ("x", "y", "z", "value"))
            mats.append(shp.translate(_xyz(c, 0.0, "translate")))
        elif c.tag == "scale":
            _check_attrs(c, ("x", "y", "z", "value"))
            mats.append(shp.scale(_xyz(c, 1.0, "scale")))
        elif c.tag == "rotate":
            _check_attrs(c, ("x", "y", "z", "value", "angle"))
            axis = _xyz(c, 0.0, "rotate axis")
            angle = _numbers(c, c.get("angle"), "angle")
            if len(angle) != 1:
                raise c.error("angle must be one number (degrees)")
            try:
                mats.append(shp.rotate(axis, angle[0]))
            except SceneError as e:
                raise c.error(str(e)) from None
        elif c.tag == "matrix":
            _check_attrs(c, ("value",))
            vals = _numbers(c, c.get("value"), "matrix")
            if len(vals) == 16:
                mats.append(np.asarray(vals).reshape(4, 4))
            elif len(vals) == 9:
                m = np.eye(4)
                m[:3, :3] = np.asarray(vals).reshape(3, 3)
                mats.append(m)
            else:
                raise c.error(
                    f"matrix has {len(vals)} numbers; expected 16 (4x4) or 9 (3x3), row-major"
                )
        elif c.tag == "lookat":
            _check_attrs(c, ("origin", "target", "up"))
            o, t, u = (_numbers(c, c.get(k), k) for k in ("origin", "target", "up"))
            if not (len(o) == len(t) == len(u) == 3):
                raise c.error("origin, target and up must each be 3 numbers")
            try:
                mats.append(shp.lookat(o, t, u))
            except SceneError as e:
                raise c.error(str(e)) from None
        else:
            raise c.error(
                f"unsupported transform element; supported: {', '.join('<' + t + '>' for t in TRANSFORM_TAGS)}"
            )
    return shp.compose(mats)


@dataclass
class _Props:
    node: _Node
    values: dict[str, tuple[str, Any, _Node]]  # name -> (tag, value, node)
    objects: list[_Node]  # nested objects and refs, in order

    def take(self, name: str, tags: tuple[str, ...], default: Any = None) -> Any:
        if name not in self.values:
            return default
        tag, value, n = self.values.pop(name)
        if tag not in tags:
            raise n.error(
                f"property {name!r} must be given as {' or '.join('<' + t + '>' for t in tags)}"
            )
        return value

    def finish(self, supported: tuple[str, ...], ignored: tuple[str, ...] = ()) -> None:
        for name, (tag, _, n) in self.values.items():
            if name in ignored:
                continue
            raise n.error(
                f"unsupported property {name!r} for {self.node.desc()}; supported: "
                f"{', '.join(supported) or 'none'}"
            )


def _props(node: _Node, object_tags: tuple[str, ...]) -> _Props:
    values: dict[str, tuple[str, Any, _Node]] = {}
    objects: list[_Node] = []
    for c in node.children:
        if c.tag in PROPERTY_TAGS:
            name = c.get("name")
            if name in values:
                raise c.error(
                    f"property {name!r} given twice (first on line {values[name][2].line})"
                )
            values[name] = (c.tag, _prop_value(c), c)
        elif c.tag in object_tags or (c.tag == "ref" and "ref" in object_tags):
            objects.append(c)
        else:
            allowed = PROPERTY_TAGS + tuple(t for t in object_tags)
            raise c.error(
                f"unsupported element inside {node.desc()}; supported: "
                f"{', '.join('<' + t + '>' for t in allowed)}"
            )
    return _Props(node, values, objects)


def _prop_value(c: _Node) -> Any:
    if c.tag == "transform":
        _check_attrs(c, ("name",))
        return _transform(c)
    if c.tag in ("point", "vector"):
        _check_attrs(c, ("name", "value", "x", "y", "z"))
        return _xyz(c, 0.0, c.tag)
    _check_attrs(c, ("name", "value"))
    v = c.get("value")
    if c.tag == "integer":
        try:
            return int(v.strip())
        except ValueError:
            raise c.error(f"value {v!r} is not an integer") from None
    if c.tag == "float":
        vals = _numbers(c, v, "value")
        if len(vals) != 1:
            raise c.error(f"value {v!r}; expected one number")
        return vals[0]
    if c.tag == "boolean":
        if v.strip().lower() not in ("true", "false"):
            raise c.error(f"value {v!r}; expected true or false")
        return v.strip().lower() == "true"
    if c.tag == "rgb":
        vals = _numbers(c, v, "rgb value")
        if len(vals) == 1:
            vals = vals * 3
        if len(vals) != 3:
            raise c.error(f"rgb value {v!r}; expected 3 numbers (or one)")
        return tuple(vals)
    return v  # string


def _color(p: _Props, name: str, default: float, node: _Node, *, lo=0.0, hi=None):
    rgb = p.take(name, ("rgb", "float"), default)
    rgb = (rgb,) * 3 if isinstance(rgb, float) else tuple(float(x) for x in rgb)
    if min(rgb) < lo or (hi is not None and max(rgb) > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise node.error(f"{name} {list(rgb)}; expected components in {rng}")
    return rgb


# ------------------------------------------------------------------------------ the importer
class _Importer:
    def __init__(self, path: Path, variables: dict[str, Any]):
        self.path = path
        self.exp = _Expander(path, variables)
        self.top = self.exp.expand(path)
        unused = self.exp.given - self.exp.declared - self.exp.referenced
        if unused:
            raise SceneError(
                f"{path}: variables {sorted(unused)} are not used by the scene "
                f"(its defaults: {', '.join(sorted(self.exp.declared)) or 'none'})"
            )
        self.ids: dict[str, _Node] = {}
        for n in self.top:
            self._collect_ids(n)
        self.materials: dict[str, Material] = {}
        self.bsdf_names: dict[int, str] = {}
        self.used_area: dict[int, int] = {}  # id(emitter node) -> line of its shape

    def _collect_ids(self, n: _Node) -> None:
        if "id" in n.attrib and n.tag != "ref":
            i = n.attrib["id"]
            if i in self.ids:
                o = self.ids[i]
                raise n.error(f"id {i!r} is already used by {o.desc()} at {o.file}:{o.line}")
            self.ids[i] = n
        for c in n.children:
            self._collect_ids(c)

    def deref(self, n: _Node, kinds: tuple[str, ...]) -> _Node:
        if n.tag != "ref":
            return n
        _check_attrs(n, ("id", "name"))
        i = n.get("id")
        if i not in self.ids:
            import difflib

            close = difflib.get_close_matches(i, list(self.ids), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise n.error(
                f"reference to undefined id {i!r}; {hint}defined ids: "
                f"{', '.join(sorted(self.ids)) or 'none'}"
            )
        target = self.ids[i]
        if target.tag not in kinds:
            raise n.error(
                f"id {i!r} is a {target.desc()}; expected a reference to {' or '.join(kinds)}"
            )
        return target

    # -------------------------------------------------------------- bsdf
    def bsdf(self, node: _Node) -> str:
        """Material name of a bsdf node (registered once per node)."""
        key = id(node)
        if key in self.bsdf_names:
            return self.bsdf_names[key]
        mat = self._bsdf_material(node, two_sided=False)
        name = node.attrib.get("id") or f"bsdf@{Path(node.file).name}:{node.line}"
        self.materials[name] = mat
        self.bsdf_names[key] = name
        return name

    def _bsdf_material(self, node: _Node, *, two_sided: bool) -> Material:
        typ = node.get("type")
        _check_attrs(node, ("type", "id", "name"))
        if typ == "twosided":
            p = _props(node, ("bsdf", "ref"))
            p.finish(())
            if len(p.objects) != 1:
                raise node.error(f"twosided wraps {len(p.objects)} bsdfs; expected exactly one")
            inner = self.deref(p.objects[0], ("bsdf",))
            if inner.attrib.get("type") == "twosided":
                raise inner.error("twosided inside twosided is not supported")
            return self._bsdf_material(inner, two_sided=True)
        if typ == "diffuse":
            p = _props(node, ())
            refl = _color(p, "reflectance", 0.5, node, lo=0.0, hi=1.0)
            p.finish(("reflectance",))
            return Material("diffuse", refl, two_sided=two_sided)
        if typ in ("conductor", "roughconductor", "dielectric", "roughdielectric"):
            return self._specular_material(node, typ, two_sided)
        raise node.error(f"unsupported bsdf type {typ!r}; supported: {', '.join(BSDF_TYPES)}")

    def _specular_material(self, node: _Node, typ: str, two_sided: bool) -> Material:
        """Mitsuba's conductor/roughconductor/dielectric/roughdielectric (isotropic, RGB)."""
        p = _props(node, ())
        params: dict[str, Any] = {}
        supported: tuple[str, ...]
        if typ.startswith("rough"):
            dist = p.take("distribution", ("string",), "beckmann")
            if dist not in ("beckmann", "ggx"):
                raise node.error(f"distribution {dist!r}; expected 'beckmann' or 'ggx'")
            params["distribution"] = dist
            params["alpha"] = p.take("alpha", ("float",), 0.1)
            # jaxray always samples visible normals; Mitsuba's sample_visible=false samples the
            # full distribution instead: the same BSDF, so the same expected image, other noise
            p.take("sample_visible", ("boolean",), True)
        if typ.endswith("conductor"):
            material = p.take("material", ("string",), None)
            eta = p.take("eta", ("rgb", "float"), None)
            k = p.take("k", ("rgb", "float"), None)
            spec = _color(p, "specular_reflectance", 1.0, node, lo=0.0, hi=1.0)
            supported = ("material", "eta", "k", "specular_reflectance", "distribution", "alpha",
                         "sample_visible")
            p.finish(supported)
            if eta is not None or k is not None:
                if material is not None:
                    raise node.error("give either material or eta/k, not both")
                params["eta"] = eta if eta is not None else 0.0
                params["k"] = k if k is not None else 1.0
            elif material in (None, "none"):
                if typ == "conductor":  # Mitsuba's default: a perfect mirror
                    return Material("mirror", spec, two_sided=two_sided)
                params["eta"], params["k"] = 0.0, 1.0
            else:
                params["material"] = material
            params["specular_reflectance"] = spec
            if two_sided:
                params["two_sided"] = True
        else:
            if two_sided:
                raise node.error("twosided around a dielectric: dielectrics are two-sided already")
            ior = [self._ior(node, p, name, default) for name, default in
                   (("int_ior", "bk7"), ("ext_ior", "air"))]
            params["int_ior"], params["ext_ior"] = ior
            params["specular_reflectance"] = _color(p, "specular_reflectance", 1.0, node, hi=1.0)
            params["specular_transmittance"] = _color(p, "specular_transmittance", 1.0, node,
                                                      hi=1.0)
            supported = ("int_ior", "ext_ior", "specular_reflectance", "specular_transmittance",
                         "distribution", "alpha", "sample_visible")
            p.finish(supported)
        try:
            return Material(typ, two_sided=two_sided, params=tuple(sorted(params.items())))._checked()
        except ValueError as e:
            raise node.error(str(e)) from None

    @staticmethod
    def _ior(node: _Node, p: _Props, name: str, default: str) -> float:
        v = p.take(name, ("float", "string"), default)
        if isinstance(v, str):
            if v.lower() not in IOR_NAMES:
                raise node.error(f"{name} {v!r} is not a known material; expected a number or one "
                                 f"of {', '.join(sorted(IOR_NAMES))}")
            return IOR_NAMES[v.lower()]
        return float(v)

    # -------------------------------------------------------------- emitters
    def area_radiance(self, node: _Node, shape_line: int) -> tuple[float, float, float]:
        typ = node.get("type")
        _check_attrs(node, ("type", "id", "name"))
        if typ != "area":
            raise node.error(f"a shape's emitter must be type 'area', got {typ!r}")
        if id(node) in self.used_area:
            raise node.error(
                f"area emitter is already attached to the shape at line {self.used_area[id(node)]}; "
                "an area emitter can be attached to one shape only (as in Mitsuba)"
            )
        p = _props(node, ())
        rad = _color(p, "radiance", 1.0, node)
        p.finish(("radiance",))
        self.used_area[id(node)] = shape_line
        return rad  # type: ignore[return-value]

    def point_light(self, node: _Node) -> PointLight:
        _check_attrs(node, ("type", "id", "name"))
        p = _props(node, ())
        pos = p.take("position", ("point", "vector"))
        tw = p.take("to_world", ("transform",))
        if pos is not None and tw is not None:
            raise node.error("give either position or to_world, not both")
        if tw is not None:
            pos = tuple(float(x) for x in tw[:3, 3])
        inten = _color(p, "intensity", 1.0, node)
        p.finish(("position", "to_world", "intensity"))
        return PointLight(position=tuple(pos or (0.0, 0.0, 0.0)), intensity=inten)  # type: ignore[arg-type]

    def spot_light(self, node: _Node) -> PointLight:
        """Mitsuba's ``spot``: at ``to_world``'s origin, along its +z axis; ``cutoff_angle``
        (default 20) and ``beam_width`` (default 3/4 of it) in degrees, linear falloff."""
        _check_attrs(node, ("type", "id", "name"))
        p = _props(node, ())
        tw = p.take("to_world", ("transform",))
        tw = np.eye(4) if tw is None else np.asarray(tw, np.float64)
        inten = _color(p, "intensity", 1.0, node)
        cutoff = float(p.take("cutoff_angle", ("float",), 20.0))
        beam = float(p.take("beam_width", ("float",), 0.75 * cutoff))
        p.finish(("to_world", "intensity", "cutoff_angle", "beam_width"))
        light = PointLight(
            position=tuple(float(x) for x in tw[:3, 3]),  # type: ignore[arg-type]
            intensity=inten,  # type: ignore[arg-type]
            direction=tuple(float(x) for x in tw[:3, 2]),  # type: ignore[arg-type]
            cutoff_angle=cutoff,
            beam_width=beam,
        )
        try:
            light.check("spot")
        except SceneError as e:
            raise node.error(str(e).removeprefix("spot: ")) from None
        return light

    # -------------------------------------------------------------- shapes
    def shape(self, node: _Node, index: int) -> Shape:
        typ = node.get("type")
        _check_attrs(node, ("type", "id", "name"))
        if typ not in SHAPE_TYPES:
            raise node.error(f"unsupported shape type {typ!r}; supported: {', '.join(SHAPE_TYPES)}")
        p = _props(node, ("bsdf", "emitter", "ref"))
        to_world = p.take("to_world", ("transform",))
        flip = p.take("flip_normals", ("boolean",), False)
        supported = ["to_world", "flip_normals"]
        if typ in ("obj", "ply"):
            fn = p.take("filename", ("string",))
            if fn is None:
                raise node.error('missing <string name="filename" value="..."/>')
            fpath = _resolve(node, fn, self.exp.root_dir)
            if fpath.suffix.lower() != f".{typ}":
                raise node.error(f"filename {fn!r} does not end in .{typ}")
            where = f"{node.file}:{node.line}: {node.desc()}"
            mesh = load_mesh(fpath, where=where)
            v, f = mesh.vertices, mesh.faces
            default_name = fpath.stem
            supported += ["filename", "face_normals"]
        elif typ == "rectangle":
            (v, f), default_name = shp.rectangle(), f"rectangle{index}"
        elif typ == "cube":
            (v, f), default_name = shp.cube(), f"cube{index}"
        else:
            center = p.take("center", ("point", "vector"), (0.0, 0.0, 0.0))
            radius = p.take("radius", ("float",), 1.0)
            if radius <= 0:
                raise node.error(f"radius {radius}; expected > 0")
            v, f = shp.sphere((0.0, 0.0, 0.0), 1.0, SPHERE_SUBDIVISIONS)
            local = shp.translate(center) @ shp.scale(radius)
            to_world = local if to_world is None else to_world @ local
            default_name = f"sphere{index}"
            supported += ["center", "radius"]
        p.finish(tuple(supported), ignored=("face_normals", "flip_tex_coords"))
        if to_world is not None:
            v = shp.transform_points(to_world, v)
        if flip:
            f = f[:, ::-1].copy()

        mat_name, emission = None, None
        for o in p.objects:
            t = self.deref(o, ("bsdf", "emitter"))
            if t.tag == "bsdf":
                if mat_name is not None:
                    raise o.error("shape has more than one bsdf")
                mat_name = self.bsdf(t)
            else:
                if emission is not None:
                    raise o.error("shape has more than one emitter")
                emission = self.area_radiance(t, node.line)
        if mat_name is None:
            mat_name = DEFAULT_MATERIAL
            self.materials.setdefault(DEFAULT_MATERIAL, Material("diffuse", (0.5, 0.5, 0.5)))
        name = node.attrib.get("id", default_name)
        return Shape(
            name=name,
            vertices=np.ascontiguousarray(v, np.float32),
            faces=np.ascontiguousarray(f, np.int32),
            material=mat_name,
            emission=emission,
        )

    # -------------------------------------------------------------- sensor / integrator
    def sensor(self, node: _Node) -> tuple[Camera, int]:
        typ = node.get("type")
        _check_attrs(node, ("type", "id", "name"))
        if typ not in SENSOR_TYPES:
            raise node.error(
                f"unsupported sensor type {typ!r}; supported: {', '.join(SENSOR_TYPES)}"
            )
        p = _props(node, ("film", "sampler"))
        fov = p.take("fov", ("float",))
        fov_axis = p.take("fov_axis", ("string",), "x")
        if fov is None:  # Mitsuba's default: 50 mm focal length on 36 mm film, along x
            fov, fov_axis = math.degrees(2 * math.atan(18.0 / 50.0)), "x"
        near = p.take("near_clip", ("float",), 1e-2)
        far = p.take("far_clip", ("float",), 1e4)
        tw = p.take("to_world", ("transform",), np.eye(4))
        p.finish(
            ("fov", "fov_axis", "near_clip", "far_clip", "to_world"), ignored=("focus_distance",)
        )
        if not (0.0 < fov < 180.0):
            raise node.error(f"fov {fov}; expected 0 < fov < 180 degrees")
        from .description import FOV_AXES

        if fov_axis not in FOV_AXES:
            raise node.error(f"fov_axis {fov_axis!r}; expected one of {', '.join(FOV_AXES)}")
        if not (0.0 < near < far):
            raise node.error(
                f"near_clip {near} / far_clip {far}; expected 0 < near_clip < far_clip"
            )
        width, height, spp = 768, 576, 4
        films = [o for o in p.objects if o.tag == "film"]
        samplers = [o for o in p.objects if o.tag == "sampler"]
        for lst, what in ((films, "film"), (samplers, "sampler")):
            if len(lst) > 1:
                raise lst[1].error(f"sensor has more than one {what}")
        if films:
            width, height = self.film(films[0])
        if samplers:
            spp = self.sampler(samplers[0])
        cam = Camera(
            type="perspective",
            to_world=np.asarray(tw, np.float64),
            fov=float(fov),
            fov_axis=fov_axis,
            width=width,
            height=height,
            near_clip=float(near),
            far_clip=float(far),
        )
        return cam, spp

    def film(self, node: _Node) -> tuple[int, int]:
        _check_attrs(node, ("type", "id", "name"))
        if node.get("type") != "hdrfilm":
            raise node.error(f"unsupported film type {node.attrib['type']!r}; supported: hdrfilm")
        p = _props(node, ("rfilter",))
        w = p.take("width", ("integer",), 768)
        h = p.take("height", ("integer",), 576)
        p.finish(("width", "height"), ignored=("pixel_format", "component_format", "file_format"))
        if w <= 0 or h <= 0:
            raise node.error(f"resolution {w}x{h}; expected positive width and height")
        for rf in p.objects:
            _check_attrs(rf, ("type", "id", "name"))
            if rf.get("type") != "box":
                raise rf.error(f"unsupported rfilter type {rf.attrib['type']!r}; supported: box")
            _props(rf, ()).finish(())
        return w, h

    def sampler(self, node: _Node) -> int:
        _check_attrs(node, ("type", "id", "name"))
        if node.get("type") != "independent":
            raise node.error(
                f"unsupported sampler type {node.attrib['type']!r}; supported: independent"
            )
        p = _props(node, ())
        spp = p.take("sample_count", ("integer",), 4)
        p.finish(("sample_count",), ignored=("seed",))
        if spp <= 0:
            raise node.error(f"sample_count {spp}; expected a positive integer")
        return spp

    def integrator(self, node: _Node) -> IntegratorSettings:
        _check_attrs(node, ("type", "id", "name"))
        typ = node.get("type")
        if typ not in INTEGRATOR_TYPES:
            raise node.error(
                f"unsupported integrator type {typ!r}; supported: {', '.join(INTEGRATOR_TYPES)}"
            )
        p = _props(node, ())
        d = IntegratorSettings()
        md = p.take("max_depth", ("integer",), d.max_depth)
        rr = p.take("rr_depth", ("integer",), d.rr_depth)
        hide = p.take("hide_emitters", ("boolean",), False)
        p.finish(("max_depth", "rr_depth", "hide_emitters"))
        if md < 1:
            raise node.error(
                f"max_depth {md}; jaxray needs a finite max_depth >= 1 (-1 = unbounded is not supported)"
            )
        if rr < 1:
            raise node.error(f"rr_depth {rr}; expected >= 1")
        if hide:
            raise node.error("hide_emitters=true is not supported")
        return IntegratorSettings(type="path", max_depth=md, rr_depth=rr)

    # -------------------------------------------------------------- scene
    def scene(self) -> Scene:
        shapes: list[Shape] = []
        lights: list[PointLight] = []
        camera, spp, integ = None, None, None
        sensor_node = integ_node = None
        area_nodes: list[_Node] = []
        for n in self.top:
            if n.tag == "shape":
                shapes.append(self.shape(n, len(shapes)))
            elif n.tag == "bsdf":
                if "id" in n.attrib:
                    self.bsdf(n)
            elif n.tag == "emitter":
                typ = n.get("type")
                if typ == "point":
                    lights.append(self.point_light(n))
                elif typ == "spot":
                    lights.append(self.spot_light(n))
                elif typ == "area":
                    area_nodes.append(n)
                else:
                    raise n.error(
                        f"unsupported emitter type {typ!r}; supported: {', '.join(EMITTER_TYPES)}"
                    )
            elif n.tag == "sensor":
                if sensor_node is not None:
                    raise n.error(
                        f"only one sensor is supported (first at line {sensor_node.line})"
                    )
                sensor_node = n
                camera, spp = self.sensor(n)
            elif n.tag == "integrator":
                if integ_node is not None:
                    raise n.error(
                        f"only one integrator is supported (first at line {integ_node.line})"
                    )
                integ_node = n
                integ = self.integrator(n)
        for n in area_nodes:  # Mitsuba ignores an area emitter that no shape references
            if id(n) not in self.used_area:
                log.warning(
                    "%s:%d: %s is not attached to any shape; ignored", n.file, n.line, n.desc()
                )
        if camera is None:
            raise SceneError(f'{self.path}: no <sensor>; expected one <sensor type="perspective">')
        names: set[str] = set()
        unique = []
        for s in shapes:
            name, k = s.name, 1
            while name in names:
                name, k = f"{s.name}.{k}", k + 1
            names.add(name)
            unique.append(
                s if name == s.name else Shape(name, s.vertices, s.faces, s.material, s.emission)
            )
        scene = Scene(
            shapes=tuple(unique),
            materials=dict(self.materials),
            camera=camera,
            point_lights=tuple(lights),
            integrator=integ or IntegratorSettings(),
            spp=int(spp or 4),
            source=str(self.path),
        )
        return scene.validate()


def load_mitsuba_xml(path: str | os.PathLike, *, variables: dict[str, Any] | None = None) -> Scene:
    """Import a Mitsuba 3 XML scene (subset: see the module docstring)."""
    return _Importer(Path(path), dict(variables or {})).scene()
