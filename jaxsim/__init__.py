"""jaxsim: a JAX-vectorised Monte-Carlo robustness analyser for the delayed-measurement
unicycle controller of Guechi, Lauber, Dambrine & Defoort (IET Control Theory & Applications
6(5):726–733, 2012).

The package has four wings and the API, imported one way (cli → api, analysis, bench →
engine → model):

- :mod:`jaxsim.model` — the paper's closed loop as pure JAX functions;
- :mod:`jaxsim.engine` — studies, blocks, local and Dask execution, the HDF5 store;
- :mod:`jaxsim.analysis` — theory, summaries, plots, the paper's figures;
- :mod:`jaxsim.api` — the Python API: :func:`sweep`, :func:`edge`, :func:`falsify`,
  :func:`simulate`, :func:`converge` (``docs/api.md``), what the command line runs;
- :mod:`jaxsim.cli` and :mod:`jaxsim.bench` — the command line and the benchmark;
- :func:`register` and :func:`components` — the registries of the loop's components
  (controllers, estimator forms, trajectories, noise, integrators, metrics:
  :mod:`jaxsim.model.registry`), where a module of one's own adds more.

Importing jaxsim changes nothing global. For one XLA CPU device per core (what the command
line does), call :func:`configure_cpu_devices` before JAX's first computation.
"""

from .engine.devices import configure_cpu_devices
from .errors import JaxsimError
from .version import __version__

# Params, Static, resolve and the API load on first use (PEP 562): `import jaxsim` then costs
# only the standard library, so the command line has its signal handling in place before
# NumPy and JAX are imported.
_LAZY = {"Params", "Static", "resolve"}
_API = {"sweep", "edge", "falsify", "simulate", "converge"}
_REGISTRY = {"register", "components"}


def __getattr__(name: str):
    if name in _LAZY:
        from .model import params

        return getattr(params, name)
    if name in _REGISTRY:
        from .model import params  # noqa: F401 (its parameters follow every registration)
        from .model import registry

        return getattr(registry, name)
    if name == "Spec":
        from .model.params import Spec

        return Spec
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'jaxsim' has no attribute {name!r}")


__all__ = ["JaxsimError", "Params", "Spec", "Static", "components", "configure_cpu_devices",
           "converge", "edge", "falsify", "register", "resolve", "simulate", "sweep",
           "__version__"]
