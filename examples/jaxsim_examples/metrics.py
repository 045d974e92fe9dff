"""A map of one's own: the median RMS tracking error of a cell's trials, written to every
sweep file as the dataset ``rms_error_median`` once this module is imported (a study names
it under ``components``). A metric is a NumPy function of a cell's per-trial outcomes
(trials on the last axis); ``source`` names the outcome it reads beyond the usual ones."""

import jaxsim
from jaxsim.model.maps import quantile


@jaxsim.register("metric", "rms_error_median", units="m", source="rms_error",
                 label="median RMS position error [m]")
def rms_error_median(outcome):
    """median RMS position error over the last rms_window"""
    return quantile(outcome["rms_error"], 0.5)
