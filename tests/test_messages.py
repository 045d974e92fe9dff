"""Messages that name what is wrong, and where it came from (issue 30, item 3)."""

from pathlib import Path

import pytest


from jaxsim import cli
from sweep_helpers import run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STUDY = """
name = "tiny"
seed = 7
trials_per_cell = 2
[params]
duration = 0.3
[grid]
tau = [0.05, 0.1]
"""


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_set_on_a_swept_axis_is_blamed_on_set(tmp_path, capsys):
    assert cli.main(["sweep", str(ROOT / "studies/default.toml"), "--set", "tau=0.1",
                     "-o", str(tmp_path / "x.h5")]) == 2
    assert _err(capsys).startswith("jaxsim sweep: error: --set: tau=0.1 sets tau, which ")
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.slow
def test_a_refused_resume_names_the_parameter_and_both_values(tmp_path, capsys):
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY)
    out = tmp_path / "x.h5"
    assert run(study, "-o", out, "--set", "duration=0.2") == 0
    capsys.readouterr()
    assert run(study, "-o", out, "--resume") == 2
    line = _err(capsys)
    assert "made with --set duration=0.2" in line
    assert "duration: the file has 0.2, this run 0.3" in line


def test_a_search_table_in_a_sweep_says_to_use_falsify(capsys):
    study = ROOT / "studies/falsify_tau.toml"
    assert cli.main(["sweep", str(study), "-o", "/nonexistent/x.h5"]) == 2
    line = _err(capsys)
    assert "[search] table makes a falsify study; run it with jaxsim falsify" in line


def test_plot_of_a_falsify_file_says_what_it_is_and_what_plot_draws(tmp_path, capsys):
    assert cli.main(["plot", str(ROOT / "results/falsify_tau.h5"),
                     "-o", str(tmp_path / "f.png")]) == 2
    line = _err(capsys)
    assert "a jaxsim falsify file" in line and "plot draws sweep, edge and run files" in line
    assert "not a jaxsim" not in line


def test_bare_jaxsim_points_to_help(capsys):
    assert cli.main([]) == 2
    assert "jaxsim --help lists the commands" in _err(capsys)


def test_an_unknown_option_is_refused_by_its_command(capsys):
    assert cli.main(["sweep", "studies/default.toml", "--bogus"]) == 2
    line = _err(capsys)
    assert line.startswith("jaxsim sweep: error: unrecognized arguments: --bogus")
    assert "jaxsim sweep --help" in line


def test_the_help_describes_jaxsim_in_whole_sentences(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    text = " ".join(out.split())
    assert "``" not in out and "Monte-Carlo robustness analysis" in text
    assert "docs/failures.md)." in text
