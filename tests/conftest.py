import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import jaxsim  # noqa: E402,F401  (sets the XLA device count before JAX initialises)


@pytest.fixture(scope="session")
def repo_root():
    from pathlib import Path

    return Path(__file__).resolve().parents[1]
