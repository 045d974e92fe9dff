"""The sweep engine: one compile, block/device invariance, streaming, resume, layout."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from jaxsim import cli
from jaxsim.engine import blocks, plan, progress, study, sweep
from jaxsim.model.metrics import OUTCOME_FIELDS
from sweep_helpers import assert_same, datasets, run  # noqa: E402

STUDY = """
name = "tiny"
description = "a small test study"
seed = 7
trials_per_cell = 5
[params]
duration = 1.0
[grid]
tau = [0.05, 0.1, 0.2]
L = [5, 10]
"""


@pytest.fixture
def study_file(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    return p


@pytest.mark.slow
def test_one_compilation_per_sweep_whatever_the_values(study_file, tmp_path):
    blocks.compiled.cache_clear()
    before = blocks.TRACES["count"]
    assert run(study_file, "-o", tmp_path / "a.h5", "--block", "16") == 0  # 30 trials: 2 blocks
    assert blocks.TRACES["count"] == before + 1
    other = tmp_path / "other.toml"
    other.write_text(STUDY.replace("[0.05, 0.1, 0.2]", "[0.01, 0.07, 0.13]")
                     .replace("[5, 10]", "[3, 4]"))
    assert run(other, "-o", tmp_path / "b.h5", "--block", "16") == 0
    assert blocks.TRACES["count"] == before + 1  # same shapes: no new trace


@pytest.mark.slow
def test_results_do_not_depend_on_block_size_or_devices(study_file, tmp_path):
    import jax

    ref = tmp_path / "ref.h5"
    assert run(study_file, "-o", ref) == 0
    variants = [("--block", "16", "--devices", "1"), ("--block", "48", "--devices", "1")]
    if len(jax.local_devices()) > 1:
        variants.append(("--block", "16", "--devices", "2"))
    for i, extra in enumerate(variants):
        out = tmp_path / f"v{i}.h5"
        assert run(study_file, "-o", out, *extra) == 0
        assert_same(datasets(ref), datasets(out))


def test_layout_reads_as_a_labelled_xarray_dataset(study_file, tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "x.h5"
    assert run(study_file, "-o", out) == 0
    ds = xr.open_dataset(out, engine="h5netcdf")
    assert dict(ds.sizes) == {"tau": 3, "L": 2, "trial": 5}
    np.testing.assert_allclose(ds.tau.values, [0.05, 0.1, 0.2])
    for k in OUTCOME_FIELDS:
        assert ds[k].dims == ("tau", "L", "trial"), k
    for k in ("stable_fraction", "diverged_fraction", "t_conv_median", "t_conv_p90",
              "t_tau_median", "done"):
        assert ds[k].dims == ("tau", "L"), k
    assert ds.done.values.all() and bool(ds.attrs["complete"])
    assert ds.attrs["seed"] == 7 and ds.attrs["trials_per_cell"] == 5
    assert ds.attrs["study_text"] == STUDY and "jax_version" in ds.attrs
    assert ds.attrs["duration"] == 1.0 and ds.attrs["band_pos"] == 0.05
    # the maps are the statistics of the per-trial variables
    np.testing.assert_allclose(ds.stable_fraction, ds.stable.mean("trial"))
    # tau = 0.2 s exceeds tau_max = 0.15 s: τ̂ cannot reach it and no trial converges
    assert (ds.stable_fraction.sel(tau=0.2) == 0).all()
    assert (ds.stable_fraction.sel(tau=0.05) == 1).all()
    ds.close()


@pytest.mark.slow
def test_interrupted_sweep_resumes_to_the_uninterrupted_result(tmp_path):
    study_file = tmp_path / "more.toml"  # 120 trials: 8 blocks of 16
    study_file.write_text(STUDY.replace("trials_per_cell = 5", "trials_per_cell = 20"))
    ref = tmp_path / "ref.h5"
    assert run(study_file, "-o", ref) == 0
    out = tmp_path / "part.h5"
    pl = plan.plan(study.load(study_file), block=16)
    stop = progress.Interrupt()
    real_write = sweep.write

    def write_then_stop(f, pl, trials, result):
        real_write(f, pl, trials, result)
        if f["done"][()].any():  # Ctrl-C in the second block, as the first cell is done
            stop.request()
    sweep.write = write_then_stop
    try:  # the block in flight is written, nothing more (issue 30: not the one behind it)
        assert not sweep.execute(pl, out, False, 16, 1, False, stop)
    finally:
        sweep.write = real_write
    part = datasets(out)
    assert part["done"].sum() == 1  # 32 trials written: one cell of 20 finished, one begun
    written = ~np.isnan(part["t_conv"].reshape(-1, 20))  # unwritten trials hold the NaN fill
    assert written[0].all() and written[1, :12].all() and not written[1, 12:].any()
    with h5py.File(out) as f:
        assert not f.attrs["complete"]
    assert run(study_file, "-o", out, "--resume") == 0
    assert_same(datasets(ref), datasets(out))


def _sweep_cmd(study_file, out, *extra):
    return [sys.executable, "-m", "jaxsim", "sweep", str(study_file), "-o", str(out), "--quiet",
            "--block", "16", "--devices", "1", *extra]


@pytest.mark.slow
def test_kill_9_at_random_moments_then_resume(study_file, tmp_path):
    long = tmp_path / "long.toml"  # 60 blocks of 16 trials: a kill lands mid-sweep
    long.write_text(STUDY.replace("trials_per_cell = 5", "trials_per_cell = 160")
                    .replace("duration = 1.0", "duration = 2.0"))
    ref = tmp_path / "ref.h5"
    assert run(long, "-o", ref, "--block", "64") == 0
    out = tmp_path / "killed.h5"
    rng = np.random.default_rng(0)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    for attempt in range(3):
        extra = ("--resume",) if out.exists() else ()
        proc = subprocess.Popen(_sweep_cmd(long, out, *extra), env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 60
        while not out.exists() and time.time() < deadline:  # wait for the sweep to start
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 1.5))  # then kill at a random moment of the writing
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    extra = ("--resume",) if out.exists() else ("--overwrite",)
    done = subprocess.run(_sweep_cmd(long, out, *extra), env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert_same(datasets(ref), datasets(out))


def test_sigint_stops_cleanly_and_says_how_to_resume(study_file, tmp_path):
    long = tmp_path / "long.toml"
    long.write_text(STUDY.replace("trials_per_cell = 5", "trials_per_cell = 400")
                    .replace("duration = 1.0", "duration = 2.0"))
    out = tmp_path / "int.h5"
    proc = subprocess.Popen(_sweep_cmd(long, out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not out.exists() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == cli.EXIT_INTERRUPTED, err
    assert "--resume" in err and "Traceback" not in err
    with h5py.File(out) as f:  # a valid file
        assert not f.attrs["complete"] and f["done"][()].sum() < f["done"].size


def test_existing_output_is_never_touched_without_resume_or_overwrite(study_file, tmp_path,
                                                                      capsys):
    out = tmp_path / "x.h5"
    out.write_bytes(b"precious")
    assert run(study_file, "-o", out) == 2
    assert out.read_bytes() == b"precious"
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1


def test_resume_refuses_a_file_of_another_study(study_file, tmp_path, capsys):
    out = tmp_path / "x.h5"
    assert run(study_file, "-o", out) == 0
    before = out.read_bytes()
    other = tmp_path / "other.toml"
    other.write_text(STUDY.replace("seed = 7", "seed = 8"))
    assert run(other, "-o", out, "--resume") == 2
    assert "another study" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert run(study_file, "-o", out, "--resume", "--set", "G=0.03") == 2  # other parameters


def test_overwrite_replaces_a_sweep_file_only(study_file, tmp_path):
    out = tmp_path / "x.h5"
    out.write_bytes(b"old")  # not a jaxsim sweep file: --overwrite refuses to replace it
    assert run(study_file, "-o", out, "--overwrite") == 2
    assert out.read_bytes() == b"old"
    out.unlink()
    assert run(study_file, "-o", out, "--set", "G=0.02") == 0
    assert run(study_file, "-o", out, "--overwrite") == 0  # a sweep file is replaced
    assert datasets(out)["done"].all()


def test_max_trials_refuses_up_front(study_file, tmp_path, capsys):
    out = tmp_path / "x.h5"
    assert run(study_file, "-o", out, "--max-trials", "10") == 2
    assert "30 trials is more than --max-trials 10" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_static_axis_compiles_once_per_value_and_labels_strings(tmp_path):
    p = tmp_path / "ws.toml"
    p.write_text('name = "ws"\ntrials_per_cell = 2\n[params]\nduration = 0.5\n'
                 '[grid]\nw_source = ["oracle", "differentiator"]\nG = [0.01, 0.02]\n')
    out = tmp_path / "ws.h5"
    assert run(p, "-o", out) == 0
    d = datasets(out)
    assert [s.decode() for s in d["w_source"]] == ["oracle", "differentiator"]
    assert d["stable"].shape == (2, 2, 2) and d["done"].all()


def test_progress_summary_and_info(study_file, tmp_path, capsys):
    out = tmp_path / "x.h5"
    assert cli.main(["sweep", str(study_file), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "stable fraction overall" in text and "for L in:" in text
    # per value of tau (no averaging over it): the stable range of L
    assert "  tau = 0.05: 5–10\n" in text and "  tau = 0.2: none\n" in text
    assert cli.main(["info", str(out)]) == 0
    info = capsys.readouterr().out
    assert "axis tau: 3 values" in info and "complete" in info and "seed 7" in info


def test_progress_bar_only_when_enabled(capsys):
    bar = progress.Progress(total=100, enabled=True)
    bar.update(40)
    bar.update(10)  # the rate is measured from the end of the first block
    bar.close()
    err = capsys.readouterr().err
    assert "40/100 trials" in err and "50/100 trials" in err and "trials/s" in err and "ETA" in err
    quiet = progress.Progress(total=100, enabled=False)
    quiet.update(40)
    quiet.close()
    assert capsys.readouterr().err == ""


def test_summary_ranges_name_every_run_and_unfinished_cells():
    from jaxsim.analysis.summary import _ranges

    v = np.arange(40) * 0.5
    stable = (v < 3) | ((v > 10) & (v < 11)) | (v > 18)
    done = np.ones(40, bool)
    assert _ranges(v, stable, done) == "0–2.5, 10.5, 18.5–19.5"  # nothing cut, however long
    done[0] = False
    assert _ranges(v, stable, done) == "0.5–2.5, 10.5, 18.5–19.5 (1 cells not yet run)"
    assert _ranges(v, np.zeros(40, bool), np.ones(40, bool)) == "none"


@pytest.mark.slow
def test_summary_and_info_warn_when_cells_cannot_excite_the_observer(tmp_path, capsys):
    """No noise, τ known, no initial estimation error: the observer error is exactly zero, so
    an unstable L·τ reads "stable"; the summary and info say so for those cells only."""
    p = tmp_path / "quiet.toml"
    p.write_text('name = "quiet"\ntrials_per_cell = 1\n[params]\nduration = 0.2\n'
                 'tau_known = 1\n[grid]\nnoise_std = [0.0, 0.01]\nL = [10, 40]\n')
    out = tmp_path / "quiet.h5"
    assert cli.main(["sweep", str(p), "-o", str(out)]) == 0
    assert "warning: 2 of 4 cells cannot excite the observer" in capsys.readouterr().out
    assert cli.main(["info", str(out)]) == 0
    assert "2 of 4 cells cannot excite the observer" in capsys.readouterr().out
    q = tmp_path / "noisy.toml"
    q.write_text(p.read_text().replace("[0.0, 0.01]", "[0.01]").replace('"quiet"', '"noisy"'))
    assert cli.main(["sweep", str(q), "-o", str(tmp_path / "noisy.h5")]) == 0
    assert "excite" not in capsys.readouterr().out


def _cell_by_cell(stable, diverged, t_conv, t_tau, confidence):
    """Every map of one cell from its trials, one scalar SciPy or NumPy call at a time: the
    reference the block-at-once path must equal, bit for bit."""
    from scipy import stats

    n, a = len(stable), 1 - confidence
    out = {"stable_fraction": np.mean(stable), "diverged_fraction": np.mean(diverged),
           "t_conv_median": np.nanquantile(t_conv, 0.5, method="inverted_cdf"),
           "t_conv_p90": np.nanquantile(t_conv, 0.9, method="inverted_cdf"),
           "t_tau_median": np.nanquantile(t_tau, 0.5, method="inverted_cdf")}
    for name, x in (("stable", stable), ("diverged", diverged)):
        k = int(np.sum(x))
        out[f"{name}_fraction_lo"] = stats.beta.ppf(a / 2, k, n - k + 1) if k > 0 else 0.0
        out[f"{name}_fraction_hi"] = stats.beta.ppf(1 - a / 2, k + 1, n - k) if k < n else 1.0
    lo_rank = int(stats.binom.ppf(a / 2, n, 0.5))
    if stats.binom.cdf(lo_rank, n, 0.5) <= a / 2:
        lo_rank += 1
    lo_rank = min(lo_rank, (n + 1) // 2)
    for name, x in (("t_conv", t_conv), ("t_tau", t_tau)):
        s = np.sort(x)
        lo, hi = ((-np.inf, np.inf) if lo_rank < 1 else (s[lo_rank - 1], s[n - lo_rank]))
        out[f"{name}_median_lo"], out[f"{name}_median_hi"] = lo, hi
    return out


@pytest.mark.parametrize("tpc, block", [(5, 16), (1, 16), (20, 16)])
def test_block_at_once_maps_equal_a_cell_by_cell_reference(tmp_path, tpc, block):
    """The maps of every cell, written a block at a time (cells inside a block, cells split
    over blocks, one trial per cell), equal the statistics of its trials computed alone."""
    p = tmp_path / "s.toml"
    p.write_text(STUDY.replace("trials_per_cell = 5", f"trials_per_cell = {tpc}")
                 .replace("duration = 1.0", "duration = 0.5")
                 .replace("[0.05, 0.1, 0.2]", "[0.05, 0.1, 0.15, 0.2, 0.3]")
                 .replace("[5, 10]", "[5, 10, 20, 40]"))
    out = tmp_path / "s.h5"
    assert run(p, "-o", out, "--block", str(block), "--devices", "1") == 0
    d = datasets(out)
    with h5py.File(out) as f:
        confidence = float(f.attrs["cell_confidence"])
    checked = 0
    for idx in np.ndindex(*d["done"].shape):
        ref = _cell_by_cell(*(d[k][idx] for k in ("stable", "diverged", "t_conv", "t_tau")),
                            confidence)
        for k, v in ref.items():
            assert d[k][idx] == np.asarray(v).astype(d[k].dtype), (k, idx)
            checked += 1
    assert checked == d["done"].size * 13 and d["done"].all()
    assert np.isinf(d["t_conv_median"]).any() and (d["stable_fraction"] == 1).any()


def test_flat_writes_fill_exactly_their_positions(tmp_path):
    """store.write_flat: any set of flat positions of any shape, in at most 2·ndim − 1
    hyperslab boxes per run of consecutive positions, writes those positions and no other."""
    from jaxsim.engine import store

    rng = np.random.default_rng(3)
    with h5py.File(tmp_path / "w.h5", "w") as f:
        for shape in [(), (7,), (3, 4), (2, 3, 4), (5, 1, 3, 2)]:
            n = int(np.prod(shape))
            for _ in range(20):
                pos = np.flatnonzero(rng.random(n) < rng.random())
                d = f.create_dataset(f"d{len(f)}", shape=shape, dtype="f8", fillvalue=np.nan)
                store.write_flat(d, pos, pos + 0.5)
                want = np.full(n, np.nan)
                want[pos] = pos + 0.5
                np.testing.assert_array_equal(d[()].reshape(-1), want)
            for start in range(n + 1):
                for stop in range(start, n + 1):
                    assert len(store.boxes(start, stop, shape)) <= max(1, 2 * len(shape) - 1)


def test_quantile_equals_numpys_nanquantile_cell_by_cell():
    from jaxsim.model.maps import quantile

    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        x = rng.exponential(size=(40, 9)).astype(dtype)
        x[rng.random(x.shape) < 0.3] = np.nan  # trials not run
        x[rng.random(x.shape) < 0.2] = np.inf  # never
        x[:3] = np.nan  # cells with no trial run
        for q in (0.1, 0.5, 0.9):
            got = quantile(x, q)
            assert got.dtype == dtype
            with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
                ref = [np.nanquantile(row, q, method="inverted_cdf") for row in x]
            np.testing.assert_array_equal(got, np.array(ref, dtype))


def test_a_stop_in_the_first_block_does_not_run_the_block_dispatched_behind_it(
        study_file, tmp_path, monkeypatch):
    """Issue 30: Ctrl-C during the first block said "stopping after this block", then also
    waited for and wrote the block dispatched behind it (for a study of two blocks, all of
    it). Only the block in flight is written; --resume completes the file."""
    pl = plan.plan(study.load(study_file), block=16)  # 30 trials: two blocks of 16
    stop = progress.Interrupt()
    real_write, writes = sweep.write, []

    def write_then_stop(f, pl, trials, result):
        real_write(f, pl, trials, result)
        writes.append(len(trials))
        stop.request()
    monkeypatch.setattr(sweep, "write", write_then_stop)
    out = tmp_path / "part.h5"
    assert not sweep.execute(pl, out, False, 16, 1, False, stop)
    assert writes == [16]
    monkeypatch.undo()
    ref = tmp_path / "ref.h5"
    assert run(study_file, "-o", ref) == 0
    assert run(study_file, "-o", out, "--resume") == 0
    assert_same(datasets(ref), datasets(out))
