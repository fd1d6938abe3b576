"""Export of a jaxray :class:`~jaxray.scene.Scene` to Mitsuba 3 (``mi.load_dict``).

``to_mitsuba(scene)`` returns ``(scene_dict, unsupported)``. ``scene_dict`` holds

* every shape as an in-memory ``mi.Mesh`` (world-space vertices and faces, no normals, so Mitsuba
  shades with face normals as jaxray does) with its bsdf and area emitter attached;
* ``diffuse`` bsdfs (rgb ``reflectance``; ``two_sided`` → a ``twosided`` wrapper) and the models
  both renderers share (``mirror`` → ``conductor`` with ``material: none``, ``conductor``,
  ``roughconductor``, ``dielectric``, ``roughdielectric``), one object per jaxray material,
  shared by the meshes that use it;
* ``area`` emitters (rgb ``radiance``, one-sided on the winding front, as in both renderers) and
  ``point`` emitters (``position``, rgb ``intensity``);
* a ``perspective`` (``fov``, ``fov_axis``, ``near_clip``, ``far_clip``) or ``orthographic`` sensor
  (``to_world`` scaled so its view matches ``Camera.scale``) with ``hdrfilm`` (width, height,
  ``rgb`` pixels, ``box`` rfilter) and an ``independent`` sampler (``sample_count`` = ``scene.spp``);
* a ``path`` integrator (``max_depth``, ``rr_depth``).

``unsupported`` lists, as readable strings, every part of the scene that was *not* exported
faithfully (a material model Mitsuba lacks -- Oren-Nayar, Phong, Blinn-Phong, Torrance-Sparrow --,
an unknown camera or integrator type, a field added to the scene description after this module
was written and set to a non-default value): nothing is dropped silently. Such a material is
exported as Mitsuba's default diffuse (0.5) so the geometry still renders. Camera conventions need no conversion: jaxray's camera space is Mitsuba's.

A Mitsuba variant must be set (``mi.set_variant``) before calling; when none is, ``scalar_rgb`` is
set. RGB variants are intended: colours are given as ``rgb`` values.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

import numpy as np

from .scene.description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape

#: Fields of the scene description this module exports (or knows to be irrelevant to Mitsuba).
#: Any other field with a non-default value is reported as unsupported.
_KNOWN_FIELDS: dict[type, set[str]] = {
    Scene: {
        "shapes",
        "materials",
        "camera",
        "point_lights",
        "integrator",
        "accel",
        "spp",
        "source",
    },
    Shape: {"name", "vertices", "faces", "material", "emission"},
    Material: {"type", "reflectance", "two_sided", "params"},
    PointLight: {"position", "intensity", "direction", "cutoff_angle", "beam_width", "falloff"},
    Camera: {
        "type",
        "to_world",
        "fov",
        "fov_axis",
        "width",
        "height",
        "near_clip",
        "far_clip",
        "scale",
    },
    IntegratorSettings: {"type", "max_depth", "rr_depth", "spp_per_pass"},
}


def _unknown_fields(obj: Any, what: str, out: list[str]) -> None:
    known = set().union(*(_KNOWN_FIELDS.get(t, set()) for t in type(obj).__mro__))
    for f in dataclasses.fields(obj):
        if f.name in known:
            continue
        value = getattr(obj, f.name)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = object()
        try:
            same = bool(np.all(np.asarray(value) == np.asarray(default)))
        except (TypeError, ValueError):  # not comparable as arrays: report it
            same = False
        if not same:
            out.append(f"{what}.{f.name} = {value!r}: not exported (unknown to jaxray.interop)")


def _key(name: str, used: set[str]) -> str:
    """A Mitsuba object id made of [A-Za-z0-9_], unique among ``used``."""
    base = re.sub(r"[^A-Za-z0-9_]", "_", name) or "object"
    if base[0].isdigit():
        base = "_" + base
    key, k = base, 1
    while key in used:
        key, k = f"{base}_{k}", k + 1
    used.add(key)
    return key


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in c]}


#: jaxray material types with a Mitsuba 3 plugin of the same model.
_MITSUBA_SPECULAR = {
    "mirror": "conductor",
    "conductor": "conductor",
    "roughconductor": "roughconductor",
    "dielectric": "dielectric",
    "roughdielectric": "roughdielectric",
}


def _bsdf_dict(name: str, m: Material, unsupported: list[str]) -> dict:
    _unknown_fields(m, f"materials[{name!r}]", unsupported)
    if m.type == "diffuse":
        p = dict(m.parameters()) if hasattr(m, "parameters") else {}
        refl = p.pop("reflectance", m.reflectance)
        two_sided = bool(p.pop("two_sided", m.two_sided))
        for k, v in sorted(p.items()):
            unsupported.append(f"materials[{name!r}]: diffuse parameter {k}={v!r} not exported")
        inner = {"type": "diffuse", "reflectance": _rgb(np.broadcast_to(refl, (3,)))}
    elif m.type in _MITSUBA_SPECULAR:
        p = dict(m.parameters())
        two_sided = bool(p.pop("two_sided", False))
        inner = {"type": _MITSUBA_SPECULAR[m.type]}
        if m.type == "mirror":
            inner["specular_reflectance"] = _rgb(np.broadcast_to(p.pop("reflectance"), (3,)))
            inner["material"] = "none"
        if "distribution" in p:
            inner["distribution"] = p.pop("distribution")
        if "alpha" in p:
            inner["alpha"] = float(p.pop("alpha"))
        if "eta" in p and m.type.endswith("dielectric"):
            inner["int_ior"], inner["ext_ior"] = float(p.pop("eta")), 1.0
        for key in ("int_ior", "ext_ior"):
            if key in p:
                inner[key] = float(p.pop(key))
        if "material" in p:
            inner["material"] = p.pop("material")
        for key in ("eta", "k", "specular_reflectance", "specular_transmittance"):
            if key in p:
                inner[key] = _rgb(np.broadcast_to(p.pop(key), (3,)))
        if p.pop("importance", False):
            unsupported.append(f"materials[{name!r}]: importance transport mode not exported")
        for k, v in sorted(p.items()):
            unsupported.append(f"materials[{name!r}]: {m.type} parameter {k}={v!r} not exported")
    else:
        two_sided = m.two_sided
        unsupported.append(
            f"materials[{name!r}]: type {m.type!r} has no Mitsuba equivalent; "
            "exported as diffuse 0.5"
        )
        inner = {"type": "diffuse", "reflectance": _rgb((0.5, 0.5, 0.5))}
    return {"type": "twosided", "bsdf": inner} if two_sided else inner


def _sensor_dict(scene: Scene, unsupported: list[str]) -> dict:
    import mitsuba as mi

    c = scene.camera
    _unknown_fields(c, "camera", unsupported)
    film = {
        "type": "hdrfilm",
        "width": int(c.width),
        "height": int(c.height),
        "pixel_format": "rgb",
        "rfilter": {"type": "box"},
    }
    sampler = {"type": "independent", "sample_count": int(scene.spp)}
    to_world = np.asarray(c.to_world, np.float64)
    sensor: dict[str, Any] = {
        "near_clip": float(c.near_clip),
        "far_clip": float(c.far_clip),
        "film": film,
        "sampler": sampler,
    }
    if c.type == "orthographic":
        # Mitsuba's orthographic view is [-1, 1] wide and [-1/aspect, 1/aspect] high in camera
        # space; jaxray's is scale * aspect by scale (half extents).
        k = float(c.scale) * c.width / c.height
        to_world = to_world @ np.diag([k, k, 1.0, 1.0])
        sensor["type"] = "orthographic"
    else:
        if c.type != "perspective":
            unsupported.append(f"camera.type {c.type!r}: exported as a perspective sensor")
        sensor.update(type="perspective", fov=float(c.fov), fov_axis=str(c.fov_axis))
    sensor["to_world"] = mi.ScalarTransform4f(to_world.tolist())
    return sensor


def _mesh(key: str, shape: Shape, bsdf, emitter):
    import mitsuba as mi

    v = np.ascontiguousarray(shape.vertices, np.float32)
    f = np.ascontiguousarray(shape.faces, np.uint32)
    props = mi.Properties()
    props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(key, len(v), len(f), props=props)
    params = mi.traverse(mesh)
    params["vertex_positions"] = type(params["vertex_positions"])(v.ravel())
    params["faces"] = type(params["faces"])(f.ravel())
    params.update()
    return mesh


def to_mitsuba(scene: Scene) -> tuple[dict, list[str]]:
    """A Mitsuba 3 scene dict for ``scene`` (``mi.load_dict(d)``) and the list of what was not
    exported faithfully (empty when the export is complete)."""
    import mitsuba as mi

    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    unsupported: list[str] = []
    _unknown_fields(scene, "scene", unsupported)
    used: set[str] = {"type", "integrator", "sensor"}
    out: dict[str, Any] = {"type": "scene"}

    it = scene.integrator
    _unknown_fields(it, "integrator", unsupported)
    if it.type != "path":
        unsupported.append(f"integrator.type {it.type!r}: exported as Mitsuba's path integrator")
    out["integrator"] = {
        "type": "path",
        "max_depth": int(it.max_depth),
        "rr_depth": int(it.rr_depth),
    }
    out["sensor"] = _sensor_dict(scene, unsupported)

    bsdfs = {
        name: mi.load_dict(_bsdf_dict(name, m, unsupported)) for name, m in scene.materials.items()
    }
    for s in scene.shapes:
        _unknown_fields(s, f"shapes[{s.name!r}]", unsupported)
        emitter = None
        if s.emission is not None:
            emitter = mi.load_dict({"type": "area", "radiance": _rgb(s.emission)})
        key = _key(s.name, used)
        out[key] = _mesh(key, s, bsdfs[s.material], emitter)
    for i, light in enumerate(scene.point_lights):
        _unknown_fields(light, f"point_lights[{i}]", unsupported)
        out[_key(f"point_light_{i}", used)] = _light_dict(light, f"point_lights[{i}]", unsupported)
    return out, unsupported


def _light_dict(light: PointLight, what: str, unsupported: list[str]) -> dict:
    """Mitsuba's ``point``, or ``spot`` (its +z axis along ``direction``: ``look_at``; the cone is
    symmetric about it, so any up vector not parallel to it will do)."""
    if not light.is_spot:
        return {
            "type": "point",
            "position": [float(x) for x in light.position],
            "intensity": _rgb(light.intensity),
        }
    import mitsuba as mi

    if light.falloff != "linear":
        unsupported.append(
            f"{what}.falloff {light.falloff!r}: exported as Mitsuba's spot (linear in the angle)"
        )
    o = np.asarray(light.position, np.float64)
    d = np.asarray(light.direction, np.float64)
    d = d / np.linalg.norm(d)
    up = (0.0, 1.0, 0.0) if abs(d[1]) < 0.9 else (1.0, 0.0, 0.0)
    return {
        "type": "spot",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=[float(x) for x in o], target=[float(x) for x in o + d], up=list(up)
        ),
        "intensity": _rgb(light.intensity),
        "cutoff_angle": float(light.cutoff_angle),
        "beam_width": float(light.beam_width),
    }
