"""Per-trial outcome metrics, accumulated in the scan carry: no trajectory is kept.

The samples t_k = k·dt, k = 0 … n − 1 of a run enter the metrics. A trial *diverges* when its
position error exceeds ``diverge_pos`` or its state stops being finite; from then on its
metrics stop changing, so one bad trial never spoils its block (trials share no arithmetic).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

# The per-trial outcome, in the order of the HDF5 variables.
OUTCOME_FIELDS = ("stable", "diverged", "t_conv", "t_tau", "t_div", "rms_error", "peak_error",
                  "final_tau_hat", "peak_v", "peak_w")

# (units, long name) of each outcome, as the files label them (CF conventions; "1": a flag)
OUTCOME_META = {
    "stable": ("1", "stable: not diverged and converged"),
    "diverged": ("1", "diverged: non-finite state or position error above diverge_pos"),
    "t_conv": ("s", "convergence time of the tracking error (inf: never)"),
    "t_tau": ("s", "settling time of the delay estimate (inf: never)"),
    "t_div": ("s", "divergence time (inf: not diverged)"),
    "rms_error": ("m", "RMS position error over the last rms_window"),
    "peak_error": ("m", "peak position error"),
    "final_tau_hat": ("s", "final delay estimate"),
    "peak_v": ("m/s", "peak |v|"),
    "peak_w": ("rad/s", "peak |w|"),
}


class Accumulator(NamedTuple):
    last_out: jnp.ndarray  # last step with the tracking error outside its band (−1: none)
    last_tau_out: jnp.ndarray  # last step with |τ̂ − τ| outside its band (−1: none)
    div_step: jnp.ndarray  # step at which divergence was detected (−1: none)
    peak_error: jnp.ndarray
    sum_sq: jnp.ndarray  # Σ e² over the rms window
    peak_v: jnp.ndarray
    peak_w: jnp.ndarray
    final_tau_hat: jnp.ndarray  # τ̂ after the last step in which the trial was alive


class Outcome(NamedTuple):
    stable: jnp.ndarray  # not diverged and t_conv finite
    diverged: jnp.ndarray
    t_conv: jnp.ndarray  # s, +inf if the error never stays in its band
    t_tau: jnp.ndarray  # s, +inf if |τ̂ − τ| never stays in its band
    t_div: jnp.ndarray  # s, +inf if not diverged
    rms_error: jnp.ndarray  # m, over the last rms_window seconds; +inf if diverged
    peak_error: jnp.ndarray  # m
    final_tau_hat: jnp.ndarray  # s
    peak_v: jnp.ndarray  # m/s
    peak_w: jnp.ndarray  # rad/s


def wrap_angle(a):
    """Wrap to (−π, π] without trigonometric functions."""
    return jnp.pi - jnp.remainder(jnp.pi - a, 2 * jnp.pi)


def init(shape, tau_hat0, dtype) -> Accumulator:
    minus_one = jnp.full(shape, -1, jnp.int32)
    zero = jnp.zeros(shape, dtype)
    return Accumulator(minus_one, minus_one, minus_one, zero, zero, zero, zero,
                       jnp.broadcast_to(jnp.asarray(tau_hat0, dtype), shape))


def update(acc: Accumulator, k, live, pos_error, heading_error, tau_error, v, w,
           rms_from, p) -> Accumulator:
    """Fold sample k into the accumulator where ``live`` (alive and inside its horizon)."""
    out = (pos_error > p.band_pos) | (jnp.abs(heading_error) > p.band_theta)
    tau_out = tau_error > p.band_tau
    sq = jnp.where(k >= rms_from, pos_error * pos_error, 0)
    return Accumulator(
        last_out=jnp.where(live & out, k, acc.last_out),
        last_tau_out=jnp.where(live & tau_out, k, acc.last_tau_out),
        div_step=acc.div_step,
        peak_error=jnp.where(live, jnp.maximum(acc.peak_error, pos_error), acc.peak_error),
        sum_sq=jnp.where(live, acc.sum_sq + sq, acc.sum_sq),
        peak_v=jnp.where(live, jnp.maximum(acc.peak_v, jnp.abs(v)), acc.peak_v),
        peak_w=jnp.where(live, jnp.maximum(acc.peak_w, jnp.abs(w)), acc.peak_w),
        final_tau_hat=acc.final_tau_hat,
    )


def horizon(p):
    """(n, first step of the rms window) of each trial, from its duration and dt."""
    n = jnp.maximum(jnp.rint(p.duration / p.dt), 1).astype(jnp.int32)
    window = jnp.maximum(jnp.rint(p.rms_window / p.dt), 1).astype(jnp.int32)
    return n, jnp.maximum(n - window, 0)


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
    )
