"""Is a study's dt fine enough? Rerun some of its cells at dt/2 and dt/4 and compare outcomes.

``jaxsim converge`` picks N cells of a study at random (drawn from the study's seed, so the
same study picks the same cells), runs all their trials with the same noise keys at the
study's dt, at dt/2 and at dt/4, through the engine's compiled blocks, and compares each
level with the next: the fraction of trials whose ``stable`` or ``diverged`` outcome changes,
and the median absolute change of ``t_conv`` and ``t_tau`` over the trials where both runs
have a finite value. The study's dt is called *fine enough* when, from dt to dt/2, at most
:data:`FLIP_MAX` of the trials change outcome and both medians are at most :data:`T_MAX`.

A change that does not shrink from (dt → dt/2) to (dt/2 → dt/4) is not the integrator's
error alone. With ``noise_rate = 0`` the noise is drawn per step, so halving dt draws another
noise signal; with ``noise_rate > 0`` (the default) every dt sees the same noise signal, and
what flips are trials at the edge of stability (or of a band, or with the sliding-mode
estimator running), where small changes of the trajectory decide.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..model.outcomes import FLAGS, MAP_INPUTS
from . import blocks as B
from . import devices
from .plan import Plan, blocks, block_size, plan, work
from .study import Study, from_dict

FACTORS = (1, 2, 4)  # dt, dt/2, dt/4
DEFAULT_CELLS = 8
FLIP_MAX = 0.02  # at most 2 % of the trials may change `stable` or `diverged`
T_MAX = 0.05  # s: at most this median change of t_conv and of t_tau
OUTCOMES = MAP_INPUTS  # (:mod:`jaxsim.model.outcomes`)


def pick_cells(study: Study, n: int) -> np.ndarray:
    """n distinct flat cell indices (all cells if the study has fewer), drawn from the
    study's seed, in increasing order."""
    rng = np.random.default_rng(study.seed)
    n = min(int(n), study.n_cells)
    return np.sort(rng.choice(study.n_cells, size=n, replace=False))


def refined(study: Study, factor: int) -> Study:
    """The same study at dt/factor (a dt axis is divided value by value)."""
    if factor == 1:
        return study
    grid = {k: v.tolist() for k, v in study.grid.items()}
    fixed = dict(study.params)
    if "dt" in grid:
        grid["dt"] = [x / factor for x in grid["dt"]]
    else:
        fixed["dt"] = float(study.resolved["dt"]) / factor
    doc = {"name": study.name, "description": study.description, "seed": study.seed,
           "trials_per_cell": study.trials_per_cell, "params": fixed, "grid": grid}
    return from_dict(doc, source=f"{study.source} at dt/{factor}")


def run_cells(pl: Plan, cells: np.ndarray, n_devices: int) -> dict[str, np.ndarray]:
    """Outcomes of every trial of ``cells`` (all trials, the study's noise keys), as
    name → [len(cells), trials_per_cell] arrays in the order of ``cells``."""
    tpc = pl.study.trials_per_cell
    done = np.ones(pl.study.n_cells, bool)
    done[cells] = False
    per_device = block_size(len(cells) * tpc, n_devices)
    size = per_device * n_devices
    out = {k: np.empty((len(cells), tpc), bool if k in FLAGS else float)
           for k in OUTCOMES}
    row = {c: i for i, c in enumerate(cells)}
    for combo, todo in work(pl, done.reshape(pl.shape)):
        for trials in blocks(todo, tpc, size):
            res = B.run(B.inputs(pl, combo, trials, size), n_devices)
            rows = np.array([row[c] for c in trials // tpc])
            for k in OUTCOMES:
                out[k][rows, trials % tpc] = np.asarray(getattr(res, k))
    return out


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, Any]:
    """How the outcomes of the same trials change from run ``a`` to run ``b``."""
    out: dict[str, Any] = {}
    for k in FLAGS:
        out[f"{k}_changed"] = float(np.mean(a[k] != b[k]))
    for k in ("t_conv", "t_tau"):
        both = np.isfinite(a[k]) & np.isfinite(b[k])
        d = np.abs(a[k][both] - b[k][both])
        out[f"{k}_median_change"] = float(np.median(d)) if d.size else None
        out[f"{k}_compared"] = int(both.sum())
        out[f"{k}_finite_changed"] = float(np.mean(np.isfinite(a[k]) != np.isfinite(b[k])))
    return out


def fine_enough(c: dict[str, Any]) -> bool:
    """The documented test on the comparison of dt with dt/2."""
    flips = max(c["stable_changed"], c["diverged_changed"]) <= FLIP_MAX
    times = all(c[f"{k}_median_change"] is None or c[f"{k}_median_change"] <= T_MAX
                for k in ("t_conv", "t_tau"))
    return bool(flips and times)


def converge(study: Study, n_cells: int = DEFAULT_CELLS, n_devices: int | None = None,
             progress=None) -> dict[str, Any]:
    """Rerun ``n_cells`` random cells of ``study`` at dt, dt/2, dt/4; returns the report
    (a JSON-able dict: levels, comparisons, verdict)."""
    n_devices = len(devices.local(n_devices))
    cells = pick_cells(study, n_cells)
    runs, dts = [], []
    for factor in FACTORS:
        s = refined(study, factor)
        pl = plan(s, block=block_size(len(cells) * s.trials_per_cell, n_devices))
        runs.append(run_cells(pl, cells, n_devices))
        dts.append(_dt_of(s))
        if progress is not None:
            progress(factor)
    comparisons = []
    for i in range(len(FACTORS) - 1):
        c = compare(runs[i], runs[i + 1])
        c.update(dt_from=dts[i], dt_to=dts[i + 1])
        comparisons.append(c)
    ok = fine_enough(comparisons[0])
    first, second = comparisons
    shrinks = all(_size(second, k) <= 0.75 * _size(first, k) or _size(first, k) == 0
                  for k in ("stable_changed", "t_conv_median_change", "t_tau_median_change"))
    index = np.unravel_index(cells, study.shape) if study.grid else ()
    cell_values = [{a: _plain(np.asarray(v)[index[j][i]]) for j, (a, v)
                    in enumerate(study.grid.items())} for i in range(len(cells))]
    return {
        "study": study.name, "source": study.source, "seed": study.seed,
        "trials_per_cell": study.trials_per_cell, "cells": cells.tolist(),
        "cell_values": cell_values, "n_trials": int(len(cells) * study.trials_per_cell),
        "integrator": _values(study, "integrator"), "dt": dts, "comparisons": comparisons,
        "thresholds": {"flip_max": FLIP_MAX, "t_max_s": T_MAX},
        "fine_enough": ok, "changes_shrink": bool(shrinks),
        "verdict": verdict(ok, shrinks, dts[0], _per_step_noise(study), first,
                           int(len(cells) * study.trials_per_cell)),
    }


def compared(c: dict[str, Any] | None, n_trials: int | None = None) -> str:
    """What the comparison of dt with dt/2 compared: the outcomes of how many trials, and the
    median changes over the trials with finite times, or that there were none."""
    if c is None:
        return ""
    of = f" of {n_trials} trials" if n_trials is not None else ""
    parts = [f"stable changes in {c['stable_changed']:.1%}, diverged in "
             f"{c['diverged_changed']:.1%}{of}"]
    for k in ("t_conv", "t_tau"):
        n = c.get(f"{k}_compared", 0)
        if c.get(f"{k}_median_change") is None or not n:
            parts.append(f"no {k} compared (no trial has a finite {k} at both dt)")
        else:
            parts.append(f"{k} by {c[f'{k}_median_change'] * 1e3:.3g} ms (median over {n} "
                         f"trials)")
    return "; ".join(parts)


def verdict(ok: bool, shrinks: bool, dt, per_step_noise: bool = False,
            first: dict[str, Any] | None = None, n_trials: int | None = None) -> str:
    """The verdict, stating only what was compared (``first``: dt against dt/2)."""
    dt_text = _fmt_dt(dt)
    if ok:
        if first is None:
            return (f"dt = {dt_text} is fine enough: halving it changes at most "
                    f"{FLIP_MAX:.0%} of the outcomes and the convergence times by at most "
                    f"{T_MAX * 1e3:g} ms (median)")
        judged = ["stable", "diverged"] + [k for k in ("t_conv", "t_tau")
                                           if first.get(f"{k}_median_change") is not None]
        return (f"dt = {dt_text} is fine enough for {', '.join(judged)}: halving it, "
                f"{compared(first, n_trials)} (thresholds: {FLIP_MAX:.0%} of the outcomes, "
                f"{T_MAX * 1e3:g} ms median)")
    why = ("the changes shrink with dt: use a smaller dt (or integrator = \"heun\")"
           if shrinks else "the changes do not shrink as dt is halved again, so they are not "
           "the integrator's error alone: " + (
               "the noise is drawn per step (noise_rate = 0: a finer dt draws another noise "
               "signal), and trials at the edge of stability or of a band flip with it"
               if per_step_noise else
               "the noise signal is the same at every dt (noise_rate), and trials at the edge "
               "of stability or of a band, or whose sliding-mode estimator is running, flip "
               "on small changes of their trajectory"))
    return f"dt = {dt_text} is NOT fine enough: {why}"


def _size(c, k) -> float:
    v = c[k]
    return 0.0 if v is None else float(v)


def _dt_of(s: Study):
    v = s.grid.get("dt")
    return float(s.resolved["dt"]) if v is None else [float(x) for x in v]


def _fmt_dt(dt) -> str:
    if isinstance(dt, list):
        return f"{min(dt) * 1e3:g}–{max(dt) * 1e3:g} ms"
    return f"{dt * 1e3:g} ms"


def _per_step_noise(s: Study) -> bool:
    """Some cell draws its noise anew every step (noise_rate = 0) with noise on."""
    rate = np.asarray(s.grid.get("noise_rate", s.resolved["noise_rate"]), float)
    std = np.asarray(s.grid.get("noise_std", s.resolved["noise_std"]), float)
    return bool((rate == 0).any() and (std > 0).any())


def _values(s: Study, key: str):
    v = s.grid.get(key)
    return s.resolved[key] if v is None else [str(x) for x in v]


def _plain(x):
    return x.item() if hasattr(x, "item") else x


def table(report: dict[str, Any]) -> str:
    """The report as the command prints it."""
    lines = [f"jaxsim converge {report['source']}: {len(report['cells'])} cells, "
             f"{report['n_trials']} trials, integrator {report['integrator']}"]
    lines.append(f"{'dt → dt':<22} {'stable chg':>10} {'diverged chg':>12} "
                 f"{'t_conv med |Δ| s':>16} {'t_tau med |Δ| s':>15}")
    for c in report["comparisons"]:
        t = lambda k: "-" if c[k] is None else f"{c[k]:.4f}"  # noqa: E731
        lines.append(f"{_fmt_dt(c['dt_from']) + ' → ' + _fmt_dt(c['dt_to']):<22} "
                     f"{c['stable_changed']:>10.1%} {c['diverged_changed']:>12.1%} "
                     f"{t('t_conv_median_change'):>16} {t('t_tau_median_change'):>15}")
    lines.append(report["verdict"])
    return "\n".join(lines)


__all__ = ["converge", "compare", "fine_enough", "pick_cells", "refined", "run_cells", "table",
           "FACTORS", "FLIP_MAX", "T_MAX", "DEFAULT_CELLS"]
