"""Intervals and stopping rules (jaxsim.model.confidence) against their definitions, and the
interval datasets of a fixed sweep."""

import math

import numpy as np
import pytest
from scipy import stats

from jaxsim.model import confidence as C
from jaxsim.model.maps import cell_maps

# beta.ppf is SciPy's own inverse of the regularised incomplete beta function: the checks
# below recompute the defining tail probabilities, which must match to float64 rounding of
# the inversion (1e-9 absolute is far below any interval width of interest and well above
# the inversion's error, about 1e-14).
TOL = 1e-9


@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
@pytest.mark.parametrize("n", [1, 2, 7, 16, 100, 401])
def test_clopper_pearson_is_the_beta_quantile_interval(n, confidence):
    k = np.arange(n + 1)
    lo, hi = C.clopper_pearson(k, n, confidence)
    a = 1 - confidence
    assert lo[0] == 0 and hi[-1] == 1
    # defining property: at the lower end, P(X ≥ k | p = lo) = α/2; at the upper end
    # P(X ≤ k | p = hi) = α/2 (binomial tails, independent of the beta function)
    inner = k[1:]
    np.testing.assert_allclose(stats.binom.sf(inner - 1, n, lo[1:]), a / 2, atol=TOL)
    np.testing.assert_allclose(stats.binom.cdf(k[:-1], n, hi[:-1]), a / 2, atol=TOL)
    np.testing.assert_allclose(lo[1:], stats.beta.ppf(a / 2, inner, n - inner + 1), rtol=0)
    assert np.all(lo <= k / n) and np.all(k / n <= hi)
    assert np.all(np.diff(lo) > 0) and np.all(np.diff(hi) > 0)


def test_clopper_pearson_covers_at_least_the_confidence_for_every_p():
    # exact coverage: Σ_k P(k) · [lo(k) ≤ p ≤ hi(k)], on a fine grid of p (no sampling)
    n, conf = 30, 0.95
    k = np.arange(n + 1)
    lo, hi = C.clopper_pearson(k, n, conf)
    for p in np.linspace(0.001, 0.999, 499):
        cover = stats.binom.pmf(k, n, p)[(lo <= p) & (p <= hi)].sum()
        assert cover >= conf - 1e-12, p


def test_the_issues_example_16_trials():
    # 15 of 16 stable reads 0.94, and may be anything from 0.70 to 1.00 at 95 %
    lo, hi = C.clopper_pearson(15, 16, 0.95)
    assert round(float(lo), 2) == 0.70 and round(float(hi), 2) == 1.00
    assert math.isnan(C.clopper_pearson(0, 0, 0.95)[0])


@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
@pytest.mark.parametrize("n", list(range(1, 40)) + [100, 255, 1000])
def test_median_ranks_from_the_binomial_half_cdf(n, confidence):
    l, u = C.median_ranks(n, confidence)
    a = 1 - confidence
    B = stats.binom(n, 0.5)
    if l == 0:  # no pair of order statistics reaches the confidence
        assert 1 - 2 * B.cdf(0) < confidence
        return
    assert u == n + 1 - l and 1 <= l <= u <= n
    assert B.cdf(l - 1) <= a / 2 + 1e-15  # coverage 1 − 2 F(l − 1) ≥ confidence
    if l < (n + 1) // 2:  # and the next-narrower pair would not reach it
        assert B.cdf(l) > a / 2


def test_median_interval_covers_a_known_median():
    # exact order-statistic coverage by simulation: 2000 samples of 25 from an exponential
    # with median ln 2; coverage ≥ 0.95 in expectation (exact: 1 − 2F(7; 25, ½) = 0.9567),
    # the binomial sampling error over 2000 repeats has σ ≈ 0.0045: allow 4σ below 0.9567
    rng = np.random.default_rng(3)
    x = rng.exponential(size=(2000, 25))
    lo, hi = C.median_interval(x, 0.95)
    cover = np.mean((lo <= math.log(2)) & (math.log(2) <= hi))
    l, _ = C.median_ranks(25, 0.95)
    exact = 1 - 2 * stats.binom.cdf(l - 1, 25, 0.5)
    assert exact >= 0.95 and cover >= exact - 4 * 0.0045
    s = np.sort(x, axis=-1)
    np.testing.assert_array_equal(lo, s[:, l - 1])
    np.testing.assert_array_equal(hi, s[:, 25 - l])


def test_median_interval_keeps_never_as_the_largest_value():
    x = np.array([0.3] * 10 + [np.inf] * 10)
    lo, hi = C.median_interval(x, 0.95)
    assert lo == 0.3 and hi == np.inf
    lo, hi = C.median_interval(np.array([1.0, 2.0]), 0.95)  # too few: the whole line
    assert lo == -np.inf and hi == np.inf


def test_bonferroni_divides_the_error_over_cells():
    assert C.cell_confidence(0.95, 200, False) == 0.95
    assert math.isclose(C.cell_confidence(0.95, 200, True), 1 - 0.05 / 200)


def test_trials_for_half_width():
    # ~70 trials give ±0.05 at p = 0 (the issue's number): 1 − 0.025^(1/n) ≤ 0.05 ⇔ n ≥ 72
    assert C.half_width_met(0, 72, 0.95, 0.05) and not C.half_width_met(0, 71, 0.95, 0.05)
    n = C.trials_for_half_width(0.95, 0.05)
    k = np.arange(n + 1)
    assert C.half_width_met(k, n, 0.95, 0.05).all()
    assert not C.half_width_met(np.arange(n), n - 1, 0.95, 0.05).all()
    assert 380 <= n <= 420  # the normal approximation says 1.96² / (4 · 0.05²) = 384


def test_sprt_thresholds_and_error_rates():
    d, ind, a, b = 0.5, 0.1, 0.05, 0.05
    up, down = math.log((1 - b) / a), math.log(b / (1 - a))
    step_s, step_f = math.log(0.6 / 0.4), math.log(0.4 / 0.6)
    # all successes: +1 once k·ln(1.5) ≥ ln 19, i.e. k ≥ 8 (7.26 → 8)
    assert C.sprt(7, 7, d, ind, a, b) == 0 and C.sprt(8, 8, d, ind, a, b) == 1
    assert C.sprt(0, 8, d, ind, a, b) == -1
    assert 8 * step_s >= up and 8 * step_f <= down
    # error rate at p = p0 by exact enumeration of the sequential test's paths (n ≤ 200)
    p0 = d - ind
    alive = {0: 1.0}  # k → probability of having not stopped after n trials
    wrong = 0.0
    for n in range(1, 201):
        nxt = {}
        for k, pr in alive.items():
            for dk, q in ((1, p0), (0, 1 - p0)):
                kk = k + dk
                verdict = int(C.sprt(kk, n, d, ind, a, b))
                if verdict == 1:
                    wrong += pr * q
                elif verdict == 0:
                    nxt[kk] = nxt.get(kk, 0.0) + pr * q
        alive = nxt
    assert wrong <= a / (1 - b)  # Wald's bound on the error of the first kind


def test_cell_maps_write_intervals_next_to_their_estimates():
    rng = np.random.default_rng(0)
    outcome = {"stable": rng.random((3, 40)) < 0.7, "diverged": rng.random((3, 40)) < 0.1,
               "t_conv": rng.exponential(size=(3, 40)), "t_tau": rng.exponential(size=(3, 40))}
    m = cell_maps(outcome, 0.95)
    lo, hi = C.clopper_pearson(outcome["stable"].sum(-1), 40, 0.95)
    np.testing.assert_array_equal(m["stable_fraction_lo"], lo)
    np.testing.assert_array_equal(m["stable_fraction_hi"], hi)
    assert np.all(m["t_conv_median_lo"] <= m["t_conv_median"])
    assert np.all(m["t_conv_median"] <= m["t_conv_median_hi"])
    assert np.all(m["diverged_fraction_lo"] <= m["diverged_fraction"])
