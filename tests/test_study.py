"""Study files: every bad input is refused with the file, the key and what is allowed."""

import numpy as np
import pytest

from jaxsim import JaxsimError, cli
from jaxsim.engine import study

GOOD = {"name": "s", "seed": 1, "trials_per_cell": 4, "params": {"duration": 2.0},
        "grid": {"tau": {"start": 0.02, "stop": 0.1, "num": 5}, "L": [2, 5]}}


def test_good_study_and_ranges():
    s = study.from_dict(GOOD)
    np.testing.assert_allclose(s.grid["tau"], np.linspace(0.02, 0.1, 5))
    assert s.shape == (5, 2) and s.n_trials == 40
    s = study.from_dict({**GOOD, "grid": {"G": {"start": 1e-3, "stop": 1e-1, "num": 3,
                                                 "log": True}}})
    np.testing.assert_allclose(s.grid["G"], [1e-3, 1e-2, 1e-1])


@pytest.mark.parametrize("change, fragment", [
    ({"nmae": "x"}, "unknown key 'nmae'; did you mean 'name'?"),
    ({"trials_per_cell": 0}, "trials_per_cell=0 must be an integer in [1,"),
    ({"trials_per_cell": 2.5}, "trials_per_cell=2.5 must be an integer"),
    ({"seed": -1}, "seed=-1 must be an integer"),
    ({"grid": {"tua": [0.1]}}, "unknown parameter 'tua'; did you mean 'tau'?"),
    ({"grid": {"tau": []}}, "the axis is empty"),
    ({"grid": {"tau": [0.1, float("nan")]}}, "is not finite"),
    ({"grid": {"tau": [0.1, float("inf")]}}, "is not finite"),
    ({"grid": {"tau": [0.1, "a"]}}, "is not a number"),
    ({"grid": {"tau": [-0.1]}}, "tau=-0.1 is out of range"),
    ({"grid": {"tau": {"start": 0, "stop": 1}}}, "missing num"),
    ({"grid": {"tau": {"start": 0, "stop": 1, "num": 3, "step": 1}}}, "unknown key 'step'"),
    ({"grid": {"G": {"start": 0, "stop": 1, "num": 3, "log": True}}}, "log range needs"),
    ({"grid": {"tau": 0.1}}, "must be a list of values or a table"),
    ({"grid": {"duration": [1.0, 2.0]}, "params": {"duration": 2.0}},
     "'duration' is both in [params] and [grid]"),
    ({"grid": {"L": [1, 2], "L1": [3]}}, "overlap"),
    ({"grid": {"L1": [1, 2]}, "params": {"L": 3}}, "'L1' is both in [params] and [grid]"),
    ({"grid": {"tau_hat0": [0.1, 0.2]}}, "tau_hat0=0.2 is above tau_max=0.15"),
    ({"grid": {"tau_max": [0.02, 0.2]}}, "tau_hat0=0.04 is above tau_max=0.02"),
    ({"params": {"dt": 0}}, "dt=0 is out of range"),
    ({"params": "x"}, "[params] must be a table"),
    ({"grid": {"tau": [0.1, 0.1]}}, "repeats a value"),
    ({"grid": {"trajectory": ["bezier", "square"]}}, "one of 'bezier', 'eight', 'circle'"),
])
def test_bad_studies(change, fragment):
    doc = {**GOOD, **change}
    with pytest.raises(JaxsimError) as e:
        study.from_dict(doc, source="bad.toml")
    assert fragment in str(e.value) and "bad.toml" in str(e.value)


def test_cli_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "o.h5"
    cases = [tmp_path / "missing.toml", tmp_path / "notoml.toml"]
    cases[1].write_text("this is = = not toml")
    for case in cases:
        assert cli.main(["sweep", str(case), "-o", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and str(case) in err and "Traceback" not in err
    assert not out.exists()


def test_range_values_are_the_decimals_the_range_names():
    """Issue 30: linspace's 0.09999999999999999 for 0.1 made ``.sel(tau=0.1)`` a KeyError."""
    s = study.from_dict({**GOOD, "grid": {"tau": {"start": 0.02, "stop": 0.3, "num": 29}}})
    assert s.grid["tau"].tolist() == [round(0.02 + 0.01 * k, 2) for k in range(29)]
    assert 0.1 in s.grid["tau"].tolist() and 0.04 in s.grid["tau"].tolist()
    log = study.from_dict({**GOOD, "grid": {"G": {"start": 1e-3, "stop": 1.0, "num": 7,
                                                   "log": True}}})
    assert log.grid["G"][::2].tolist() == [0.001, 0.01, 0.1, 1.0]
    np.testing.assert_allclose(log.grid["G"], np.geomspace(1e-3, 1.0, 7), rtol=1e-15)
    sym = study.range_values(-0.3, 0.3, 7)
    assert sym.tolist() == [-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3]


def test_a_swept_range_is_stored_and_run_as_the_values_it_names(tmp_path):
    """The file's coordinate holds 0.04, not 0.039999999999999994, and the trials ran with
    the stored values: the file is the one of the same study with the values listed."""
    xr = pytest.importorskip("xarray")
    from sweep_helpers import datasets, run
    body = ('name = "r"\nseed = 0\ntrials_per_cell = 1\n[params]\nduration = 0.3\n'
            '[grid]\ntau = {}\n')
    (tmp_path / "range.toml").write_text(body.format("{ start = 0.02, stop = 0.1, num = 5 }"))
    (tmp_path / "list.toml").write_text(body.format("[0.02, 0.04, 0.06, 0.08, 0.1]"))
    for name in ("range", "list"):
        assert run(tmp_path / f"{name}.toml", "-o", tmp_path / f"{name}.h5") == 0
    with xr.open_dataset(tmp_path / "range.h5", engine="h5netcdf") as ds:
        assert ds.tau.values.tolist() == [0.02, 0.04, 0.06, 0.08, 0.1]
        ds.stable_fraction.sel(tau=0.1)
        ds.stable_fraction.sel(tau=0.04)
    a, b = datasets(tmp_path / "range.h5"), datasets(tmp_path / "list.h5")
    for k in a:
        if k in b and a[k].dtype.kind in "fiub":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
