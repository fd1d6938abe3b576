"""Scenes: the host-side description and its loaders (YAML, Mitsuba 3 XML, built-in scenes)."""

from .builtin import BUILTIN_SCENES as BUILTIN_SCENES, cornell_box as cornell_box
from .description import (
    Camera as Camera,
    IntegratorSettings as IntegratorSettings,
    Material as Material,
    PointLight as PointLight,
    Scene as Scene,
    SceneFeatures as SceneFeatures,
    Shape as Shape,
)
from .loading import load_scene as load_scene
from .mesh import MeshData as MeshData, load_mesh as load_mesh
from .mitsuba_xml import load_mitsuba_xml as load_mitsuba_xml
from .yaml_format import parse_scene_dict as parse_scene_dict
