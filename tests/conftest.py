"""Suite-wide fixtures."""

import gc

import jax
import pytest

from jaxray.render import clear_compile_cache


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program after each test module. A single pytest process otherwise
    accumulates a thousand or more XLA:CPU executables (each holding its own JIT-ed code
    mappings); in one full run XLA then crashed (segfault) inside a later compile."""
    yield
    clear_compile_cache()
    jax.clear_caches()
    gc.collect()
