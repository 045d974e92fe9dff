import atexit
import os
import shutil
import tempfile

import pytest
from hypothesis import settings

# CI runs the property tests derandomised (the same examples every run, so that a green run
# means the code and not the draw); local runs keep drawing new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("local", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "local")

os.environ.setdefault("MPLBACKEND", "Agg")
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
