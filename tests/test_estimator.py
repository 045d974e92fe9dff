"""Answers that do not depend on the grid (issue 12): the delay estimator's outcome with the
paper's noise is the same, in distribution, for τ on and off the 1 ms grid, in float32 and in
float64; and the paper's literal discretisation, which fails this, is still there.

The statistics. Each comparison has two independent ensembles of N = 64 trials (distinct
noise keys) and asks, at α = 1e-3 per test:
- t_tau: Mann–Whitney U, two-sided (ranks; +inf = "never settles" ranks last). Power ≈ 0.99
  against a shift of one standard deviation of t_tau, 0.76 against 0.75 SD (simulated,
  normal samples of 64).
- the fractions settled (t_tau finite) and stable: Fisher's exact test. Power ≈ 0.99 against
  1.00 vs 0.70, 0.76 against 1.00 vs 0.80.
- final |τ̂ − τ|: Mann–Whitney U on the error rounded to 0.1 ms (2 % of the 5 ms band): below
  that resolution a difference says nothing about the loop, and float32 and float64 round
  τ̂/dt differently there.
Examples are derandomised in CI; a local run draws new ones, where 3 tests × 8 examples at
α = 1e-3 give a false alarm in at most 2.4 % of runs.
"""

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import stats

from jaxsim.model import loop, params
from jaxsim.model.keys import trial_key

N = 64
ALPHA = 1e-3
DT = 1e-3
# G, noise and the rest: the defaults. 4 s: at τ = 130 ms the tracking settles near 3 s once
# τ̂ waits for the start transient (release_band), so a 3 s run made `stable` a coin toss on
# t_conv against the horizon (measured medians 2.96 and 2.98 s at τ = 130 and 130.75 ms)
BASE = {"duration": 4.0, "tau_max": 0.15}
LITERAL = {"sign_step": "explicit", "dw_scheme": "backward", "G": 0.01,  # the paper, stepped
           "release_band": float("inf")}  # literally, released at hold_until


@lru_cache(maxsize=None)
def _run(static):
    return jax.jit(lambda p, k: loop.run(static, p, k))


def ensemble(tau, over=None, seed=0):
    """Trials with per-trial τ (a [n] array) and otherwise shared parameters."""
    r = params.resolve({**BASE, **(over or {})})
    arr = {**r, "tau": np.asarray(tau, float)}
    static = params.static_for(arr)
    p = params.Params(*(np.asarray(arr[k], r["dtype"]) for k in params.TRACED_KEYS))
    keys = trial_key(seed, jnp.arange(len(tau), dtype=jnp.uint32))
    out = {k: np.asarray(v) for k, v in _run(static)(p, keys)._asdict().items()}
    out["error"] = np.round(np.abs(out["final_tau_hat"] - arr["tau"]) / 1e-4)  # 0.1 ms units
    return out


def p_values(a, b):
    """The p-value of each comparison of two ensembles (module docstring)."""
    def fisher(x, y):
        return stats.fisher_exact([[x.sum(), len(x) - x.sum()], [y.sum(), len(y) - y.sum()]])

    return {
        "t_tau": stats.mannwhitneyu(a["t_tau"], b["t_tau"]).pvalue,
        "settled": fisher(np.isfinite(a["t_tau"]), np.isfinite(b["t_tau"])).pvalue,
        "stable": fisher(a["stable"], b["stable"]).pvalue,
        "error": stats.mannwhitneyu(a["error"], b["error"]).pvalue,
    }


def shifted_pair(tau, shift, over=None):
    """N trials at τ and N at τ + shift, in one block (one compile), independent noise."""
    out = ensemble(np.r_[np.full(N, tau), np.full(N, tau + shift)], over)
    return ({k: v[:N] for k, v in out.items()}, {k: v[N:] for k, v in out.items()})


@pytest.mark.slow
@settings(max_examples=8, deadline=None)
@given(tau_steps=st.integers(60, 140), shift=st.floats(0.05, 0.95))
def test_a_sub_step_shift_of_tau_does_not_change_the_estimator_outcome(tau_steps, shift):
    """τ on the grid (a whole number of steps) against τ + s, s ∈ (0, dt): same outcome
    distribution, with the paper's noise, at the default G."""
    a, b = shifted_pair(tau_steps * DT, shift * DT)
    for name, pv in p_values(a, b).items():
        assert pv > ALPHA, (name, pv)
    assert np.isfinite(a["t_tau"]).mean() > 0.9  # and the estimator does settle


@pytest.mark.slow
def test_the_papers_literal_step_depends_on_the_grid():
    """The same test rejects the explicit sign step with the backward w' (G = 0.01): on the
    grid τ̂ settles in every trial, half a step off it in about a third (measured 64/64 vs
    ≈ 20/64), so the comparison above can fail."""
    a, b = shifted_pair(0.1, 0.5 * DT, LITERAL)
    pv = p_values(a, b)
    assert pv["settled"] < ALPHA and pv["t_tau"] < ALPHA, pv
    assert np.isfinite(a["t_tau"]).all() and np.isfinite(b["t_tau"]).mean() < 0.6


@pytest.mark.slow
def test_float32_and_float64_give_the_same_estimator_maps():
    """A small G × τ̂(0) map, τ dithered within ±0.5 ms of 0.1 s: every cell's outcome
    distribution is the same in both dtypes (α = 1e-3 per comparison, Bonferroni over the
    cells: 6 cells × 4 comparisons)."""
    rng = np.random.default_rng(12)
    tau = 0.1 + rng.uniform(-5e-4, 5e-4, N)
    cells = [(G, h) for G in (0.01, 0.02, 0.05) for h in (0.0, 0.15)]
    alpha = ALPHA / (len(cells) * 4)
    for G, hat0 in cells:
        a = ensemble(tau, {"G": G, "tau_hat0": hat0, "dtype": "float32"})
        b = ensemble(tau, {"G": G, "tau_hat0": hat0, "dtype": "float64"}, seed=1)
        for name, pv in p_values(a, b).items():
            assert pv > alpha, (G, hat0, name, pv)


@pytest.mark.slow
def test_the_outcome_converges_as_dt_shrinks():
    """The noise is held for 1 ms whatever dt is (noise_rate), so the same trial sees the same
    noise realisation n(t) at every dt: trial by trial, t_tau and t_conv converge as dt is
    halved (median change per trial measured 5.5 ms, 0.5 ms, then 0.13 ms at 0.125 ms; asked:
    each halving at least halves it), and the settled and stable fractions stay the same."""
    rng = np.random.default_rng(3)
    tau = 0.1 + rng.uniform(-5e-4, 5e-4, N)
    runs = [ensemble(tau, {"duration": 1.5, "dt": dt}) for dt in (1e-3, 5e-4, 2.5e-4)]
    for name in ("t_tau", "t_conv"):
        steps = [np.median(np.abs(a[name] - b[name])) for a, b in zip(runs, runs[1:])]
        assert steps[1] <= steps[0] / 2, (name, steps)
    for r in runs[1:]:
        pv = p_values(runs[0], r)
        assert pv["settled"] > ALPHA and pv["stable"] > ALPHA, pv


@pytest.mark.slow
def test_a_map_that_cannot_excite_the_observer_is_flagged():
    """L·τ = 4 ≫ π/2 with τ known and no noise: the observer error is exactly zero and the
    loop reports "stable"; the check says so. With the paper's noise the same cell diverges,
    and the check does not flag it."""
    from jaxsim.model.excitation import excited

    quiet = {"L": 40.0, "tau_known": 1, "noise_std": 0.0, "duration": 2.0}
    r = params.resolve(quiet)
    assert not excited(r)
    out = ensemble(np.full(16, 0.1), quiet)
    assert out["stable"].all()  # what the map would wrongly report
    noisy = {**quiet, "noise_std": params.PAPER_NOISE_STD}
    assert excited(params.resolve(noisy))
    assert ensemble(np.full(16, 0.1), noisy)["diverged"].all()
    for over, flagged in (({"eh0_x": 0.01}, False), ({"tau_known": 0, "tau_hat0": 0.04}, False),
                          ({"tau_known": 0, "tau_hat0": 0.1}, True),
                          ({"tau_known": 0, "tau_hat0": 0.1, "w_source": "differentiator"},
                           False),
                          ({"frame_rate": 60.0}, True),
                          ({"frame_rate": 60.0, "frame_age": "ignored"}, False),
                          ({"tau_jitter": 1e-3, "frame_rate": 250.0}, False)):
        assert excited(params.resolve({**quiet, **over})) == (not flagged), over


def test_every_shipped_study_excites_the_observer(repo_root):
    from jaxsim.engine import study

    for path in sorted((repo_root / "studies").glob("*.toml")):
        if path.stem.startswith("falsify_"):  # a worst-case search chooses its own noise
            continue
        cells = study.unexcited_cells(study.load(path))
        assert not cells.any(), (path.name, int(cells.sum()))


@pytest.mark.slow
@pytest.mark.parametrize("frame_age", ["compensated", "ignored"])
def test_held_frames_are_compared_at_their_capture_time(frame_age):
    """Noise off, frames at 30 and 120 Hz, τ off the grid. A held frame compared with the live
    x̂(t − τ̂) shows a delay of τ plus its age, which saws between 0 and 1/f − dt: τ̂ settles
    late, by about the mean age (1/f − dt)/2 and never more than 1/f (measured at G = 0.02:
    20.3 ms at 30 Hz where the mean age is 16.2, 3.7 ms at 120 Hz; at G = 0.005 16.1 ms at
    30 Hz). Compared at its capture time, τ̂ settles on τ itself (tolerance 0.1 ms)."""
    rates = np.repeat([30.0, 120.0], 8)
    r = params.resolve({**BASE, "noise_std": 0.0, "frame_age": frame_age, "duration": 6.0})
    arr = {**r, "tau": np.full(16, 0.1003), "frame_rate": rates}
    static = params.static_for(arr)
    p = params.Params(*(np.broadcast_to(np.asarray(arr[k], r["dtype"]), (16,))
                        for k in params.TRACED_KEYS))
    out = _run(static)(p, trial_key(0, jnp.arange(16, dtype=jnp.uint32)))
    bias = np.asarray(out.final_tau_hat) - 0.1003
    if frame_age == "ignored":
        mean_age = (1 / rates - DT) / 2
        assert np.all((bias > 0.9 * mean_age) & (bias < 1 / rates)), bias
    else:
        np.testing.assert_allclose(bias, 0, atol=1e-4)
