"""The devices a batch is sharded over."""

from __future__ import annotations

import os
from collections.abc import Iterable

import jax


def use_host_devices(n: int | None = None) -> int:
    """Ask for one CPU device per core (or ``n``) before JAX starts its backends.

    Respects a host device count the user already chose (``XLA_FLAGS`` or
    ``jax_num_cpu_devices``), and does nothing once the backends are running (then the
    batch uses whatever devices there are). Returns the number of local devices JAX
    will have (or has).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    initialized = jax._src.xla_bridge.backends_are_initialized()  # noqa: SLF001
    chosen = "xla_force_host_platform_device_count" in flags or jax.config.jax_num_cpu_devices != -1
    if not initialized and (n is not None or not chosen):
        jax.config.update("jax_num_cpu_devices", int(n or os.cpu_count() or 1))
    return jax.local_device_count()


def check_devices(devices) -> tuple | None:
    """``devices`` as a tuple of JAX devices (``None``: all local devices), else
    ``ValueError`` naming the argument: an empty list would shard a batch over nothing."""
    if devices is None:
        return None
    if isinstance(devices, (str, bytes)) or not isinstance(devices, Iterable):
        raise ValueError(f"devices = {devices!r}: must be a sequence of JAX devices (jax.devices()) or None")
    devs = tuple(devices)
    if not devs:
        raise ValueError(f"devices = {devices!r}: must hold at least one JAX device (None: all local devices)")
    bad = next((d for d in devs if not isinstance(d, jax.Device)), None)
    if bad is not None:
        raise ValueError(f"devices: {bad!r} is not a JAX device (jax.devices() lists them)")
    return devs
