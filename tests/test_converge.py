"""`jaxsim converge` (issue 15): cells drawn from the seed, reruns at dt/2 and dt/4 with the
same trials, the comparison and its documented threshold, the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxsim.cli import main
from jaxsim.engine import converge, study

TINY = """name = "tiny"
seed = 3
trials_per_cell = 16
[params]
duration = 0.6
tau_known = 1
noise_std = 0.0
e0_x = 0.05
eh0_theta_deg = 2.0
[grid]
L = [5, 10, 40]
"""


def test_cells_are_drawn_from_the_seed_and_refinement_divides_dt():
    s = study.from_dict({"name": "s", "seed": 7, "grid": {"tau": [0.05, 0.1, 0.15],
                                                          "L": [2, 5, 8, 10]}})
    a, b = converge.pick_cells(s, 5), converge.pick_cells(s, 5)
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 5 and np.all(np.diff(a) > 0) and a.max() < 12
    assert len(converge.pick_cells(s, 100)) == 12  # no more than the study has
    other = study.from_dict({"name": "s", "seed": 8, "grid": {"tau": [0.05, 0.1, 0.15],
                                                              "L": [2, 5, 8, 10]}})
    assert not np.array_equal(converge.pick_cells(other, 5), a)
    assert converge.refined(s, 4).resolved["dt"] == s.resolved["dt"] / 4
    swept = study.from_dict({"name": "s", "grid": {"dt": [1e-3, 2e-3]}})
    np.testing.assert_allclose(converge.refined(swept, 2).grid["dt"], [5e-4, 1e-3])


def test_compare_and_the_threshold():
    tpc = 100
    a = {"stable": np.ones((1, tpc), bool), "diverged": np.zeros((1, tpc), bool),
         "t_conv": np.full((1, tpc), 1.0), "t_tau": np.full((1, tpc), np.inf)}
    b = {k: v.copy() for k, v in a.items()}
    b["stable"][0, :2] = False  # 2 % change: at the threshold, allowed
    b["t_conv"][0, :2] = np.inf
    b["t_conv"][0, 2:] += 0.0499  # median change just under 50 ms: allowed
    c = converge.compare(a, b)
    assert c["stable_changed"] == pytest.approx(0.02) and c["diverged_changed"] == 0
    assert c["t_conv_median_change"] == pytest.approx(0.0499) and c["t_conv_compared"] == 98
    assert c["t_conv_finite_changed"] == pytest.approx(0.02)
    assert c["t_tau_median_change"] is None and c["t_tau_compared"] == 0
    assert converge.fine_enough(c)
    b["stable"][0, 2] = False  # 3 %: too many
    assert not converge.fine_enough(converge.compare(a, b))
    b["stable"][0, 2] = True
    b["t_conv"][0, 2:] += 0.0002  # just over 50 ms: too large
    assert not converge.fine_enough(converge.compare(a, b))


def test_verdict_names_the_noise_only_where_it_is_drawn_per_step():
    """Changes that do not shrink are blamed on a new noise signal only where a cell draws
    its noise every step (noise_rate = 0, noise on); with the held noise (the default) every
    dt sees the same signal."""
    held = study.from_dict({"name": "s", "grid": {"G": [0.01, 0.02]}})
    per_step = study.from_dict({"name": "s", "params": {"noise_rate": 0.0}})
    quiet = study.from_dict({"name": "s", "params": {"noise_rate": 0.0, "noise_std": 0.0}})
    assert [converge._per_step_noise(x) for x in (held, per_step, quiet)] == [False, True, False]
    assert "drawn per step" in converge.verdict(False, False, 1e-3, True)
    text = converge.verdict(False, False, 1e-3, False)
    assert "drawn per step" not in text and "the same at every dt" in text
    assert "use a smaller dt" in converge.verdict(False, True, 1e-3, False)


@pytest.mark.bench
def test_converge_command_reruns_the_same_trials(tmp_path, capsys):
    """Noise off, τ̂ = τ, ê_θ = 2°: the observer of L = 40 (L·τ = 4) is unstable at every dt
    and L = 5, 10 converge, so no outcome changes; the t_conv of the same trials move by the
    discretisation only (Euler: O(dt), under a millisecond here, and less from dt/2 to
    dt/4)."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out = tmp_path / "r.json"
    assert main(["converge", str(path), "--cells", "3", "-o", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "fine enough" in printed and "1 ms → 0.5 ms" in printed
    r = json.loads(out.read_text())
    assert r["cells"] == [0, 1, 2] and r["n_trials"] == 48 and r["dt"] == [1e-3, 5e-4, 2.5e-4]
    first, second = r["comparisons"]
    assert first["stable_changed"] == 0 and first["diverged_changed"] == 0
    assert first["t_conv_compared"] == 32  # the two converging cells
    assert 0 < first["t_conv_median_change"] < 1e-3
    assert second["t_conv_median_change"] <= first["t_conv_median_change"]
    assert r["fine_enough"] is True and r["thresholds"] == {"flip_max": 0.02, "t_max_s": 0.05}
    assert [c["L"] for c in r["cell_values"]] == [5.0, 10.0, 40.0]


def test_converge_bad_input_exits_2(tmp_path, capsys):
    assert main(["converge", str(tmp_path / "missing.toml")]) == 2
    assert "no such study file" in capsys.readouterr().err
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    assert main(["converge", str(path), "-o", str(tmp_path / "no" / "r.json")]) == 2
    assert "no such directory" in capsys.readouterr().err
    assert main(["converge", str(path), "--set", "integrator=rk9"]) == 2
    assert "integrator must be one of" in capsys.readouterr().err


@pytest.mark.slow
def test_the_report_follows_the_output_rule(tmp_path, capsys):
    """An existing report is replaced only with --overwrite, only if it is a JSON report, and
    not while another jaxsim writes it (each refusal one line, the file untouched)."""
    from jaxsim.engine import outputs

    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    report = tmp_path / "r.json"
    report.write_text("not json")
    assert main(["converge", str(path), "-o", str(report), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "not a JSON report" in err and len(err.strip().splitlines()) == 1
    report.write_text("{}")
    assert main(["converge", str(path), "-o", str(report)]) == 2
    assert "use --overwrite" in capsys.readouterr().err
    with outputs.WriterLock(report):
        assert main(["converge", str(path), "--cells", "1", "-o", str(report), "--overwrite",
                     "--quiet"]) == 2
        assert "another jaxsim" in capsys.readouterr().err
    assert report.read_text() == "{}"
    assert main(["converge", str(path), "--cells", "1", "-o", str(report), "--overwrite",
                 "--quiet"]) == 0
    assert len(json.loads(report.read_text())["cells"]) == 1


def test_a_verdict_states_only_what_was_compared():
    """Issue 30: with duration = 2 no trial converged, yet the verdict said the convergence
    times change "by at most 50 ms". It names what it judged and what it could not."""
    c = {"stable_changed": 0.0, "diverged_changed": 0.0, "t_conv_median_change": None,
         "t_conv_compared": 0, "t_tau_median_change": 0.001, "t_tau_compared": 30}
    text = converge.verdict(True, True, 1e-3, False, c, 32)
    assert text.startswith("dt = 1 ms is fine enough for stable, diverged, t_tau:")
    assert "no t_conv compared" in text and "median over 30 trials" in text
    assert "convergence times by at most" not in text and "of 32 trials" in text
