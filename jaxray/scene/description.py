"""Host-side scene description: plain Python + numpy, produced by every loader.

Loaders (YAML, Mitsuba XML, built-in scenes) produce a :class:`Scene`; ``render`` turns it into
device arrays (:mod:`jaxray.scene.arrays`) once, outside ``jit``. Geometry is stored in world space:
the loader applies each shape's ``to_world`` transform.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .._errors import SceneError
from ..emitters.point import FALLOFFS
from ..integrators.registry import INTEGRATORS
from ..materials.registry import DELTA_TYPES, REGISTRY, TRANSMISSIVE_TYPES, make, parameter_names

#: Material types the renderer knows (``jaxray.materials.REGISTRY``). Loaders reject other names.
MATERIAL_TYPES = tuple(sorted(REGISTRY))
CAMERA_TYPES = ("perspective", "orthographic")
FOV_AXES = ("x", "y", "diagonal", "smaller", "larger")


@dataclass(frozen=True)
class Material:
    """A BSDF by registry name (``jaxray.materials.make``) and plain-Python parameters.

    ``reflectance`` and ``two_sided`` apply to the types that take them (diffuse, oren_nayar,
    mirror; two_sided to every reflection model); every other parameter (``alpha``, ``eta``,
    ``material="Au"``, ...) goes in ``params`` as sorted (name, value) pairs.
    """

    type: str = "diffuse"
    reflectance: tuple[float, float, float] = (0.5, 0.5, 0.5)
    #: A one-sided BSDF (Mitsuba's default) is black seen from the back of a surface.
    two_sided: bool = False
    params: tuple[tuple[str, object], ...] = ()

    def parameters(self) -> dict:
        names = parameter_names(self.type)
        p = dict(self.params)
        if "reflectance" in names:
            p.setdefault("reflectance", self.reflectance)
        if "two_sided" in names:
            p.setdefault("two_sided", self.two_sided)
        return p

    def bsdf(self):
        """The BSDF Module (parameters validated: ValueError naming the parameter)."""
        return make(self.type, **self.parameters())

    def _checked(self) -> Material:
        self.bsdf()
        return self

    @property
    def is_delta(self) -> bool:
        return self.type in DELTA_TYPES


@dataclass(frozen=True)
class Shape:
    """A triangle mesh in world space with one material and an optional diffuse area emitter."""

    name: str
    vertices: np.ndarray  # (V, 3) float32, world space
    faces: np.ndarray  # (F, 3) int32
    material: str  # key into Scene.materials
    #: Radiance of a diffuse area emitter on the front side of every face, or None.
    emission: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class PointLight:
    """A point light, or a spot light when ``cutoff_angle < 180``: radiant intensity
    ``intensity * falloff`` (W/sr per channel) about the axis ``direction``, full within
    ``beam_width`` degrees of it, zero beyond ``cutoff_angle`` degrees, and in between the
    ``falloff`` curve (``jaxray.emitters.point``: Mitsuba's ``"linear"``, ``"pbrt-v3"``,
    ``"smoothstep"`` of pbrt-v4)."""

    position: tuple[float, float, float]
    intensity: tuple[float, float, float]  # W/sr per channel
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    cutoff_angle: float = 180.0
    beam_width: float = 180.0
    falloff: str = "linear"

    @property
    def is_spot(self) -> bool:
        return self.cutoff_angle < 180.0

    def check(self, where: str) -> None:
        """Raise :class:`SceneError` naming ``where`` and the field for a malformed light."""
        d = np.asarray(self.direction, np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.any(d != 0):
            raise SceneError(f"{where}: direction is {self.direction!r}; expected a non-zero vector")
        if not (0.0 < self.cutoff_angle <= 180.0):
            raise SceneError(
                f"{where}: cutoff_angle is {self.cutoff_angle}; expected 0 < cutoff_angle <= 180 "
                "degrees"
            )
        if not (0.0 <= self.beam_width <= self.cutoff_angle):
            raise SceneError(
                f"{where}: beam_width is {self.beam_width}; expected 0 <= beam_width <= "
                f"cutoff_angle ({self.cutoff_angle}) degrees"
            )
        if self.falloff not in FALLOFFS:
            raise SceneError(f"{where}: falloff is {self.falloff!r}; expected one of {FALLOFFS}")


@dataclass(frozen=True)
class Camera:
    """Pinhole perspective or orthographic camera.

    ``to_world`` maps camera space to world space; camera space looks along +z with +y up and +x to the
    image's left (Mitsuba's convention, so imported Mitsuba sensors need no conversion).
    Perspective: ``fov`` in degrees along ``fov_axis``. Orthographic: ``scale`` is the half-height of
    the view in world units (the half-width follows from the aspect ratio).
    """

    type: str = "perspective"
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4, dtype=np.float64))
    fov: float = 40.0
    fov_axis: str = "x"
    width: int = 256
    height: int = 256
    near_clip: float = 1e-2
    far_clip: float = 1e4
    scale: float = 1.0


@dataclass(frozen=True)
class IntegratorSettings:
    type: str = "path"
    #: Longest path in segments, Mitsuba's meaning: 1 = emitters seen directly, 2 = direct light.
    max_depth: int = 6
    #: Depth at which Russian roulette starts (Mitsuba's ``rr_depth``).
    rr_depth: int = 5
    #: Samples per pixel taken by one pass of the progressive loop.
    spp_per_pass: int = 4
    #: Integrator-specific settings as sorted ``(name, value)`` pairs (hashable); checked against
    #: the integrator's fields by ``jaxray.integrators.registry.make``.
    params: tuple = ()


@dataclass(frozen=True)
class Scene:
    shapes: tuple[Shape, ...]
    materials: dict[str, Material]
    camera: Camera
    point_lights: tuple[PointLight, ...] = ()
    integrator: IntegratorSettings = IntegratorSettings()
    accel: str = "auto"
    #: Default sample count from the scene file (the CLI and ``render`` may override it).
    spp: int = 64
    #: Where the scene came from (file path or built-in name), used in error messages.
    source: str = "<memory>"

    def replace(self, **changes) -> Scene:
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ derived, host side
    def triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """All shapes merged: (vertices (V, 3) float32, faces (F, 3) int32)."""
        verts, faces, offset = [], [], 0
        for s in self.shapes:
            verts.append(np.asarray(s.vertices, np.float32))
            faces.append(np.asarray(s.faces, np.int64) + offset)
            offset += len(s.vertices)
        if not verts:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        return np.concatenate(verts), np.concatenate(faces).astype(np.int32)

    @property
    def num_triangles(self) -> int:
        return int(sum(len(s.faces) for s in self.shapes))

    @property
    def features(self) -> SceneFeatures:
        return SceneFeatures(
            material_types=tuple(sorted({self.materials[s.material].type for s in self.shapes})),
            has_area_lights=any(s.emission is not None for s in self.shapes),
            has_point_lights=len(self.point_lights) > 0,
            has_specular=any(self.materials[s.material].is_delta for s in self.shapes),
            has_transmission=any(
                self.materials[s.material].type in TRANSMISSIVE_TYPES for s in self.shapes
            ),
        )

    def validate(self) -> Scene:
        """Check cross references and values; raise :class:`SceneError` naming the field."""
        where = self.source
        if not self.shapes:
            raise SceneError(f"{where}: scene has no shapes; expected at least one triangle mesh")
        for s in self.shapes:
            if s.material not in self.materials:
                raise SceneError(
                    f"{where}: shape {s.name!r} refers to material {s.material!r}, "
                    f"which is not defined (defined: {sorted(self.materials)})"
                )
        for name, m in self.materials.items():
            if m.type not in MATERIAL_TYPES:
                raise SceneError(
                    f"{where}: material {name!r} has type {m.type!r}; expected one of {MATERIAL_TYPES}"
                )
            try:
                m.bsdf()
            except ValueError as e:
                raise SceneError(f"{where}: material {name!r}: {e}") from None
        if not (any(s.emission is not None for s in self.shapes) or self.point_lights):
            raise SceneError(f"{where}: scene has no light; expected an area emitter or a point light")
        for i, light in enumerate(self.point_lights):
            light.check(f"{where}: lights[{i}]")
        c = self.camera
        if c.type not in CAMERA_TYPES:
            raise SceneError(f"{where}: camera.type is {c.type!r}; expected one of {CAMERA_TYPES}")
        if c.width <= 0 or c.height <= 0:
            raise SceneError(f"{where}: camera resolution {c.width}x{c.height}; expected positive")
        if c.type == "perspective" and not (0.0 < c.fov < 180.0):
            raise SceneError(f"{where}: camera.fov is {c.fov}; expected 0 < fov < 180 degrees")
        if c.fov_axis not in FOV_AXES:
            raise SceneError(f"{where}: camera.fov_axis is {c.fov_axis!r}; expected one of {FOV_AXES}")
        it = self.integrator
        if it.type not in INTEGRATORS:
            raise SceneError(
                f"{where}: integrator.type is {it.type!r}; expected one of {tuple(INTEGRATORS)}"
            )
        if it.max_depth < 1:
            raise SceneError(f"{where}: integrator.max_depth is {it.max_depth}; expected >= 1")
        if self.spp <= 0:
            raise SceneError(f"{where}: spp is {self.spp}; expected a positive integer")
        return self


@dataclass(frozen=True)
class SceneFeatures:
    """What a scene needs; integrators compile only these branches."""

    material_types: tuple[str, ...]
    has_area_lights: bool
    has_point_lights: bool
    #: Any surface with only delta lobes (mirror, smooth conductor, smooth dielectric).
    has_specular: bool
    #: Any transmissive surface (smooth or rough dielectric).
    has_transmission: bool = False
