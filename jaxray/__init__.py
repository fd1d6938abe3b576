"""jaxray: a JAX research framework for physically based rendering."""

from ._devices import configure_host_devices as _configure_host_devices

_configure_host_devices()

from . import io as io
from . import metrics as metrics
from ._errors import ConfigError as ConfigError
from ._errors import JaxrayError as JaxrayError
from ._errors import SceneError as SceneError
from .accel import build_accel as build_accel
from .accel import intersect as intersect
from .accel import occluded as occluded
from .render import RenderResult as RenderResult
from .render import render as render
from .scene import Scene as Scene
from .scene import load_scene as load_scene

__version__ = "0.1.0"
