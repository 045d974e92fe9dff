"""Edge files (``jaxsim edge``): their layout and their damage check."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from ..model.maps import INTERVAL_FIELDS
from . import layout

# Flat at the root and xarray-readable like a sweep file: one coordinate per base axis, plus
# `round` and `probe`; the traced edge and its bracket over the base axes; every probe over
# (*base axes, round, probe). Allocated in full when the file is created (the number of rounds
# is bounded in advance), so a trace killed at any moment leaves a readable file; `round_done`
# says which rounds are in it.

EDGE_MAPS = ("edge", "edge_lo", "edge_hi")  # float, NaN where not found
EDGE_FLAGS = ("found", "monotone")  # bool
EDGE_COUNTS = ("trials", "rounds")  # int64: trials run and rounds used, per base cell
# per probe: the value tried, its fraction of counting trials, and the two counts behind it
# (the hook for per-probe confidence intervals)
PROBE_FIELDS = ("probe_value", "probe_fraction", "probe_trials", "probe_successes")


def damage(f: h5py.File) -> str | None:
    """What an edge file lacks or holds wrongly (None: intact)."""
    for a in ("axes", "trials_per_cell", "seed", "study_name", "edge_along"):
        if a not in f.attrs:
            return f"no attribute {a!r}"
    shape = []
    for a in layout.axis_names(f):
        if a not in f or f[a].ndim != 1:
            return f"no 1-D axis dataset {a!r}"
        shape.append(f[a].shape[0])
    for a in ("round", "probe"):
        if a not in f or f[a].ndim != 1:
            return f"no 1-D axis dataset {a!r}"
    probe_shape = tuple(shape) + (f["round"].shape[0], f["probe"].shape[0])
    intervals = list(INTERVAL_FIELDS) if "confidence" in f.attrs else []  # (older: none)
    for name, shp in ([(k, tuple(shape)) for k in EDGE_MAPS + EDGE_FLAGS + EDGE_COUNTS]
                      + [(k, probe_shape) for k in PROBE_FIELDS + tuple(intervals)]
                      + [("round_done", (f["round"].shape[0],))]):
        if name not in f:
            return f"no dataset {name!r}"
        if f[name].shape != shp:
            return f"dataset {name!r} has shape {f[name].shape}, expected {shp}"
    return None


EDGE_META = {
    "edge": "the edge: midpoint of the final bracket (NaN: not found in [lo, hi])",
    "edge_lo": "lower end of the final bracket", "edge_hi": "upper end of the final bracket",
    "found": "the criterion changes inside [lo, hi]",
    "monotone": "no round saw the criterion flip more than once across its probes",
    "trials": "trials run for the base cell", "rounds": "rounds used for the base cell",
    "probe_value": "value tried",
    "probe_fraction": "fraction of the probe's trials meeting the criterion",
    "probe_trials": "trials of the probe", "probe_successes": "trials meeting the criterion",
    "round_done": "round finished", "round": "round of the k-section",
    "probe": "probe within the round",
}


def create_edge(path: Path, axes: Mapping[str, np.ndarray], rounds: int, probes: int,
                attrs: Mapping[str, Any]) -> None:
    """Lay out an edge file with every dataset allocated; no round done."""
    with layout.atomic_create(path) as f:
        make = layout.lay_out(f, {**axes, "round": np.arange(rounds), "probe": np.arange(probes)})
        base_dims = tuple(axes)
        probe_dims = base_dims + ("round", "probe")

        for name in EDGE_MAPS:
            make(name, base_dims, np.float64, np.nan)
        for name in EDGE_FLAGS:
            make(name, base_dims, np.bool_, False)
        for name in EDGE_COUNTS:
            make(name, base_dims, np.int64, 0)
        make("probe_value", probe_dims, np.float64, np.nan)
        make("probe_fraction", probe_dims, np.float64, np.nan)
        make("probe_trials", probe_dims, np.int64, 0)
        make("probe_successes", probe_dims, np.int64, 0)
        if "confidence" in attrs:  # each probe's intervals, as a sweep file's cells have
            for name in INTERVAL_FIELDS:
                make(name, probe_dims, np.float64, np.nan)
        make("round_done", ("round",), np.bool_, False)
        layout.describe(f)
        along = layout.meta(str(attrs.get("edge_along", "")))
        for name, text in EDGE_META.items():
            unit = along[0] if name in ("edge", "edge_lo", "edge_hi", "probe_value") and along \
                else "1"
            f[name].attrs["units"], f[name].attrs["long_name"] = unit, text
        layout.write_attrs(f, layout.provenance("edge", attrs, axes))
        layout.write_attrs(f, attrs)
        f.attrs["complete"] = False
