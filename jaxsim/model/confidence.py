"""How sure a map cell is: exact intervals for its fractions and medians, and the stopping
rules that decide when a cell has had enough trials.

Pure NumPy/SciPy on per-cell counts and per-trial values (no JAX): the engine calls it after
each block or round, the plots and summaries read what it wrote.

* :func:`clopper_pearson` — the exact binomial interval (Clopper & Pearson, Biometrika 1934)
  from beta quantiles: it covers the true probability with at least the stated confidence for
  every n and every p (it is conservative, never anti-conservative).
* :func:`median_interval` — the distribution-free interval for a median from two order
  statistics: P(X_(l) ≤ m < X_(u)) = P(l ≤ B < u) for B ~ Binomial(n, 1/2), whatever the
  distribution of X (Hahn & Meeker, *Statistical Intervals*, 1991, §5.2). ``+inf`` (a trial
  that never settled) is an ordinary, largest value.
* :func:`sprt` — Wald's sequential probability ratio test of p ≥ p₁ against p ≤ p₀.
* :func:`cell_confidence` — the Bonferroni correction that makes every cell's interval hold
  jointly.
"""

from __future__ import annotations

import math

import numpy as np


def _stats():
    """scipy.stats, imported on first use: it costs 0.4–0.7 s, and a sweep's worker
    processes, which import this module through the plan, never need it."""
    from scipy import stats

    return stats


def preload() -> None:
    """Import scipy.stats now, where the caller would otherwise only wait (a sweep's parent
    while its workers start), rather than when the first finished cell needs its intervals."""
    _stats()


def clopper_pearson(k, n, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """The two-sided exact interval for a binomial probability from k successes in n trials.

    lo = B⁻¹(α/2; k, n − k + 1) (0 when k = 0), hi = B⁻¹(1 − α/2; k + 1, n − k) (1 when
    k = n), α = 1 − confidence. n = 0 gives NaN (nothing is known yet)."""
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    a = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, _stats().beta.ppf(a / 2, np.maximum(k, 1), n - k + 1), 0.0)
        hi = np.where(k < n, _stats().beta.ppf(1 - a / 2, k + 1, np.maximum(n - k, 1)), 1.0)
    empty = n <= 0
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)


def median_ranks(n: int, confidence: float) -> tuple[int, int]:
    """1-based ranks (l, u) of the order statistics that bound the median: the largest l with
    P(B ≤ l − 1) ≤ α/2 for B ~ Binomial(n, 1/2), and u = n + 1 − l, so that the coverage
    1 − 2·P(B ≤ l − 1) is at least the confidence. (0, n + 1) when n is too small for any
    pair of order statistics to reach it (the interval is then the whole line)."""
    a = 1.0 - confidence
    if n < 1:
        return 0, n + 1
    l = int(_stats().binom.ppf(a / 2, n, 0.5))  # smallest l' with P(B ≤ l') ≥ α/2
    # P(B ≤ l − 1) ≤ α/2  ⇔  l − 1 < l', or l − 1 = l' when the CDF hits α/2 exactly
    if _stats().binom.cdf(l, n, 0.5) <= a / 2:
        l += 1
    l = min(l, (n + 1) // 2)
    if l < 1:
        return 0, n + 1
    return l, n + 1 - l


def median_interval(x, confidence: float, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """The order-statistic interval for the median of ``x`` over ``axis`` (every slice the
    same number of trials; NaN is not allowed here — pass only trials that ran). A slice too
    short for the confidence gives (−inf, +inf); an empty one NaN."""
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    n = x.shape[-1]
    out_shape = x.shape[:-1]
    if n == 0:
        return np.full(out_shape, np.nan), np.full(out_shape, np.nan)
    l, u = median_ranks(n, confidence)
    if l == 0:
        return np.full(out_shape, -np.inf), np.full(out_shape, np.inf)
    s = np.sort(x, axis=-1)
    return s[..., l - 1], s[..., u - 1]


def cell_confidence(confidence: float, n_cells: int, bonferroni: bool) -> float:
    """The confidence each cell's interval is computed at: ``confidence`` itself, or with the
    Bonferroni correction 1 − (1 − confidence)/n_cells, under which all n_cells intervals of a
    map hold together with probability at least ``confidence`` (the union bound; it needs no
    independence between cells)."""
    return 1.0 - (1.0 - confidence) / n_cells if bonferroni else confidence


def half_width_met(k, n, confidence: float, half_width: float) -> np.ndarray:
    """Whether the Clopper–Pearson interval of k of n lies within ``half_width`` of k/n on
    each side."""
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    lo, hi = clopper_pearson(k, n, confidence)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        return (n > 0) & (p - lo <= half_width) & (hi - p <= half_width)


def trials_for_half_width(confidence: float, half_width: float, step: int = 1) -> int:
    """The fewest trials (a multiple of ``step``) whose Clopper–Pearson interval is within
    ``half_width`` on each side whatever the outcome: what a fixed allocation must give every
    cell to guarantee the half-width everywhere. Found by bisection over n (the widest interval
    over k, near k = n/2, narrows as n grows); every k = 0 … n is checked at the answer."""

    def enough(n: int, every_k: bool = False) -> bool:
        # the widest intervals are those of k near n/2: the search looks there, the answer
        # is checked over every k
        w = n if every_k else int(3 * math.sqrt(n)) + 2
        k = np.arange(max(0, n // 2 - w), min(n, n // 2 + w) + 1)
        return bool(half_width_met(k, np.full_like(k, n), confidence, half_width).all())

    lo, hi = 0, step  # lo: known not enough (0 trials never are); hi: to be found enough
    while not enough(hi):
        lo, hi = hi, 2 * hi
    while hi - lo > step:
        mid = lo + (hi - lo) // (2 * step) * step
        lo, hi = (lo, mid) if enough(mid) else (mid, hi)
    while not enough(hi, every_k=True):
        hi += step
    return hi


def trials_for_half_width_estimate(confidence: float, half_width: float) -> float:
    """The normal approximation z²/(4·half_width²) of :func:`trials_for_half_width` (cheap:
    for refusing half-widths that would need impossibly many trials before searching)."""
    z = _stats().norm.ppf(1 - (1 - confidence) / 2)
    return z * z / (4 * half_width * half_width)


def sprt(k, n, decide: float, indifference: float, alpha: float, beta: float) -> np.ndarray:
    """Wald's sequential probability ratio test of H₁: p ≥ decide + indifference against
    H₀: p ≤ decide − indifference, after k successes in n trials: +1 (accept H₁), −1 (accept
    H₀), 0 (keep sampling). The log-likelihood ratio
    Λ = k·ln(p₁/p₀) + (n − k)·ln((1 − p₁)/(1 − p₀)) is compared with ln((1 − β)/α) and
    ln(β/(1 − α)) (Wald, *Sequential Analysis*, 1947): a wrong "+1" has probability at most
    about α, a wrong "−1" about β. Checking only after whole rounds keeps those bounds (the
    likelihood-ratio bound P₀(Λ_N ≥ a) ≤ e^(−a) holds at any stopping time N)."""
    p0, p1 = decide - indifference, decide + indifference
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    llr = k * math.log(p1 / p0) + (n - k) * math.log((1 - p1) / (1 - p0))
    upper, lower = math.log((1 - beta) / alpha), math.log(beta / (1 - alpha))
    return np.where(llr >= upper, 1, np.where(llr <= lower, -1, 0)).astype(np.int8)
