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


@pytest.fixture(autouse=True)
def close_figures():
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


def legend_texts(ax):
    """The labels of the figure's legend (one, below the panels, for all of them)."""
    return [t.get_text() for leg in ax.figure.legends for t in leg.get_texts()]


@pytest.mark.slow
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


@pytest.mark.slow
def test_three_axes_make_small_multiples(tmp_path):
    p = tmp_path / "three.toml"
    p.write_text('name = "three"\ntrials_per_cell = 2\n[params]\nduration = 0.5\n'
                 '[grid]\ntau = [0.05, 0.1]\nL = [5, 10]\nG = [0.01, 0.02, 0.04]\n')
    out = tmp_path / "three.h5"
    assert cli.main(["sweep", str(p), "-o", str(out), "--quiet"]) == 0
    fig = plots.figure(plots.load(out))
    titles = [a.get_title() for a in fig.axes if a.get_title()]
    unit = "[s²/rad, s/rad]"  # G's unit depends on the estimator form
    assert titles == [f"G = {g} {unit}" for g in ("0.01", "0.02", "0.04")]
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


# --- figures fit for a paper ------------------------------------------------------------------
# Synthetic maps (no sweep: fast) over the committed studies' own grids.

from jaxsim.analysis import figstyle, paper, theory  # noqa: E402
from jaxsim.model import params as P  # noqa: E402

L_GRID = np.array([2, 5, 8, 11, 14, 15, 16, 17, 20, 25], float)  # studies/L_channels.toml
SIGMA = np.array([0.0, 0.003, 0.01, 0.02, 0.0316, 0.05, 0.1])  # studies/noise_tau.toml
G12 = np.geomspace(1e-3, 0.2, 12)  # studies/G_tau_hat0.toml: six-digit values


def synthetic(axes, metric="stable_fraction", value=None, **params):
    shape = tuple(len(v) for v in axes.values())
    rng = np.random.default_rng(0)
    if value is None:
        value = rng.uniform(0.2, 8.0, shape) if metric in plots.LOG_METRICS else \
            rng.uniform(0, 1, shape)
    attrs = {**P.resolve({"duration": 10.0, **params}), "trials_per_cell": 16}
    for a in axes:
        attrs.pop(a, None)
    return plots.MapData("synthetic", metric, dict(axes), value, None, None,
                         np.ones(shape, bool), attrs=attrs)


def lines(ax, fragment):
    return [l for l in ax.get_lines() if fragment in l.get_label()]


def assert_no_overlapping_tick_labels(fig):
    fig.canvas.draw()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            assert not figstyle.overlapping(axis.get_ticklabels()), (
                ax.get_xlabel() or ax.get_ylabel(),
                [t.get_text() for t in axis.get_ticklabels()])


@pytest.mark.parametrize("axes, metric", [
    ({"L1": L_GRID, "L3": L_GRID}, "stable_fraction"),  # L_channels
    ({"G": G12, "tau_hat0": np.array([0, .02, .04, .06, .08, .1, .12, .15])}, "t_tau_median"),
    ({"w_source": np.array(["oracle", "differentiator"], object),  # w_source: 3 panels
      "G": np.geomspace(1e-3, 0.2, 8), "noise_std": np.array([0, 0.01, 0.0316])}, "t_tau_median"),
    ({"tau": np.linspace(0.02, 0.3, 29), "L": np.array([2, 5, 8, 10, 12, 15, 20.])},
     "stable_fraction"),  # tau_L
])
def test_tick_labels_of_every_axis_do_not_overlap(axes, metric):
    fig = plots.figure(synthetic(axes, metric))
    assert_no_overlapping_tick_labels(fig)
    # and the labels are short plain numbers: no six-digit G values
    texts = [t.get_text() for ax in fig.axes for t in ax.get_yticklabels() + ax.get_xticklabels()]
    assert not any(len(t.replace("0.", "")) > 5 for t in texts if t[:1].isdigit()), texts


def test_an_uneven_grid_is_drawn_as_evenly_spaced_categories():
    fig = plots.figure(synthetic({"noise_std": SIGMA, "tau": np.linspace(0.0203, 0.3003, 15)}))
    ax = fig.axes[0]
    np.testing.assert_array_equal(ax.get_yticks(), np.arange(len(SIGMA)))
    assert [t.get_text() for t in ax.get_yticklabels()] == \
        ["0", "0.003", "0.01", "0.02", "0.0316", "0.05", "0.1"]
    assert ax.get_yscale() == "linear" and ax.get_ylim() == (-0.5, len(SIGMA) - 0.5)
    assert ax.get_xscale() == "linear"  # an even grid stays a linear axis
    # a geometric grid is a log axis, each cell labelled
    g = plots.figure(synthetic({"G": G12, "tau_hat0": np.linspace(0, 0.14, 8)})).axes[0]
    assert g.get_yscale() == "log"


def test_log_colour_bar_is_labelled_in_plain_numbers():
    fig = plots.figure(synthetic({"G": G12, "tau_hat0": np.linspace(0, 0.14, 8)},
                                 "t_tau_median"))
    bar = [a for a in fig.axes if a.get_label() == "<colorbar>"][0]
    labels = [t.get_text() for t in bar.get_yticklabels() if t.get_text()]
    assert len(labels) >= 3
    values = [float(t) for t in labels]  # plain numbers: "0.5", "2", not "$10^{0}$"
    assert all(0.2 <= v <= 8 for v in values) and "[s]" in bar.get_ylabel()


def test_title_names_the_horizon_the_trials_per_cell_and_the_fixed_delay_and_noise(result):
    d, _ = result
    title = plots.figure(plots.load(d / "tl.h5")).texts[0].get_text()
    assert "horizon 2 s" in title and "4 trials per cell" in title
    assert "noise_std = 0.0316 [m, rad]" in title  # the paper's noise, fixed
    title = plots.figure(synthetic({"noise_std": SIGMA, "L": L_GRID})).texts[0].get_text()
    assert "tau = 0.1 s (estimated)" in title and "noise_std =" not in title


def test_lemma2_line_on_gain_axes_at_the_fixed_delay():
    """L_channels: L·τ = π/2 per channel at τ = 0.1 s, i.e. L = 15.71 /s, which lies 0.71 of
    the way from the cell of 15 to the cell of 16 (cells 5 and 6)."""
    fig = plots.figure(synthetic({"L1": L_GRID, "L3": L_GRID}))
    ax = fig.axes[0]
    lemma = lines(ax, "Lemma 2")
    assert len(lemma) == 2  # one per axis
    positions = sorted(float(l.get_xdata()[0]) if l.get_xdata()[0] == l.get_xdata()[1]
                       else float(l.get_ydata()[0]) for l in lemma)
    np.testing.assert_allclose(positions, 5 + (np.pi / 0.2 - 15), rtol=1e-9)
    assert len(lines(ax, "forward Euler")) == 2


def test_lemma2_line_on_the_delay_axis_at_the_fixed_gain():
    """noise_tau: τ = π/(2L) = 0.1571 s at the default L = 10 /s, a vertical line."""
    fig = plots.figure(synthetic({"noise_std": SIGMA, "tau": np.linspace(0.0203, 0.3003, 15)}))
    (line,) = lines(fig.axes[0], "Lemma 2")
    np.testing.assert_allclose(line.get_xdata(), np.pi / 20, rtol=1e-12)
    assert "L = 10 1/s" in line.get_label()


@pytest.mark.slow
def test_actuator_axes_carry_the_paths_top_speed_and_yaw_rate():
    top = theory.path_extremes("bezier", duration=20.0)
    # the default path as documented in model/paths.py (0.48–0.88 m/s, |w_r| ≤ 1.22 rad/s);
    # sampled every 1 ms, so within 0.005 of the two-digit figures
    assert abs(top.v_max - 0.88) < 0.005 and abs(top.w_max - 1.22) < 0.005
    v = np.array([0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.5, 3.0])
    w = np.array([0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 5.0, 20.0])
    fig = plots.figure(synthetic({"v_max": v, "w_max": w}, "t_conv_median", duration=20.0))
    ax = fig.axes[0]
    (speed,), (yaw,) = lines(ax, "top speed"), lines(ax, "top yaw rate")
    # v_max, w_max are uneven: category axes, the value placed between the cells around it
    np.testing.assert_allclose(speed.get_ydata(), 3 + (top.v_max - 0.8) / 0.1, rtol=1e-9)
    np.testing.assert_allclose(yaw.get_xdata(), 2 + (top.w_max - 1.0) / 0.25, rtol=1e-9)
    assert f"{top.v_max:.3g} m/s" in speed.get_label()


def test_the_legend_is_below_the_panels_and_its_samples_show(result):
    d, _ = result
    fig = plots.figure(plots.load(d / "tl.h5"))
    fig.canvas.draw()
    (leg,) = fig.legends
    box = leg.get_window_extent()
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent())
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width  # within the figure
    # the white dashed Euler line has a dark outline, and so has its legend sample
    (euler,) = [h for h in leg.legend_handles if "Euler" in h.get_label()]
    assert euler.get_path_effects()


def test_a_1d_cut_starts_at_zero_and_marks_the_boundary(result):
    d, _ = result
    fig = plots.figure(plots.load(d / "tl.h5", "t_conv", {"L": "10"}))
    ax = fig.axes[0]
    assert ax.get_ylim()[0] == 0 and ax.get_yscale() == "linear"
    (line,) = lines(ax, "Lemma 2")
    np.testing.assert_allclose(line.get_xdata(), np.pi / 20, rtol=1e-12)
    fig = plots.figure(plots.load(d / "tl.h5", "stable_fraction", {"tau": "0.1"}))
    assert fig.axes[0].get_ylim() == (0, 1.05)
    (line,) = lines(fig.axes[0], "Lemma 2")  # L = π/(2τ) on the gain axis
    np.testing.assert_allclose(line.get_xdata(), np.pi / 0.2, rtol=1e-12)


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run.h5"
    assert cli.main(["simulate", "--set", "duration=1", "-o", str(out)]) == 0
    return out


@pytest.mark.slow
def test_plot_of_a_simulate_file_draws_its_time_series(run_file, capsys):
    assert cli.main(["plot", str(run_file)]) == 0
    png = run_file.with_suffix(".png")
    assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"
    fig = plots.build(run_file)
    titles = " ".join(a.get_title() for a in fig.axes) + " ".join(
        t.get_text() for sub in fig.subfigs for t in sub.texts)
    for fragment in ("Paths", "Tracking errors", "velocities", "Delay estimate"):
        assert fragment in titles
    assert cli.main(["plot", str(run_file), "--metric", "t_conv_median",
                     "-o", str(png.with_name("x.png"))]) == 2
    assert "a run file is drawn as its time series" in capsys.readouterr().err


def test_velocities_do_not_clip_the_transient(run_file):
    s, p = plots.load_run(run_file)
    fig = paper.fig_velocities(s, p)
    for ax, data in ((fig.axes[1], s["w"]), (fig.axes[3], s["w"] - s["w_ref"])):
        lo, hi = ax.get_ylim()
        assert lo <= data.min() and hi >= data.max()


def test_a_large_grid_is_drawn_as_an_image_with_merged_hatching():
    """A map of 300 × 400 cells (log G axis, unfinished and uncertain regions): its colours
    and fills are images, its hatching a few contour regions, no patch per cell; and the
    cells land where the small-grid mesh puts them."""
    import matplotlib.collections as mc
    from matplotlib.image import AxesImage

    tau, G = np.linspace(0.02, 0.2, 300), np.geomspace(1e-3, 0.2, 400)
    T, Gm = np.meshgrid(tau, G, indexing="ij")
    v = np.round(np.clip(1.5 - T * 10 * (1 + np.log10(Gm / 1e-3) / 3), 0, 1) * 16) / 16
    done = np.ones_like(v, bool)
    done[200:, 250:] = False
    unsure = done & (np.abs(v - 0.5) < 0.2)
    d = plots.MapData("big", "stable_fraction", {"tau": tau, "G": G}, np.where(done, v, np.nan),
                      None, None, done, 1e-3, unsure, "95 % interval holds 0.5", None,
                      {"trials_per_cell": 16}, {})
    fig = plots.figure(d)
    ax = fig.axes[0]
    images = [a for a in ax.get_children() if isinstance(a, AxesImage)]
    assert len(images) == 2  # the colours, the unfinished cells' white
    assert images[0].get_array().shape == v.shape  # one pixel per cell: even in log G
    assert not [c for c in ax.collections if isinstance(c, (mc.PolyCollection, mc.QuadMesh))]
    assert sum(len(c.get_paths()) for c in ax.collections) <= 4  # merged hatch regions
    assert {"unfinished", "95 % interval holds 0.5"} <= set(legend_texts(ax))
    # a cell's colour is where the mesh of a small grid draws it: sample one cell's centre
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    i, j = 40, 10  # a done cell off the hatching
    assert not unsure[i, j] and done[i, j]
    px, py = ax.transData.transform((G[j], tau[i]))
    got = rgba[int(round(fig.bbox.height - py)), int(round(px)), :3] / 255
    want = np.array(images[0].cmap(images[0].norm(v[i, j]))[:3])
    np.testing.assert_allclose(got, want, atol=0.02)


# --- issue 30, item 6: colour scales that say what the numbers are -----------------------

TAU_L = {"tau": np.array([0.05, 0.1, 0.15]), "L": np.array([2.0, 5.0, 10.0])}


def test_a_signed_rate_is_drawn_on_a_diverging_scale_with_its_unit_and_its_infinities():
    value = np.array([[-2.0, 0.5, np.inf], [-1.0, 0.0, 3.0], [-np.inf, 1.0, 2.0]])
    fig = plots.figure(synthetic(TAU_L, "growth_rate", value))
    ax, bar = fig.axes[0], fig.axes[-1]
    mesh = ax.collections[0]
    assert mesh.cmap.name == "RdBu_r" and mesh.norm.vmin == -mesh.norm.vmax == -3.0
    assert "[1/s]" in bar.get_ylabel()
    texts = legend_texts(ax)
    assert "diverged (+inf)" in texts and "decayed below rounding (−inf)" in texts
    assert "never" not in texts


def test_a_constant_map_has_one_tick_at_its_value():
    fig = plots.figure(synthetic(TAU_L, "n_trials", np.full((3, 3), 16.0)))
    bar = fig.axes[-1]
    ticks = [t.get_text() for t in bar.get_yticklabels() if t.get_text()]
    assert ticks == ["16"], ticks


def test_a_time_of_zero_on_a_log_scale_is_named_not_drawn_as_the_fastest():
    value = np.array([[0.0, 0.5, 1.0], [0.0, 0.2, 2.0], [0.3, 0.4, 5.0]])
    fig = plots.figure(synthetic(TAU_L, "t_tau_median", value))
    ax = fig.axes[0]
    mesh = ax.collections[0]
    assert np.ma.count_masked(mesh.get_array()) == 2  # not coloured as 0.2 s
    assert any(t.startswith("0 s (from the start") for t in legend_texts(ax))


def test_an_edge_over_a_map_is_drawn_where_it_leaves_the_map():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    fig = plots.build(root / "results/edge_tau_L.h5", "stable_fraction", {},
                      root / "results/tau_L.h5")
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
    for c in ax.containers:  # the edge's error bars
        for ln in c.get_children():
            if hasattr(ln, "get_xdata"):
                x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
                ok = np.isfinite(x) & np.isfinite(y)
                assert (x[ok] >= x0).all() and (x[ok] <= x1).all()
                assert (y[ok] >= y0).all() and (y[ok] <= y1).all()
    assert ax.containers
