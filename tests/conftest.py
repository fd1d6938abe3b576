"""Suite-wide fixtures and the worker count of pytest-xdist."""

import gc
import os

# Each xdist worker is its own JAX process: on a GPU they must not each preallocate most of
# its memory.
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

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


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per core, at most 4 (every worker compiles its own programs and
    holds its own device buffers; more workers than that stop paying on this suite)."""
    return max(1, min(len(os.sched_getaffinity(0)), 4))
