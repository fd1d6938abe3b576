"""Import of a pbrt-v4 scene subset (enough for Bitterli's Cornell box ``scene-v4.pbrt``).

Supported (anything else raises :class:`SceneError` ``<file>:<line>: <Directive>: <problem>``):

* transforms ``LookAt``, ``Transform``, ``ConcatTransform``, ``Translate``, ``Scale``, ``Rotate``,
  ``CoordinateSystem``/``CoordSysTransform``, ``ReverseOrientation``; ``AttributeBegin``/``End``
  (and the deprecated ``TransformBegin``/``End``); ``Include``/``Import`` (relative to the including
  file, then to the top-level file's folder); ``WorldBegin``;
* ``Camera "perspective"`` (``fov``, default 90, along the *shorter* image axis);
  ``Film "rgb"`` (``xresolution``, ``yresolution``, default 1280x720; ``filename`` ignored);
  ``Sampler`` of any type (``pixelsamples`` → spp, default 16; ``stratified``: x*y samples);
  ``PixelFilter`` is accepted and ignored with a warning (jaxray's film uses a box filter);
  ``Integrator "path"``/``"volpath"`` (``maxdepth``, default 5);
* ``Shape "trianglemesh"`` (``point3 P``, ``integer indices``; ``normal N`` only orients the faces;
  ``uv``/``S``/``faceIndices`` ignored), ``"plymesh"`` (``filename``), ``"sphere"`` (``radius``;
  tessellated, :data:`SPHERE_SUBDIVISIONS`);
* materials ``Material``/``MakeNamedMaterial``/``NamedMaterial`` of type ``diffuse`` (``rgb
  reflectance``, default 0.5). Other pbrt-v4 material types raise "material type X is not supported
  yet": add a converter to :data:`MATERIAL_CONVERTERS` when the material library has them;
* ``AreaLightSource "diffuse"`` (``rgb L``, ``scale``; ``twosided true`` is an error) on the shapes
  that follow in the same attribute block; ``LightSource "point"`` (``rgb I``, ``point3 from``,
  ``scale``) and ``"spot"`` (also ``point3 to``, ``coneangle``, ``conedelta``; pbrt-v4's
  smoothstep falloff; ``blackbody I`` and ``power`` raise errors).

Semantics (see also ``docs/scene-format.md``, section "pbrt-v4 subset"):

* **Handedness.** pbrt's camera space looks along +z with +y up and +x to the image's *right*;
  jaxray (Mitsuba) puts camera +x on the image's *left*. The CTM at ``Camera`` is pbrt's
  camera-from-world, so ``Camera.to_world = inverse(CTM) @ diag(-1, 1, 1, 1)``: the image is the
  one pbrt renders, not its mirror.
* **Depth.** pbrt-v4's ``maxdepth`` counts scattering events (0 = emitters seen directly, 1 =
  direct lighting); Mitsuba's/jaxray's ``max_depth`` counts path segments, so ``max_depth =
  maxdepth + 1``.
* **Light units.** pbrt-v4 divides an RGB light's spectrum by the luminance of the colour space's
  illuminant, so ``"rgb L" [1 1 1]`` seen directly renders as RGB (1, 1, 1): the rgb values (times
  ``scale``) are used as jaxray radiance / intensity directly.
* **Orientation.** The front (emitting side) of a face is its object-space front carried through the
  CTM and flipped by ``ReverseOrientation``: the side of the shading normals ``N`` when a mesh has
  them, else the winding normal (outward for spheres). Faces are re-wound so jaxray's winding front
  is that side. pbrt's diffuse BSDF reflects on both sides, so imported materials are two-sided.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._errors import SceneError
from . import shapes as shp
from .description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape
from .mesh import load_mesh, validate_mesh

log = logging.getLogger("jaxray.scene")

SPHERE_SUBDIVISIONS = 4
DEFAULT_MATERIAL = "pbrt-default"
#: pbrt-v4 has no clip planes; these are only the limits of jaxray's camera ray.
NEAR_CLIP, FAR_CLIP = 1e-4, 1e30

SUPPORTED_DIRECTIVES = (
    "AreaLightSource", "AttributeBegin", "AttributeEnd", "Camera", "ConcatTransform",
    "CoordinateSystem", "CoordSysTransform", "Film", "Import", "Include", "Integrator",
    "LightSource", "LookAt", "MakeNamedMaterial", "Material", "NamedMaterial", "PixelFilter",
    "ReverseOrientation", "Rotate", "Sampler", "Scale", "Shape", "Transform", "TransformBegin",
    "TransformEnd", "Translate", "WorldBegin",
)  # fmt: skip
#: pbrt-v4 directives jaxray knows but does not implement (named in the error).
UNSUPPORTED_DIRECTIVES = (
    "Accelerator", "ActiveTransform", "Attribute", "ColorSpace", "MakeNamedMedium",
    "MediumInterface", "ObjectBegin", "ObjectEnd", "ObjectInstance", "Option", "Texture",
    "TransformTimes",
)  # fmt: skip
#: Directives allowed only before / only after WorldBegin.
OPTIONS_ONLY = ("Camera", "Film", "Sampler", "Integrator", "PixelFilter")
WORLD_ONLY = (
    "AreaLightSource", "AttributeBegin", "AttributeEnd", "LightSource", "MakeNamedMaterial",
    "Material", "NamedMaterial", "ReverseOrientation", "Shape",
)  # fmt: skip
PBRT_MATERIALS = (
    "coateddiffuse", "coatedconductor", "conductor", "dielectric", "diffuse", "diffusetransmission",
    "hair", "interface", "measured", "mix", "subsurface", "thindielectric",
)  # fmt: skip
SHAPE_TYPES = ("trianglemesh", "plymesh", "sphere")
PARAM_TYPES = (
    "integer", "float", "point2", "vector2", "point3", "vector3", "normal", "normal3", "point",
    "vector", "rgb", "color", "spectrum", "blackbody", "bool", "string", "texture",
)  # fmt: skip


# ------------------------------------------------------------------------------ tokens
@dataclass(frozen=True)
class _Tok:
    text: str  # a string token without its quotes
    kind: str  # "word" | "string" | "[" | "]"
    file: str
    line: int


def tokenize(text: str, file: str) -> list[_Tok]:
    """pbrt tokens with line numbers: quoted strings (with escapes), ``[``, ``]``, bare words and
    numbers; ``#`` starts a comment to the end of the line."""
    toks: list[_Tok] = []
    i, n, line = 0, len(text), 1
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            i += 1
        elif c in " \t\r\f\v":
            i += 1
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif c in "[]":
            toks.append(_Tok(c, c, file, line))
            i += 1
        elif c == '"':
            start, j, buf = line, i + 1, []
            while True:
                if j >= n:
                    raise SceneError(f'{file}:{start}: unterminated string (missing closing ")')
                ch = text[j]
                if ch == '"':
                    break
                if ch == "\n":
                    raise SceneError(f'{file}:{start}: newline inside a string (missing closing ")')
                if ch == "\\" and j + 1 < n:
                    j += 1
                    ch = {"n": "\n", "t": "\t", "b": "\b", "f": "\f", "r": "\r"}.get(
                        text[j], text[j]
                    )
                buf.append(ch)
                j += 1
            toks.append(_Tok("".join(buf), "string", file, start))
            i = j + 1
        else:
            j = i
            while j < n and text[j] not in ' \t\r\n\f\v"[]#':
                j += 1
            toks.append(_Tok(text[i:j], "word", file, line))
            i = j
    return toks


# ------------------------------------------------------------------------------ parameters
@dataclass
class _Param:
    type: str
    name: str
    values: list  # floats, strings or bools
    line: int
    used: bool = False


@dataclass
class _Params:
    """A directive's parameter list; ``take`` marks a parameter used, ``finish`` rejects the rest."""

    file: str
    line: int  # the directive's line
    label: str  # 'Directive "type"'
    items: dict[str, _Param]

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}: {self.label}"

    def error(self, msg: str, p: _Param | None = None) -> SceneError:
        if p is not None:  # point at the parameter's own line
            return SceneError(f"{self.file}:{p.line}: {self.label}: parameter {p.name!r}: {msg}")
        return SceneError(f"{self.where}: {msg}")

    def take(self, name: str, types: tuple[str, ...]) -> _Param | None:
        p = self.items.get(name)
        if p is None:
            return None
        if p.type not in types:
            if set(types) & {"rgb", "color"} and p.type in ("spectrum", "blackbody", "texture"):
                raise self.error(
                    f'"{p.type} {name}" is not supported yet; give it as "rgb {name}" [r g b]', p
                )
            raise self.error(
                f"declared as {p.type!r}; expected {' or '.join(repr(t) for t in types)}", p
            )
        p.used = True
        return p

    def number(self, name: str, default, *, integer: bool = False):
        p = self.take(name, ("integer",) if integer else ("float",))
        if p is None:
            return default
        if len(p.values) != 1:
            raise self.error(f"{len(p.values)} values; expected exactly one", p)
        v = p.values[0]
        if not isinstance(v, float):
            raise self.error(f"value {v!r} is not a number", p)
        if integer and v != int(v):
            raise self.error(f"value {v!r} is not an integer", p)
        return int(v) if integer else v

    def floats(self, name: str, types: tuple[str, ...], multiple: int) -> np.ndarray | None:
        p = self.take(name, types)
        if p is None:
            return None
        if not all(isinstance(v, float) for v in p.values):
            raise self.error("values must be numbers", p)
        if len(p.values) == 0 or len(p.values) % multiple:
            raise self.error(
                f"{len(p.values)} values; expected a non-empty multiple of {multiple}", p
            )
        return np.asarray(p.values, np.float64)

    def rgb(self, name: str, default) -> tuple[float, float, float]:
        p = self.take(name, ("rgb", "color"))
        if p is None:
            return default
        if len(p.values) != 3 or not all(isinstance(v, float) for v in p.values):
            raise self.error(f"{len(p.values)} values; expected 3 numbers (r g b)", p)
        return tuple(float(v) for v in p.values)  # type: ignore[return-value]

    def string(self, name: str, default: str | None = None) -> str | None:
        p = self.take(name, ("string",))
        if p is None:
            return default
        if len(p.values) != 1 or not isinstance(p.values[0], str):
            raise self.error("expected exactly one string", p)
        return p.values[0]

    def boolean(self, name: str, default: bool) -> bool:
        p = self.take(name, ("bool",))
        if p is None:
            return default
        if len(p.values) != 1 or not isinstance(p.values[0], bool):
            raise self.error("expected exactly one of true, false", p)
        return p.values[0]

    def finish(self, ignored: tuple[str, ...] = ()) -> None:
        supported = sorted(k for k, p in self.items.items() if p.used)
        for p in self.items.values():
            if not p.used and p.name not in ignored:
                raise self.error(
                    f'unsupported parameter "{p.type} {p.name}"; jaxray reads '
                    f"{', '.join(supported) or 'no parameters'} here"
                    + (f" and ignores {', '.join(ignored)}" if ignored else ""),
                    p,
                )


# ------------------------------------------------------------------------------ graphics state
@dataclass
class _State:
    ctm: np.ndarray = field(default_factory=lambda: np.eye(4))
    reverse: bool = False
    material: str = DEFAULT_MATERIAL
    #: (rgb radiance, "<file>:<line>") of the active AreaLightSource, or None.
    area: tuple[tuple[float, float, float], str] | None = None

    def copy(self) -> _State:
        return _State(self.ctm.copy(), self.reverse, self.material, self.area)


def _diffuse(params: _Params) -> Material:
    refl = params.rgb("reflectance", (0.5, 0.5, 0.5))
    if min(refl) < 0.0 or max(refl) > 1.0:
        raise params.error(f"reflectance {list(refl)}; expected components in [0, 1]")
    return Material("diffuse", refl, two_sided=True)


#: pbrt material type -> converter from its parameters. The hook for the material library: add
#: e.g. ``"dielectric": _dielectric`` once ``jaxray.scene.description`` has that material.
MATERIAL_CONVERTERS: dict[str, Callable[[_Params], Material]] = {"diffuse": _diffuse}


class _Parser:
    def __init__(self, path: Path):
        self.root = path
        self.stack: list[Path] = []
        self.state = _State()
        self.saved: list[tuple[_State, str, str]] = []  # (state, kind, "<file>:<line>")
        self.named_cs: dict[str, np.ndarray] = {}
        self.in_world = False
        self.world_at: str | None = None
        self.camera_ctm: np.ndarray | None = None
        self.camera_fov = 90.0
        self.width, self.height = 1280, 720
        self.spp = 16
        self.max_depth = 5 + 1
        self.materials: dict[str, Material] = {}
        self.shapes: list[Shape] = []
        self.lights: list[PointLight] = []
        self.seen: dict[str, str] = {}  # options directive -> where first given

    # -------------------------------------------------------------- files and tokens
    def run(self, path: Path, at: str | None = None) -> None:
        if path.resolve() in [p.resolve() for p in self.stack]:
            chain = " -> ".join(str(p) for p in self.stack + [path])
            raise SceneError(f"{at or path}: include cycle: {chain}")
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise SceneError(
                f"{at + ': ' if at else ''}{path}: pbrt scene file does not exist"
            ) from None
        except UnicodeDecodeError:
            raise SceneError(
                f"{path}: not a UTF-8 text file (gzip-compressed .pbrt.gz is not supported)"
            ) from None
        except OSError as e:
            raise SceneError(f"{path}: cannot read pbrt scene file: {e.strerror or e}") from None
        self.stack.append(path)
        toks = tokenize(text, str(path))
        i = 0
        while i < len(toks):
            i = self.directive(toks, i)
        self.stack.pop()

    def resolve(self, where: str, name: str) -> Path:
        """A file named in the current file: relative to it, then to the top-level file's folder."""
        p = Path(os.path.expanduser(name))
        cands = [p] if p.is_absolute() else [self.stack[-1].parent / p, self.root.parent / p]
        for c in cands:
            if c.is_file():
                return c
        tried = ", ".join(dict.fromkeys(str(c) for c in cands))
        raise SceneError(f"{where}: file {name!r} not found (tried {tried})")

    @staticmethod
    def _numbers(toks: list[_Tok], i: int, count: int, where: str) -> tuple[list[float], int]:
        """``count`` numbers, bare or inside one pair of brackets."""
        bracket = i < len(toks) and toks[i].kind == "["
        j = i + 1 if bracket else i
        vals: list[float] = []
        while len(vals) < count:
            if j >= len(toks) or toks[j].kind != "word":
                break
            try:
                v = float(toks[j].text)
            except ValueError:
                break
            if not math.isfinite(v):
                raise SceneError(f"{where}: value {toks[j].text!r} is not finite")
            vals.append(v)
            j += 1
        if len(vals) < count:
            got = toks[j].text if j < len(toks) else "end of file"
            raise SceneError(f"{where}: expected {count} numbers, got {len(vals)} (then {got!r})")
        if bracket:
            if j >= len(toks) or toks[j].kind != "]":
                raise SceneError(f"{where}: expected ']' after {count} numbers")
            j += 1
        return vals, j

    def _string_arg(self, toks: list[_Tok], i: int, where: str, what: str) -> tuple[_Tok, int]:
        if i >= len(toks) or toks[i].kind != "string":
            got = repr(toks[i].text) if i < len(toks) else "end of file"
            raise SceneError(f"{where}: expected the {what} as a quoted string, got {got}")
        return toks[i], i + 1

    def _params(self, toks: list[_Tok], i: int, head: _Tok, label: str) -> tuple[_Params, int]:
        items: dict[str, _Param] = {}
        while i < len(toks) and toks[i].kind == "string":
            decl = toks[i]
            parts = decl.text.split()
            pwhere = f"{decl.file}:{decl.line}: {label}"
            if len(parts) != 2:
                raise SceneError(
                    f'{pwhere}: parameter declaration "{decl.text}"; expected "<type> <name>"'
                )
            ptype, name = parts
            if ptype not in PARAM_TYPES:
                raise SceneError(
                    f"{pwhere}: parameter {name!r} has unknown type {ptype!r}; "
                    f"expected one of {', '.join(PARAM_TYPES)}"
                )
            if name in items:
                raise SceneError(
                    f"{pwhere}: parameter {name!r} given twice (first on line {items[name].line})"
                )
            i += 1
            if i >= len(toks):
                raise SceneError(f"{pwhere}: parameter {name!r} has no value")
            raw: list[_Tok]
            if toks[i].kind == "[":
                j = i + 1
                while j < len(toks) and toks[j].kind in ("word", "string"):
                    j += 1
                if j >= len(toks) or toks[j].kind != "]":
                    raise SceneError(f"{pwhere}: parameter {name!r}: '[' without a matching ']'")
                raw, i = toks[i + 1 : j], j + 1
            elif toks[i].kind in ("word", "string"):
                raw, i = [toks[i]], i + 1
            else:
                raise SceneError(f"{pwhere}: parameter {name!r}: unexpected ']'")
            items[name] = _Param(ptype, name, self._values(ptype, name, raw, pwhere), decl.line)
        return _Params(head.file, head.line, label, items), i

    @staticmethod
    def _values(ptype: str, name: str, raw: list[_Tok], where: str) -> list:
        out: list = []
        for t in raw:
            if ptype in ("string", "texture"):
                if t.kind != "string":
                    raise SceneError(
                        f"{where}: parameter {name!r}: {t.text!r} must be a quoted string"
                    )
                out.append(t.text)
            elif ptype == "bool":
                v = t.text.lower()
                if v not in ("true", "false"):
                    raise SceneError(
                        f"{where}: parameter {name!r}: {t.text!r}; expected true or false"
                    )
                out.append(v == "true")
            elif ptype == "spectrum" and t.kind == "string":
                out.append(t.text)
            else:
                try:
                    v = float(t.text) if t.kind == "word" else None
                except ValueError:
                    v = None
                if v is None:
                    raise SceneError(f"{where}: parameter {name!r}: {t.text!r} is not a number")
                if not math.isfinite(v):
                    raise SceneError(f"{where}: parameter {name!r}: {t.text!r} is not finite")
                out.append(v)
        return out

    # -------------------------------------------------------------- directives
    def directive(self, toks: list[_Tok], i: int) -> int:
        tok = toks[i]
        name = tok.text
        at = f"{tok.file}:{tok.line}"
        where = f"{at}: {name}"
        if tok.kind != "word":
            raise SceneError(f"{at}: expected a directive, got {tok.kind} {tok.text!r}")
        if name not in SUPPORTED_DIRECTIVES:
            if name in UNSUPPORTED_DIRECTIVES:
                raise SceneError(f"{where}: directive is not supported by jaxray's pbrt-v4 subset")
            if name == "WorldEnd":
                raise SceneError(f"{where}: pbrt-v3 directive; pbrt-v4 files have no WorldEnd")
            import difflib

            close = difflib.get_close_matches(
                name, SUPPORTED_DIRECTIVES + UNSUPPORTED_DIRECTIVES, n=1
            )
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise SceneError(f"{where}: unknown directive{hint}")
        if self.in_world and name in OPTIONS_ONLY:
            raise SceneError(
                f"{where}: only allowed before WorldBegin (WorldBegin at {self.world_at})"
            )
        if not self.in_world and name in WORLD_ONLY:
            raise SceneError(f"{where}: only allowed after WorldBegin")
        i += 1
        st = self.state
        if name in ("Translate", "Scale", "Rotate", "LookAt", "Transform", "ConcatTransform"):
            count = {"Translate": 3, "Scale": 3, "Rotate": 4, "LookAt": 9}.get(name, 16)
            v, i = self._numbers(toks, i, count, where)
            if name == "Translate":
                m = shp.translate(v)
            elif name == "Scale":
                m = shp.scale(v)
            elif name == "Rotate":
                try:
                    m = shp.rotate(v[1:], v[0])
                except SceneError as e:
                    raise SceneError(f"{where}: {e}") from None
            elif name == "LookAt":
                m = _pbrt_lookat(v[0:3], v[3:6], v[6:9], where)
            else:  # pbrt lists matrices column by column
                m = np.asarray(v, np.float64).reshape(4, 4).T
            st.ctm = m if name == "Transform" else st.ctm @ m
        elif name == "CoordinateSystem":
            t, i = self._string_arg(toks, i, where, "name")
            self.named_cs[t.text] = st.ctm.copy()
        elif name == "CoordSysTransform":
            t, i = self._string_arg(toks, i, where, "name")
            if t.text not in self.named_cs:
                raise SceneError(
                    f"{where}: unknown coordinate system {t.text!r}; defined: "
                    f"{', '.join(sorted(self.named_cs)) or 'none'}"
                )
            st.ctm = self.named_cs[t.text].copy()
        elif name == "ReverseOrientation":
            st.reverse = not st.reverse
        elif name in ("AttributeBegin", "TransformBegin"):
            self.saved.append((st.copy(), name, at))
        elif name in ("AttributeEnd", "TransformEnd"):
            begin = "AttributeBegin" if name == "AttributeEnd" else "TransformBegin"
            if not self.saved:
                raise SceneError(f"{where}: without a matching {begin}")
            old, kind, bat = self.saved.pop()
            if kind != begin:
                raise SceneError(
                    f"{where}: closes the {kind} at {bat}; expected {kind.replace('Begin', 'End')}"
                )
            if name == "TransformEnd":
                st.ctm = old.ctm
            else:
                self.state = old
        elif name == "WorldBegin":
            if self.in_world:
                raise SceneError(f"{where}: WorldBegin given twice (first at {self.world_at})")
            self.in_world, self.world_at = True, at
            st.ctm = np.eye(4)
            self.named_cs["world"] = np.eye(4)
        elif name in ("Include", "Import"):
            t, i = self._string_arg(toks, i, where, "file name")
            self.run(self.resolve(where, t.text), at=where)
        elif name == "NamedMaterial":
            t, i = self._string_arg(toks, i, where, "material name")
            if t.text not in self.materials or t.text.startswith("material@"):
                import difflib

                named = [k for k in self.materials if not k.startswith("material@")]
                close = difflib.get_close_matches(t.text, named, n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise SceneError(
                    f"{where}: material {t.text!r} is not defined by an earlier MakeNamedMaterial; "
                    f"{hint}defined: {', '.join(named) or 'none'}"
                )
            st.material = t.text
        else:
            t, i = self._string_arg(
                toks, i, where, "name" if name == "MakeNamedMaterial" else "type"
            )
            params, i = self._params(toks, i, tok, f'{name} "{t.text}"')
            getattr(self, "do_" + name)(t.text, params, where)
        return i

    def _once(self, name: str, where: str) -> None:
        if name in self.seen:
            raise SceneError(f"{where}: given twice (first at {self.seen[name]})")
        self.seen[name] = where.rsplit(": ", 1)[0]

    def do_Camera(self, typ: str, p: _Params, where: str) -> None:
        self._once("Camera", where)
        if typ != "perspective":
            raise p.error(f"camera type {typ!r} is not supported; supported: perspective")
        fov = p.number("fov", 90.0)
        if not (0.0 < fov < 180.0):
            raise p.error(f"fov {fov}; expected 0 < fov < 180 degrees")
        lens = p.number("lensradius", 0.0)
        if lens != 0.0:
            raise p.error(f"lensradius {lens}: depth of field is not supported; expected 0")
        p.finish(ignored=("focaldistance", "shutteropen", "shutterclose"))
        ctm = self.state.ctm
        if not np.isfinite(ctm).all() or abs(np.linalg.det(ctm[:3, :3])) < 1e-12:
            raise p.error("the current transform (camera-from-world) is not invertible")
        self.camera_ctm, self.camera_fov = ctm.copy(), fov
        self.named_cs["camera"] = np.linalg.inv(ctm)

    def do_Film(self, typ: str, p: _Params, where: str) -> None:
        self._once("Film", where)
        if typ != "rgb":
            raise p.error(f"film type {typ!r} is not supported; supported: rgb")
        self.width = p.number("xresolution", 1280, integer=True)
        self.height = p.number("yresolution", 720, integer=True)
        if self.width <= 0 or self.height <= 0:
            raise p.error(f"resolution {self.width}x{self.height}; expected positive integers")
        p.string("filename")
        p.finish(ignored=("savefp16", "diagonal"))

    def do_Sampler(self, typ: str, p: _Params, where: str) -> None:
        self._once("Sampler", where)
        if typ == "stratified":
            spp = p.number("xsamples", 4, integer=True) * p.number("ysamples", 4, integer=True)
            p.boolean("jitter", True)
        else:
            spp = p.number("pixelsamples", 16, integer=True)
        if spp <= 0:
            raise p.error(f"{spp} samples per pixel; expected a positive integer")
        self.spp = spp
        p.finish(ignored=("seed", "randomization", "dimension"))

    def do_PixelFilter(self, typ: str, p: _Params, where: str) -> None:
        self._once("PixelFilter", where)
        log.warning("%s: PixelFilter %r ignored (jaxray uses a box filter)", where, typ)

    def do_Integrator(self, typ: str, p: _Params, where: str) -> None:
        self._once("Integrator", where)
        if typ not in ("path", "volpath"):
            raise p.error(f"integrator type {typ!r} is not supported; supported: path, volpath")
        depth = p.number("maxdepth", 5, integer=True)
        if depth < 0:
            raise p.error(f"maxdepth {depth}; expected >= 0")
        if p.boolean("regularize", False):
            raise p.error("regularize true is not supported")
        self.max_depth = depth + 1  # pbrt counts bounces, Mitsuba/jaxray path segments
        p.finish(ignored=("lightsampler",))

    # -------------------------------------------------------------- materials and lights
    def _material(self, typ: str, p: _Params) -> Material:
        conv = MATERIAL_CONVERTERS.get(typ)
        if conv is None:
            if typ in PBRT_MATERIALS:
                raise p.error(
                    f"material type {typ!r} is not supported yet (supported: "
                    f"{', '.join(MATERIAL_CONVERTERS)}; converters live in "
                    "jaxray.scene.pbrt.MATERIAL_CONVERTERS)"
                )
            raise p.error(
                f"unknown material type {typ!r}; pbrt-v4 types: {', '.join(PBRT_MATERIALS)}"
            )
        m = conv(p)
        p.finish()
        return m

    def do_Material(self, typ: str, p: _Params, where: str) -> None:
        name = f"material@{where.rsplit(': ', 1)[0]}"
        self.materials[name] = self._material(typ, p)
        self.state.material = name

    def do_MakeNamedMaterial(self, name: str, p: _Params, where: str) -> None:
        if name in self.materials:
            raise p.error(f"material {name!r} is already defined")
        typ = p.string("type")
        if typ is None:
            raise p.error('missing "string type" (e.g. "string type" "diffuse")')
        self.materials[name] = self._material(typ, p)

    def do_AreaLightSource(self, typ: str, p: _Params, where: str) -> None:
        if typ != "diffuse":
            raise p.error(f"area light type {typ!r} is not supported; supported: diffuse")
        L = p.rgb("L", (1.0, 1.0, 1.0))
        s = p.number("scale", 1.0)
        if p.boolean("twosided", False):
            raise p.error(
                "twosided area lights are not supported (jaxray's emitters are one-sided)",
                p.items["twosided"],
            )
        for k in ("power", "filename"):
            if k in p.items:
                raise p.error(f"parameter {k!r} is not supported yet")
        p.finish()
        rad = tuple(float(c * s) for c in L)
        if min(rad) < 0:
            raise p.error(f"radiance L * scale = {list(rad)}; expected components >= 0")
        self.state.area = (rad, where.rsplit(": ", 1)[0])  # type: ignore[assignment]

    def do_LightSource(self, typ: str, p: _Params, where: str) -> None:
        if typ not in ("point", "spot"):
            raise p.error(f"light type {typ!r} is not supported yet; supported: point, spot")
        inten = p.rgb("I", (1.0, 1.0, 1.0))
        s = p.number("scale", 1.0)
        frm = p.floats("from", ("point3", "point"), 3)
        if frm is not None and len(frm) != 3:
            raise p.error(f"'from' has {len(frm)} values; expected 3")
        frm = np.zeros(3) if frm is None else frm
        spot = {}
        if typ == "spot":
            to = p.floats("to", ("point3", "point"), 3)
            if to is not None and len(to) != 3:
                raise p.error(f"'to' has {len(to)} values; expected 3")
            to = np.array([0.0, 0.0, 1.0]) if to is None else to
            cone = float(p.number("coneangle", 30.0))
            delta = float(p.number("conedelta", 5.0))
            axis = shp.transform_points(self.state.ctm, to[None])[0] - shp.transform_points(
                self.state.ctm, frm[None]
            )[0]
            if not (np.all(np.isfinite(axis)) and np.any(axis != 0)):
                raise p.error(f"'from' {frm.tolist()} and 'to' {to.tolist()} give no direction")
            if not (0.0 < cone <= 180.0 and 0.0 <= delta <= cone):
                raise p.error(
                    f"coneangle {cone}, conedelta {delta}; expected 0 < coneangle <= 180 and "
                    "0 <= conedelta <= coneangle (degrees)"
                )
            # pbrt-v4: smoothstep from cos(coneangle) to cos(coneangle - conedelta)
            spot = {
                "direction": tuple(float(x) for x in axis),
                "cutoff_angle": cone,
                "beam_width": cone - delta,
                "falloff": "smoothstep",
            }
        if "power" in p.items:
            raise p.error("parameter 'power' is not supported yet")
        p.finish()
        pos = shp.transform_points(self.state.ctm, frm[None])[0]
        if not np.isfinite(pos).all():
            raise p.error(f"light position {pos.tolist()} is not finite")
        inten = tuple(float(c * s) for c in inten)
        if min(inten) < 0:
            raise p.error(f"intensity I * scale = {list(inten)}; expected components >= 0")
        self.lights.append(PointLight(tuple(float(x) for x in pos), inten, **spot))  # type: ignore[arg-type]

    # -------------------------------------------------------------- shapes
    def do_Shape(self, typ: str, p: _Params, where: str) -> None:
        st = self.state
        ctm = st.ctm
        normals = None
        if typ == "trianglemesh":
            P = p.floats("P", ("point3", "point"), 3)
            if P is None:
                raise p.error('missing "point3 P" (vertex positions)')
            P = P.reshape(-1, 3)
            idx = p.floats("indices", ("integer",), 3)
            if idx is None:
                if len(P) != 3:
                    raise p.error(
                        f'missing "integer indices" ({len(P)} vertices; only a single triangle '
                        "of exactly 3 vertices may omit them)"
                    )
                idx = np.arange(3.0)
            N = p.floats("N", ("normal", "normal3"), 3)
            if N is not None:
                if len(N) != 3 * len(P):
                    raise p.error(
                        f"'N' has {len(N) // 3} normals for {len(P)} vertices; expected one per vertex"
                    )
                normals = N.reshape(-1, 3)
            p.finish(ignored=("uv", "S", "faceIndices"))
            mesh = validate_mesh(P, idx.reshape(-1, 3), where=f'{where} "{typ}"')
            v, f = mesh.vertices.astype(np.float64), mesh.faces
            default_name = f"trianglemesh{len(self.shapes)}"
        elif typ == "plymesh":
            fn = p.string("filename")
            if fn is None:
                raise p.error('missing "string filename"')
            path = self.resolve(f'{where} "{typ}"', fn)
            for k in ("displacement", "edgelength", "alpha"):
                if k in p.items:
                    raise p.error(f"parameter {k!r} is not supported")
            p.finish()
            mesh = load_mesh(path, where=f'{where} "{typ}"')
            v, f = mesh.vertices.astype(np.float64), mesh.faces
            default_name = path.stem
        elif typ == "sphere":
            r = p.number("radius", 1.0)
            if r <= 0:
                raise p.error(f"radius {r}; expected > 0")
            for k in ("zmin", "zmax", "phimax"):
                if k in p.items:
                    raise p.error(f"parameter {k!r}: partial spheres are not supported")
            p.finish()
            v, f = shp.sphere((0.0, 0.0, 0.0), r, SPHERE_SUBDIVISIONS)
            default_name = f"sphere{len(self.shapes)}"
        else:
            raise p.error(
                f"shape type {typ!r} is not supported; supported: {', '.join(SHAPE_TYPES)}"
            )

        if not np.isfinite(ctm).all() or abs(np.linalg.det(ctm[:3, :3])) < 1e-300:
            raise p.error("the current transform is singular or not finite")
        wv = shp.transform_points(ctm, v)
        if not np.isfinite(wv).all():
            raise p.error("transformed vertices are not finite (float32 overflow)")
        f = np.asarray(f, np.int32)
        if normals is not None:
            n_world = normals @ np.linalg.inv(
                ctm[:3, :3]
            )  # normals transform by the inverse transpose
            if st.reverse:
                n_world = -n_world
            side = np.einsum("ij,ij->i", shp.face_normals(wv, f), n_world[f].sum(axis=1))
            flip = side < 0
        else:
            swaps = np.linalg.det(ctm[:3, :3]) < 0
            flip = np.full(len(f), bool(st.reverse) != bool(swaps))
        f = np.where(flip[:, None], f[:, ::-1], f)

        if st.material == DEFAULT_MATERIAL:
            self.materials.setdefault(DEFAULT_MATERIAL, Material("diffuse", (0.5,) * 3, True))
        self.shapes.append(
            Shape(
                name=default_name,
                vertices=np.ascontiguousarray(wv, np.float32),
                faces=np.ascontiguousarray(f, np.int32),
                material=st.material,
                emission=None if st.area is None else st.area[0],
            )
        )

    # -------------------------------------------------------------- result
    def scene(self) -> Scene:
        if self.saved:
            _, kind, at = self.saved[-1]
            raise SceneError(
                f"{at}: {kind} is never closed (missing {kind.replace('Begin', 'End')})"
            )
        if not self.in_world:
            raise SceneError(
                f"{self.root}: no WorldBegin; expected the scene's shapes after WorldBegin"
            )
        ctm = np.eye(4) if self.camera_ctm is None else self.camera_ctm
        to_world = np.linalg.inv(ctm) @ np.diag([-1.0, 1.0, 1.0, 1.0])
        cam = Camera(
            type="perspective",
            to_world=to_world,
            fov=float(self.camera_fov),
            fov_axis="smaller",
            width=int(self.width),
            height=int(self.height),
            near_clip=NEAR_CLIP,
            far_clip=FAR_CLIP,
        )
        names: set[str] = set()
        shapes = []
        for s in self.shapes:
            name, k = s.name, 1
            while name in names:
                name, k = f"{s.name}.{k}", k + 1
            names.add(name)
            shapes.append(
                s if name == s.name else Shape(name, s.vertices, s.faces, s.material, s.emission)
            )
        used = {s.material for s in shapes}
        return Scene(
            shapes=tuple(shapes),
            materials={
                k: m
                for k, m in self.materials.items()
                if k in used or not k.startswith("material@")
            },
            camera=cam,
            point_lights=tuple(self.lights),
            integrator=IntegratorSettings(type="path", max_depth=int(self.max_depth)),
            spp=int(self.spp),
            source=str(self.root),
        ).validate()


def _pbrt_lookat(eye, look, up, where: str) -> np.ndarray:
    """pbrt's ``LookAt``: camera-from-world (the inverse of the camera's placement)."""
    e, t, u = (np.asarray(x, np.float64) for x in (eye, look, up))
    d = t - e
    if np.linalg.norm(d) == 0:
        raise SceneError(f"{where}: eye and look-at point are the same point {e.tolist()}")
    d = d / np.linalg.norm(d)
    right = np.cross(u / (np.linalg.norm(u) or 1.0), d)
    if np.linalg.norm(right) < 1e-12:
        raise SceneError(
            f"{where}: up vector {u.tolist()} is parallel to the view direction {d.tolist()}"
        )
    right = right / np.linalg.norm(right)
    new_up = np.cross(d, right)
    world_from_camera = np.eye(4)
    world_from_camera[:3, 0], world_from_camera[:3, 1] = right, new_up
    world_from_camera[:3, 2], world_from_camera[:3, 3] = d, e
    return np.linalg.inv(world_from_camera)


def load_pbrt(path: str | os.PathLike) -> Scene:
    """Import a pbrt-v4 scene (subset: see the module docstring)."""
    path = Path(path)
    parser = _Parser(path)
    parser.run(path)
    return parser.scene()
