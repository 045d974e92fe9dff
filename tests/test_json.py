"""``--json`` (issue 19): `simulate`, `sweep`, `info` and `bench` print exactly one JSON
document on stdout, with the keys and types docs/json.md documents (generated from
jaxsim.cli.jsonout.SCHEMAS, which every document here is checked against), agreeing with the
text output and with the file's data."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxsim import cli
from jaxsim.analysis import summary
from jaxsim.bench import throughput as T
from jaxsim.cli import jsonout
from jaxsim.engine import store

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}
TINY = """\
name = "tiny"
seed = 5
trials_per_cell = 4
[params]
duration = 0.3
[grid]
tau = [0.05, 0.1]
L = [5, 10, 40]
"""


def jaxsim(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def document(text: str) -> dict:
    """stdout as one JSON document, checked against its schema."""
    doc = json.loads(text)  # the whole of stdout: one document, nothing else
    assert jsonout.problems(doc) == [], jsonout.problems(doc)
    return doc


def finite(v):
    return math.inf if v is None else v  # null stands for a value JSON cannot hold


def test_the_json_page_is_generated_from_the_schemas():
    page = (ROOT / "docs" / "json.md").read_text(encoding="utf-8")
    assert page == jsonout.page(), ("docs/json.md is stale: regenerate it with the command "
                                    "at its top")


def test_plain_values_are_json_numbers_and_what_json_cannot_hold_is_null():
    doc = jsonout.plain({"a": np.float32(0.5), "b": np.int64(3), "c": np.bool_(True),
                         "d": np.array([1.0, np.nan, np.inf, -np.inf]), "e": (b"x", 2),
                         "f": float("nan")})
    assert doc == {"a": 0.5, "b": 3, "c": True, "d": [1.0, None, None, None], "e": ["x", 2],
                   "f": None}
    assert type(doc["b"]) is int and type(doc["a"]) is float and type(doc["c"]) is bool
    json.dumps(doc, allow_nan=False)


def test_the_schema_check_finds_a_missing_an_undocumented_and_a_mistyped_key():
    good = jsonout.document("simulate", summary.run_data(
        Path("x.h5"), 10, {k: 1.0 for k in summary.OUTCOME_META} | {"stable": True,
                                                                  "diverged": False}))
    assert jsonout.problems(good) == []
    bad = json.loads(json.dumps(good))
    del bad["every"]
    bad["extra"] = 1
    bad["outcome"]["t_conv"] = "soon"
    bad["outcome"]["stable"] = 1
    found = jsonout.problems(bad)
    assert "document: no key 'every'" in found and "extra: not in the schema" in found
    assert any(p.startswith("outcome.t_conv: 'soon'") for p in found)
    assert any(p.startswith("outcome.stable: 1 is not boolean") for p in found)
    with pytest.raises(ValueError, match="unknown schema"):
        jsonout.problems({**good, "schema": "jaxsim.simulate/0"})


@pytest.mark.slow
def test_simulate_json_is_one_document_that_agrees_with_the_text_and_the_file(tmp_path,
                                                                               capsys):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    rc, text, _ = jaxsim(capsys, "simulate", "--set", "duration=0.4", "-o", a)
    assert rc == 0
    rc, out, err = jaxsim(capsys, "simulate", "--set", "duration=0.4", "-o", b, "--json")
    assert rc == 0 and err.strip() == f"wrote {b}"  # the message went to stderr
    doc = document(out)
    assert doc["schema"] == "jaxsim.simulate/1" and doc["output"] == str(b)
    assert doc["every"] == 10 and doc["case"] is None
    rows = dict(line.split(None, 1) for line in text.splitlines()[:-1])
    assert rows.keys() == doc["outcome"].keys()
    with h5py.File(b) as f:
        for k, v in doc["outcome"].items():
            assert rows[k].split()[0] == summary.fmt(finite(v)), k  # the text's value
            stored = f.attrs[f"metric_{k}"]
            assert (v == bool(stored)) if isinstance(v, bool) else (
                finite(v) == float(stored)), k  # and the file's, exactly


def test_simulate_json_in_a_process_prints_nothing_else_on_stdout(tmp_path):
    out = tmp_path / "r.h5"
    r = subprocess.run([sys.executable, "-m", "jaxsim", "simulate", "--set", "duration=0.1",
                        "-o", str(out), "--json"], env=ENV, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert document(r.stdout)["output"] == str(out)
    assert f"wrote {out}" in r.stderr


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("json")
    src = d / "tiny.toml"
    src.write_text(TINY)
    return src, d


@pytest.mark.slow
def test_sweep_json_is_the_summary_of_the_file(sweep_file, capsys):
    src, d = sweep_file
    text_out, json_out = d / "text.h5", d / "json.h5"
    rc, text, _ = jaxsim(capsys, "sweep", src, "-o", text_out, "--devices", "1")
    assert rc == 0
    rc, out, err = jaxsim(capsys, "sweep", src, "-o", json_out, "--devices", "1", "--json")
    assert rc == 0 and err.splitlines() == [f"writing {json_out}", f"wrote {json_out}"]
    doc = document(out)
    assert doc["schema"] == "jaxsim.sweep/1" and doc["output"] == str(json_out)
    with h5py.File(json_out) as f:
        sf, done = f["stable_fraction"][()], f["done"][()].astype(bool)
        assert doc["cells"] == done.size == doc["cells_done"]
        assert doc["stable_fraction"] == pytest.approx(sf.mean(), rel=1e-12)  # float64 mean
        assert doc["certainty"]["confidence"] == f.attrs["confidence"]
        axes = store.axis_values(f)
    assert doc["along"] == "L" and [r["at"]["tau"] for r in doc["stable"]] == list(axes["tau"])
    for row, cell in zip(doc["stable"], sf):
        stable_L = {float(v) for v, s in zip(axes["L"], cell) if s >= 0.5}
        ranged = {float(v) for a, b in row["ranges"] for v in axes["L"] if a <= v <= b}
        assert ranged == stable_L and row["not_run"] == 0
    # the same numbers as the text summary of the same study
    assert f"stable fraction overall: {doc['stable_fraction']:.3f} (6 of 6 cells done)" in text
    again = summary.sweep_text(doc)  # the text, rendered from the JSON document itself
    assert text.replace(str(text_out), "X") == (again + "\nwrote X\n").replace(str(json_out),
                                                                               "X")
    # --quiet --json: still the document, nothing on stderr
    rc, out, err = jaxsim(capsys, "sweep", src, "-o", json_out, "--devices", "1", "--json",
                          "--quiet", "--overwrite")
    assert rc == 0 and err == "" and document(out) == doc


COMMITTED = sorted(p.relative_to(ROOT) for p in (ROOT / "results").rglob("*.h5"))


@pytest.mark.parametrize("path", COMMITTED, ids=str)
def test_info_json_of_every_committed_file_is_documented_and_is_the_file(path, capsys,
                                                                          monkeypatch):
    monkeypatch.chdir(ROOT)
    rc, out, _ = jaxsim(capsys, "info", path, "--json")
    assert rc == 0
    doc = document(out)
    rc, text, _ = jaxsim(capsys, "info", path)
    assert rc == 0 and text.startswith(f"{path}: jaxsim {doc['kind']} file")
    with h5py.File(ROOT / path) as f:
        a = f.attrs
        assert doc["kind"] == a["jaxsim_kind"] and doc["jaxsim_version"] == a["jaxsim_version"]
        if doc["kind"] == "run":
            assert doc["samples"] == len(f["t"]) and doc["every"] == a["every"]
            assert f"{doc['samples']} samples" in text
        elif doc["kind"] == "sweep":
            done = f["done"][()].astype(bool)
            assert doc["cells_done"] == done.sum() and doc["complete"] == bool(a["complete"])
            for name, values in store.axis_values(f).items():
                assert doc["axes"][name] == list(values)
                assert f"axis {name}: {len(values)} values" in text
            assert doc["stable_fraction_done"] == pytest.approx(
                f["stable_fraction"][()][done].mean(), rel=1e-12)
            assert f"stable fraction over done cells: {doc['stable_fraction_done']:.3f}" in text
        elif doc["kind"] == "edge":
            found = f["found"][()].reshape(-1)
            edge = f["edge"][()].reshape(-1)
            assert [e["found"] for e in doc["edges"]] == list(found)
            for e, v in zip(doc["edges"], edge):
                assert e["edge"] == (float(v) if e["found"] else None)
                if e["found"]:
                    assert f"= {v:.6g}  [" in text
        else:
            best = f["best_objective"][()]
            for c in doc["cases"]:
                assert c["objective"] == float(best[c["case"]])
                assert f"case {c['case']}: {doc['maximize']} = {summary.fmt(best[c['case']])}" \
                    in text


def test_bench_json_is_the_measurements_their_medians_and_the_targets(monkeypatch, capsys):
    runs = {"jaxsim-workers": [{"rate": 6e7, "wall": 1.0, "compile": 2.5, "rss_mb": 300.0,
                                "stable": 0.5}, {"rate": 5e7, "wall": 1.2, "compile": 2.7,
                                                 "rss_mb": 310.0, "stable": 0.5},
                               {"rate": 7e7, "wall": 0.9, "compile": 2.4, "rss_mb": 290.0,
                                "stable": 0.5}],
            "numpy": [{"rate": 1e6, "wall": 60.0, "compile": 0.0, "rss_mb": 100.0,
                       "stable": 0.5}] * 3,
            "numba-steps-hash": [{"impl": "numba-steps-hash", "error": "boom"}] * 3}
    monkeypatch.setattr(T, "implementations", lambda: list(runs))
    monkeypatch.setattr(T, "measure_all", lambda args, impls, log: runs)
    rc, out, err = jaxsim(capsys, "bench", "--json", "--repeats", "3")
    assert rc == 0 and err.startswith("jaxsim bench: 4096 trials × 10 s at dt = 1 ms")
    doc = document(out)
    assert doc["schema"] == "jaxsim.bench/1" and doc["reference"] == "jaxsim-workers"
    rows = {r["impl"]: r for r in doc["rows"]}
    assert rows["jaxsim-workers"]["rate"] == 6e7 and rows["jaxsim-workers"]["compile"] == 2.5
    assert rows["jaxsim-workers"]["rates"] == [6e7, 5e7, 7e7]
    assert rows["numpy"]["ref_speedup"] == 60.0 and rows["numpy"]["error"] is None
    assert rows["numba-steps-hash"]["rate"] is None and rows["numba-steps-hash"]["error"] == "boom"
    assert doc["targets"] == [{"name": "worker start + compile", "value": 2.5, "unit": "s",
                               "op": "≤", "target": 3.0, "met": True}]
    rc, text, _ = jaxsim(capsys, "bench", "--repeats", "3")  # the text of the same data
    assert rc == 0 and text.splitlines()[0] == err.splitlines()[0]
    assert "worker start + compile: 2.50 s (target ≤ 3: met)" in text
    assert f"{T.IMPLS['numba-steps-hash']:<54} failed: boom" in text
    assert f"{6e7:>13.3g}" in text and "60.00" in text


@pytest.mark.slow
def test_adaptive_and_old_files_are_documented_too(tmp_path, capsys):
    """An adaptive study (rule decide, Bonferroni) fills the certainty's adaptive table; a file
    from before confidence intervals empties it. Both as documented, both as the text says."""
    src = tmp_path / "ad.toml"
    src.write_text(TINY.replace("trials_per_cell = 4\n", "bonferroni = true\n")
                   + "[adaptive]\ndecide = 0.5\nindifference = 0.2\nalpha = 0.05\n"
                   "beta = 0.05\nround = 4\nmax_trials_per_cell = 12\n")
    out = tmp_path / "ad.h5"
    rc, text_out, _ = jaxsim(capsys, "sweep", src, "-o", out, "--devices", "1", "--json")
    assert rc == 0
    doc = document(text_out)
    rc, out_info, _ = jaxsim(capsys, "info", out, "--json")
    info = document(out_info)
    assert info["certainty"] == doc["certainty"] and info["adaptive"] is True
    ad = doc["certainty"]["adaptive"]
    with h5py.File(out) as f:
        n, decision = f["n_trials"][()], f["decision"][()]
    assert ad["rule"] == "decide" and ad["trials_run"] == n.sum() and ad["round"] == 4
    assert (ad["trials_per_cell_min"], ad["trials_per_cell_max"]) == (n.min(), n.max())
    c = ad["decisions"]
    assert (c["above"], c["below"], c["undecided"]) == (
        (decision > 0).sum(), (decision < 0).sum(), (decision == 0).sum())
    assert ad["half_width"] is None and doc["certainty"]["bonferroni"] is True
    rc, text, _ = jaxsim(capsys, "info", out)
    assert f"decisions: {c['above']} above, {c['below']} below" in text and "Bonferroni" in text
    with h5py.File(out, "r+") as f:  # a file from before intervals
        for k in [k for k in f if k.endswith(("_lo", "_hi"))]:
            del f[k]
        del f.attrs["confidence"]
    rc, out_info, _ = jaxsim(capsys, "info", out, "--json")
    assert rc == 0 and document(out_info)["certainty"] == {
        "intervals": False, "confidence": None, "cell_confidence": None, "bonferroni": False,
        "adaptive": None, "widest": None}


def test_a_replayed_case_is_documented_and_says_what_the_text_says():
    outcome = {k: 0.25 for k in summary.OUTCOME_META} | {"stable": True, "diverged": False,
                                                         "t_conv": math.inf}
    case = {"file": "f.h5", "case": 2, "maximize": "peak_error", "objective": 0.25}
    data = summary.run_data(Path("r.h5"), 5, outcome, case)
    doc = jsonout.document("simulate", data)
    assert jsonout.problems(doc) == [] and doc["case"]["equal"] is True
    assert doc["outcome"]["t_conv"] is None  # inf: never
    text = summary.run_text(data)
    assert text.endswith("case 2 of f.h5: peak_error = 0.25, equal to the stored objective 0.25")
    other = summary.run_data(Path("r.h5"), 5, outcome, {**case, "objective": 0.5})
    assert "DIFFERENT from" in summary.run_text(other)
    assert jsonout.document("simulate", other)["case"]["equal"] is False


@pytest.mark.slow
def test_edge_json_is_the_traced_edge_of_the_file(tmp_path, capsys):
    """Issue 30: `--json` on every command that prints a result; edge's is info's of its
    file, with the file written."""
    from test_edge import EASY
    study = tmp_path / "easy.toml"
    study.write_text(EASY.replace("rtol = 0.01", "rtol = 0.2").replace("duration = 2.0",
                                                                     "duration = 1.0"))
    out = tmp_path / "e.h5"
    rc, text, err = jaxsim(capsys, "edge", study, "-o", out, "--devices", "1", "--json")
    assert rc == 0 and f"wrote {out}" in err
    doc = document(text)
    assert doc["schema"] == "jaxsim.edge/1" and doc["output"] == str(out)
    info = document(jaxsim(capsys, "info", out, "--json")[1])
    assert {k: v for k, v in doc.items() if k not in ("schema", "output")} == {
        k: v for k, v in info.items() if k not in ("schema", "file", "kind", "jaxsim_version",
                                                   "jax_version", "created", "components")}


def test_falsify_json_is_the_best_cases_of_the_file(tmp_path, capsys):
    from test_falsify import STUDY
    study = tmp_path / "fz.toml"
    study.write_text(STUDY)
    out = tmp_path / "fz.h5"
    rc, text, err = jaxsim(capsys, "falsify", study, "-o", out, "--json")
    assert rc == 0 and f"writing {out}" in err and f"wrote {out}" in err
    doc = document(text)
    assert doc["schema"] == "jaxsim.falsify/1" and doc["complete"]
    assert [c["case"] for c in doc["cases"]] == [0]


@pytest.mark.slow
def test_converge_json_is_its_report(tmp_path, capsys):
    study = tmp_path / "c.toml"
    study.write_text('seed = 1\ntrials_per_cell = 2\n[params]\nduration = 0.5\n'
                     '[grid]\ntau = [0.05, 0.1]\n')
    report = tmp_path / "r.json"
    rc, text, err = jaxsim(capsys, "converge", study, "--cells", "1", "-o", report, "--json",
                           "--devices", "1")
    assert rc == 0 and f"wrote {report}" in err
    doc = document(text)
    assert doc["schema"] == "jaxsim.converge/1" and doc["output"] == str(report)
    assert {k: v for k, v in doc.items() if k not in ("schema", "output")} == \
        json.loads(report.read_text())
