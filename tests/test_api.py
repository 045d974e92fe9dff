"""The Python API (docs/api.md): the command line's results, bit for bit; no signal handler,
no exit, no output; errors in the API's words."""

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

import jaxsim
from jaxsim import api, cli

xr = pytest.importorskip("xarray")

TINY = {"name": "tiny", "seed": 3, "trials_per_cell": 5, "params": {"duration": 0.5},
        "grid": {"tau": [0.05, 0.1, 0.2], "L": [5, 10]}}

# what may differ between two files of the same study: where the study came from, and when
# the file was made
SOURCE = {"study_source", "created"}


def assert_same_dataset(a, b):
    assert set(a.data_vars) == set(b.data_vars)
    assert set(a.coords) == set(b.coords)
    for k in [*a.data_vars, *a.coords]:
        assert a[k].dims == b[k].dims, k
        np.testing.assert_array_equal(a[k].values, b[k].values, err_msg=k)
        assert a[k].values.dtype == b[k].values.dtype, k
    keys = set(a.attrs) | set(b.attrs)
    for k in keys - SOURCE:
        np.testing.assert_array_equal(a.attrs.get(k), b.attrs.get(k), err_msg=k)


@pytest.fixture
def no_signal_handlers(monkeypatch):
    """Fails the test if anything sets a handler of SIGINT or SIGTERM."""
    calls = []
    real = signal.signal

    def spy(signum, handler):
        calls.append(signum)
        return real(signum, handler)

    monkeypatch.setattr(signal, "signal", spy)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    yield calls
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    assert not [s for s in calls if s in (signal.SIGINT, signal.SIGTERM)], calls


@pytest.mark.bench  # about 40 s on 2 shared cores: the 1680 trials twice; the tiny study below
def test_sweep_of_the_default_study_is_the_command_lines(tmp_path, capsys,
                                                          no_signal_handlers):
    out = tmp_path / "cli.h5"
    assert cli.main(["sweep", "studies/default.toml", "--set", "duration=0.5", "-o", str(out),
                     "--quiet"]) == 0
    capsys.readouterr()
    no_signal_handlers.clear()  # the command line in-process takes them; the API must not
    ds = jaxsim.sweep("studies/default.toml", overrides={"duration": 0.5})
    assert capsys.readouterr() == ("", "")  # nothing printed unless asked
    assert isinstance(ds, xr.Dataset) and ds.sizes["tau"] == 15 and ds.sizes["L"] == 7
    with xr.open_dataset(out, engine="h5netcdf") as ref:
        assert_same_dataset(ds, ref.load())
    assert ds.attrs["study_overrides"] == "duration=0.5"


def test_a_dict_study_is_the_study_file_it_stands_for(tmp_path):
    """A dict gives the file its TOML text would: the same maps, the same stored study."""
    path = tmp_path / "tiny.toml"
    path.write_text(api.to_toml(TINY))
    a = jaxsim.sweep(TINY, workers=0)
    b = jaxsim.sweep(path, out=tmp_path / "tiny.h5", workers=0)
    assert_same_dataset(a, b)
    assert (tmp_path / "tiny.h5").exists()
    assert a.attrs["study_text"] == path.read_text()


def test_an_existing_out_is_refused_in_the_apis_words_and_resumed(tmp_path):
    out = tmp_path / "t.h5"
    first = jaxsim.sweep(TINY, out=out, workers=0)
    with pytest.raises(jaxsim.JaxsimError, match="resume=True .* overwrite=True"):
        jaxsim.sweep(TINY, out=out)
    assert_same_dataset(jaxsim.sweep(TINY, out=out, resume=True), first)
    assert_same_dataset(jaxsim.sweep(TINY, out=out, overwrite=True), first)


@pytest.mark.slow
def test_simulate_returns_the_time_series_over_t(no_signal_handlers, capsys):
    ds = jaxsim.simulate({"duration": 1})
    assert capsys.readouterr() == ("", "")
    assert ds["x"].dims == ("t",) and ds.sizes["t"] == 100
    assert ds.attrs["duration"] == 1.0 and "metric_stable" in ds.attrs
    np.testing.assert_allclose(ds["t"].values[:3], [0.0, 0.01, 0.02])


def test_simulate_is_the_command_lines_run_file(tmp_path, capsys):
    out = tmp_path / "run.h5"
    assert cli.main(["simulate", "--set", "duration=0.5", "--set", "tau=0.08", "-o",
                     str(out)]) == 0
    capsys.readouterr()
    with xr.open_dataset(out, engine="h5netcdf") as ref:
        assert_same_dataset(jaxsim.simulate({"duration": 0.5, "tau": 0.08}), ref.load())


@pytest.mark.parametrize("call", [
    lambda: jaxsim.simulate({"duration": -1}),
    lambda: jaxsim.sweep(TINY, overrides={"duration": -1}),
    lambda: jaxsim.converge(TINY, overrides={"duration": -1}),
])
def test_a_bad_override_names_the_key_and_the_value(call, no_signal_handlers):
    with pytest.raises(jaxsim.JaxsimError) as e:
        call()
    msg = str(e.value)
    assert msg.startswith("overrides:") and "duration=-1" in msg and "--" not in msg, msg


def test_bad_arguments_are_errors_in_the_apis_words():
    with pytest.raises(jaxsim.JaxsimError, match=r"^overrides: unknown parameter 'no_such_key'"):
        jaxsim.simulate({"no_such_key": 1})
    with pytest.raises(jaxsim.JaxsimError, match=r"^every=0: must be"):
        jaxsim.simulate({"duration": 0.1}, every=0)
    with pytest.raises(jaxsim.JaxsimError, match=r"^every=5000: more than the run's"):
        jaxsim.simulate({"duration": 0.1}, every=5000)
    with pytest.raises(jaxsim.JaxsimError, match=r"^workers=-1: must be"):
        jaxsim.sweep(TINY, workers=-1)
    with pytest.raises(jaxsim.JaxsimError, match=r"^study=42"):
        jaxsim.sweep(42)
    with pytest.raises(jaxsim.JaxsimError, match=r"^<study>: unknown key 'nmae'"):
        jaxsim.sweep({"nmae": "x", "params": {}})


@pytest.mark.slow
def test_converge_returns_the_report(no_signal_handlers, capsys):
    report = jaxsim.converge(TINY, cells=2)
    assert capsys.readouterr() == ("", "")
    assert report["study"] == "tiny" and len(report["cells"]) == 2
    assert isinstance(report["fine_enough"], bool) and report["verdict"]


def test_edge_returns_the_edge_file(tmp_path, capsys):
    s = {"name": "e", "seed": 0, "trials_per_cell": 4, "params": {"duration": 1.0},
         "grid": {"tau": [0.1]},
         "edge": {"along": "L", "lo": 1.0, "hi": 30.0, "rtol": 0.1}}
    out = tmp_path / "e.h5"
    path = tmp_path / "e.toml"
    path.write_text(api.to_toml(s))
    assert cli.main(["edge", str(path), "-o", str(out), "--quiet"]) == 0
    ds = jaxsim.edge(s)
    assert capsys.readouterr().out == ""
    with xr.open_dataset(out, engine="h5netcdf") as ref:
        assert_same_dataset(ds, ref.load())


FALSIFY = {"name": "fz", "seed": 3,
           "params": {"duration": 1.0, "dt": 0.01, "tau_known": 1},
           "search": {"maximize": "peak_heading_estimation_error", "optimizer": "random",
                      "budget": 48, "population": 16, "threshold": 0.01,
                      "noise": "adversarial", "noise_segments": 5,
                      "bounds": {"tau": [0.02, 0.12]}}}


@pytest.mark.slow
def test_falsify_of_a_dict_is_the_command_lines_and_its_case_replays(tmp_path, capsys,
                                                                      no_signal_handlers):
    path = tmp_path / "fz.toml"
    path.write_text(api.to_toml(FALSIFY))
    ds = jaxsim.falsify(FALSIFY, out=tmp_path / "api.h5")
    assert capsys.readouterr() == ("", "")
    assert not no_signal_handlers  # the API's call took no signal
    assert cli.main(["falsify", str(path), "-o", str(tmp_path / "cli.h5"), "--quiet"]) == 0
    with xr.open_dataset(tmp_path / "cli.h5", engine="h5netcdf") as ref:
        assert_same_dataset(ds, ref.load())
    # the dict's file holds its study as TOML: its case replays from the file alone
    assert cli.main(["simulate", "--case", f"{tmp_path / 'api.h5'}:0", "-o",
                     str(tmp_path / "case.h5")]) == 0
    assert "equal to the stored objective" in capsys.readouterr().out
    no_signal_handlers.clear()  # the command line in-process takes them; the API did not


def test_importing_the_api_loads_neither_jax_nor_xarray():
    """A sweep's parent never imports JAX on the worker path, through the API as through
    the command line; xarray comes with the first Dataset."""
    code = ("import json, sys, jaxsim, jaxsim.api\n"
            "print(json.dumps(sorted(m for m in ('jax', 'xarray') if m in sys.modules)))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, check=True)
    assert json.loads(p.stdout) == []
