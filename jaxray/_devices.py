"""Host-device setup. XLA's CPU backend runs one while-loop program per device, so jaxray exposes
every core as a host device (``--xla_force_host_platform_device_count``) and shards ray batches over
them. This must run before JAX initialises its CPU backend, so ``jaxray/__init__`` calls it first.

``JAXRAY_HOST_DEVICES=N`` picks the count (``1`` turns sharding off); an ``XLA_FLAGS`` that already
sets the count wins.
"""

import os

_FLAG = "--xla_force_host_platform_device_count"


def configure_host_devices() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG in flags:
        return
    requested = os.environ.get("JAXRAY_HOST_DEVICES", "")
    count = int(requested) if requested.strip() else (os.cpu_count() or 1)
    if count > 1:
        os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={count}".strip()
