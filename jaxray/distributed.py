"""Several processes, one render: ``jax.distributed`` (multi-controller JAX).

Every process runs the same program (same scene, same seed, same calls); ``jax.devices()`` then
lists the devices of all processes and jaxray's sharded passes (``_sharding.map_batch``) split
their samples over all of them. Each process gets the whole image back; only the main process
(:func:`is_main_process`) should write files, which ``jaxray render`` does by itself.

Launch, e.g. two machines (or two processes on one) with one GPU each::

    # on every process, with its own PROCESS_ID in 0..N-1
    JAXRAY_COORDINATOR=host0:12355 JAXRAY_NUM_PROCESSES=2 JAXRAY_PROCESS_ID=$PROCESS_ID \\
        jaxray render cornell-box --out runs/demo --spp 1024

On a cluster whose launcher JAX recognises (SLURM, Open MPI, Kubernetes), ``JAXRAY_DISTRIBUTED=1``
alone is enough: ``jax.distributed.initialize()`` reads the job's environment. On CPU the
processes exchange data through gloo collectives (JAX's default). Integrators with their own pass program
(``render_pass``: SPPM, photon mapping, radiosity...) run in one process only.
"""

from __future__ import annotations

import itertools
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ._errors import ConfigError

_ENV = ("JAXRAY_COORDINATOR", "JAXRAY_NUM_PROCESSES", "JAXRAY_PROCESS_ID")
_BARRIERS = itertools.count()


def initialize(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> None:
    """``jax.distributed.initialize`` for jaxray: call it first in every process, before any other
    JAX call. Arguments left out are taken from the launcher's environment (see module doc)."""
    if jax.distributed.is_initialized():
        return
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=num_processes,
        process_id=process_id,
    )


def initialize_from_env() -> bool:
    """Initialise when ``JAXRAY_DISTRIBUTED=1`` or ``JAXRAY_COORDINATOR`` etc. are set (the CLI
    calls this first); returns whether it did."""
    coordinator, n, pid = (os.environ.get(k) for k in _ENV)
    if coordinator or n or pid:
        missing = [k for k, v in zip(_ENV, (coordinator, n, pid), strict=True) if not v]
        if missing:
            raise ConfigError(
                f"multi-process run: {', '.join(missing)} not set; expected all of {', '.join(_ENV)}"
            )
        initialize(coordinator, int(n), int(pid))
        return True
    if os.environ.get("JAXRAY_DISTRIBUTED", "") not in ("", "0"):
        initialize()
        return True
    return False


def is_multiprocess() -> bool:
    return jax.process_count() > 1


def is_main_process() -> bool:
    return jax.process_index() == 0


def barrier(name: str, timeout_s: float = 3600.0) -> None:
    """Wait until every process reaches ``barrier(name)`` (a no-op in a single process). Called
    between compiling and running a pass program: processes compile at different speeds, and the
    CPU collectives give up after 30 s of waiting for a peer."""
    if is_multiprocess():
        from jax._src import distributed as _state  # the client has no public accessor

        # every process makes the same calls in the same order, so the n-th barrier matches
        _state.global_state.client.wait_at_barrier(f"{name}-{next(_BARRIERS)}", int(timeout_s * 1000))


def replicate(tree):
    """Every array leaf of ``tree`` as a global array replicated on all devices of all processes
    (each process passes the same values); the identity in a single process."""
    if not is_multiprocess():
        return tree
    sharding = NamedSharding(Mesh(np.array(jax.devices()), ("all",)), P())

    def put(x):
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            data = replicate(jax.random.key_data(x))
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
        if isinstance(x, (jax.Array, np.ndarray, np.generic)):
            return jax.device_put(np.asarray(x), sharding)
        return x

    return jax.tree.map(put, tree)


def replicated_output(x):
    """Inside a jitted program: ``x`` replicated on every device (so every process can read it);
    the identity in a single process."""
    if not is_multiprocess():
        return x
    sharding = NamedSharding(Mesh(np.array(jax.devices()), ("all",)), P())
    return jax.lax.with_sharding_constraint(x, sharding)
