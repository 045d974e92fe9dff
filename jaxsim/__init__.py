"""jaxsim: a JAX-vectorised Monte-Carlo robustness analyser for the delayed-measurement
unicycle controller of Guechi, Lauber, Dambrine & Defoort (IET Control Theory & Applications
6(5):726–733, 2012).

The package has four wings, imported one way (cli and bench → analysis, engine → model):

- :mod:`jaxsim.model` — the paper's closed loop as pure JAX functions;
- :mod:`jaxsim.engine` — studies, blocks, local and Dask execution, the HDF5 store;
- :mod:`jaxsim.analysis` — theory, summaries, plots, the paper's figures;
- :mod:`jaxsim.cli` and :mod:`jaxsim.bench` — the command line and the benchmark.

Importing jaxsim changes nothing global. For one XLA CPU device per core (what the command
line does), call :func:`configure_cpu_devices` before JAX's first computation.
"""

from .engine.devices import configure_cpu_devices
from .errors import JaxsimError
from .model.params import Params, Static, resolve
from .version import __version__

__all__ = ["JaxsimError", "Params", "Static", "configure_cpu_devices", "resolve",
           "__version__"]
