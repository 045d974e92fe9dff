"""Text for people: the metrics table of a run, the summary of a sweep, the description of a
result file."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..engine import store
from ..model import params as P
from ..model.observer import excited
from ..model.metrics import OUTCOME_META

UNITS = {k: u for k, (u, _) in OUTCOME_META.items() if u != "1"}


def fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    v = float(v)
    return "never" if math.isinf(v) else f"{v:.4g}"


def fmt_value(v: Any) -> str:
    """A parameter value as a study file would write it."""
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str):
        return v
    return f"{float(v):g}"


def differs(key: str, value: Any) -> bool:
    """Whether a stored parameter value is not its default (derived ones never count)."""
    default = P.SPECS[key].default
    if key in P.DERIVED or default is None:
        return False
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(default, str):
        return str(value) != default
    return not math.isclose(float(value), float(default), rel_tol=1e-9)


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
        if kind == "falsify":
            return "\n".join(lines + falsify_lines(f))
        axes = store.axis_values(f)
        done = f["done"][()]
        upto = "up to " if f.attrs.get("adaptive") else ""
        lines.append(f"  study {f.attrs['study_name']!r}: {int(np.prod(done.shape))} cells × "
                     f"{upto}{f.attrs['trials_per_cell']} trials, seed {f.attrs['seed']}")
        if f.attrs.get("study_description"):
            lines.append(f"  {f.attrs['study_description']}")
        changed = [f"{k}={fmt_value(f.attrs[k])}" for k in P.SPECS
                   if k in f.attrs and k != "seed" and differs(k, f.attrs[k])]
        lines.append("  fixed parameters other than the defaults: "
                     + (", ".join(changed) or "none"))
        if f.attrs.get("study_overrides"):
            lines.append(f"  --set on the command line: {f.attrs['study_overrides']}")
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
        lines += ["  " + s for s in certainty(f)]
        warning = unexcited_warning(f)
        if warning:
            lines.append("  " + warning)
        return "\n".join(lines)


def certainty(f) -> list[str]:
    """How sure the maps of an open sweep file are: the widest stable-fraction interval over
    the done cells, and where an adaptive study spent its trials."""
    if "stable_fraction_lo" not in f:
        return ["no confidence intervals (written by a jaxsim from before they were added)"]
    done = f["done"][()].astype(bool)
    axes = store.axis_values(f)
    conf = float(f.attrs["confidence"])
    cell_conf = float(f.attrs.get("cell_confidence", conf))
    lines = []
    adaptive = f.attrs.get("adaptive")
    n = f["n_trials"][()] if adaptive else np.where(done, int(f.attrs["trials_per_cell"]), 0)
    if adaptive:
        rule = (f"half_width {f.attrs['adaptive_half_width']:g}" if adaptive == "half_width"
                else f"decide {f.attrs['adaptive_decide']:g} ± "
                f"{f.attrs['adaptive_indifference']:g}, alpha {f.attrs['adaptive_alpha']:g}, "
                f"beta {f.attrs['adaptive_beta']:g}")
        ran = n[n > 0]
        lines.append(f"adaptive ({rule}; rounds of {f.attrs['adaptive_round']}, at most "
                     f"{f.attrs['trials_per_cell']} per cell): {int(n.sum())} trials run, "
                     + (f"{ran.min()}–{ran.max()} per cell" if ran.size else "none yet"))
        if adaptive == "decide":
            d = f["decision"][()][done]
            lines.append(f"decisions: {int((d > 0).sum())} above, {int((d < 0).sum())} below, "
                         f"{int((d == 0).sum())} undecided (of {int(done.sum())} done cells)")
    if not done.any():
        return lines
    lo, hi = f["stable_fraction_lo"][()], f["stable_fraction_hi"][()]
    width = np.where(done, hi - lo, -np.inf)
    i = np.unravel_index(int(np.argmax(width)), width.shape) if width.ndim else ()
    where = ", ".join(f"{a} = {v[k] if v.dtype.kind == 'O' else f'{v[k]:g}'}"
                      for (a, v), k in zip(axes.items(), i))
    joint = (f" (Bonferroni: each cell at {100 * cell_conf:.4g} %, so all hold together)"
             if bool(f.attrs.get("bonferroni")) else "")
    lines.append(f"widest {100 * conf:g} % interval{joint}: stable fraction "
                 f"{f['stable_fraction'][()][i]:.3f} in [{lo[i]:.3f}, {hi[i]:.3f}]"
                 + (f" at {where}" if where else "") + f" ({int(n[i])} trials)")
    return lines


def sweep_summary(out: Path) -> str:
    """The overall stable fraction, then where the loop is stable (fraction ≥ 0.5): along
    the last axis, for every value of the others (no averaging over an axis, nothing cut)."""
    with store.open_jaxsim(out, "sweep") as f:
        sf = f["stable_fraction"][()]
        done = f["done"][()].astype(bool)
        axes = store.axis_values(f)
        sure = certainty(f)
        warning = unexcited_warning(f)
    lines = [f"stable fraction overall: {np.nanmean(np.where(done, sf, np.nan)):.3f} "
             f"({int(done.sum())} of {done.size} cells done)", *sure]
    if warning:
        lines.append(warning)
    if not axes:
        return "\n".join(lines)
    names = list(axes)
    along, others = names[-1], names[:-1]
    lines.append(f"stable (stable fraction ≥ 0.5) for {along} in:" if others else
                 f"stable (stable fraction ≥ 0.5) for {along} in: "
                 + _ranges(axes[along], sf >= 0.5, done))
    for index in np.ndindex(*sf.shape[:-1]) if others else ():
        where = ", ".join(f"{a} = {_value(axes[a][i])}" for a, i in zip(others, index))
        lines.append(f"  {where}: {_ranges(axes[along], sf[index] >= 0.5, done[index])}")
    return "\n".join(lines)


def _value(v) -> str:
    return str(v) if isinstance(v, str) else f"{float(v):g}"


def _ranges(values, stable, done) -> str:
    """Runs of consecutive stable values as "a–b", unfinished cells named as such."""
    runs, start = [], None
    for i in range(len(values) + 1):
        inside = i < len(values) and done[i] and stable[i]
        if inside and start is None:
            start = i
        if not inside and start is not None:
            a, b = _value(values[start]), _value(values[i - 1])
            runs.append(a if start == i - 1 else f"{a}–{b}")
            start = None
    text = ", ".join(runs) if runs else "none"
    if not np.all(done):
        text += f" ({int(np.sum(~np.asarray(done)))} cells not yet run)"
    return text


def parameters_text() -> str:
    """Every parameter, one per line: name, unit, default, allowed, meaning (the same source
    as docs/parameters.md)."""
    rows = []
    for k, spec in P.SPECS.items():
        default = P.DERIVED[k] if k in P.DERIVED else (
            f"{spec.default:.6g}" if isinstance(spec.default, float) else str(spec.default))
        rows.append((k, spec.unit, default, spec.allowed(), spec.doc))
    rows.append(("L", "1/s", "—", "as L1", "sets L1, L2 and L3 at once"))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    head = f"{'name':<{w[0]}}  {'unit':<{w[1]}}  {'default':<{w[2]}}  allowed; meaning"
    return "\n".join([head] + [f"{a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}; {e}"
                                for a, b, c, d, e in rows])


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
    for idx in np.ndindex(found.shape):
        where = ", ".join(f"{k} = {fmt(axes[k][i])}" for k, i in zip(names, idx)) or "edge"
        if found[idx]:
            flag = "" if mono[idx] else "  (not monotone)"
            lines.append(f"  {where}: {along} = {edge[idx]:.6g}  [{lo[idx]:.6g}, "
                         f"{hi[idx]:.6g}]{flag}")
        else:
            lines.append(f"  {where}: no change of the criterion in [lo, hi]")
    return lines


def edge_summary(out: Path) -> str:
    """Each base cell's edge and bracket."""
    with store.open_jaxsim(out, "edge") as f:
        return "\n".join(_edge_lines(f))


def unexcited_warning(f) -> str | None:
    """A warning line when some cells of a sweep file cannot excite the observer (no noise,
    τ̂ ≡ τ, no initial estimation error: the observer error stays exactly zero, so their
    stability says nothing about L·τ), from the file's own parameters and axes."""
    values = {}
    for k, spec in P.SPECS.items():
        v = f.attrs.get(k, spec.default)
        values[k] = v.decode() if isinstance(v, bytes) else v
    axes = store.axis_values(f)
    mesh = np.meshgrid(*axes.values(), indexing="ij") if axes else []
    for axis, cell_values in zip(axes, mesh):
        for member in P.ALIASES.get(axis, (axis,)):
            values[member] = cell_values
    P.derive(values, set(axes) | {k for k in P.SPECS if k in f.attrs})
    quiet = ~np.broadcast_to(excited(values), tuple(len(v) for v in axes.values()))
    if not quiet.any():
        return None
    return (f"warning: {int(quiet.sum())} of {quiet.size} cells cannot excite the observer "
            f"(no noise, τ̂ ≡ τ, no initial estimation error): the observer error stays zero "
            f"there, so their stability says nothing about L·τ")
def falsify_lines(f) -> list[str]:
    """The search of a falsify file: what it maximised, how far it got, its best cases."""
    a = f.attrs
    done = f["generations_done"][()]
    threshold = float(a.get("threshold", float("nan")))
    lines = [f"  study {a['study_name']!r}: maximize {a['maximize']} by {a['optimizer']}, "
             f"budget {a['budget']} trials, population {a['population']}, "
             f"{a['restarts']} restart(s), noise {a['noise']}",
             f"  generations done: {int(done.sum())} of {done.size * f['generation'].shape[0]}"
             f" — {'complete' if bool(a.get('complete')) else 'incomplete (resume with --resume)'}"]
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["param"][()]]
    for r in range(done.size):
        if done[r] == 0:
            continue
        params = ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, f["best_params"][r]))
        crossed = ""
        if math.isfinite(threshold):
            crossed = (f"; > {threshold:g} after {int(f['trials_to_falsify'][r])} trials"
                       if bool(f["falsified"][r]) else f"; never > {threshold:g}")
        lines.append(f"  case {r}: {a['maximize']} = {fmt(f['best_objective'][r])}"
                     + (f" ({params})" if params else "") + crossed)
    return lines
