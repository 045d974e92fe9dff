"""Falsify files (``jaxsim falsify``): their layout, a generation's rows, the overall best,
and their damage check."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from ..model.outcomes import OUTCOME_META
from . import layout

# Flat at the root, readable as an xarray Dataset: dimension scales `restart`, `generation`,
# `member` (a candidate of a generation), `dim` (the searched numbers, named), `param` (the
# bounded parameters), `channel`, `segment`. Every dataset is allocated when the file is
# created; a generation writes its rows, then `generations_done` (last), so a killed search
# leaves a file that resumes from its last whole generation.

# (units, long name) of the datasets of a falsify file; "objective": the maximised metric's
FALSIFY_META = {
    "restart": ("1", "independent search"), "generation": ("1", "generation of the search"),
    "member": ("1", "candidate within a generation"), "dim": ("1", "searched number"),
    "param": ("1", "bounded parameter"), "channel": ("1", "noise channel"),
    "segment": ("1", "piecewise-constant noise segment"),
    "x": ("1", "candidate in the unit cube of the search space"),
    "objective": ("objective", "METRIC of each candidate"),
    "gradient": ("objective", "gradient of METRIC in the unit cube"),
    "generation_best": ("objective", "best METRIC of the generation"),
    "generation_median": ("objective", "median METRIC of the generation"),
    "best_so_far": ("objective", "best METRIC of the restart so far"),
    "generations_done": ("1", "generations finished"), "trials_used": ("1", "trials run"),
    "best_x": ("1", "best case of the restart in the unit cube"),
    "best_objective": ("objective", "METRIC of the restart's best case"),
    "best_params": ("1", "bounded parameters of the restart's best case (units: see param)"),
    "best_generation": ("1", "generation of the restart's best case"),
    "best_member": ("1", "member of the restart's best case"),
    "falsified": ("1", "the restart found a case above the threshold"),
    "trials_to_falsify": ("1", "trials to the first case above the threshold (-1: none)"),
    "best_noise": ("m, rad", "adversarial noise of the restart's best case"),
    "overall_noise": ("m, rad", "adversarial noise of the overall best case"),
    "overall_params": ("1", "bounded parameters of the overall best case (units: see param)"),
    "overall_objective": ("objective", "METRIC of the overall best case"),
}


def create_falsify(path: Path, pb, attrs: Mapping[str, Any]) -> None:  # pb: falsify.Problem
    """Lay out a falsify file for the problem ``pb`` (:class:`jaxsim.engine.falsify.Problem`)."""
    s = pb.search
    R, G, M = s.restarts, s.generations, s.population
    coords = {"restart": np.arange(R), "generation": np.arange(G), "member": np.arange(M),
              "dim": np.array(pb.dim_names(), dtype=object),
              "param": np.array(pb.param_names, dtype=object)}
    if s.adversarial:
        coords["channel"] = np.array(["x", "y", "theta"], dtype=object)
        coords["segment"] = np.arange(s.noise_segments)
    with layout.atomic_create(path) as f:
        make = layout.lay_out(f, coords)

        f64 = np.float64
        make("x", ("restart", "generation", "member", "dim"), f64, np.nan)
        make("objective", ("restart", "generation", "member"), f64, np.nan)
        if s.optimizer in ("gradient", "auto"):  # auto: its refinement generations
            make("gradient", ("restart", "generation", "member", "dim"), f64, np.nan)
        make("generation_best", ("restart", "generation"), f64, np.nan)
        make("generation_median", ("restart", "generation"), f64, np.nan)
        make("best_so_far", ("restart", "generation"), f64, np.nan)
        make("generations_done", ("restart",), np.int64, 0)
        make("trials_used", ("restart",), np.int64, 0)
        make("best_x", ("restart", "dim"), f64, np.nan)
        make("best_objective", ("restart",), f64, np.nan)
        make("best_params", ("restart", "param"), f64, np.nan)
        make("best_generation", ("restart",), np.int64, -1)
        make("best_member", ("restart",), np.int64, -1)
        make("falsified", ("restart",), np.bool_, False)
        make("trials_to_falsify", ("restart",), np.int64, -1)
        if s.adversarial:
            make("best_noise", ("restart", "channel", "segment"), f64, np.nan)
            make("overall_noise", ("channel", "segment"), f64, np.nan)
        make("overall_params", ("param",), f64, np.nan)
        f.create_dataset("overall_objective", data=np.nan)
        unit = OUTCOME_META.get(s.maximize, ("1", ""))[0]
        for name, (u, text) in FALSIFY_META.items():
            if name in f:
                f[name].attrs["units"] = unit if u == "objective" else u
                f[name].attrs["long_name"] = text.replace("METRIC", s.maximize)
        layout.write_attrs(f, layout.provenance("falsify", {**pb.resolved, **attrs}))
        layout.write_attrs(f, attrs)
        f.attrs["complete"] = False
        f.attrs["falsified_any"] = False
        f.attrs["overall_restart"] = -1
        f.attrs["trials_used_total"] = 0


def write_generation(f: h5py.File, r: int, g: int, X, objective, gradient, threshold,
                     decode_best) -> None:
    """Store generation g of restart r and update that restart's best case and counters;
    ``decode_best(x)`` gives (bounded parameter values, noise table or None) of a candidate."""
    M = len(X)
    objective = np.asarray(objective, np.float64)
    f["x"][r, g] = X
    f["objective"][r, g] = objective
    if gradient is not None:
        f["gradient"][r, g] = gradient
    rank = np.nan_to_num(objective, nan=-np.inf)
    best = int(np.argmax(rank))
    f["generation_best"][r, g] = objective[best]
    f["generation_median"][r, g] = float(np.median(objective))
    previous = float(f["best_objective"][r])
    if g == 0 or not rank[best] <= previous:  # first, or strictly better (inf beats finite)
        previous = float(objective[best])
        f["best_objective"][r] = previous
        f["best_x"][r] = X[best]
        f["best_generation"][r] = g
        f["best_member"][r] = best
        values, table = decode_best(X[best])
        if len(values):
            f["best_params"][r] = values
        if table is not None:
            f["best_noise"][r] = table
    f["best_so_far"][r, g] = previous
    if threshold is not None and int(f["trials_to_falsify"][r]) < 0:
        over = np.flatnonzero(rank > threshold)
        if over.size:
            f["trials_to_falsify"][r] = g * M + int(over[0]) + 1
            f["falsified"][r] = True
    f["trials_used"][r] = (g + 1) * M
    f.flush()
    f["generations_done"][r] = g + 1
    f.flush()


def finish_falsify(f: h5py.File) -> None:
    """The overall best case and the totals, once every restart is complete."""
    best = np.nan_to_num(f["best_objective"][()], nan=-np.inf)
    r = int(np.argmax(best))
    f.attrs["overall_restart"] = r
    f["overall_objective"][()] = f["best_objective"][r]
    f["overall_params"][:] = f["best_params"][r]
    if "overall_noise" in f:
        f["overall_noise"][:] = f["best_noise"][r]
    f.attrs["falsified_any"] = bool(f["falsified"][()].any())
    f.attrs["trials_used_total"] = int(f["trials_used"][()].sum())
    f.attrs["complete"] = True
    f.flush()


def damage(f: h5py.File) -> str | None:
    """What a falsify file lacks (None: intact)."""
    for a in ("study_text", "study_overrides", "fingerprint"):
        if a not in f.attrs:
            return f"no attribute {a!r}"
    missing = [k for k in ("x", "objective", "generations_done", "best_x",
                           "best_objective") if k not in f]
    return f"no dataset {missing[0]!r}" if missing else None
