"""jaxsim: a JAX-vectorised Monte-Carlo robustness analyser for the delayed-measurement
unicycle controller of Guechi, Lauber, Dambrine & Defoort (IET Control Theory & Applications
6(5):726–733, 2012).

Importing jaxsim enables float64 in JAX (simulations choose their dtype explicitly) and, unless
XLA_FLAGS already says otherwise, asks XLA for one CPU device per core, so that a sweep keeps
every core busy. Both must happen before JAX initialises its backend.
"""

from __future__ import annotations

from . import devices as _devices

_devices.configure_default()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .errors import JaxsimError  # noqa: E402
from .params import Params, Static, resolve  # noqa: E402

__all__ = ["JaxsimError", "Params", "Static", "resolve", "__version__"]
