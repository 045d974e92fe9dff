"""Where outputs go (issue 30, item 4): names that say what they are, directories made as
documented, default outputs that git ignores."""

import subprocess
from pathlib import Path

import pytest

from jaxsim import cli
from jaxsim.analysis import plots

ROOT = Path(__file__).resolve().parents[1]
STUDY = ('name = "tiny"\nseed = 7\ntrials_per_cell = 1\n[params]\nduration = 0.2\n'
         '[grid]\ntau = [0.05, 0.1]\n')


@pytest.mark.parametrize("command", ["sweep", "edge", "falsify", "simulate"])
@pytest.mark.parametrize("name", ["m.png", "m.PDF", "m.json"])
def test_an_hdf5_output_named_as_another_format_is_refused(tmp_path, capsys, command, name):
    study = {"sweep": ROOT / "studies/default.toml", "edge": ROOT / "studies/edge_tau_L.toml",
             "falsify": ROOT / "studies/falsify_tau.toml"}.get(command)
    argv = [command] + ([str(study)] if study else []) + ["-o", str(tmp_path / name)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "name for an HDF5 file" in err[0] and ".h5" in err[0], err
    assert not (tmp_path / name).exists()


def test_missing_directories_of_an_output_are_created_as_documented(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    out = tmp_path / "nodir" / "sub" / "x.h5"
    assert cli.main(["sweep", str(study), "-o", str(out), "--quiet"]) == 0
    assert out.is_file()
    assert "creates missing directories" in (ROOT / "docs/files.md").read_text()


def test_the_default_outputs_of_simulate_and_its_plot_are_ignored_by_git():
    run = Path("results/simulate.h5")
    for path in (run, plots.default_output(run, "stable_fraction")):
        r = subprocess.run(["git", "check-ignore", "-q", str(path)], cwd=ROOT)
        assert r.returncode == 0, f"{path} is not in .gitignore"
