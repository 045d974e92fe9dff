"""The docs stand alone and stay current: a short README that links to docs/, a generated
parameter page that is never stale, links that resolve, every command listed."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from jaxsim import cli
from jaxsim.model import params

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [ROOT / "README.md", *DOCS]


def test_parameter_page_is_generated_from_the_namespace():
    page = (ROOT / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert page == params.parameters_page(), (
        "docs/parameters.md is stale: regenerate it with the command at its top")


def test_readme_is_short_and_links_every_page_of_the_docs():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    for page in DOCS:
        assert f"docs/{page.name}" in text, f"README does not link docs/{page.name}"


def test_docs_cite_nothing_outside_the_repository():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        assert not re.search(r"\bSPEC\b|PERF-NOTES|shared/", text), page.name


def test_every_relative_link_and_image_resolves():
    missing = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            if not (page.parent / target).exists():
                missing.append(f"{page.relative_to(ROOT)} → {target}")
    assert not missing, missing


def test_readme_lists_every_command():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    for name in sub.choices:
        assert f"`jaxsim {name}" in text, name


def test_every_test_the_docs_name_exists():
    """A row of the failure-mode table (or any page) that names a test names a real one."""
    missing = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for row in text.splitlines():
            files = re.findall(r"(test_\w+\.py)(?:::(\w+))?", row)
            current = None
            for name, first in files:
                path = ROOT / "tests" / name
                if not path.exists():
                    missing.append(f"{page.name}: {name}")
                    continue
                current = path.read_text(encoding="utf-8")
                if first and f"def {first}" not in current:
                    missing.append(f"{page.name}: {name}::{first}")
            # further names in the same cell, after the first `file::name`, belong to that file
            for extra in re.findall(r"`(test_\w+)`", row):
                if current is not None and f"def {extra}" not in current and not any(
                        f"def {extra}" in (ROOT / "tests" / n).read_text(encoding="utf-8")
                        for n, _ in files if (ROOT / "tests" / n).exists()):
                    missing.append(f"{page.name}: {extra}")
    assert not missing, missing


def test_jaxsim_params_lists_what_the_docs_list(capsys):
    assert cli.main(["params"]) == 0
    text = capsys.readouterr().out
    for key in [*params.SPECS, *params.ALIASES]:
        assert any(line.split()[0] == key for line in text.splitlines()[1:]), key
    assert cli.main(["params", "--markdown"]) == 0
    assert capsys.readouterr().out.strip() == params.markdown_table()


@pytest.mark.slow
def test_the_tables_of_the_docs_are_the_committed_data():
    """Every `<!-- table ... -->` block is what jaxsim.analysis.tables makes of the committed
    file it names (regenerate with `python -m jaxsim.analysis.tables`)."""
    from jaxsim.analysis import tables

    found = 0
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        found += len(tables.MARKER.findall(text)) + len(tables.VALUE.findall(text))
        assert tables.refresh(text, ROOT) == text, (
            f"{page.name}: a table or value differs from the data; run python -m "
            f"jaxsim.analysis.tables")
    assert found > 0


def test_a_number_in_the_prose_that_the_data_does_not_give_is_caught():
    """A value marker regenerates its text from the file: a hand-edited number (here the
    G_tau_hat0 claim the docs once got wrong, "0.37–0.64 s at G = 0.0069") is rewritten, and
    the statistic is over the cells the conditions keep (min and max bracket the range)."""
    from jaxsim.analysis import tables

    args = "results/G_tau_hat0.h5 t_tau_median range select=G:0.00686654 where=tau_hat0!=0.1"
    text = f"settles in <!-- value {args} -->0.37–0.64 s<!-- end value --> at G = 0.0069"
    new = tables.refresh(text, ROOT)
    assert new != text
    got = tables.VALUE.search(new)["body"]
    lo = tables.render_value(args.replace(" range ", " min "), ROOT)
    hi = tables.render_value(args.replace(" range ", " max "), ROOT)
    assert got == f"{lo.removesuffix(' s')}–{hi}"
    assert tables.refresh(new, ROOT) == new  # regenerating is idempotent


@pytest.mark.parametrize("args, words", [
    ("results/G_tau_hat0.h5 t_tau_median mean", "choose one of min, max, range"),
    ("results/G_tau_hat0.h5 t_tau_median max where=K>=1", "AXIS one of G, tau_hat0"),
    ("results/G_tau_hat0.h5 t_tau_median max where=G>=5", "keeps no value"),
    ("results/G_tau_hat0.h5 no_such max", "no dataset"),
    ("results/G_tau_hat0.h5 t_tau_median max bogus", "unknown option"),
    ("results/edge_G.h5 theory_deviation max", "only for an L-edge over tau"),
])
def test_a_bad_value_marker_says_what_is_wrong(args, words):
    from jaxsim.analysis import tables

    with pytest.raises(ValueError, match=words):
        tables.render_value(args, ROOT)
