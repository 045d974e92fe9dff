"""Per-cell maps of a sweep: statistics over a cell's trials of the per-trial outcome.

The per-trial outcome (:mod:`jaxsim.model.metrics`) is what one closed-loop run gives; a map
is what a cell of a parameter grid gives, taken over its trials (the last axis).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..errors import JaxsimError
from . import registry
from .confidence import clopper_pearson, median_interval
from .outcomes import FLAGS, MAP_INPUTS, OUTCOME_FIELDS

# Map datasets of a sweep file, over the grid's axes: one per entry of the metric registry
# (:mod:`.registry`; the built-ins are the functions below, in MAP_FIELDS). Which maps a file
# holds is the file's own: a sweep file records the names it was laid out with (attribute
# ``maps``, JSON, with ``layout_version`` = LAYOUT_VERSION); a file without them (written
# before the layout was versioned) holds LEGACY_MAPS, frozen here: adding a metric never
# changes what an older file must hold (:func:`jaxsim.engine.sweep_file.map_names`).
_METRICS = registry.components("metric")
MAP_FIELDS = tuple(k for k in _METRICS if not _METRICS.entry(k).module)
LEGACY_MAPS = ("stable_fraction", "diverged_fraction", "t_conv_median", "t_conv_p90",
               "t_tau_median")
LAYOUT_VERSION = 1


def map_fields() -> tuple[str, ...]:
    """The maps a new sweep file is laid out with: every registered metric (the built-ins,
    then those registered from outside the package), in the order of registration."""
    return tuple(_METRICS)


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


# the other datasets of a sweep file, whose names no metric may take
_TAKEN = ("done", "n_trials", "decision", "trial")


def _metric_registered(c: registry.Component) -> None:
    """A metric's name becomes a dataset of the sweep files: one that names another dataset
    (an outcome, an interval, ``done``, ``trial``, a parameter: an axis) is refused."""
    if c.kind != "metric" or not c.module:
        return
    from . import params as P

    taken = {*OUTCOME_FIELDS, *INTERVAL_FIELDS, *_TAKEN, *P.SPECS, *P.ALIASES}
    if c.name in taken:
        raise JaxsimError(
            f"register: metric={c.name!r} is not allowed; a metric's name is a dataset of "
            f"the sweep files, and {c.name!r} is already one (an outcome, an interval, "
            f"done, n_trials, decision, trial or a parameter)")
    reads = ([c.meta["source"]] if "source" in c.meta else []) + list(c.meta.get("inputs", ()))
    for k in reads:
        if k not in OUTCOME_FIELDS:
            raise JaxsimError(f"register: metric {c.name!r}: source/inputs {k!r} is not an "
                              f"outcome; allowed: {', '.join(OUTCOME_FIELDS)}")


registry.listen(_metric_registered)


def map_meta(name: str) -> tuple[str, str] | None:
    """(units, long name) of a map dataset: MAP_META's, else its metric's in the registry
    (a metric registered from outside: its ``units``, default "1", and its doc)."""
    if name in MAP_META:
        return MAP_META[name]
    if name in _METRICS:
        c = _METRICS.entry(name)
        return str(c.meta.get("units", "1")), c.doc or name
    return None


def map_inputs(names: Sequence[str]) -> tuple[str, ...]:
    """The per-trial outcomes the maps ``names`` and the intervals are taken of: MAP_INPUTS,
    and each metric's ``source`` and ``inputs`` (a metric registered from outside may read any
    outcome: ``jaxsim.register("metric", "rms_median", source="rms_error")``)."""
    out = list(MAP_INPUTS)
    for name in names:
        meta = _METRICS.entry(name).meta if name in _METRICS else {}
        for k in ([meta["source"]] if "source" in meta else []) + list(meta.get("inputs", ())):
            if k not in out:
                out.append(k)
    return tuple(out)


def cell_maps(outcome: Mapping[str, np.ndarray], confidence: float = DEFAULT_CONFIDENCE,
              names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The per-cell maps and their intervals from per-trial outcomes with trials on the last
    axis (every trial run: cells of an adaptive sweep are passed their first n_trials).
    ``names``: the maps to compute (a file's own, :func:`jaxsim.engine.sweep_file.map_names`);
    default every registered metric (:func:`map_fields`); ``()`` the intervals only."""
    maps = {name: _METRICS[name](outcome)
            for name in (map_fields() if names is None else names)}
    for name in FLAGS:
        x = np.asarray(outcome[name])
        lo, hi = clopper_pearson(np.sum(x, axis=-1), x.shape[-1], confidence)
        maps[f"{name}_fraction_lo"], maps[f"{name}_fraction_hi"] = lo, hi
    for name in ("t_conv", "t_tau"):
        lo, hi = median_interval(outcome[name], confidence)
        maps[f"{name}_median_lo"], maps[f"{name}_median_hi"] = lo, hi
    return maps
