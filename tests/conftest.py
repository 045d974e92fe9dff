import atexit
import os
import shutil
import signal
import tempfile

import pytest
from hypothesis import settings

# CI runs the property tests derandomised (the same examples every run, so that a green run
# means the code and not the draw); local runs keep drawing new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("local", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "local")

os.environ.setdefault("MPLBACKEND", "Agg")

# A suite started as a background job (`pytest … &`, `nohup`) inherits SIGINT ignored, and so
# would every command it starts: jaxsim leaves an inherited SIG_IGN alone (cli/guard.py), so
# the Ctrl-C tests would see no Ctrl-C. With a Python handler here, the tests' commands start
# with the default disposition (an exec resets a handler, not an SIG_IGN).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
# Compiled programs go to a cache of this session's own (workers and subprocesses inherit it),
# not the user's: a test run neither reads nor leaves entries in ~/.cache/jaxsim.
_CACHE = tempfile.mkdtemp(prefix="jaxsim-test-cache-")
atexit.register(shutil.rmtree, _CACHE, True)
os.environ["JAXSIM_CACHE_DIR"] = _CACHE

import jaxsim  # noqa: E402

# One XLA CPU device per core, as the command line asks, before any test starts JAX.
jaxsim.configure_cpu_devices()

import jax  # noqa: E402

# The engine runs every block inside jax.enable_x64(True); tests that call the model's
# functions directly get the same numerics by opting in for the whole session.
# (tests/test_package.py checks, in fresh processes, that importing jaxsim changes nothing
# and that float64 studies run without this switch.)
jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="session")
def repo_root():
    from pathlib import Path

    return Path(__file__).resolve().parents[1]


EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture
def registries_restored():
    """What a test registers (and the example modules it imports) is gone after it: the
    tables, the parameters and the docs page the other test files see are the built-ins'.
    Used by the test files that register components (``pytestmark``)."""
    import sys

    from jaxsim.model import params as P, registry

    tables = {k: dict(t._entries) for k, t in registry._TABLES.items()}
    specs, extra, gain = dict(P.SPECS), dict(P.EXTRA_KEYS), dict(P.FORM_GAIN)
    modules = set(sys.modules)
    yield
    for k, t in registry._TABLES.items():
        t._entries.clear()
        t._entries.update(tables[k])
    for now, then in ((P.SPECS, specs), (P.EXTRA_KEYS, extra), (P.FORM_GAIN, gain)):
        now.clear()
        now.update(then)
    for m in set(sys.modules) - modules:
        if m.startswith("jaxsim_examples"):
            del sys.modules[m]


@pytest.fixture
def examples_on_path(monkeypatch):
    """examples/ importable here and in every worker process a sweep starts."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(EXAMPLES), *filter(None, [os.environ.get("PYTHONPATH")])]))


def pytest_collection_modifyitems(config, items):
    """A bench-tier test is slow too: the working tier, -m "not slow", leaves both out."""
    for item in items:
        if item.get_closest_marker("bench") is not None:
            item.add_marker(pytest.mark.slow)
