"""jaxray: a JAX research framework for physically based rendering."""

from ._devices import configure_host_devices as _configure_host_devices

_configure_host_devices()

__version__ = "0.1.0"
