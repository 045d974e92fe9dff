"""The per-trial outcome: its fields, their units and names, as plain data importable
without JAX (the command line lists them in its help before it imports JAX, and a sweep's
parent unpickles its workers' outcomes without it; :mod:`.metrics` computes them)."""

from __future__ import annotations

from typing import Any, NamedTuple


class Outcome(NamedTuple):
    """What each trial of a block ends with: arrays over its trials (JAX inside the loop,
    NumPy once they leave it)."""

    stable: Any  # not diverged and t_conv finite
    diverged: Any
    t_conv: Any  # s, +inf if the error never stays in its band
    t_tau: Any  # s, +inf if |τ̂ − τ| never stays in its band
    t_div: Any  # s, +inf if not diverged
    rms_error: Any  # m, over the last rms_window seconds; +inf if diverged
    peak_error: Any  # m
    final_tau_hat: Any  # s
    peak_v: Any  # m/s
    peak_w: Any  # rad/s
    growth_rate: Any  # 1/s, of ‖q̂ − q‖ (:mod:`.metrics`); +inf if diverged
    mode_rate: Any  # 1/s, of the loop's slowest mode, per channel (:mod:`.metrics`)
    peak_estimation_error: Any  # m, largest ‖(x̂ − x, ŷ − y)‖ over the run
    peak_heading_estimation_error: Any  # rad, largest |θ̂ − θ| (wrapped) over the run
    tau_error: Any  # s, |final τ̂ − τ|


# The per-trial outcome, in the order of the HDF5 variables.
OUTCOME_FIELDS = Outcome._fields
# the outcomes a cell's maps and their intervals are taken of (:mod:`.maps`), and those of
# them that are flags (true or false per trial; the rest are times)
MAP_INPUTS = ("stable", "diverged", "t_conv", "t_tau")
FLAGS = ("stable", "diverged")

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
    "growth_rate": ("1/s", "exponential rate of the estimation error ‖q̂ − q‖ (+inf diverged, "
                    "−inf decayed below rounding)"),
    "mode_rate": ("1/s", "rate of the slowest mode of the estimation error, per channel "
                  "(+inf diverged, −inf decayed below rounding)"),
    "peak_estimation_error": ("m", "peak position estimation error of the observer"),
    "peak_heading_estimation_error": ("rad", "peak heading estimation error of the observer"),
    "tau_error": ("s", "final delay-estimation error |tau_hat - tau|"),
}
