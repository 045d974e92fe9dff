"""The names of the per-trial outcome and their units, as plain data: importable without JAX
(the command line lists them in its help before it imports JAX; :mod:`.metrics` computes
them)."""

# The per-trial outcome, in the order of the HDF5 variables.
OUTCOME_FIELDS = ("stable", "diverged", "t_conv", "t_tau", "t_div", "rms_error", "peak_error",
                  "final_tau_hat", "peak_v", "peak_w", "growth_rate", "peak_estimation_error",
                  "peak_heading_estimation_error", "tau_error")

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
    "peak_estimation_error": ("m", "peak position estimation error of the observer"),
    "peak_heading_estimation_error": ("rad", "peak heading estimation error of the observer"),
    "tau_error": ("s", "final delay-estimation error |tau_hat - tau|"),
}
