"""`jaxsim falsify`: a search for the worst case within bounds, against a known answer.

The known answer. With τ̂ = τ (tau_known = 1) and τ = N·dt, the heading estimation error
ε_k = θ̂_k − θ_k of the forward-Euler loop obeys, exactly,

    ε_{k+1} = ε_k − dt·L3·ε_{k−N} + dt·L3·n_k,      ε_j = ε_0 = n_0  for j ≤ 0

(the w terms of θ̂ and θ cancel; n_0 also sets θ̂(0) = z_θ(0)). So ε_k = Σ_j c_kj n_j is a
linear map of the θ noise alone, and under |n_j| ≤ b the worst peak max_k |ε_k| is
b·max_k Σ_j |c_kj|, reached by n_j = ±b·sign(c_kj). With the noise piecewise constant over S
segments the worst peak is b·max_k Σ_s |Σ_{j∈s} c_kj| (a little less).
"""

from __future__ import annotations

import copy
import tomllib

import h5py
import numpy as np
import pytest

from jaxsim import cli
from jaxsim.engine import falsify, falsify_file
from jaxsim.model import bounded_noise

KNOWN = dict(duration=2.0, dt=0.01, tau=0.1, tau_known=1, L=10.0, noise_bound=0.02)
N_STEPS, N_DELAY, DT, L3, BOUND = 200, 10, 0.01, 10.0, 0.02
SEGMENTS = 25


def coefficients(n=N_STEPS, delay=N_DELAY, dt=DT, gain=L3) -> np.ndarray:
    """c[k, j] = ∂ε_k/∂n_j of the recursion above."""
    c = np.zeros((n, n))
    c[0, 0] = 1.0
    for k in range(n - 1):
        c[k + 1] = c[k] - dt * gain * c[max(k - delay, 0)]
        c[k + 1, k] += dt * gain
    return c


def l1_bound(c=None) -> float:
    c = coefficients() if c is None else c
    return BOUND * np.abs(c).sum(axis=1).max()


def segment_bound(segments: int, c=None) -> float:
    c = coefficients() if c is None else c
    seg = (np.arange(c.shape[1]) * segments) // c.shape[1]
    summed = np.zeros((c.shape[0], segments))
    for j in range(c.shape[1]):
        summed[:, seg[j]] += c[:, j]
    return BOUND * np.abs(summed).sum(axis=1).max()


def problem(params=None, **search) -> falsify.Problem:
    doc = {"name": "t", "seed": 0, "params": dict(KNOWN if params is None else params),
           "search": dict(maximize="peak_heading_estimation_error", optimizer="cmaes",
                          budget=160, population=16, noise="adversarial",
                          noise_segments=SEGMENTS, noise_channels=["theta"])}
    bounds = search.pop("bounds", {})
    doc["search"].update(search)
    if bounds:
        doc["search"]["bounds"] = bounds
        for k in bounds:
            doc["params"].pop(k, None)
    return falsify.from_dict(doc)


def search(pb: falsify.Problem, path) -> h5py.File:
    falsify_file.create_falsify(path, pb, {"study_text": "", "study_overrides": "{}",
                                    "fingerprint": pb.fingerprint()})
    f = h5py.File(path, "r+")
    assert falsify.run(pb, f)
    return f


@pytest.mark.slow
def test_the_loop_reaches_the_l1_bound_with_bang_bang_noise():
    """The premise: the closed loop's θ channel is the recursion, to rounding (float64).
    Tolerance 1e-12 rad: the recursion and the loop round differently (θ itself grows to a
    few rad along the path), nothing else."""
    c = coefficients()
    k_star = int(np.abs(c).sum(axis=1).argmax())
    pb = problem({**KNOWN, "dtype": "float64"}, noise_segments=N_STEPS)
    x = np.full((2, pb.dim), 0.5)  # noise 0 …
    x[0] = 0.5 + 0.5 * np.sign(c[k_star])  # … or bang-bang: ±b = b·(2x − 1)
    x[1] = 0.5 - 0.5 * np.sign(c[k_star])
    got = falsify.evaluate(pb, x)
    np.testing.assert_allclose(got, l1_bound(c), rtol=0, atol=1e-12)
    # constant noise is far from the worst: the map changes sign (9 times here)
    assert BOUND * abs(c[k_star].sum()) < 0.4 * l1_bound(c)
    assert segment_bound(SEGMENTS, c) > 0.99 * l1_bound(c)


@pytest.mark.slow
@pytest.mark.parametrize("optimizer, budget", [("gradient", 160), ("cmaes", 1600)])
def test_search_reaches_95_percent_of_the_known_worst_case(optimizer, budget, tmp_path):
    """float32 (the default): the bound holds to 1e-5 relative (float32 rounding of a peak
    of 200 steps), and the search must come within 5 % of it."""
    bound = l1_bound()
    with search(problem(optimizer=optimizer, budget=budget), tmp_path / "f.h5") as f:
        best = float(f["overall_objective"][()])
        assert best <= bound * (1 + 1e-5)
        assert best >= 0.95 * bound, (optimizer, best / bound)


def test_random_search_falls_far_short(tmp_path):
    with search(problem(optimizer="random", budget=1600), tmp_path / "f.h5") as f:
        assert float(f["overall_objective"][()]) < 0.75 * l1_bound()


@pytest.mark.bench
def test_the_worst_delay_of_a_stable_linear_channel_is_the_upper_bound(tmp_path):
    """τ ∈ [0.05, 0.1] s with L3 = 10 (L3·τ ≤ 1 < π/2: stable). The worst-case gain grows
    with τ (checked on the recursion at τ = 5 … 10 steps), so the search must put τ at the
    upper bound (to half a step) and reach 95 % of the bound there."""
    gains = [l1_bound(coefficients(delay=d)) for d in range(5, 11)]
    assert np.all(np.diff(gains) > 0)
    pb = problem(optimizer="gradient", budget=320, bounds={"tau": [0.05, 0.1]})
    with search(pb, tmp_path / "f.h5") as f:
        assert float(f["overall_params"][0]) >= 0.1 - DT / 2
        assert float(f["overall_objective"][()]) >= 0.95 * gains[-1]


@pytest.mark.bench
def test_gradient_through_the_loop_matches_central_differences():
    """A smooth case: τ known (no sign() switching), τ off the bounds' grid points, rms of the
    tracking error, float64. Central differences with h = 1e-5 in the unit cube: truncation
    O(h²) and rounding O(1e-16/h), both below 1e-8 of the gradient's scale; the tolerance is
    1e-6 of the largest component."""
    params = {k: v for k, v in KNOWN.items() if k not in ("noise_bound", "L")}
    params.update(L2=10.0, L3=10.0)
    params.update(dtype="float64", duration=1.0, noise_bound=0.05, e0_theta_deg=10.0)
    pb = problem(params, maximize="rms_error", optimizer="gradient", noise_segments=4,
                 noise_channels=["x", "theta"],
                 bounds={"k1": [100.0, 200.0], "L1": [5.0, 12.0], "eh0_x": [-0.1, 0.1]})
    rng = np.random.default_rng(1)
    X = rng.uniform(0.2, 0.8, (3, pb.dim))
    g = falsify.gradient(pb, X)
    h = 1e-5
    fd = np.zeros_like(g)
    for i in range(pb.dim):
        e = np.zeros(pb.dim)
        e[i] = h
        fd[:, i] = (falsify.evaluate(pb, X + e) - falsify.evaluate(pb, X - e)) / (2 * h)
    assert np.abs(g).max() > 1e-3  # something to compare
    np.testing.assert_allclose(g, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


class StopAfter:
    """An interrupt that is requested at its n-th look (after n − 1 whole generations)."""

    def __init__(self, n):
        self.n, self.seen = n, 0

    @property
    def requested(self):
        self.seen += 1
        return self.seen >= self.n


def stopped_and_resumed_is(pb, path, ref, stop_after):
    """A search of pb stopped after ``stop_after`` generations and resumed ends in a file
    whose datasets equal ``ref`` (an uninterrupted search's) bit for bit."""
    falsify_file.create_falsify(path, pb, {"study_text": "", "study_overrides": "{}",
                                    "fingerprint": pb.fingerprint()})
    with h5py.File(path, "r+") as f:
        assert not falsify.run(pb, f, StopAfter(stop_after))
        assert int(f["generations_done"][0]) == stop_after
    with h5py.File(path, "r+") as f:
        assert falsify.run(pb, f)
        for k, v in ref.items():
            np.testing.assert_array_equal(f[k][()], v, err_msg=k)


def test_same_seed_same_search_and_resume_per_generation(tmp_path):
    """Deterministic for a seed; a search stopped after 3 generations and resumed ends in the
    same file as an uninterrupted one (the optimiser's state is replayed)."""
    pb = problem(optimizer="cmaes", budget=16 * 6)

    with search(pb, tmp_path / "a.h5") as a:
        ref = {k: a[k][()] for k in ("x", "objective", "best_x", "generation_best")}
    stopped_and_resumed_is(pb, tmp_path / "b.h5", ref, stop_after=3)


def test_auto_explores_then_runs_cma_then_refines_and_resumes_bit_identical(tmp_path):
    """The default optimiser's blocks: half Latin-hypercube exploration, CMA-ES restarts, a
    quarter gradient refinement (its gradients stored); stopped inside the CMA phase and
    resumed, it ends in the same file as an uninterrupted search."""
    pb = problem(optimizer="auto", budget=16 * 8)
    assert falsify.from_dict({"name": "d", "params": dict(KNOWN), "search": {
        "maximize": "peak_heading_estimation_error", "noise": "adversarial"}}
    ).search.optimizer == "auto"  # the default
    opt = falsify.optimiser(pb, 0)
    assert (opt.n_explore, opt.n_cma, opt.n_refine) == (4, 2, 2)

    keys = ("x", "objective", "gradient", "best_x", "generation_best")
    with search(pb, tmp_path / "a.h5") as a:
        ref = {k: a[k][()] for k in keys}
    assert np.isnan(ref["gradient"][0, :6]).all() and np.isfinite(ref["gradient"][0, 6:]).all()
    # a Latin hypercube with about half its numbers put on a bound: the others keep one
    # point in each 1/16 of each axis (at most one per stratum), the snapped ones are 0 or 1
    X = ref["x"][0, 0]
    on = (X == 0) | (X == 1)
    for d in range(pb.dim):
        strata = np.floor(X[~on[:, d], d] * 16)
        assert len(np.unique(strata)) == len(strata)
    # 16·dim numbers, each snapped with probability 1/2: 4.5 standard deviations either side
    n = X.size
    assert abs(on.sum() - n / 2) <= 4.5 * np.sqrt(n / 4), (on.sum(), n)
    stopped_and_resumed_is(pb, tmp_path / "b.h5", ref, stop_after=5)


def test_auto_reaches_95_percent_of_the_known_worst_case(tmp_path):
    """float32; the same 5 % as the other optimisers, at a fifth of cmaes's budget."""
    bound = l1_bound()
    with search(problem(optimizer="auto", budget=320), tmp_path / "f.h5") as f:
        best = float(f["overall_objective"][()])
        assert 0.95 * bound <= best <= bound * (1 + 1e-5), best / bound


def test_segments_cover_the_run_evenly():
    import jax.numpy as jnp

    for s, n in ((1, 7), (3, 10), (10, 10), (25, 200)):
        seg = np.asarray(bounded_noise.segment(jnp.arange(n), s, n))
        assert seg[0] == 0 and seg[-1] == s - 1 and np.all(np.diff(seg) >= 0)
        assert np.bincount(seg).max() - np.bincount(seg).min() <= 1


STUDY = """name = "fz"
seed = 3
[params]
duration = 1.0
dt = 0.01
tau_known = 1
[search]
maximize = "peak_heading_estimation_error"
optimizer = "random"
budget = 48
population = 16
threshold = 0.01
noise = "adversarial"
noise_segments = 5
[search.bounds]
tau = [0.02, 0.12]
"""


@pytest.mark.slow
def test_cli_writes_an_xarray_file_and_simulate_case_replays_it_exactly(tmp_path, capsys):
    xr = pytest.importorskip("xarray")
    study = tmp_path / "fz.toml"
    study.write_text(STUDY)
    out = tmp_path / "fz.h5"
    assert cli.main(["falsify", str(study), "-o", str(out), "--quiet"]) == 0
    ds = xr.open_dataset(out, engine="h5netcdf")
    assert ds["objective"].dims == ("restart", "generation", "member")
    assert ds["best_noise"].dims == ("restart", "channel", "segment")
    assert list(ds["param"].values) == ["tau"]
    assert int(ds["trials_used"][0]) == 48
    best = float(ds["overall_objective"])
    assert bool(ds["falsified"][0]) == (best > 0.01)
    ds.close()
    run = tmp_path / "case.h5"
    assert cli.main(["simulate", "--case", f"{out}:0", "-o", str(run)]) == 0
    assert "equal to the stored objective" in capsys.readouterr().out
    with h5py.File(run) as f:
        assert f.attrs["metric_peak_heading_estimation_error"] == best
        assert f.attrs["case_objective"] == best
    # the same study again: the same numbers
    out2 = tmp_path / "fz2.h5"
    assert cli.main(["falsify", str(study), "-o", str(out2), "--quiet"]) == 0
    with h5py.File(out) as a, h5py.File(out2) as b:
        np.testing.assert_array_equal(a["x"][()], b["x"][()])
        np.testing.assert_array_equal(a["objective"][()], b["objective"][()])


def _bad(tmp_path, capsys, text, *extra):
    study = tmp_path / "bad.toml"
    study.write_text(text)
    out = tmp_path / "bad.h5"
    code = cli.main(["falsify", str(study), "-o", str(out), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("*.part"))
    return err


@pytest.mark.parametrize("change, expect", [
    (("tau = [0.02, 0.12]", "tau = [0.02, 20.0]"), "out of range"),
    (("tau = [0.02, 0.12]", "tau = [0.12, 0.02]"), "lo < hi"),
    (("tau = [0.02, 0.12]", "dt = [0.001, 0.01]"), "cannot be searched"),
    (("tau = [0.02, 0.12]", "tau = 0.1"), "[lo, hi]"),
    (("tau = [0.02, 0.12]", "tau_hat0 = [0.0, 0.5]"), "tau_hat0"),
    (("peak_heading_estimation_error", "worst_error"), "not a per-trial metric"),
    (("budget = 48", "budget = 8"), "less than population"),
    (("noise_segments = 5", "noise_segments = 0"), "noise_segments"),
    (("noise_segments = 5", "noise_segments = 101"), "more than the 100 steps"),
    (('optimizer = "random"', 'optimizer = "newton"'), "optimizer"),
    (('maximize = "peak_heading_estimation_error"', 'maximize = "t_conv"\noptimizer2 = 1'),
     "unknown key"),
    (("[search.bounds]", "[grid]\ntau = [0.05, 0.1]\n[search.bounds]"), "both in"),
    (("duration = 1.0", "duration = 1.0\ntau = 0.05"), "both in [params]"),
])
def test_bad_search_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, change, expect):
    err = _bad(tmp_path, capsys, STUDY.replace(*change))
    assert expect in err, err


def test_a_bounded_parameter_also_set_is_refused(tmp_path, capsys):
    assert "both in [params]" in _bad(tmp_path, capsys, STUDY, "--set", "tau=0.05")


def test_gradient_refuses_a_settling_time(tmp_path, capsys):
    text = STUDY.replace('"random"', '"gradient"').replace(
        '"peak_heading_estimation_error"', '"t_conv"')
    assert "gradient" in _bad(tmp_path, capsys, text)


def test_committed_falsify_studies_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in sorted((root / "studies").glob("falsify_*.toml")):
        pb = falsify.load(path)
        assert pb.search.generations >= 1, path
        doc = tomllib.loads(path.read_text())
        assert copy.deepcopy(doc)["search"]["maximize"] in falsify.METRICS


@pytest.mark.slow
def test_observer_error_metrics_on_cases_with_known_values():
    """No noise, τ̂ = τ: each observer channel is the linear delayed equation of the known
    answer driven by its initial error alone, whose response never exceeds that error (the
    first sample is the largest), so the peaks are the initial errors; with G = 0 and τ
    unknown the estimator never moves, so tau_error = |τ̂(0) − τ|. float64; tolerance 1e-12
    (rounding only)."""
    from jaxsim.model import params as P

    c = coefficients()
    assert np.abs(c[:, 0]).max() == 1.0  # the premise, on the recursion
    quiet = {**KNOWN, "dtype": "float64", "noise_std": 0.0}
    kw = dict(noise="random", maximize="tau_error", optimizer="random",
              bounds={"k2": [20.0, 30.0]})
    pb = problem({**quiet, "eh0_x": 0.03, "eh0_y": -0.04}, **kw)
    out = falsify.outcome_of(pb, np.full(pb.dim, 0.5))
    np.testing.assert_allclose(out["peak_estimation_error"], 0.05, atol=1e-12)
    pb = problem({**quiet, "eh0_theta_deg": 2.0}, **kw)
    out = falsify.outcome_of(pb, np.full(pb.dim, 0.5))
    np.testing.assert_allclose(out["peak_heading_estimation_error"], np.deg2rad(2.0),
                               atol=1e-12)
    pb = problem({**quiet, "G": 0.0, "tau_known": 0}, **kw)
    out = falsify.outcome_of(pb, np.full(pb.dim, 0.5))
    np.testing.assert_allclose(out["tau_error"], abs(P.SPECS["tau_hat0"].default - 0.1),
                               atol=1e-12)



def test_falsify_takes_the_writer_lock(tmp_path, capsys):
    """A second writer of the same output is refused in one line and nothing is written."""
    from jaxsim.engine import outputs

    study = tmp_path / "fz.toml"
    study.write_text(STUDY)
    out = tmp_path / "fz.h5"
    with outputs.WriterLock(out):
        assert cli.main(["falsify", str(study), "-o", str(out), "--quiet"]) == 2
        assert "another jaxsim" in capsys.readouterr().err
    assert not out.exists()
    out.write_text("{}")  # another kind of file: --overwrite does not replace it
    assert cli.main(["falsify", str(study), "-o", str(out), "--overwrite", "--quiet"]) == 2
    assert "not a jaxsim falsify file" in capsys.readouterr().err
    assert out.read_text() == "{}"
