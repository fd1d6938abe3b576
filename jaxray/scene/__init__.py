"""Scenes: the host-side description and its loaders (YAML, Mitsuba 3 XML, pbrt-v4, built-in scenes)."""

from .builtin import BUILTIN_SCENES as BUILTIN_SCENES
from .builtin import cornell_box as cornell_box
from .description import Camera as Camera
from .description import IntegratorSettings as IntegratorSettings
from .description import Material as Material
from .description import PointLight as PointLight
from .description import Scene as Scene
from .description import SceneFeatures as SceneFeatures
from .description import Shape as Shape
from .loading import load_scene as load_scene
from .mesh import MeshData as MeshData
from .mesh import load_mesh as load_mesh
from .mitsuba_xml import load_mitsuba_xml as load_mitsuba_xml
from .pbrt import load_pbrt as load_pbrt
from .yaml_format import parse_scene_dict as parse_scene_dict
