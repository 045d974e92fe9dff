"""Self-describing files: every variable and coordinate of a sweep file and of a run file
carries CF ``units`` and ``long_name``, so that xarray labels a plot by itself."""

import warnings

import numpy as np
import pytest

from jaxsim import cli
from sweep_helpers import run  # noqa: E402

xr = pytest.importorskip("xarray")

STUDY = """
name = "labels"
trials_per_cell = 2
[params]
duration = 0.2
[grid]
tau = [0.05, 0.1]
L = [5, 10]
w_source = ["oracle", "differentiator"]
"""


def _check(ds):
    for name in list(ds.variables):
        attrs = ds[name].attrs
        assert attrs.get("units") and attrs.get("long_name"), name


@pytest.mark.slow
def test_every_variable_of_a_sweep_file_is_labelled(tmp_path):
    p = tmp_path / "labels.toml"
    p.write_text(STUDY)
    out = tmp_path / "labels.h5"
    assert run(p, "-o", out) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_dataset(out, engine="h5netcdf")
    _check(ds)
    assert ds.tau.attrs["units"] == "s" and ds.L.attrs["units"] == "1/s"
    assert ds.t_conv.attrs["units"] == "s" and ds.stable_fraction.attrs["units"] == "1"
    ds.close()


def test_a_run_file_opens_over_its_time_dimension(tmp_path):
    out = tmp_path / "run.h5"
    assert cli.main(["simulate", "--set", "duration=0.3", "-o", str(out)]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_dataset(out, engine="h5netcdf")
    assert set(ds.dims) == {"t"} and ds.x.dims == ("t",)
    np.testing.assert_allclose(ds.t.values[:3], [0.0, 0.01, 0.02], atol=1e-9)
    _check(ds)
    assert ds.theta.attrs["units"] == "rad"
    ds.close()
