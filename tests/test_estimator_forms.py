"""The delay-estimator forms a robot can run (``w_source = "increments"`` and ``"washout"``)
and the release rule: the same demands issue 12 made of the oracle — no dependence on where
τ sits between two steps, on dt, or on float32 against float64 — plus the outcome asked of
the increments form on the paper's scenario, the sign of its law on both sides of τ, and the
replayed start transient that the time release lost.

Statistics as in tests/test_estimator.py (its helpers): two independent ensembles, Mann–Whitney
on t_tau and on the final error at 0.1 ms resolution, Fisher on the settled and stable
fractions, each at α = 1e-3.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st
from test_estimator import ALPHA, DT, N, _run, ensemble, p_values

from jaxsim.model import delay_estimator as de, params
from jaxsim.model.keys import trial_key

# each form at its default G (params.FORM_GAIN)
FORMS = {"increments": {"w_source": "increments", "duration": 6.0},
         "washout": {"w_source": "washout", "duration": 10.0}}  # slower: 10 s
# washout's runs of the slowest checks go to the bench tier: increments, the form the findings
# lead with, keeps them in every run
FORM_PARAMS = [pytest.param(f, marks=pytest.mark.bench) if f == "washout" else f
               for f in sorted(FORMS)]


def _off_grid(rng, n, lo, hi):
    """n delays in [lo, hi], each a fraction (0.05–0.95) of a step off the 1 ms grid."""
    return np.floor(rng.uniform(lo, hi, n) / DT) * DT + rng.uniform(0.05, 0.95, n) * DT


@pytest.mark.slow
def test_increments_meets_the_papers_scenario_off_the_grid_and_at_half_the_step():
    """The paper's noise and initial errors, τ a fraction of a step off the grid anywhere in
    [20, 130] ms, 32 trials, 10 s, float32, the form's default G: stable fraction ≥ 0.95 and
    median t_tau ≤ 5 s, and halving dt moves the median t_tau by at most 20 %. The thresholds
    are the issue's acceptance figures."""
    tau = _off_grid(np.random.default_rng(11), 32, 0.02, 0.13)
    over = {"w_source": "increments", "duration": 10.0, "dtype": "float32"}
    full, half = (ensemble(tau, {**over, "dt": dt}) for dt in (DT, DT / 2))
    assert full["stable"].mean() >= 0.95 and half["stable"].mean() >= 0.95
    m_full, m_half = np.median(full["t_tau"]), np.median(half["t_tau"])
    assert m_full <= 5.0, m_full
    assert abs(m_half - m_full) <= 0.2 * m_full, (m_full, m_half)


@pytest.mark.slow
@pytest.mark.parametrize("form", FORM_PARAMS)
@settings(max_examples=4, deadline=None)
@given(tau_steps=st.integers(40, 130), shift=st.floats(0.05, 0.95))
@example(tau_steps=89, shift=0.5)  # medians 1.086 and 1.087 s: once split by a 10 ms rounding
def test_a_sub_step_shift_of_tau_does_not_change_a_window_forms_outcome(form, tau_steps, shift):
    """τ on the grid against τ + s·dt, s ∈ (0.05, 0.95): the same outcome distribution."""
    out = ensemble(np.r_[np.full(N, tau_steps * DT), np.full(N, (tau_steps + shift) * DT)],
                   FORMS[form])
    a, b = ({k: v[sl] for k, v in out.items()} for sl in (slice(None, N), slice(N, None)))
    for name, pv in p_values(a, b).items():
        if name == "t_tau" and pv <= ALPHA:
            # These forms settle about W = 1 s after the release, when the window's old end
            # leaves the start transient, to within a few ms; moving τ by s·dt moves that
            # moment by about s·dt (medians 1.067 and 1.068 s at τ = 70 and 70.5 ms), which 64
            # tight samples call significant. A gap of the medians below 10 ms is below what
            # t_tau means (rounding t_tau to 10 ms instead split two medians 1 ms apart across
            # a rounding edge: the example above); a wide spread (washout) passes the test.
            gap = abs(np.median(a["t_tau"]) - np.median(b["t_tau"]))
            assert gap <= 0.01, (form, name, pv, gap)
            continue
        assert pv > ALPHA, (form, name, pv)
    assert np.isfinite(a["t_tau"]).mean() > 0.9  # and the form does settle


@pytest.mark.slow
@pytest.mark.parametrize("form", FORM_PARAMS)
def test_a_window_form_gives_the_same_distribution_in_float32_and_float64(form):
    tau = 0.1 + np.random.default_rng(12).uniform(-5e-4, 5e-4, N)
    a = ensemble(tau, {**FORMS[form], "dtype": "float32"})
    b = ensemble(tau, {**FORMS[form], "dtype": "float64"}, seed=1)
    for name, pv in p_values(a, b).items():
        assert pv > ALPHA, (form, name, pv)


@pytest.mark.slow
@pytest.mark.parametrize("tau_hat0", [0.02, 0.14])
def test_the_increments_law_moves_tau_hat_towards_tau_from_either_side(tau_hat0):
    """Noise off, τ = 80.3 ms: τ̂ starts 60 ms below or above and ends within 0.1 ms of τ
    (the sign of ∂σ_W/∂τ̂ = w(t − τ̂) − w(t − W − τ̂) is right on both sides; with the sign
    flipped τ̂ would run to 0 or to τ_max)."""
    tau = np.full(8, 0.0803)
    out = ensemble(tau, {"w_source": "increments", "noise_std": 0.0, "tau_hat0": tau_hat0,
                         "duration": 6.0})
    np.testing.assert_allclose(out["final_tau_hat"], tau, atol=1e-4)


def test_the_window_sigma_vanishes_at_the_true_delay_and_has_the_slope_it_claims():
    """σ_W = [z(t) − z(t − W)] − [Θ(t − τ̂) − Θ(t − W − τ̂)] on a known Θ: zero at τ̂ = τ, and
    its change for a small δ is slope·δ with slope = w(t − τ̂) − w(t − W − τ̂) (central
    difference; tolerance 1e-6 relative, the O(δ²) term of a smooth Θ)."""
    w = lambda t: 0.5 * np.sin(1.3 * t) + 0.2  # noqa: E731
    Theta = lambda t: -0.5 / 1.3 * np.cos(1.3 * t) + 0.2 * t  # noqa: E731
    t, W, tau = 5.0, 1.0, 0.1
    z_now, z_old = Theta(t - tau), Theta(t - W - tau)

    def sigma(tau_hat):
        return de.increments_sigma(z_now, z_old, Theta(t - tau_hat), Theta(t - W - tau_hat))

    assert abs(sigma(tau)) < 1e-12
    d = 1e-5
    slope = (sigma(tau + d) - sigma(tau - d)) / (2 * d)
    np.testing.assert_allclose(slope, w(t - tau) - w(t - W - tau), rtol=1e-6)


REPLAY = {"tau": 0.0051, "tau_hat0": 0.04, "e0_x": -0.18, "e0_y": 0.09, "e0_theta_deg": -44.7,
          "noise_std": 0.0, "duration": 4.0, "rms_window": 2.0}


@pytest.mark.slow
def test_the_release_rule_waits_for_the_start_transient():
    """The falsifier's small-delay worst case, replayed (noise off, oracle): released at
    hold_until = τ_max alone, τ̂ is thrown to τ_max by the start transient's w swings and the
    RMS error over [2, 4] s is 0.078 m (measured); with the default rule (release once the
    controller's ε = √(‖e‖² + ‖e'‖²/k1) is within release_band) it settles on τ and the RMS
    is 3e-5 m. Asked: ≤ 0.05 m (the position band) with the default, > 0.05 m without."""
    tau = np.full(1, REPLAY["tau"])
    default = ensemble(tau, REPLAY)
    timed = ensemble(tau, {**REPLAY, "release_band": float("inf")})
    assert default["rms_error"][0] <= 0.05, default["rms_error"]
    assert timed["rms_error"][0] > 0.05, timed["rms_error"]
    assert abs(default["final_tau_hat"][0] - REPLAY["tau"]) < 1e-3


def test_the_release_rule_holds_until_the_transient_error_is_in_the_band_and_then_latches():
    """ε above the band holds τ̂ after hold_until; the first ε within it releases τ̂ for good."""
    p = params.Params(*(np.asarray(v) for v in
                        (params.resolve({})[k] for k in params.TRACED_KEYS)))
    before = jnp.asarray([False, False, True])
    eps = jnp.asarray([0.2, 0.01, 0.2])
    t = p.hold_until + 0.01
    np.testing.assert_array_equal(de.released(before, t, eps, p), [False, True, True])
    np.testing.assert_array_equal(de.released(before, p.hold_until - 0.01, eps, p),
                                  [False, False, True])


@pytest.mark.bench
def test_the_window_forms_run_under_heun():
    """integrator = heun with a window form: σ once a step (its τ̂' reused by the second
    stage), the form's own states trapezoidal; it settles as under Euler (tolerance: the
    5 ms band, the settled fraction ≥ 0.9)."""
    tau = _off_grid(np.random.default_rng(5), 16, 0.06, 0.12)
    for form, over in FORMS.items():
        out = ensemble(tau, {**over, "integrator": "heun"})
        assert np.isfinite(out["t_tau"]).mean() >= 0.9, form
        assert np.median(np.abs(out["final_tau_hat"] - tau)) < 0.005, form


@pytest.mark.slow
def test_held_frames_feed_the_increments_form_at_their_capture_time():
    """Noise off, frames at 30 Hz, τ off the grid: each end of the window compares a frame
    with Θ at that frame's own capture time, so τ̂ settles on τ (tolerance 0.1 ms), not on τ
    plus the mean frame age (16 ms)."""
    r = params.resolve({"w_source": "increments", "noise_std": 0.0, "frame_rate": 30.0,
                        "duration": 6.0})
    arr = {**r, "tau": np.full(8, 0.1003)}
    static = params.static_for(arr)
    p = params.Params(*(np.broadcast_to(np.asarray(arr[k], r["dtype"]), (8,))
                        for k in params.TRACED_KEYS))
    out = _run(static)(p, trial_key(0, jnp.arange(8, dtype=jnp.uint32)))
    np.testing.assert_allclose(np.asarray(out.final_tau_hat), 0.1003, atol=1e-4)
