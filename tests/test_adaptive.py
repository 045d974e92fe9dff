"""Adaptive trials per cell and the interval datasets of sweep files: the study keys, the
rounds, reproducibility and resume, the file layout, and what info/plot make of it."""

import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from jaxsim import cli
from jaxsim.analysis import plots, summary
from jaxsim.engine import plan, progress, store, study, sweep
from jaxsim.model import confidence as C
from jaxsim.model.maps import INTERVAL_FIELDS, MAP_FIELDS
from sweep_helpers import assert_same, datasets, run  # noqa: E402

# release_band = inf: τ̂ released at hold_until, into the start transient, which is what makes
# one cell's trials differ (the comments below count on it)
BASE = """
name = "ad"
seed = 7
[params]
duration = 1.0
release_band = inf
[grid]
tau = [0.05, 0.1, 0.2]
L = [5, 10]
"""
# half_width 0.1 at 95 %: a cell of all-equal outcomes closes after 40 trials (its interval's
# width 1 − 0.025^(1/n) is 0.105 at n = 32, 0.088 at 40); the one cell with a failure among
# its trials (tau = 0.1, L = 10) needs 48; p = 1/2 would need 112 (the maximum)
HALF = BASE + "[adaptive]\nhalf_width = 0.1\nround = 8\n"
DECIDE = BASE + ("[adaptive]\ndecide = 0.5\nindifference = 0.2\nalpha = 0.05\nbeta = 0.05\n"
                 "round = 4\nmax_trials_per_cell = 40\n")


@pytest.fixture
def files(tmp_path):
    def make(text, name="ad"):
        p = tmp_path / f"{name}.toml"
        p.write_text(text)
        return p
    return make


@pytest.mark.slow
def test_every_cell_stops_when_its_rule_is_met(files, tmp_path):
    out = tmp_path / "h.h5"
    assert run(files(HALF), "-o", out) == 0
    s = study.load(files(HALF))
    top = s.trials_per_cell
    assert top == C.trials_for_half_width(0.95, 0.1, 8) >= C.trials_for_half_width(0.95, 0.1)
    with h5py.File(out) as f:
        n = f["n_trials"][()]
        stable = f["stable"][()]
        t_conv = f["t_conv"][()]
        assert f.attrs["adaptive"] == "half_width" and f.attrs["trials_per_cell"] == top
        assert f["done"][()].all() and f.attrs["complete"]
        sf, lo, hi = (f[k][()] for k in ("stable_fraction", "stable_fraction_lo",
                                         "stable_fraction_hi"))
    assert (n % 8 == 0).all() and (n >= 8).all() and (n <= top).all()
    assert top == 112 and len(np.unique(n)) > 1  # the cells did not all need the same
    for idx in np.ndindex(n.shape):
        m = int(n[idx])
        k = stable[idx][:m].sum()
        # the unused part is marked as not run: NaN floats, False booleans
        assert np.isnan(t_conv[idx][m:]).all() and not stable[idx][m:].any()
        assert not np.isnan(t_conv[idx][:m]).any()
        met = C.half_width_met(k, m, 0.95, 0.1)
        assert met or m == top
        assert not C.half_width_met(stable[idx][:m - 8].sum(), m - 8, 0.95, 0.1)  # not earlier
        np.testing.assert_allclose(sf[idx], k / m, rtol=1e-6)  # float32 maps
        l_, h_ = C.clopper_pearson(k, m, 0.95)
        np.testing.assert_allclose([lo[idx], hi[idx]], [l_, h_], rtol=1e-6)


@pytest.mark.slow
def test_decide_runs_walds_test_per_cell(files, tmp_path):
    out = tmp_path / "d.h5"
    assert run(files(DECIDE), "-o", out) == 0
    with h5py.File(out) as f:
        n, dec, stable = f["n_trials"][()], f["decision"][()], f["stable"][()]
        assert f["done"][()].all()
    for idx in np.ndindex(n.shape):
        m = int(n[idx])
        k = stable[idx][:m].sum()
        assert dec[idx] == C.sprt(k, m, 0.5, 0.2, 0.05, 0.05)
        assert dec[idx] != 0 or m == 40
    # tau = 0.05 is stable in every trial, tau = 0.2 never (tau_max = 0.15): decided fast
    assert (dec[0] == 1).all() and (dec[2] == -1).all() and (n[[0, 2]] <= 8).all()


@pytest.mark.slow
def test_trial_j_has_the_same_numbers_whatever_runs_it(files, tmp_path):
    ref = tmp_path / "ref.h5"
    assert run(files(HALF), "-o", ref) == 0
    for i, extra in enumerate([("--block", "16", "--devices", "1")]):
        out = tmp_path / f"v{i}.h5"
        assert run(files(HALF), "-o", out, *extra) == 0
        assert_same(datasets(ref), datasets(out))
    # and trial j of a cell is trial j of the fixed study with as many trials per cell
    fixed = tmp_path / "fixed.h5"
    top = study.load(files(HALF)).trials_per_cell
    assert run(files(BASE.replace("seed = 7", f"seed = 7\ntrials_per_cell = {top}")),
               "-o", fixed) == 0
    a, b = datasets(ref), datasets(fixed)
    ran = np.arange(top) < a["n_trials"][..., None]
    np.testing.assert_array_equal(a["t_conv"][ran], b["t_conv"][ran])


def test_interrupt_mid_round_then_resume_is_bit_identical(files, tmp_path):
    ref = tmp_path / "ref.h5"
    assert run(files(HALF), "-o", ref, "--block", "16") == 0
    out = tmp_path / "part.h5"
    pl = plan.plan(study.load(files(HALF)), block=16)
    stop = progress.Interrupt()
    stop.requested = True  # stops after the first two blocks of the first round's three
    assert not sweep.execute(pl, out, False, 16, 1, False, stop)
    with h5py.File(out) as f:
        assert not f["done"][()].any() and (f["n_trials"][()] == 0).all()
        assert not f.attrs["complete"]
    assert run(files(HALF), "-o", out, "--resume") == 0
    assert_same(datasets(ref), datasets(out))


def test_resume_settles_cells_a_kill_left_between_n_trials_and_done(files, tmp_path):
    ref = tmp_path / "ref.h5"
    assert run(files(HALF), "-o", ref) == 0
    out = tmp_path / "killed.h5"
    shutil.copy(ref, out)
    with h5py.File(out, "r+") as f:  # as if killed after n_trials, before maps and done
        for k in MAP_FIELDS + INTERVAL_FIELDS:
            f[k][...] = np.nan
        f["done"][...] = False
        f.attrs["complete"] = False
    assert run(files(HALF), "-o", out, "--resume") == 0
    assert_same(datasets(ref), datasets(out))


@pytest.mark.bench
def test_kill_9_then_resume(files, tmp_path):
    p = files(HALF, "long")
    ref = tmp_path / "ref.h5"
    assert run(p, "-o", ref, "--block", "16") == 0
    out = tmp_path / "killed.h5"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, "-m", "jaxsim", "sweep", str(p), "-o", str(out), "--quiet",
           "--block", "16", "--devices", "1"]
    rng = np.random.default_rng(1)
    for _ in range(2):
        proc = subprocess.Popen(cmd + (["--resume"] if out.exists() else []), env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 60
        while not out.exists() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(rng.uniform(1.0, 5.0))  # compile takes ~3 s: land in it or in a round
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    done = subprocess.run(cmd + (["--resume"] if out.exists() else ["--overwrite"]), env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert_same(datasets(ref), datasets(out))


def test_adaptive_file_reads_as_xarray_and_is_checked_for_damage(files, tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "x.h5"
    assert run(files(DECIDE), "-o", out) == 0
    ds = xr.open_dataset(out, engine="h5netcdf")
    for k in ("n_trials", "decision", "stable_fraction_lo", "t_tau_median_hi"):
        assert ds[k].dims == ("tau", "L"), k
    assert ds.t_conv.dims == ("tau", "L", "trial") and ds.sizes["trial"] == 40
    assert int(ds.n_trials.sum()) == int(ds.t_conv.notnull().sum())
    ds.close()
    with h5py.File(out, "r+") as f:
        del f["decision"]
    with pytest.raises(Exception, match="no dataset 'decision'"):
        store.open_jaxsim(out, "sweep")


@pytest.mark.bench
def test_fixed_sweep_files_carry_intervals_and_old_files_still_read(files, tmp_path, capsys):
    p = files(BASE.replace("seed = 7", "seed = 7\ntrials_per_cell = 16"), "fixed")
    out = tmp_path / "f.h5"
    assert run(p, "-o", out) == 0
    with h5py.File(out) as f:
        assert f.attrs["confidence"] == 0.95 and "n_trials" not in f
        k = f["stable"][()].sum(-1)
        lo, hi = C.clopper_pearson(k, 16, 0.95)
        np.testing.assert_allclose(f["stable_fraction_lo"][()], lo, rtol=1e-6)
        np.testing.assert_allclose(f["stable_fraction_hi"][()], hi, rtol=1e-6)
        t = np.sort(f["t_conv"][()], axis=-1)
        l_, u_ = C.median_ranks(16, 0.95)  # (4, 13) at n = 16
        assert (l_, u_) == (4, 13)
        np.testing.assert_array_equal(f["t_conv_median_lo"][()], t[..., l_ - 1])
        np.testing.assert_array_equal(f["t_conv_median_hi"][()], t[..., u_ - 1])
    text = summary.info(out)
    assert "widest 95 % interval: stable fraction" in text
    with h5py.File(out, "r+") as f:  # a file from before intervals
        for k in INTERVAL_FIELDS:
            del f[k]
        del f.attrs["confidence"]
    assert "no confidence intervals" in summary.info(out)
    assert plots.load(out).uncertain is None
    assert cli.main(["plot", str(out), "-o", str(tmp_path / "old.png")]) == 0
    before = out.read_bytes()
    assert run(p, "-o", out, "--resume") == 2  # refused in one line, the file untouched
    err = capsys.readouterr().err
    assert "from before confidence intervals" in err and len(err.strip().splitlines()) == 1
    assert out.read_bytes() == before


@pytest.mark.slow
def test_bonferroni_widens_every_interval_to_hold_jointly(files, tmp_path):
    p = files(BASE.replace("seed = 7", "seed = 7\ntrials_per_cell = 16\nbonferroni = true"))
    out = tmp_path / "b.h5"
    assert run(p, "-o", out) == 0
    with h5py.File(out) as f:
        assert np.isclose(f.attrs["cell_confidence"], 1 - 0.05 / 6)
        k = f["stable"][()].sum(-1)
        lo, _ = C.clopper_pearson(k, 16, 1 - 0.05 / 6)
        np.testing.assert_allclose(f["stable_fraction_lo"][()], lo, rtol=1e-6)
    assert "Bonferroni" in summary.info(out)


def test_plot_hatches_uncertain_cells_and_shows_where_the_trials_went(files, tmp_path):
    import matplotlib.pyplot as plt

    out = tmp_path / "d.h5"
    assert run(files(DECIDE), "-o", out) == 0
    d = plots.load(out)
    with h5py.File(out) as f:
        np.testing.assert_array_equal(d.uncertain, f["decision"][()] == 0)
    fig = plots.figure(d)
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert ("undecided" in labels) == bool(d.uncertain.any())
    plt.close(fig)
    n = plots.load(out, "n_trials")
    with h5py.File(out) as f:
        np.testing.assert_array_equal(n.value, f["n_trials"][()])
    assert cli.main(["plot", str(out), "--metric", "n_trials", "-o", str(tmp_path / "n.png")]) == 0
    # a fixed file: 4 trials per cell leave every interval around 0.5
    few = files(BASE.replace("seed = 7", "seed = 7\ntrials_per_cell = 4"), "few")
    out4 = tmp_path / "f4.h5"
    assert run(few, "-o", out4) == 0
    d4 = plots.load(out4)
    assert d4.uncertain.all()  # 4 of 4 stable: [0.40, 1]; 0 of 4: [0, 0.60]
    assert (plots.load(out4, "n_trials").value == 4).all()
    fig = plots.figure(d4)
    assert "95 % interval holds 0.5" in [t.get_text() for leg in fig.legends for t in
                                         leg.get_texts()]
    plt.close(fig)


BAD = [
    ("half_width = 0.0", "half_width=0.0 must be a number in (0, 0.5)"),
    ("half_width = 0.5", "half_width=0.5 must be a number in (0, 0.5)"),
    ("half_width = -0.1", "half_width=-0.1"),
    ("decide = 1.0\nindifference = 0.1\nmax_trials_per_cell = 32", "decide=1.0 must be"),
    ("decide = 0.0\nindifference = 0.1\nmax_trials_per_cell = 32", "decide=0.0 must be"),
    ("decide = 0.5\nindifference = 0.1\nalpha = 0.5\nmax_trials_per_cell = 32",
     "alpha=0.5 must be a number in (0, 0.5)"),
    ("decide = 0.5\nindifference = 0.1\nbeta = 0\nmax_trials_per_cell = 32", "beta=0"),
    ("decide = 0.9\nindifference = 0.2\nmax_trials_per_cell = 32", "must lie inside (0, 1)"),
    ("decide = 0.5\nmax_trials_per_cell = 32", "decide needs an indifference"),
    ("decide = 0.5\nindifference = 0.1", "decide needs max_trials_per_cell"),
    ("half_width = 0.1\nround = 0", "round=0 must be an integer"),
    ("half_width = 0.1\nround = 16\nmax_trials_per_cell = 8",
     "max_trials_per_cell=8 must be at least round=16"),
    ("half_width = 0.1\ndecide = 0.5", "exactly one rule"),
    ("half_width = 0.1\nalpha = 0.1", "alpha belongs to the decide rule"),
    ("half_width = 0.1\nrounds = 4", "unknown key 'rounds'; did you mean 'round'?"),
    ("half_width = 0.1\nmax_trials_per_cell = 64", "trials_per_cell=32 contradicts"),
    ("half_width = 1e-6", "half_width=1e-06 would need about 9.6e+11 trials per cell"),
]


@pytest.mark.parametrize("table,fragment", BAD)
def test_bad_adaptive_tables_exit_2_with_one_line_and_write_nothing(files, tmp_path, capsys,
                                                                    table, fragment):
    text = BASE + "[adaptive]\n" + table + "\n"
    if "contradicts" in fragment:
        text = text.replace("seed = 7", "seed = 7\ntrials_per_cell = 32")
    out = tmp_path / "out.h5"
    assert run(files(text), "-o", out) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists() and not list(tmp_path.glob("*.h5*"))


@pytest.mark.parametrize("line,fragment", [
    ("confidence = 1.0", "confidence=1.0 must be a number in (0, 1)"),
    ("confidence = 0", "confidence=0"),
    ("bonferroni = 1", "bonferroni=1 must be true or false"),
    ("adaptive = 3", "[adaptive] must be a table"),
])
def test_bad_confidence_keys(files, tmp_path, capsys, line, fragment):
    out = tmp_path / "out.h5"
    assert run(files(BASE.replace("seed = 7", f"seed = 7\n{line}")), "-o", out) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_an_explicit_trials_per_cell_is_the_maximum(files):
    s = study.load(files(BASE.replace("seed = 7", "seed = 7\ntrials_per_cell = 48")
                         + "[adaptive]\nhalf_width = 0.1\n"))
    assert s.trials_per_cell == 48 and s.adaptive.max_trials_per_cell == 48


def test_the_rule_enters_the_fingerprint(files):
    a = plan.plan(study.load(files(HALF)))
    b = plan.plan(study.load(files(HALF.replace("half_width = 0.1", "half_width = 0.09"))))
    c = plan.plan(study.load(files(BASE.replace("seed = 7", "seed = 7\nconfidence = 0.9\n"
                                                "trials_per_cell = 16"))))
    d = plan.plan(study.load(files(BASE.replace("seed = 7", "seed = 7\ntrials_per_cell = 16"))))
    e = plan.plan(study.load(files(BASE.replace("seed = 7", "seed = 7\nbonferroni = true\n"
                                                "trials_per_cell = 16"))))
    assert len({x.fingerprint() for x in (a, b, c, d, e)}) == 5
    # the defaults leave a study's fingerprint as it was before intervals existed
    explicit = plan.plan(study.load(files(BASE.replace(
        "seed = 7", "seed = 7\nconfidence = 0.95\nbonferroni = false\ntrials_per_cell = 16"))))
    assert explicit.fingerprint() == d.fingerprint()


def test_dask_refuses_an_adaptive_study_before_writing(files, tmp_path):
    pl = plan.plan(study.load(files(HALF)))
    out = tmp_path / "x.h5"
    with pytest.raises(Exception, match="local devices only"):
        sweep.execute(pl, out, False, 16, 1, False, None, executor=object())
    assert not out.exists()


EDGE = """name = "edge_ci"
seed = 3
trials_per_cell = 8
[params]
duration = 1.0
tau_known = 1
tau_max = 0.3
[grid]
tau = [0.1, 0.2]
[edge]
along = "L"
lo = 2.0
hi = 30.0
probes = 3
rtol = 0.2
"""


@pytest.mark.bench
def test_edge_files_carry_each_probes_intervals(files, tmp_path):
    out = tmp_path / "e.h5"
    assert cli.main(["edge", str(files(EDGE, "edge")), "-o", str(out), "--quiet"]) == 0
    with h5py.File(out) as f:
        n, k = f["probe_trials"][()], f["probe_successes"][()]
        lo, hi = f["stable_fraction_lo"][()], f["stable_fraction_hi"][()]
        ran = n > 0
        assert ran.any() and (n[ran] == 8).all()
        # the criterion is "stable": the probe's successes are its stable trials
        want_lo, want_hi = C.clopper_pearson(k[ran], n[ran], 0.95)
        np.testing.assert_allclose(lo[ran], want_lo, rtol=1e-12)
        np.testing.assert_allclose(hi[ran], want_hi, rtol=1e-12)
        assert np.isnan(lo[~ran]).all()
        for name in INTERVAL_FIELDS:
            assert f[name].shape == n.shape, name
        assert (f["t_conv_median_lo"][()][ran] <= f["t_conv_median_hi"][()][ran]).all()
    store.open_jaxsim(out, "edge").close()  # and the damage check knows them
