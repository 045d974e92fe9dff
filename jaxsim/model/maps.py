"""Per-cell maps of a sweep: statistics over a cell's trials of the per-trial outcome.

The per-trial outcome (:mod:`jaxsim.model.metrics`) is what one closed-loop run gives; a map
is what a cell of a parameter grid gives, taken over its trials (the last axis).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from . import registry
from .confidence import clopper_pearson, median_interval
from .outcomes import FLAGS

# Map datasets of a sweep file, over the grid's axes: the metric registry's built-in entries
# (:mod:`.registry`; each a function below). A metric registered from outside the package is
# not yet written to files (their layout is fixed by these names).
_METRICS = registry.components("metric")
MAP_FIELDS = tuple(k for k in _METRICS if not _METRICS.entry(k).module)
# How sure each map is: the ends of its interval at the study's confidence (exact
# Clopper–Pearson for the fractions, order statistics for the medians), over the grid's axes.
INTERVAL_FIELDS = ("stable_fraction_lo", "stable_fraction_hi", "diverged_fraction_lo",
                   "diverged_fraction_hi", "t_conv_median_lo", "t_conv_median_hi",
                   "t_tau_median_lo", "t_tau_median_hi")
DEFAULT_CONFIDENCE = 0.95

# (units, long name) of each map, as the files label them
MAP_META = {
    **{k: (_METRICS.entry(k).meta["units"], _METRICS.entry(k).doc) for k in MAP_FIELDS},
    "done": ("1", "cell finished"),
    "n_trials": ("1", "trials run in the cell (adaptive study; later trials not run)"),
    "decision": ("1", "sequential test: +1 P(stable) above, -1 below, 0 undecided"),
}
MAP_META.update({
    f"{name}_{end}": (MAP_META[name][0], f"{which} end of the confidence interval of {name} "
                                         f"({how})")
    for name, how in (("stable_fraction", "Clopper-Pearson"),
                      ("diverged_fraction", "Clopper-Pearson"),
                      ("t_conv_median", "order statistics"), ("t_tau_median", "order statistics"))
    for end, which in (("lo", "lower"), ("hi", "upper"))})


def quantile(x: np.ndarray, q: float, axis: int = -1) -> np.ndarray:
    """An order statistic over trials (no interpolation, so +inf = "never" stays well defined);
    NaN entries (trials not yet run) are left out, and a cell with none gives NaN.

    ``np.nanquantile`` of each cell, vectorised: NumPy's own loops over the cells one by one
    (``apply_along_axis``, 0.1 ms a cell); here the cells are sorted together and those with
    the same number of trials run share one ``np.quantile`` call (the same element)."""
    x = np.moveaxis(np.asarray(x), axis, -1)
    shape, n = x.shape[:-1], x.shape[-1]
    if n == 0:
        return np.full(shape, np.nan)
    rows = np.sort(x.reshape(-1, n), axis=-1)  # NaN last
    ran = ((~np.isnan(rows)).sum(axis=-1) if rows.dtype.kind in "fc"
           else np.full(len(rows), n))
    out = np.full(len(rows), np.nan, rows.dtype if rows.dtype.kind in "fc" else np.float64)
    for m in np.unique(ran[ran > 0]):
        sel = ran == m
        out[sel] = np.quantile(rows[sel, :m], q, axis=-1, method="inverted_cdf")
    return out.reshape(shape)[()]


def stable_fraction(outcome):
    return np.mean(outcome["stable"], axis=-1)


def diverged_fraction(outcome):
    return np.mean(outcome["diverged"], axis=-1)


def t_conv_median(outcome):
    return quantile(outcome["t_conv"], 0.5)


def t_conv_p90(outcome):
    return quantile(outcome["t_conv"], 0.9)


def t_tau_median(outcome):
    return quantile(outcome["t_tau"], 0.5)


def cell_maps(outcome: Mapping[str, np.ndarray],
              confidence: float = DEFAULT_CONFIDENCE) -> dict[str, np.ndarray]:
    """The per-cell maps and their intervals from per-trial outcomes with trials on the last
    axis (every trial run: cells of an adaptive sweep are passed their first n_trials)."""
    maps = {name: _METRICS[name](outcome) for name in MAP_FIELDS}
    for name in FLAGS:
        x = np.asarray(outcome[name])
        lo, hi = clopper_pearson(np.sum(x, axis=-1), x.shape[-1], confidence)
        maps[f"{name}_fraction_lo"], maps[f"{name}_fraction_hi"] = lo, hi
    for name in ("t_conv", "t_tau"):
        lo, hi = median_interval(outcome[name], confidence)
        maps[f"{name}_median_lo"], maps[f"{name}_median_hi"] = lo, hi
    return maps
