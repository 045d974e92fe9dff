"""Text for people: the metrics table of a run, the summary of a sweep, the description of a
result file."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..engine import store

UNITS = {"t_conv": "s", "t_tau": "s", "t_div": "s", "rms_error": "m", "peak_error": "m",
         "final_tau_hat": "s", "peak_v": "m/s", "peak_w": "rad/s"}


def fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    v = float(v)
    return "never" if math.isinf(v) else f"{v:.4g}"


def outcome_table(outcome: Mapping[str, Any]) -> str:
    """The metrics of one run, one per line."""
    width = max(map(len, outcome))
    rows = []
    for k, v in outcome.items():
        text = fmt(v)
        unit = "" if text in ("never", "yes", "no") else UNITS.get(k, "")
        rows.append(f"{k:<{width}}  {text:>10} {unit}".rstrip())
    return "\n".join(rows)


def info(path: Path) -> str:
    with store.open_jaxsim(path) as f:
        kind = f.attrs["jaxsim_kind"]
        lines = [f"{path}: jaxsim {kind} file, jaxsim {f.attrs.get('jaxsim_version')}, "
                 f"jax {f.attrs.get('jax_version')}"
                 + (f", created {f.attrs['created']}" if "created" in f.attrs else "")]
        if kind == "run":
            t = f["t"][()]
            lines.append(f"  {len(t)} samples over [0, {t[-1]:g}] s, every {f.attrs['every']} "
                         f"steps; trajectory {f.attrs['trajectory']}")
            lines += ["  " + s for s in outcome_table(
                {k[7:]: f.attrs[k] for k in f.attrs if k.startswith("metric_")}).splitlines()]
            return "\n".join(lines)
        if kind == "edge":
            return "\n".join(lines + ["  " + x for x in _edge_lines(f)])
        axes = store.axis_values(f)
        done = f["done"][()]
        lines.append(f"  study {f.attrs['study_name']!r}: {int(np.prod(done.shape))} cells × "
                     f"{f.attrs['trials_per_cell']} trials, seed {f.attrs['seed']}")
        for a, v in axes.items():
            rng = (", ".join(map(str, v)) if len(v) <= 6 or v.dtype.kind == "O"
                   else f"{v.min():g} … {v.max():g}")
            lines.append(f"  axis {a}: {len(v)} values [{rng}]")
        n_done = int(done.sum())
        state = "complete" if bool(f.attrs.get("complete")) else "incomplete (resume with " \
            "`jaxsim sweep STUDY --resume -o FILE`)"
        lines.append(f"  cells done: {n_done} of {done.size} — {state}")
        if n_done:
            sf = f["stable_fraction"][()][done.astype(bool)]
            lines.append(f"  stable fraction over done cells: {np.mean(sf):.3f}")
        return "\n".join(lines)


def sweep_summary(out: Path) -> str:
    """Overall stable fraction and, per axis, where stability is lost."""
    with store.open_jaxsim(out, "sweep") as f:
        sf = f["stable_fraction"][()]
        done = f["done"][()].astype(bool)
        axes = store.axis_values(f)
        lines = [f"stable fraction overall: {np.nanmean(np.where(done, sf, np.nan)):.3f} "
                 f"({int(done.sum())} of {done.size} cells done)"]
        for i, (a, vals) in enumerate(axes.items()):
            other = tuple(x for x in range(len(axes)) if x != i)
            with np.errstate(invalid="ignore"):
                marg = np.nanmean(np.where(done, sf, np.nan), axis=other) if other else sf
            lost = [str(v) if vals.dtype.kind == "O" else f"{v:g}"
                    for v, m in zip(vals, marg) if m < 0.5]
            msg = (f"stable fraction < 0.5 at {a} = " + ", ".join(lost[:8])
                   + (" …" if len(lost) > 8 else "")) if lost else "stable fraction ≥ 0.5 "\
                "at every value"
            lines.append(f"  {a}: {msg}")
        return "\n".join(lines)


def _edge_lines(f) -> list[str]:
    a = f.attrs
    along = a["edge_along"]
    axes = store.axis_values(f)
    found, edge = f["found"][()], f["edge"][()]
    lo, hi, mono = f["edge_lo"][()], f["edge_hi"][()], f["monotone"][()]
    n = int(np.prod(found.shape))
    state = "complete" if bool(a.get("complete")) else "incomplete (resume with " \
        "`jaxsim edge STUDY --resume -o FILE`)"
    lines = [f"study {a['study_name']!r}: edge of {a['edge_criterion']!r} (level "
             f"{a['edge_level']:g}) along {along} in [{a['edge_lo']:g}, {a['edge_hi']:g}]"
             f"{' (log)' if a['edge_log'] else ''}, rtol {a['edge_rtol']:g}, "
             f"{a['edge_probes']} probes × {a['trials_per_cell']} trials — {state}",
             f"found in {int(found.sum())} of {n} base cells; {int(f['trials'][()].sum())} "
             f"trials in {int(f['round_done'][()].sum())} rounds"]
    names = list(axes)
    for idx in list(np.ndindex(found.shape))[:20]:
        where = ", ".join(f"{k} = {fmt(axes[k][i])}" for k, i in zip(names, idx)) or "edge"
        if found[idx]:
            flag = "" if mono[idx] else "  (not monotone)"
            lines.append(f"  {where}: {along} = {edge[idx]:.6g}  [{lo[idx]:.6g}, "
                         f"{hi[idx]:.6g}]{flag}")
        else:
            lines.append(f"  {where}: no change of the criterion in [lo, hi]")
    if n > 20:
        lines.append(f"  … {n - 20} more base cells")
    return lines


def edge_summary(out: Path) -> str:
    """Each base cell's edge and bracket (the first 20)."""
    with store.open_jaxsim(out, "edge") as f:
        return "\n".join(_edge_lines(f))
