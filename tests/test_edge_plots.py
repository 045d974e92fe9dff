"""`jaxsim plot EDGE.h5`: the edge with its bracket, the contour, the theory curves and
`--over MAP.h5`, read back from the returned Figure."""

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from jaxsim import cli
from jaxsim.analysis import plots, theory
from jaxsim.engine import study, trace

# τ known to the observer, the paper's noise (it excites the unstable mode within the short
# run): the L-edge of `stable` lies near the Euler boundary (31.1, 15.6 and 7.8 /s at
# τ = 0.05, 0.1, 0.2 s); L in [2, 20] holds no edge at τ = 0.05.
EDGE = """name = "{name}"
seed = 2
trials_per_cell = 4
[params]
duration = 2.0
tau_known = 1
tau_max = 0.25
[grid]
{grid}
[edge]
along = "L"
lo = 2.0
hi = 20.0
log = true
rtol = 0.05
criterion = "stable"
probes = 4
"""
MAP = """name = "map"
seed = 1
trials_per_cell = 2
[params]
duration = 2.0
tau_known = 1
tau_max = 0.25
[grid]
tau = [0.05, 0.1, 0.2]
L = [4, 10, 20]
"""


def write(d, name, text):
    p = d / f"{name}.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("edgeplots")
    one = write(d, "one", EDGE.format(name="one", grid="tau = [0.05, 0.1, 0.2]"))
    two = write(d, "two", EDGE.format(name="two", grid="tau = [0.05, 0.1, 0.2]\n"
                                      "G = [0.01, 0.02]"))
    mp = write(d, "map", MAP)
    for p in (one, two):
        assert cli.main(["edge", str(p), "-o", str(d / f"{p.stem}.h5"), "--quiet"]) == 0
    assert cli.main(["sweep", str(mp), "-o", str(d / "map.h5"), "--quiet"]) == 0
    return d


def texts(ax):
    """The labels of the figure's legend (one, below the panels, for all of them)."""
    return [t.get_text() for leg in ax.figure.legends for t in leg.get_texts()]


@pytest.mark.bench
def test_one_base_axis_draws_the_edge_with_its_bracket_and_theory(files):
    e = plots.load_edge(files / "one.h5")
    assert list(e.axes) == ["tau"] and e.along == "L"
    assert not e.found[0] and e.found[1:].all()  # no edge in [2, 20] at τ = 0.05
    fig = plots.edge_figure(e)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "tau [s]" and ax.get_ylabel() == "edge of L [1/s]"
    assert ax.get_yscale() == "log"  # the k-section ran in log(L)
    (bars,) = ax.containers  # the edge as points with the bracket as error bars
    _, y = bars.lines[0].get_data()
    np.testing.assert_array_equal(y, e.edge[1:])
    segs = bars.lines[2][0].get_segments()  # one vertical segment per found cell: [lo, hi]
    np.testing.assert_allclose([[s[0, 1], s[1, 1]] for s in segs],
                               np.c_[e.lo[1:], e.hi[1:]], rtol=1e-12)
    legend = texts(ax)
    assert "no edge in [2, 20]" in legend
    assert any("pi/2" in t for t in legend)
    euler = next(ln for ln in ax.get_lines() if "forward Euler, dt = 0.001" in ln.get_label())
    tx, ty = euler.get_data()
    assert np.interp(0.1, tx, ty) == pytest.approx(float(theory.euler_boundary_L(0.1, 1e-3)),
                                                   rel=1e-3)
    # the traced edge lies within the rtol of the bracket (5 %) and a short run's bias of
    # the Euler boundary: checks that the figure plots the file, not the theory
    assert np.all(np.abs(e.edge[1:] / theory.euler_boundary_L(e.axes["tau"][1:], 1e-3) - 1)
                  < 0.15)
    assert "study 'one': edge of L ('stable', level 0.5)" in fig._suptitle.get_text()


@pytest.mark.slow
def test_two_base_axes_draw_a_contour_with_missing_edges_hatched(files):
    e = plots.load_edge(files / "two.h5")
    fig = plots.edge_figure(e)
    ax = fig.axes[0]
    from matplotlib.contour import ContourSet

    assert ax.get_xlabel() == "G [s²/rad, s/rad]" and ax.get_ylabel() == "tau [s]"
    filled = [c for c in ax.collections if isinstance(c, ContourSet) and c.filled]
    assert len(filled) == 1
    finite = e.edge[np.isfinite(e.edge)]
    assert filled[0].levels[0] == pytest.approx(finite.min()) and \
        filled[0].levels[-1] == pytest.approx(finite.max())  # the levels span the edges
    bar = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert bar and bar[0].get_ylabel() == "edge of L [1/s]"
    assert "no edge in [2, 20]" in texts(ax)  # the τ = 0.05 row


def test_over_a_sweep_map_of_the_same_axes(files, tmp_path):
    m = plots.load(files / "map.h5")
    fig = plots.edge_figure(plots.load_edge(files / "one.h5"), m)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "L [1/s]" and ax.get_ylabel() == "tau [s]"  # the map's axes
    (bars,) = ax.containers
    _, y = bars.lines[0].get_data()  # L on x: the edge; τ on y: the base axis
    np.testing.assert_array_equal(y, [0.1, 0.2])
    legend = texts(ax)
    assert any("edge of L" in t for t in legend) and any("pi/2" in t for t in legend)
    assert "edge of L from 'one'" in fig._suptitle.get_text()
    out = tmp_path / "over.png"
    assert cli.main(["plot", str(files / "one.h5"), "--over", str(files / "map.h5"),
                     "-o", str(out)]) == 0 and out.stat().st_size > 0


def test_cli_writes_beside_the_input(files):
    assert cli.main(["plot", str(files / "one.h5")]) == 0
    assert (files / "one.png").exists()


class StopAfter:
    """An interrupt requested from its (n+1)-th look on: with round 0 in one block, the look
    after that block says go on and the look after the round is written says stop."""

    def __init__(self, n):
        self.n = n

    @property
    def requested(self):
        self.n -= 1
        return self.n < 0


@pytest.mark.bench
def test_unfinished_trace_marks_open_brackets(files, tmp_path):
    ep = trace.edge_plan(study.load(files / "one.toml"), block=64)  # round 0: 48 trials
    assert not trace.execute(ep, tmp_path / "part.h5", False, 64, 1, False, StopAfter(1))
    e = plots.load_edge(tmp_path / "part.h5")
    assert e.finished[0] and not e.found[0]  # no edge: finished after round 0
    assert e.found[1:].all() and not e.finished[1:].any()  # brackets still 3 probes wide
    assert "unfinished (bracket open)" in texts(plots.edge_figure(e).axes[0])


@pytest.mark.parametrize("edge, args, fragment", [
    ("one", ["--metric", "t_conv"], "--metric t_conv draws a sweep map; an edge file has none"),
    ("one", ["--select", "G=0.01"], "--select G: no such base axis; base axes: tau"),
    ("one", ["--select", "tau=0.1"], "no base axis left to draw against (edge of L: "),
    ("one", ["--over", "{d}/two.h5"], "not a jaxsim sweep file"),
    ("two", ["--over", "{d}/map.h5"], "the map's axes are tau, L; the edge needs G, tau"),
    ("one", ["--over", "{d}/map.h5", "--select", "x=1"], "--select x: no such axis in"),
])
def test_bad_edge_plot_arguments_exit_2_with_one_line(files, capsys, edge, args, fragment):
    args = [a.format(d=files) for a in args]
    assert cli.main(["plot", str(files / f"{edge}.h5"), *args]) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1, err


def test_over_needs_an_edge_file_first(files, capsys):
    assert cli.main(["plot", str(files / "map.h5"), "--over", str(files / "map.h5")]) == 2
    assert "give the edge file first" in capsys.readouterr().err


def synthetic(**kw):
    """An EdgeData without a run: three cells, the middle one not monotone."""
    base = {"study": "syn", "along": "tau", "criterion": "decaying", "level": 0.5,
            "log": False, "axes": {"L": np.array([5.0, 10.0, 20.0])},
            "edge": np.array([0.3, 0.156, 0.078]), "lo": np.array([0.299, 0.1559, 0.0779]),
            "hi": np.array([0.301, 0.1561, 0.0781]), "found": np.ones(3, bool),
            "finished": np.ones(3, bool), "monotone": np.array([True, False, True]),
            "span": (0.01, 0.5), "dt": 1e-3}
    return plots.EdgeData(**{**base, **kw})


def test_delay_edge_over_a_gain_inverts_the_theory_and_flags_non_monotone_cells():
    """along = tau over a base axis L: the curves are τ(L), L·τ = π/2 and the Euler boundary
    inverted (it falls monotonically in τ); to 1e-3, the interpolation's error on 4 000 points."""
    fig = plots.edge_figure(synthetic())
    ax = fig.axes[0]
    assert ax.get_xlabel() == "L [1/s]" and ax.get_ylabel() == "edge of tau [s]"
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    lx, ly = lines[r"$L\tau = \pi/2$ (Lemma 2)"].get_data()
    np.testing.assert_allclose(lx * ly, np.pi / 2, rtol=1e-12)
    ex, ey = lines["exact boundary of forward Euler, dt = 0.001 s"].get_data()
    ok = np.isfinite(ey)
    np.testing.assert_allclose(theory.euler_boundary_L(ey[ok], 1e-3), ex[ok], rtol=1e-3)
    flagged = lines["not monotone: a round saw the criterion flip more than once"]
    np.testing.assert_array_equal(flagged.get_data()[0], [10.0])


def test_no_theory_unless_a_gain_and_a_delay():
    fig = plots.edge_figure(synthetic(along="noise_std", axes={"G": np.array([0.01, 0.02,
                                                                              0.04])}))
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert not any("Lemma 2" in t or "Euler" in t for t in labels)


def test_over_a_map_with_along_on_its_y_axis_keeps_the_maps_scales_and_labels(files):
    """The map (tau on y, L on x) and an edge of tau over L: drawn in the map's frame, with
    neither the edge's log scale nor its labels imposed on it."""
    m = plots.load(files / "map.h5")
    alone = plots.figure(m).axes[0]
    e = synthetic(log=False, axes={"L": np.array([4.0, 10.0, 20.0])})
    ax = plots.edge_figure(e, m).axes[0]
    assert ax.get_ylabel() == "tau [s]" and ax.get_xlabel() == "L [1/s]"
    assert (ax.get_yscale(), ax.get_xscale()) == (alone.get_yscale(), alone.get_xscale())
    for get in ("get_xlim", "get_ylim"):  # the map whole; wider only where the edge leaves
        (a0, a1), (b0, b1) = sorted(getattr(alone, get)()), sorted(getattr(ax, get)())
        assert b0 <= a0 and a1 <= b1, get  # it (issue 30: an edge was clipped there)
    (bars,) = ax.containers
    x, y = bars.lines[0].get_data()
    np.testing.assert_array_equal(x, [4.0, 10.0, 20.0])
    np.testing.assert_array_equal(y, e.edge)
