"""`jaxsim plot`: the figure objects carry the labels, boundaries and masks they promise."""

import h5py
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from jaxsim import cli  # noqa: E402
from jaxsim.analysis import plots
from jaxsim.engine import plan, progress, study, sweep

STUDY = """
name = "tl"
seed = 1
trials_per_cell = 4
[params]
duration = 2.0
tau_known = 1
tau_max = 0.25
[grid]
tau = [0.05, 0.1, 0.2]
L = [4, 10, 20]
"""


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    d = tmp_path_factory.mktemp("plots")
    p = d / "tl.toml"
    p.write_text(STUDY)
    assert cli.main(["sweep", str(p), "-o", str(d / "tl.h5"), "--quiet"]) == 0
    return d, p


def legend_texts(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def test_heat_map_has_labels_colour_bar_boundaries_and_title(result):
    d, _ = result
    fig = plots.figure(plots.load(d / "tl.h5"))
    ax = fig.axes[0]
    assert ax.get_xlabel() == "L [1/s]" and ax.get_ylabel() == "tau [s]"
    texts = legend_texts(ax)
    assert any("pi/2" in t for t in texts)  # Lemma 2
    assert any("forward Euler, dt = 0.001" in t for t in texts)  # the discrete boundary
    assert "study 'tl'" in fig._suptitle.get_text() and "tau_known = 1" in fig._suptitle.get_text()
    assert any(a.get_label() == "<colorbar>" for a in fig.axes)
    # the boundary passes through L·τ = π/2: at τ = 0.1 the analytic line is at L = 15.7
    line = [l for l in ax.get_lines() if "Lemma 2" in l.get_label()][0]
    x, y = line.get_data()
    assert np.interp(0.1, y, x) == pytest.approx(np.pi / 2 / 0.1, rel=1e-3)


def test_stability_map_tells_the_theory(result):
    d, _ = result
    m = plots.load(d / "tl.h5")
    # L·τ: 0.2, 0.5, 1.0 | 0.4, 1.0, 2.0 | 0.8, 2.0, 4.0 — above π/2 no trial is stable
    lt = np.outer(m.axes["tau"], m.axes["L"])
    assert np.all(m.value[lt > 1.8] == 0) and np.all(m.value[lt < 1.2] == 1)


def test_never_cells_are_drawn_as_never_not_as_numbers(result):
    d, _ = result
    m = plots.load(d / "tl.h5", "t_conv_median")
    assert np.isinf(m.value).any()
    fig = plots.figure(m)
    ax = fig.axes[0]
    assert "never" in legend_texts(ax)
    mesh = ax.collections[0]
    data = mesh.get_array()
    assert np.ma.count_masked(data) == np.isinf(m.value).sum()  # masked, not coloured
    assert mesh.norm.__class__.__name__ == "LogNorm"


def test_one_axis_draws_median_and_band(result):
    d, _ = result
    fig = plots.figure(plots.load(d / "tl.h5", "t_conv", {"L": "4"}))
    ax = fig.axes[0]
    assert ax.get_xlabel() == "tau [s]" and "t_conv" in ax.get_ylabel()
    assert "10–90 % of trials" in legend_texts(ax) and "median over trials" in legend_texts(ax)
    assert "L = 4" in fig._suptitle.get_text()


def test_unfinished_file_plots_with_unfinished_cells_marked(result, tmp_path):
    d, p = result
    out = tmp_path / "part.h5"
    stop = progress.Interrupt()
    stop.requested = True
    assert not sweep.execute(plan.plan(study.load(p), block=16), out, False, 16, 1, False, stop)
    fig = plots.figure(plots.load(out))
    assert "unfinished" in legend_texts(fig.axes[0])


def test_three_axes_make_small_multiples(tmp_path):
    p = tmp_path / "three.toml"
    p.write_text('name = "three"\ntrials_per_cell = 2\n[params]\nduration = 0.5\n'
                 '[grid]\ntau = [0.05, 0.1]\nL = [5, 10]\nG = [0.01, 0.02, 0.04]\n')
    out = tmp_path / "three.h5"
    assert cli.main(["sweep", str(p), "-o", str(out), "--quiet"]) == 0
    fig = plots.figure(plots.load(out))
    titles = [a.get_title() for a in fig.axes if a.get_title()]
    assert titles == ["G = 0.01", "G = 0.02", "G = 0.04"]
    assert cli.main(["plot", str(out), "--select", "G=0.02"]) == 0
    assert (tmp_path / "three.png").exists()


def test_default_output_is_beside_the_input(result):
    d, _ = result
    assert cli.main(["plot", str(d / "tl.h5")]) == 0
    assert (d / "tl.png").exists()
    assert plots.default_output(d / "tl.h5", "t_conv_median").name == "tl_t_conv_median.png"


@pytest.mark.parametrize("args, fragment", [
    (["--metric", "speed"], "no metric 'speed'; available: stable_fraction"),
    (["--select", "tua=0.1"], "--select tua: no such axis; axes: tau, L"),
    (["--select", "tau=0.12"], "--select tau=0.12: not on the axis; nearest: 0.05, 0.1, 0.2"),
])
def test_bad_arguments_exit_2_with_one_line(result, capsys, args, fragment):
    d, _ = result
    assert cli.main(["plot", str(d / "tl.h5"), *args]) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1


def test_files_that_are_not_jaxsim_results(tmp_path, capsys):
    text = tmp_path / "a.h5"
    text.write_text("not hdf5")
    other = tmp_path / "b.h5"
    with h5py.File(other, "w") as f:
        f["x"] = [1, 2]
    for path, fragment in ((text, "not an HDF5 file"), (other, "not a jaxsim sweep file"),
                           (tmp_path / "none.h5", "no such file")):
        assert cli.main(["plot", str(path)]) == 2
        assert fragment in capsys.readouterr().err
        assert cli.main(["info", str(path)]) == 2
        capsys.readouterr()
