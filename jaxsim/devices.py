"""CPU devices: one XLA host device per core, set before JAX initialises its backend."""

from __future__ import annotations

import os
import re

_FLAG = "--xla_force_host_platform_device_count"


def configure_default(n: int | None = None) -> None:
    """Ask for ``n`` (default: the number of usable cores) CPU devices unless XLA_FLAGS
    already sets a count. Has no effect once the backend is initialised."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG in flags and n is None:
        return
    if n is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    flags = re.sub(_FLAG + r"=\d+", "", flags).strip()
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={max(int(n or 1), 1)}".strip()


def local(n: int | None = None):
    """The first ``n`` local devices (all by default)."""
    import jax

    from .errors import JaxsimError

    devs = jax.local_devices()
    if n is None:
        return devs
    if not 1 <= n <= len(devs):
        raise JaxsimError(f"--devices {n}: this machine has {len(devs)} device(s); "
                          f"choose 1 to {len(devs)}")
    return devs[:n]
