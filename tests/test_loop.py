"""The closed loop against closed forms, the paper's outcome, and its own invariants."""

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxsim.model import loop, params, paths
from jaxsim.model.keys import trial_key
from jaxsim.engine import record as simulate

EXACT = dict(tau_known=1, noise_std=0.0, dtype="float64", duration=1.0)


def tracking_error_vs_closed_form(dt):
    """max |e − e_exact| of x and y, where e'' + k2 e' + k1 e = 0 (poles −10, −15)."""
    r = params.resolve({**EXACT, "dt": dt})
    _, s = simulate.simulate(r, every=round(0.01 / dt))
    f = paths.reference("bezier", simulate.params_of(r), jnp.asarray(0.0))
    theta0 = float(paths.heading(f)) + np.deg2rad(r["e0_theta_deg"])
    v0 = float(paths.speed(f))
    out = []
    for e, de0 in ((s["x_ref"] - s["x"], float(f.dx) - v0 * np.cos(theta0)),
                   (s["y_ref"] - s["y"], float(f.dy) - v0 * np.sin(theta0))):
        a = (15 * e[0] + de0) / 5
        exact = a * np.exp(-10 * s["t"]) + (e[0] - a) * np.exp(-15 * s["t"])
        out.append(np.max(np.abs(e - exact)))
    return np.array(out), s


@pytest.mark.slow
def test_tracking_error_obeys_the_linearised_closed_form_and_euler_is_first_order():
    dts = [2e-3, 1e-3, 5e-4]
    errs = []
    for dt in dts:
        err, s = tracking_error_vs_closed_form(dt)
        # with τ̂ = τ, no noise and ê = 0 the observer is exact: x̂ ≡ x to the last bit
        assert np.max(np.abs(s["x"] - s["x_hat"])) == 0.0
        errs.append(err)
    errs = np.array(errs)
    # forward Euler: the global error is O(dt); the slope of log(err) vs log(dt) is the order
    for channel in range(2):
        fit = stats.linregress(np.log(dts), np.log(errs[:, channel]))
        assert 0.9 < fit.slope < 1.1, fit
    # and the error itself is small: e(0) = 0.2 m, so 0.5 mm at dt = 1 ms is 0.25 % of it
    assert errs[1].max() < 5e-4


@lru_cache(maxsize=None)
def _run(static):
    return jax.jit(lambda p, k: loop.run(static, p, k))


def run_block(n, seed=0, **over):
    """n trials of the same parameters (arrays allowed as values), one compile per shape."""
    r = params.resolve({k: v for k, v in over.items() if np.ndim(v) == 0})
    swept = params.expand_aliases({k: v for k, v in over.items() if np.ndim(v) > 0}, "test")
    arr = {**r, **{k: np.asarray(v, float) for k, v in swept.items()}}
    static = params.static_for(arr)
    p = params.Params(*(np.asarray(arr[k], float) for k in params.TRACED_KEYS))
    keys = trial_key(seed, jnp.arange(loop.padded(n), dtype=jnp.uint32))
    out = _run(static)(p, keys)
    return {k: np.asarray(v)[:n] for k, v in out._asdict().items()}


@pytest.mark.slow
def test_paper_scenario_outcome():
    """Section 4: τ̂ converges to τ and the tracking error tends to zero despite the noise."""
    out = run_block(32)
    assert out["stable"].all() and not out["diverged"].any()
    assert np.all(np.abs(out["final_tau_hat"] - 0.1) < 0.005)  # band_tau
    assert np.all(np.isfinite(out["t_tau"])) and np.median(out["t_tau"]) < 1.0
    assert np.all(out["rms_error"] < 0.005)  # 10 % of the 5 cm band, over the last 2 s
    assert np.all(out["t_conv"] < 2.0)


@pytest.mark.slow
def test_float32_and_float64_agree_in_distribution():
    """Noise makes the estimator chaotic: compare ensembles, not trials."""
    a = run_block(64, duration=5.0)
    b = run_block(64, duration=5.0, dtype="float64")
    assert a["stable"].mean() == b["stable"].mean() == 1.0
    # medians over 64 trials: their sampling spread is ~3 % here; 10 % is a real difference
    assert np.median(a["t_conv"]) == pytest.approx(np.median(b["t_conv"]), rel=0.1)
    assert np.median(a["rms_error"]) == pytest.approx(np.median(b["rms_error"]), rel=0.1)


@pytest.mark.slow
def test_divergence_is_a_result_and_stays_in_its_trial():
    base = np.full(16, 10.0)
    mixed = base.copy()
    mixed[8:] = 40.0  # L·τ = 4 ≫ π/2: the observer error grows exponentially
    a = run_block(16, L=base, duration=5.0, tau_known=1)
    b = run_block(16, L=mixed, duration=5.0, tau_known=1)
    assert b["diverged"][8:].all() and not b["stable"][8:].any()
    assert np.all(np.isfinite(b["t_div"][8:])) and np.all(b["t_div"][8:] < 5.0)
    assert np.all(np.isinf(b["t_div"][:8]))
    for k, v in b.items():
        assert not np.isnan(v.astype(float)).any(), k  # no NaN anywhere, diverged or not
        np.testing.assert_array_equal(v[:8], a[k][:8])  # neighbours untouched, bit for bit


@pytest.mark.slow
def test_huge_gains_and_v_through_zero_diverge_or_survive_without_nan():
    out = run_block(16, k1=np.geomspace(1e2, 1e6, 16), duration=3.0)
    for k, v in out.items():
        assert not np.isnan(v.astype(float)).any(), k
    assert out["diverged"][-1]  # k1 = 1e6 with dt = 1 ms: Euler is unstable


@pytest.mark.slow
def test_simulate_is_trial_zero_of_a_block():
    """The recorded run is trial 0 of a block with the same seed. ``loop.run`` jitted whole is
    another XLA program than the engine's (tests/test_record.py asks bit-identity of those),
    where XLA may contract a multiply-add differently: the accumulated floats agree to
    rounding (float32: 1e-6 relative; the fitted growth_rate, a least-squares slope of a
    logarithm over the run, 1e-4; mode_rate, the same fit of the heading error alone, whose
    late samples are a few ulp of θ ≈ 5 rad, 1e-3 (measured 3.1e-4); the peak estimation
    errors, differences of two states of size |θ| ≈ 5 rad that are 0.2 apart, 1e-5: a few ulp
    of the states), the discrete outcomes exactly."""
    r = params.resolve({"duration": 2.0})
    outcome, _ = simulate.simulate(r)
    block = run_block(16, duration=2.0)
    for k, v in outcome.items():
        if k in ("stable", "diverged", "t_conv", "t_tau", "t_div"):
            assert block[k][0] == v, k
        else:
            rel = {"growth_rate": 1e-4, "mode_rate": 1e-3, "peak_estimation_error": 1e-5,
                   "peak_heading_estimation_error": 1e-5}.get(k, 1e-6)
            assert block[k][0] == pytest.approx(v, rel=rel), k


@pytest.mark.slow
def test_tau_hat_stays_in_its_projection_interval():
    out = run_block(16, duration=3.0, G=np.geomspace(1e-3, 10.0, 16), tau=0.14)
    assert np.all(out["final_tau_hat"] >= 0) and np.all(out["final_tau_hat"] <= 0.15)


@pytest.mark.slow
def test_differentiator_source_recovers_the_delay_without_noise():
    out = run_block(16, duration=6.0, w_source="differentiator", noise_std=0.0, G=0.02)
    assert np.all(np.abs(out["final_tau_hat"] - 0.1) < 0.005)


@pytest.mark.slow
def test_horizon_is_counted_alike_by_the_scan_and_the_metrics():
    """Regression: the scan length was rounded in float64 and the metrics' n in float32; for
    duration = 0.1435 s they differed by one step and a trial outside its band at every sample
    was reported stable."""
    out = run_block(16, duration=0.1435, e0_x=1.0)
    assert not out["stable"].any() and np.all(np.isinf(out["t_conv"]))


def test_heading_errors_wrap_to_minus_pi_pi_closed_above():
    from jaxsim.model.metrics import wrap_angle

    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.5, -0.5, 2 * np.pi])
    np.testing.assert_allclose(np.asarray(wrap_angle(a)), [np.pi, np.pi, np.pi, 0.5, -0.5, 0],
                               atol=1e-12)


def test_the_float32_wrap_gives_xlas_remainder_bit_for_bit():
    """wrap_angle in float32 under x64 (how the engine runs) computes the remainder without
    XLA's fmodf; it must give the same bits as π − remainder(π − a, 2π) (numpy's, which is
    XLA's) exactly, with no tolerance: the shipped results were made with the remainder.
    Angles: uniform over ±50 and ±10⁴ rad, the multiples of 2π (where a rounded quotient
    crosses an integer) and their neighbours, ±0, ±π, 2·10⁹ rad; ±inf and nan give nan; a
    block holding one angle ≥ 2³¹ rad takes the remainder itself (the same bits too)."""
    import jax

    from jaxsim.model.metrics import wrap_angle

    rng = np.random.default_rng(0)
    m = np.arange(-3000, 3000) * np.float64(np.float32(2 * np.pi))
    a = np.concatenate([rng.uniform(-50, 50, 200_000), rng.uniform(-1e4, 1e4, 50_000), m,
                        [0.0, -0.0, np.pi, -np.pi, 2e9, -2e9]]).astype(np.float32)
    a = np.concatenate([a, np.nextafter(a, np.float32(np.inf)),
                        np.nextafter(a, np.float32(-np.inf))])

    def want(a):
        return np.float32(np.pi) - np.remainder(np.float32(np.pi) - a, np.float32(2 * np.pi))

    with jax.enable_x64(True):
        wrap = jax.jit(wrap_angle)
        got = np.asarray(wrap(jnp.asarray(a)))
        odd = np.asarray(wrap(jnp.asarray([np.inf, -np.inf, np.nan, 1.0], np.float32)))
        huge = np.append(a[:1000], np.float32(3e9))
        got_huge = np.asarray(wrap(jnp.asarray(huge)))
    np.testing.assert_array_equal(got.view(np.uint32), want(a).view(np.uint32))
    assert np.isnan(odd[:3]).all() and odd[3] == np.float32(1.0)
    np.testing.assert_array_equal(got_huge.view(np.uint32), want(huge).view(np.uint32))
