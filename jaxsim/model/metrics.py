"""Per-trial outcome metrics, accumulated in the scan carry: no trajectory is kept.

The samples t_k = k·dt, k = 0 … n − 1 of a run enter the metrics. A trial *diverges* when its
position error exceeds ``diverge_pos`` or its state stops being finite; from then on its
metrics stop changing, so one bad trial never spoils its block (trials share no arithmetic).

``growth_rate`` is the exponential rate (1/s) of the estimation error e_k = ‖q̂_k − q_k‖
(x, y in m and θ in rad together). With m = ⌊n/4⌋ samples per window, the second quarter
[m, 2m) and the last quarter [n − m, n) of the run, and the same smooth weights
w_j = u_j²(1 − u_j)², u_j = (j + ½)/m, j = 0 … m − 1, in each window:

    growth_rate = (⟨ln e⟩_last − ⟨ln e⟩_second) / ((n − 2m)·dt),   ⟨ln e⟩ = Σ w_j ln e / Σ w_j,

the log-ratio of the error's weighted geometric means over the two windows, divided by the
time between the windows' centres. For e_k = A·ρ^k exactly it is ln ρ / dt: the weights are
symmetric, so a weighted mean of ln e, which is linear in k, is its value at the window's
centre. A geometric mean (rather than an RMS) follows an oscillating mode A·ρ^k·|cos(ωk + φ)|
without leaning towards either end of a window, and the smooth weights (zero with their
slope at both ends) make the left-over partial period count only to O((ω·m·dt)⁻³). It is
+inf for a diverged trial, NaN for runs of fewer than 4 steps; an error that is exactly zero
counts as the smallest normal number (so an identically zero error has rate 0 exactly). It is
−inf where the error has decayed past what the arithmetic resolves: every sample of the last
quarter below √eps (1.5e-8 in float64, 3.5e-4 in float32) times the initial error e_0, where
rounding noise, not the mode, would set the rate.

``mode_rate`` is the rate of the loop's slowest mode, read per channel with the same windows
and weights: r_θ of the heading error θ̃ = θ̂ − θ and r_p of the position error ‖(x̃, ỹ)‖, each
with its own ±inf rule. With τ̂ = τ and no noise θ̃ obeys a scalar delay equation of its own
(θ̃' = −L3 θ̃(t − τ)), while x̃, ỹ are driven by it through v·(cos θ̂ − cos θ) and
v·(sin θ̂ − sin θ): their two-window rate is the heading's times a bounded envelope that
follows the path (measured: off by −0.24 … +0.07 /s at the L-edge in 20 s runs), not a mode.
So mode_rate = r_θ where the heading error is not identically zero, unless r_p exceeds r_θ by
more than ln(10)/span (the position channels then have a slower mode of their own, a
different L1, L2); elsewhere r_p (0 for an identically zero error). span is the time between
the windows' centres. The price of the margin: where the position channels' own mode is
slower than the heading's by less than ln(10)/span, mode_rate reports the heading's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import lax

from .outcomes import OUTCOME_FIELDS, OUTCOME_META, Outcome  # noqa: F401 (defined there)


class Accumulator(NamedTuple):
    last_out: jnp.ndarray  # last step with the tracking error outside its band (−1: none)
    last_tau_out: jnp.ndarray  # last step with |τ̂ − τ| outside its band (−1: none)
    div_step: jnp.ndarray  # step at which divergence was detected (−1: none)
    peak_error: jnp.ndarray
    sum_sq: jnp.ndarray  # Σ e² over the rms window
    peak_v: jnp.ndarray
    peak_w: jnp.ndarray
    final_tau_hat: jnp.ndarray  # τ̂ after the last step in which the trial was alive
    log_growth: jnp.ndarray  # Σ w ln e_k² over the last quarter − Σ over the second quarter
    growth_weight: jnp.ndarray  # Σ w over the last quarter
    error0_sq: jnp.ndarray  # e_0²
    last_max_sq: jnp.ndarray  # max e² over the last quarter
    peak_est: jnp.ndarray  # largest ‖(x̂ − x, ŷ − y)‖
    peak_est_theta: jnp.ndarray  # largest |θ̂ − θ| (wrapped)
    # mode_rate: the same two windows, per channel (positions ‖(x̃, ỹ)‖ and heading θ̃)
    log_pos: jnp.ndarray  # Σ w ln ‖(x̃, ỹ)‖² over the last quarter − over the second
    log_theta: jnp.ndarray  # Σ w ln θ̃² over the last quarter − over the second
    pos0_sq: jnp.ndarray  # ‖(x̃_0, ỹ_0)‖²
    theta0_sq: jnp.ndarray  # θ̃_0²
    last_max_pos_sq: jnp.ndarray  # max ‖(x̃, ỹ)‖² over the last quarter
    last_max_theta_sq: jnp.ndarray  # max θ̃² over the last quarter


def wrap_angle(a):
    """Wrap to (−π, π] without trigonometric functions: π − remainder(π − a, 2π).

    In float32 under x64 (as the engine runs) the remainder is computed without XLA's, which
    calls fmodf per element (the costliest op of the metrics, about 5 % of a step), and gives
    the same bits: see :func:`_remainder_2pi`. A block holding an angle of 2³¹ rad or more
    (a trial spinning at 10⁸ rad/s) takes XLA's remainder at that step; ±inf and nan give nan
    either way."""
    x = jnp.pi - jnp.asarray(a)
    if x.dtype != jnp.float32 or jnp.dtype(jnp.asarray(0.0).dtype) != jnp.float64:
        return jnp.pi - jnp.remainder(x, 2 * jnp.pi)
    huge = jnp.any((jnp.abs(x) >= 2.0 ** 31) & jnp.isfinite(x))
    return jnp.pi - lax.cond(huge, lambda x: jnp.remainder(x, 2 * jnp.pi), _remainder_2pi, x)


_TWO_PI32 = np.float32(2 * np.pi)


def _remainder_2pi(x):
    """jnp.remainder(x, 2π) of float32 ``x``, |x| < 2³¹, bit for bit. fmod(x, 2π) is exact
    and a float32; in float64, n = trunc(x / 2π) and x − n·2π are exact for such x (n·2π
    needs at most 53 bits), a quotient rounded across an integer is corrected once, and the
    remainder's own float32 step (r + 2π where r < 0) follows as XLA takes it."""
    x64, c = x.astype(jnp.float64), np.float64(_TWO_PI32)
    r = x64 - jnp.trunc(x64 * (1 / c)) * c
    r = jnp.where((r != 0) & ((r < 0) != (x64 < 0)), r + jnp.where(x64 < 0, -c, c), r)
    r = jnp.where(jnp.abs(r) >= c, r - jnp.where(x64 < 0, -c, c), r).astype(jnp.float32)
    return jnp.where(r < 0, r + _TWO_PI32, r)


def init(shape, tau_hat0, dtype) -> Accumulator:
    minus_one = jnp.full(shape, -1, jnp.int32)
    zero = jnp.zeros(shape, dtype)
    return Accumulator(minus_one, minus_one, minus_one, zero, zero, zero, zero,
                       jnp.broadcast_to(jnp.asarray(tau_hat0, dtype), shape), zero, zero,
                       zero, zero, zero, zero, zero, zero, zero, zero, zero, zero)


def growth_windows(n):
    """(m, first step of the second quarter, first step of the last quarter) for n steps."""
    m = n // 4
    return m, m, n - m


class Sample(NamedTuple):
    """What the metrics fold in of sample k ([B] arrays, or scalars shared by the block)."""

    k: jnp.ndarray  # the step
    live: jnp.ndarray  # alive and inside its horizon
    pos_error: jnp.ndarray  # ‖(x − x_r, y − y_r)‖
    # its square, made outside the fold: a multiply beside the rms sum's add was contracted
    # differently in the vector body and in a block's remainder loop (block-size dependence)
    pos_error_sq: jnp.ndarray
    heading_error: jnp.ndarray  # θ − θ_r, wrapped
    tau_error: jnp.ndarray  # |τ̂ − τ|
    v: jnp.ndarray
    w: jnp.ndarray
    rms_from: jnp.ndarray  # first step of the rms window (:func:`horizon`)
    n: jnp.ndarray  # the horizon in steps (:func:`horizon`)
    est_error_sq: jnp.ndarray  # ‖q̂_k − q_k‖², for growth_rate
    est_error: jnp.ndarray  # ‖(x̂ − x, ŷ − y)‖
    est_heading_error: jnp.ndarray  # θ̂ − θ, wrapped
    est_channels_sq: tuple  # (‖(x̂ − x, ŷ − y)‖², (θ̂ − θ)²), for mode_rate


def update(acc: Accumulator, x: Sample, p) -> Accumulator:
    """Fold sample ``x.k`` into the accumulator where ``x.live`` (alive and inside its
    horizon)."""
    (k, live, pos_error, pos_error_sq, heading_error, tau_error, v, w, rms_from, n, est_error_sq,
     est_error, est_heading_error, est_channels_sq) = x
    out = (pos_error > p.band_pos) | (jnp.abs(heading_error) > p.band_theta)
    tau_out = tau_error > p.band_tau
    sq = jnp.where(k >= rms_from, pos_error_sq, 0)
    m, second, last = growth_windows(n)
    in_last = k >= last
    in_second = (k >= second) & (k < second + m)
    # the two windows' sums, under a branch: a block skips them on the steps that are in
    # neither window of any of its trials (about half of a run's); a scalar test where the
    # horizon is shared (a reduction over the block costs about 1 µs a step, measured)
    windows = lax.cond(jnp.any(in_second | in_last), _windows, _no_windows,
                       _window_sums(acc), x, m, second, last, in_last, in_second)
    error0_sq = jnp.where(k == 0, est_error_sq, acc.error0_sq)
    pos0_sq, theta0_sq = (jnp.where(k == 0, e_sq, first) for e_sq, first in
                          zip(est_channels_sq, (acc.pos0_sq, acc.theta0_sq)))
    return windows._replace(
        last_out=jnp.where(live & out, k, acc.last_out),
        last_tau_out=jnp.where(live & tau_out, k, acc.last_tau_out),
        div_step=acc.div_step,
        peak_error=jnp.where(live, jnp.maximum(acc.peak_error, pos_error), acc.peak_error),
        sum_sq=jnp.where(live, acc.sum_sq + sq, acc.sum_sq),
        peak_v=jnp.where(live, jnp.maximum(acc.peak_v, jnp.abs(v)), acc.peak_v),
        peak_w=jnp.where(live, jnp.maximum(acc.peak_w, jnp.abs(w)), acc.peak_w),
        final_tau_hat=acc.final_tau_hat,
        error0_sq=error0_sq, pos0_sq=pos0_sq, theta0_sq=theta0_sq,
        peak_est=jnp.where(live, jnp.maximum(acc.peak_est, est_error), acc.peak_est),
        peak_est_theta=jnp.where(live, jnp.maximum(acc.peak_est_theta,
                                                   jnp.abs(est_heading_error)),
                                 acc.peak_est_theta),
    )


_WINDOW_FIELDS = ("log_growth", "growth_weight", "last_max_sq", "log_pos", "log_theta",
                  "last_max_pos_sq", "last_max_theta_sq")


def _window_sums(acc: Accumulator) -> Accumulator:
    """``acc`` with only the window fields (the others None: the branch does not carry them)."""
    return Accumulator(*(getattr(acc, f) if f in _WINDOW_FIELDS else None
                         for f in Accumulator._fields))


def _no_windows(acc, x, m, second, last, in_last, in_second):
    return acc


def _windows(acc, x, m, second, last, in_last, in_second):
    """The window fields after sample ``x.k``: Σ w ln e² (signed: + in the last quarter, −
    in the second), Σ w and max e² over the last quarter, for the whole error and each
    channel."""
    k, live = x.k, x.live
    dtype = acc.log_growth.dtype
    u = ((jnp.where(in_last, k - last, k - second)).astype(dtype) + 0.5) / m.astype(dtype)
    wt = jnp.square(u * (1 - u))
    signed = jnp.where(in_last, wt, jnp.where(in_second, -wt, 0))
    tiny = jnp.finfo(dtype).tiny  # ln e² − ln tiny ≥ 0: an all-zero error sums to 0

    def folded(log_sum, max_sq, e_sq):
        ln = jnp.log(jnp.maximum(e_sq, tiny)) - jnp.log(tiny)
        return (jnp.where(live, log_sum + signed * ln, log_sum),
                jnp.where(live & in_last, jnp.maximum(max_sq, e_sq), max_sq))

    log_growth, last_max_sq = folded(acc.log_growth, acc.last_max_sq, x.est_error_sq)
    (log_pos, last_max_pos_sq), (log_theta, last_max_theta_sq) = (
        folded(s, mx, e) for s, mx, e in zip((acc.log_pos, acc.log_theta),
                                              (acc.last_max_pos_sq, acc.last_max_theta_sq),
                                              x.est_channels_sq))
    return acc._replace(
        log_growth=log_growth,
        growth_weight=jnp.where(live & in_last, acc.growth_weight + wt, acc.growth_weight),
        last_max_sq=last_max_sq, log_pos=log_pos, log_theta=log_theta,
        last_max_pos_sq=last_max_pos_sq, last_max_theta_sq=last_max_theta_sq)


def horizon(p):
    """(n, first step of the rms window) of each trial, from its duration and dt."""
    n = jnp.maximum(jnp.rint(p.duration / p.dt), 1).astype(jnp.int32)
    window = jnp.maximum(jnp.rint(p.rms_window / p.dt), 1).astype(jnp.int32)
    return n, jnp.maximum(n - window, 0)


# A position channel's rate stands for the loop where it exceeds the heading's by more than
# this log-ratio over the windows (a factor of 10): see mode_rate.
DRIVEN_MARGIN = 2.302585092994046  # ln 10


def mode_rate(acc: Accumulator, span, m, dtype):
    """The rate of the loop's slowest mode (1/s), from the per-channel window sums: the
    heading channel's rate where the heading error is not identically zero, unless the
    position channel's exceeds it by more than ln(10)/span; otherwise the position channel's
    (see the module docstring). ``span``: the time between the windows' centres."""
    inf = jnp.asarray(jnp.inf, dtype)
    eps = jnp.finfo(dtype).eps

    def rate(log_sum, e0_sq, max_sq):
        r = log_sum / (2 * acc.growth_weight * span)
        return jnp.where(max_sq >= e0_sq * eps, r, -inf)

    r_pos = rate(acc.log_pos, acc.pos0_sq, acc.last_max_pos_sq)
    r_theta = rate(acc.log_theta, acc.theta0_sq, acc.last_max_theta_sq)
    heading = acc.last_max_theta_sq > 0  # an identically zero heading error carries no mode
    own = (acc.last_max_pos_sq > 0) & (r_pos > r_theta + DRIVEN_MARGIN / span)
    r = jnp.where(heading & ~own, r_theta, r_pos)
    return jnp.where(m > 0, r, jnp.nan)


def finalize(acc: Accumulator, p) -> Outcome:
    tau_hat = acc.final_tau_hat
    n, rms_from = horizon(p)
    dt = p.dt
    inf = jnp.asarray(jnp.inf, tau_hat.dtype)
    diverged = acc.div_step >= 0

    def settle(last):  # first time after which the signal stays in its band
        t = jnp.where(last < 0, 0, (last + 1) * dt)
        return jnp.where(diverged | (last >= n - 1), inf, t).astype(tau_hat.dtype)

    t_conv = settle(acc.last_out)
    rms = jnp.sqrt(acc.sum_sq / (n - rms_from).astype(tau_hat.dtype))
    m, second, last = growth_windows(n)
    # ln e = ln(e²)/2; per-window means; divided by the time between the windows
    growth = acc.log_growth / (2 * acc.growth_weight * ((last - second) * dt))
    resolved = acc.last_max_sq >= acc.error0_sq * jnp.finfo(tau_hat.dtype).eps
    growth = jnp.where(m > 0, jnp.where(resolved, growth, -inf), jnp.nan)
    mode = mode_rate(acc, (last - second) * dt, m, tau_hat.dtype)
    return Outcome(
        stable=~diverged & jnp.isfinite(t_conv),
        diverged=diverged,
        t_conv=t_conv,
        t_tau=settle(acc.last_tau_out),
        t_div=jnp.where(diverged, acc.div_step * dt, inf).astype(tau_hat.dtype),
        rms_error=jnp.where(diverged, inf, rms),
        peak_error=acc.peak_error,
        final_tau_hat=tau_hat,
        peak_v=acc.peak_v,
        peak_w=acc.peak_w,
        growth_rate=jnp.where(diverged, inf, growth).astype(tau_hat.dtype),
        mode_rate=jnp.where(diverged, inf, mode).astype(tau_hat.dtype),
        peak_estimation_error=acc.peak_est,
        peak_heading_estimation_error=acc.peak_est_theta,
        tau_error=jnp.abs(tau_hat - p.tau),
    )
