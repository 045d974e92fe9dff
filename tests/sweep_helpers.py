"""Helpers shared by the sweep tests: read a result file, compare two, run the sweep CLI."""

import h5py
import numpy as np

from jaxsim import cli


def datasets(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f}


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def run(*args):
    return cli.main(["sweep", *map(str, args), "--quiet"])
