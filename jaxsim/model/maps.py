"""Per-cell maps of a sweep: statistics over a cell's trials of the per-trial outcome.

The per-trial outcome (:mod:`jaxsim.model.metrics`) is what one closed-loop run gives; a map
is what a cell of a parameter grid gives, taken over its trials (the last axis).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

# Map datasets of a sweep file, over the grid's axes.
MAP_FIELDS = ("stable_fraction", "diverged_fraction", "t_conv_median", "t_conv_p90",
              "t_tau_median")

# (units, long name) of each map, as the files label them
MAP_META = {
    "stable_fraction": ("1", "stable fraction of the cell's trials"),
    "diverged_fraction": ("1", "diverged fraction of the cell's trials"),
    "t_conv_median": ("s", "median convergence time t_conv"),
    "t_conv_p90": ("s", "90th percentile of t_conv"),
    "t_tau_median": ("s", "median settling time of the delay estimate t_tau"),
    "done": ("1", "cell finished"),
}


def quantile(x: np.ndarray, q: float, axis: int = -1) -> np.ndarray:
    """An order statistic over trials (no interpolation, so +inf = "never" stays well defined);
    NaN entries (trials not yet run) are left out, and a cell with none gives NaN."""
    x = np.asarray(x)
    if x.shape[axis] == 0:
        return np.full(np.delete(x.shape, axis), np.nan)
    with np.errstate(invalid="ignore"):
        return np.nanquantile(x, q, axis=axis, method="inverted_cdf")


def cell_maps(outcome: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-cell maps from per-trial outcomes with trials on the last axis."""
    return {
        "stable_fraction": np.mean(outcome["stable"], axis=-1),
        "diverged_fraction": np.mean(outcome["diverged"], axis=-1),
        "t_conv_median": quantile(outcome["t_conv"], 0.5),
        "t_conv_p90": quantile(outcome["t_conv"], 0.9),
        "t_tau_median": quantile(outcome["t_tau"], 0.5),
    }
