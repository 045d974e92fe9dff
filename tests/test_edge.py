"""jaxsim edge: the k-section, the [edge] table, the file, and the edge against theory."""

import h5py
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from jaxsim import cli
from jaxsim.analysis import theory
from jaxsim.engine import edge as E
from jaxsim.engine import study as S
from jaxsim.errors import JaxsimError

THEORY = """name = "edge_theory"
seed = 0
trials_per_cell = 1
[params]
duration = {duration}
dt = {dt}
dtype = "float64"
tau_known = 1
tau_max = 0.35
noise_std = 0.0
eh0_x = 1e-3
eh0_y = 1e-3
diverge_pos = 1e9
[grid]
tau = [{tau}]
[edge]
along = "L"
lo = {lo}
hi = {hi}
criterion = "decaying"
"""


def edge_cli(tmp_path, text, *extra, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "e.h5"
    return cli.main(["edge", str(path), "-o", str(out), "--quiet", *map(str, extra)]), out


@pytest.mark.slow
@settings(max_examples=3, deadline=None)
@given(st.integers(10, 120), st.sampled_from([1e-3, 2e-3]))
def test_decaying_edge_is_the_euler_boundary(tmp_path_factory, N, dt):
    """The traced L-edge (τ = N·dt, τ̂ = τ, no noise, ê in x and y) agrees with the exact
    forward-Euler boundary (Levin–May) to 0.1 %: the final bracket is 0.1 % wide and the
    sign of growth_rate is right that close to the boundary (runs of 20 s)."""
    tau = N * dt
    text = THEORY.format(duration=20.0, dt=dt, tau=tau, lo=1.2 / tau, hi=1.9 / tau)
    rc, out = edge_cli(tmp_path_factory.mktemp("e"), text, "--overwrite")
    assert rc == 0
    with h5py.File(out) as f:
        edge = float(f["edge"][0])
        assert bool(f["found"][0]) and bool(f["monotone"][0])
        assert f["edge_lo"][0] <= edge <= f["edge_hi"][0]
    exact = float(theory.euler_boundary_L(tau, dt))
    assert abs(edge / exact - 1) < 1e-3, (edge, exact)


ANY_START = """name = "edge_any_start"
seed = 0
trials_per_cell = 1
[params]
duration = 20.0
dt = 1e-3
dtype = "float64"
integrator = "{integrator}"
tau_known = 1
tau_max = 0.35
noise_std = 0.0
eh0_x = {ex}
eh0_y = {ey}
eh0_theta_deg = {et}
diverge_pos = 1e9
[grid]
tau = [{tau}]
[edge]
along = "L"
lo = {lo}
hi = {hi}
log = {log}
criterion = "decaying"
"""


def _error(limit):  # an initial estimation error in one channel: zero, or up to ±limit
    return st.one_of(st.just(0.0), st.floats(-limit, limit).filter(lambda x: abs(x) > 1e-5))


@pytest.mark.bench
@settings(max_examples=6, deadline=None)
@given(tau=st.floats(0.02, 0.3), on_grid=st.booleans(),
       integrator=st.sampled_from(["euler", "heun"]),
       ex=_error(0.01), ey=_error(0.01), et=_error(2.0),
       below=st.floats(0.80, 0.995), above=st.floats(1.005, 1.25), log=st.booleans())
def test_decaying_edge_does_not_depend_on_the_start(tmp_path_factory, tau, on_grid,
                                                    integrator, ex, ey, et, below, above, log):
    """The traced L-edge (τ̂ = τ, no noise) is the exact discrete boundary (forward Euler or
    Heun) to 0.1 % whatever the initial estimation error: x, y up to 1 cm, θ up to 2°, zero
    in some channels; τ on and off the 1 ms grid; a random bracket around the boundary.
    0.1 % is the final bracket's width (rtol 1e-3); mode_rate's sign is right that close to
    the boundary (the heading channel is an exact scalar mode; docs/edge.md)."""
    assume(ex or ey or et)
    if on_grid:
        tau = round(tau, 3)
    exact = float((theory.euler_boundary_L if integrator == "euler"
                   else theory.heun_boundary_L)(tau, 1e-3))
    text = ANY_START.format(integrator=integrator, ex=ex, ey=ey, et=et, tau=repr(tau),
                            lo=below * exact, hi=above * exact, log=str(log).lower())
    rc, out = edge_cli(tmp_path_factory.mktemp("e"), text, "--overwrite")
    assert rc == 0
    with h5py.File(out) as f:
        edge = float(f["edge"][0])
        assert bool(f["found"][0]) and bool(f["monotone"][0])
    assert abs(edge / exact - 1) < 1e-3, (edge, exact)


def test_ksection_finds_a_step_and_flags_non_monotone():
    spec = E.EdgeSpec(along="L", lo=0.0, hi=10.0, rtol=1e-4, probes=8)
    truth = np.array([3.14159, 7.5])  # two cells; criterion: x < edge
    b = E.start((2,))
    for r in range(E.max_rounds(spec)):
        if not b.open.any():
            break
        v = E.probe_values(b, r, spec)
        b = E.update(b, r, v, v < truth[:, None], spec)
    assert not b.open.any() and b.found.all() and b.monotone.all()
    assert np.all((b.lo <= truth) & (truth <= b.hi))
    assert np.all(b.hi - b.lo <= 1e-4 * b.hi * (1 + 1e-9))
    # a criterion that flips three times across round 0: the first change from lo, flagged
    v = E.probe_values(E.start(()), 0, spec)
    b = E.update(E.start(()), 0, v, (v < 2) | ((v > 5) & (v < 7)), spec)
    assert not b.monotone and b.lo < 2 < b.hi
    # no change inside [lo, hi]: not found, NaN edge
    b = E.update(E.start(()), 0, v, np.ones_like(v, bool), spec)
    assert not b.found and np.isnan(b.edge(spec)) and not b.open


def test_log_kscetion_round_bound_is_enough():
    spec = E.EdgeSpec(along="G", lo=1e-4, hi=1.0, log=True, rtol=1e-3, probes=8)
    b = E.start(())
    r = 0
    while b.open:
        v = E.probe_values(b, r, spec)
        b = E.update(b, r, v, v < 0.0317, spec)
        r += 1
    assert r <= E.max_rounds(spec) and b.hi / b.lo - 1 <= 1e-3 * (1 + 1e-9)


BAD = [
    ('along = "trajectory"', "along='trajectory' is not a numeric parameter"),
    ('along = "seed"', "along='seed' is not a numeric parameter"),
    ('along = "L"\nlo = 5.0\nhi = 5.0', "lo=5 must be below hi=5"),
    ('along = "e0_x"\nlo = -1.0\nhi = 1.0\nlog = true', "log search needs lo > 0"),
    ('along = "L"\nrtol = 0.0', "rtol=0 must be in (0, 1)"),
    ('along = "L"\nrtol = 1.0', "rtol=1 must be in (0, 1)"),
    ('along = "L"\ncriterion = "stabel"', "criterion='stabel' is unknown"),
    ('along = "L"\nlevel = 1.0', "level=1 must be in (0, 1)"),
    ('along = "L"\nlevel = 0.0', "level=0 must be in (0, 1)"),
    ('along = "duration"', "along='duration' is also set under [params]"),
    ('along = "L"\nprobes = 1', "probes=1 must be an integer"),
]


@pytest.mark.parametrize("table,message", BAD)
def test_bad_edge_table_exits_2_and_writes_nothing(tmp_path, capsys, table, message):
    lines = [ln for ln in table.splitlines()]
    keys = {ln.split("=")[0].strip() for ln in lines}
    lines += [x for x in ("lo = 1.0", "hi = 30.0") if x.split("=")[0].strip() not in keys]
    text = ('name = "bad"\n[params]\nduration = 1.0\n[grid]\ntau = [0.1]\n[edge]\n'
            + "\n".join(lines) + "\n")
    rc, out = edge_cli(tmp_path, text)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists() and not list(tmp_path.glob("*.h5*"))
    assert len(err.splitlines()) == 1 and "s.toml: [edge]" in err and message in err, err


EASY = """name = "easy"
seed = 3
trials_per_cell = 4
[params]
duration = 2.0
tau_known = 1
tau_max = 0.3
[grid]
tau = [0.1, 0.2]
[edge]
along = "L"
lo = 2.0
hi = 40.0
log = true
rtol = 0.01
criterion = "stable"
level = 0.5
probes = 4
"""


def read(path):
    with h5py.File(path) as f:
        return {k: f[k][()] for k in f}


@pytest.mark.slow
def test_edge_file_is_independent_of_block_and_resumes_bit_identical(tmp_path):
    rc, out = edge_cli(tmp_path, EASY)
    assert rc == 0
    a = read(out)
    assert a["round_done"].any() and a["found"].all()
    np.testing.assert_array_equal(a["probe_fraction"] * a["probe_trials"],
                                  a["probe_successes"] * (a["probe_trials"] > 0))
    rc, _ = edge_cli(tmp_path, EASY, "--overwrite", "--block", "16", "--devices", "1")
    b = read(out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # as if killed after round 0: forget the later rounds, then resume
    with h5py.File(out, "r+") as f:
        f["round_done"][1:] = False
        f.attrs["complete"] = False
    rc, _ = edge_cli(tmp_path, EASY, "--resume")
    assert rc == 0
    c = read(out)
    for k in a:
        np.testing.assert_array_equal(a[k], c[k], err_msg=k)
    # xarray reads it with its coordinates
    xr = pytest.importorskip("xarray")
    ds = xr.open_dataset(out, engine="h5netcdf", phony_dims="access")
    assert set(ds["probe_value"].dims) == {"tau", "round", "probe"}


def test_study_without_edge_is_refused(tmp_path, capsys):
    rc, out = edge_cli(tmp_path, 'name = "x"\n[grid]\ntau = [0.1]\n')
    assert rc == 2 and "no [edge] table" in capsys.readouterr().err


def test_along_in_grid_is_left_out_of_the_base():
    s = S.from_dict({"grid": {"tau": [0.1, 0.2], "L": [1.0, 2.0]},
                     "edge": {"along": "L", "lo": 1.0, "hi": 3.0}})
    assert list(s.base_grid) == ["tau"] and list(s.grid) == ["tau", "L"]
    with pytest.raises(JaxsimError, match="overlaps"):
        S.from_dict({"grid": {"L1": [1.0]}, "edge": {"along": "L", "lo": 1.0, "hi": 3.0}})


def test_rounds_left_is_exact_after_round_0():
    """The progress bar's total: after round 0 a found cell's remaining rounds are known
    exactly (each round narrows by probes + 1), so the bar ends where it said it would."""
    for spec in (E.EdgeSpec(along="L", lo=2.0, hi=40.0, log=True, rtol=1e-3, probes=8),
                 E.EdgeSpec(along="L", lo=0.0, hi=10.0, rtol=1e-4, probes=5)):
        truth = np.array([3.3, 7.9, 100.0])  # the last has no edge in [lo, hi]
        b = E.start((3,))
        assert (E.rounds_left(b, 0, spec) == E.max_rounds(spec)).all()
        ran = np.zeros(3, int)
        predicted = None
        for r in range(E.max_rounds(spec)):
            if not b.open.any():
                break
            ran += b.open
            v = E.probe_values(b, r, spec)
            b = E.update(b, r, v, v < truth[:, None], spec)
            if r == 0:
                predicted = 1 + E.rounds_left(b, 1, spec)
        np.testing.assert_array_equal(ran[:2], predicted[:2])
        assert ran[2] == 1 and predicted[2] == 1  # no edge: round 0 only


def test_one_progress_bar_over_the_whole_trace(tmp_path, monkeypatch):
    from jaxsim.engine import trace

    bars = []

    class Recorder(trace.Progress):
        def __init__(self, total, enabled):
            super().__init__(total, False)
            self.totals = [total]
            bars.append(self)

        def update(self, n):
            super().update(n)
            self.totals.append(self.total)

    monkeypatch.setattr(trace, "Progress", Recorder)
    rc, out = edge_cli(tmp_path, EASY)
    assert rc == 0
    (bar,) = bars  # one bar, not one per round
    with h5py.File(out) as f:
        assert f["round_done"][()].sum() > 1
        assert bar.done == f["trials"][()].sum() == bar.total  # it ends full
    assert bar.totals[0] >= bar.total  # the first total is the bound


@pytest.mark.bench
def test_sigint_stops_the_trace_and_resume_ends_bit_identical(tmp_path):
    """Ctrl-C (SIGINT) stops after the block in flight with exit 130 and the resume command;
    --resume then ends bit-identical to an uninterrupted trace."""
    import signal
    import subprocess
    import sys
    import time

    text = EASY.replace("trials_per_cell = 4", "trials_per_cell = 16")
    path = tmp_path / "long.toml"
    path.write_text(text)
    ref = tmp_path / "ref.h5"
    assert cli.main(["edge", str(path), "-o", str(ref), "--quiet"]) == 0
    out = tmp_path / "int.h5"
    cmd = [sys.executable, "-m", "jaxsim", "edge", str(path), "-o", str(out), "--quiet",
           "--block", "16", "--devices", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not out.exists() and time.time() < deadline:  # the file is laid out before the
        time.sleep(0.05)  # first block compiles: a SIGINT now lands inside the trace
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == cli.EXIT_INTERRUPTED, err
    assert "--resume" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("jaxsim edge: interrupted: ")
    with h5py.File(out) as f:
        assert not f.attrs["complete"] and not f["round_done"][()].all()
    assert cli.main(["edge", str(path), "-o", str(out), "--quiet", "--resume"]) == 0
    a, b = read(ref), read(out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_edge_that_may_need_more_than_max_trials_is_refused_up_front(tmp_path, capsys):
    rc, out = edge_cli(tmp_path, EASY, "--max-trials", "100")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists() and len(err.splitlines()) == 1
    assert "up to 2 cells × 4 rounds × 4 probes × 4 trials = 128 trials" in err  # the bound
    assert "more than --max-trials 100" in err and "raise rtol" in err, err


def test_overwrite_replaces_only_a_file_of_its_kind(tmp_path, capsys):
    """--overwrite replaces an edge file (see the block test above) but not another HDF5 file
    or a figure: one line, the file unchanged."""
    for name, make in (("e.h5", lambda p: h5py.File(p, "w").close()),
                       ("e.h5", lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 32))):
        out = tmp_path / name
        out.unlink(missing_ok=True)
        make(out)
        before = out.read_bytes()
        rc, _ = edge_cli(tmp_path, EASY, "--overwrite")
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "not a jaxsim edge file" in err, err
        assert out.read_bytes() == before
