"""jaxray: a JAX research framework for physically based rendering."""

from ._devices import configure_host_devices as _configure_host_devices

_configure_host_devices()

from . import io as io, metrics as metrics  # noqa: E402
from ._errors import ConfigError as ConfigError, JaxrayError as JaxrayError, SceneError as SceneError  # noqa: E402
from .accel import build_accel as build_accel, intersect as intersect, occluded as occluded  # noqa: E402
from .render import RenderResult as RenderResult, render as render  # noqa: E402
from .scene import Scene as Scene, load_scene as load_scene  # noqa: E402

__version__ = "0.1.0"
