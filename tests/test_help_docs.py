"""Help and docs that say what the program does (issue 30, item 8)."""

import re
from pathlib import Path


from jaxsim import cli
from jaxsim.analysis import paper
from jaxsim.engine import layout
from jaxsim.model import params

ROOT = Path(__file__).resolve().parents[1]


def _help(capsys, *argv):
    assert cli.main([*argv, "--help"]) == 0
    return " ".join(capsys.readouterr().out.split())


def test_edge_help_describes_its_study_and_converge_help_its_default(capsys):
    assert "study study file (TOML) with an [edge] table" in _help(capsys, "edge")
    assert "to rerun (default 8)" in _help(capsys, "converge")


def test_every_option_of_a_command_is_in_its_readme_row():
    readme = (ROOT / "README.md").read_text()
    parser = cli.build_parser()
    for name, sub in parser.commands.items():
        row = next(ln for ln in readme.splitlines() if ln.startswith(f"| `jaxsim {name}"))
        for action in sub._actions:
            names = [o for o in action.option_strings if o not in ("-h", "--help")]
            if names:
                assert any(o in row for o in names), f"README's {name} row lacks {names[-1]}"


def test_falsify_says_the_file_it_writes(tmp_path, capsys):
    from test_falsify import STUDY
    study = tmp_path / "fz.toml"
    study.write_text(STUDY)
    out = tmp_path / "fz.h5"
    assert cli.main(["falsify", str(study), "-o", str(out)]) == 0
    assert f"writing {out}" in capsys.readouterr().err


def test_doc_examples_do_not_refuse_a_committed_result():
    """A documented `jaxsim sweep|edge|falsify` of a shipped study without -o writes
    its results/ file, which is committed: without --overwrite it exits 2 on a fresh clone."""
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for line in page.read_text().splitlines():
            m = re.match(r"\s*jaxsim (sweep|edge|falsify) studies/(\w+)\.toml(.*)", line)
            if m and " -o " not in m.group(3) and (ROOT / f"results/{m.group(2)}.h5").exists():
                assert "--overwrite" in m.group(3) or "--resume" in m.group(3), \
                    f"{page.name}: {line.strip()}"


def test_the_reproduce_table_keeps_its_columns_with_combining_characters():
    r = params.resolve({})
    outcome = {"t_tau": 0.45, "rms_error": 0.00168, "t_conv": 1.0, "final_tau_hat": 0.1,
               "stable": True}
    lines = paper.report(outcome, r).splitlines()[1:7]  # the header and rows whose value fits
    # the measured column is right-aligned: it ends in the same terminal column on every row
    widths = {paper.columns(ln.rsplit("   ", 1)[0]) for ln in lines}
    assert len(widths) == 1, lines


def test_the_long_name_of_L_says_it_sets_all_three_gains():
    unit, name = layout.meta("L")
    assert unit == "1/s" and all(m in name for m in ("L1", "L2", "L3"))
