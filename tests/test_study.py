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
