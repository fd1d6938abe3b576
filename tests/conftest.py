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


#: Modules by measured cost, heaviest first (CPU seconds of one full run; few tests each, mostly
#: compilation). ``--dist loadfile`` hands whole modules to the workers in collection order: the
#: heavy ones go first so that no worker starts a long module while the other runs out of work
#: (longest-processing-time-first). The rest keep their collection order.
HEAVY_MODULES = (
    "test_whitted.py",
    "test_radiosity.py",
    "test_sppm.py",
    "test_experiment.py",
    "test_adaptive.py",
    "test_accel.py",
    "test_accel_spatial.py",
    "test_raycast.py",
    "test_hbvh.py",
    "test_zbuffer.py",
    "test_photons_render.py",
    "test_mitsuba_materials.py",
    "test_checkpoint.py",
)


def pytest_configure(config):
    # xdist otherwise reorders modules by their number of tests, which puts the few-test, heavy
    # modules last (loadscope_reorder): keep the order pytest_collection_modifyitems sets.
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


@pytest.hookimpl(trylast=True)  # after pytest's own fixture-scope reordering
def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_MODULES)}
    order = {}
    for item in items:
        order.setdefault(item.path, (rank.get(item.path.name, len(rank)), len(order)))
    items.sort(key=lambda item: order[item.path])  # stable: tests keep their order in a module


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per core, at most 4 (every worker compiles its own programs and
    holds its own device buffers; more workers than that stop paying on this suite)."""
    return max(1, min(len(os.sched_getaffinity(0)), 4))
