"""Run files say what ran (issue 30, item 5): the figure's title names the integrator, τ̂(0)
and a replayed case's adversarial noise; ``info`` shows the parameters and the case file;
every file records when it was created."""

import json
import re
from pathlib import Path

import pytest


from jaxsim import cli
from jaxsim.analysis import paper, plots, summary
from jaxsim.cli import jsonout

ROOT = Path(__file__).resolve().parents[1]


def _simulate(capsys, *argv):
    assert cli.main(["simulate", *map(str, argv)]) == 0
    capsys.readouterr()


def _info_json(capsys, path):
    assert cli.main(["info", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert jsonout.problems(doc) == []
    return doc


@pytest.mark.slow
def test_the_run_title_names_the_integrator_and_tau_hat0(tmp_path, capsys):
    out = tmp_path / "heun.h5"
    _simulate(capsys, "--set", "integrator=heun", "--set", "duration=0.3", "-o", out)
    title = paper.run_title(plots.load_run(out)[1])
    assert "integrator = heun" in title and "tau_hat0 = 0.04 s" in title
    doc = _info_json(capsys, out)
    assert doc["changed"] == {"integrator": "heun", "duration": 0.3} and doc["case"] is None
    assert cli.main(["info", str(out)]) == 0
    assert "parameters other than the defaults: integrator=heun, duration=0.3" in \
        capsys.readouterr().out


@pytest.mark.slow
def test_a_replayed_case_is_titled_with_its_adversarial_noise_and_named_by_info(tmp_path,
                                                                                capsys):
    case = ROOT / "results/falsify_tau.h5"
    out = tmp_path / "case.h5"
    _simulate(capsys, "--case", case, "-o", out)
    title = paper.run_title(plots.load_run(out)[1])
    assert "adversarial noise" in title and "noise_std" not in title
    assert f"case 0 of {case}" in title and "tau_hat0 = " in title
    doc = _info_json(capsys, out)
    assert doc["case"]["file"] == str(case) and doc["case"]["noise"] == "adversarial"
    assert "tau" in doc["changed"] and "tau_hat0" in doc["changed"]
    assert "replayed case 0 of" in summary.info(out)


@pytest.mark.slow
def test_every_file_records_when_it_was_created(tmp_path, capsys, monkeypatch):
    out = tmp_path / "now.h5"
    _simulate(capsys, "--set", "duration=0.1", "-o", out)
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", _info_json(capsys, out)["created"])
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    study = tmp_path / "s.toml"
    study.write_text('trials_per_cell = 1\n[params]\nduration = 0.1\n')
    assert cli.main(["sweep", str(study), "-o", str(tmp_path / "s.h5"), "--quiet"]) == 0
    assert _info_json(capsys, tmp_path / "s.h5")["created"] == "2023-11-14T22:13:20Z"
