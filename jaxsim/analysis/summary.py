"""Text for people, and the same facts as data: the metrics table of a run, the summary of a
sweep, the description of a result file.

Each description is built once, as a plain dict (``*_data``: pure reads of an open file), and
rendered from it: as text here (``*_text``, ``*_lines``) and as JSON by the command line
(``--json``, documented in docs/json.md). The dicts may hold NumPy values and ±inf; the JSON
writer converts them."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..engine import layout, store, sweep_file
from ..model import params as P
from ..model.excitation import excited
from ..model.outcomes import OUTCOME_META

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


def run_data(output: Path, every: int, outcome: Mapping[str, Any],
             case: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What ``jaxsim simulate`` reports: the file, its sampling, the trial's metrics and, for
    a replayed falsify case (``file``, ``case``, ``maximize``, ``objective``), whether the
    replay equals the stored objective."""
    if case is not None:
        case = {**case, "equal": bool(outcome[case["maximize"]] == case["objective"])}
    return {"output": str(output), "every": int(every), "outcome": dict(outcome), "case": case}


def run_text(d: Mapping[str, Any]) -> str:
    lines = [outcome_table(d["outcome"])]
    c = d["case"]
    if c is not None:
        same = "equal to" if c["equal"] else "DIFFERENT from"
        lines.append(f"case {c['case']} of {c['file']}: {c['maximize']} = "
                     f"{d['outcome'][c['maximize']]:.17g}, {same} the stored objective "
                     f"{c['objective']:.17g}")
    return "\n".join(lines)


def _text(v: Any) -> Any:
    return v.decode() if isinstance(v, bytes) else v


# --- jaxsim info ----------------------------------------------------------------------------

def info_data(path: Path) -> dict[str, Any]:
    """What ``jaxsim info`` says about a result file, as data."""
    with store.open_jaxsim(path) as f:
        a = f.attrs
        kind = a["jaxsim_kind"]
        d = {"file": str(path), "kind": kind, "jaxsim_version": a.get("jaxsim_version"),
             "jax_version": a.get("jax_version"), "created": a.get("created"),
             "components": layout.components_of(f)}
        if kind == "run":
            t = f["t"][()]
            d.update(samples=len(t), t_end=float(t[-1]), every=int(a["every"]),
                     trajectory=_text(a["trajectory"]),
                     changed={k: _text(a[k]) for k in P.SPECS
                              if k in a and k != "seed" and differs(k, a[k])},
                     seed=int(a["seed"]) if "seed" in a else None,
                     case=({"file": _text(a["case_file"]), "case": int(a["case"]),
                            "maximize": _text(a["maximize"]),
                            "objective": float(a["case_objective"]),
                            "noise": _text(a.get("case_noise")) or None}
                           if "case_file" in a else None),
                     outcome={k[7:]: a[k] for k in a if k.startswith("metric_")})
        elif kind == "edge":
            d.update(edge_data(f))
        elif kind == "falsify":
            d.update(falsify_data(f))
        else:
            d.update(sweep_file_data(f))
        return d


def info_text(d: Mapping[str, Any]) -> str:
    lines = [f"{d['file']}: jaxsim {d['kind']} file, jaxsim {d['jaxsim_version']}, "
             f"jax {d['jax_version']}"
             + (f", created {d['created']}" if d.get("created") is not None else "")]
    if d.get("components"):
        lines.append("  made by the components: " + ", ".join(
            f"{c.get('kind')} {c.get('name')} ({c.get('module')} {c.get('version')})"
            for c in d["components"]))
    if d["kind"] == "run":
        lines.append(f"  {d['samples']} samples over [0, {d['t_end']:g}] s, every "
                     f"{d['every']} steps; trajectory {d['trajectory']}")
        changed = [f"{k}={fmt_value(v)}" for k, v in d["changed"].items()]
        lines.append("  parameters other than the defaults: " + (", ".join(changed) or "none")
                     + (f"; seed {d['seed']}" if d.get("seed") is not None else ""))
        c = d.get("case")
        if c is not None:
            lines.append(f"  replayed case {c['case']} of {c['file']} (maximize "
                         f"{c['maximize']}, stored objective {c['objective']:.6g}"
                         + (f", {c['noise']} noise" if c["noise"] else "") + ")")
        lines += ["  " + s for s in outcome_table(d["outcome"]).splitlines()]
    elif d["kind"] == "edge":
        lines += ["  " + x for x in edge_lines(d)]
    elif d["kind"] == "falsify":
        lines += falsify_lines(d)
    else:
        lines += sweep_file_lines(d)
    return "\n".join(lines)


def info(path: Path) -> str:
    return info_text(info_data(path))


def sweep_file_data(f) -> dict[str, Any]:
    a = f.attrs
    axes = store.axis_values(f)
    done = f["done"][()].astype(bool)
    n_done = int(done.sum())
    return {
        "study": _text(a["study_name"]), "description": _text(a.get("study_description")) or None,
        "cells": int(np.prod(done.shape)), "trials_per_cell": int(a["trials_per_cell"]),
        "adaptive": bool(a.get("adaptive")), "seed": int(a["seed"]),
        "changed": {k: _text(a[k]) for k in P.SPECS
                    if k in a and k != "seed" and differs(k, a[k])},
        "overrides": _text(a.get("study_overrides")) or None,
        "axes": {k: list(v) for k, v in axes.items()},
        "cells_done": n_done, "complete": bool(a.get("complete")),
        "maps": list(sweep_file.map_names(a)), "layout_version": int(a.get("layout_version", 0)),
        "stable_fraction_done": (float(np.mean(f["stable_fraction"][()][done])) if n_done
                                 else None),
        "certainty": certainty_data(f), "warning": unexcited_warning(f)}


def sweep_file_lines(d: Mapping[str, Any]) -> list[str]:
    upto = "up to " if d["adaptive"] else ""
    lines = [f"  study {d['study']!r}: {d['cells']} cells × {upto}{d['trials_per_cell']} "
             f"trials, seed {d['seed']}"]
    if d["description"]:
        lines.append(f"  {d['description']}")
    changed = [f"{k}={fmt_value(v)}" for k, v in d["changed"].items()]
    lines.append("  fixed parameters other than the defaults: " + (", ".join(changed) or "none"))
    if d["overrides"]:
        lines.append(f"  --set on the command line: {d['overrides']}")
    for name, values in d["axes"].items():
        v = np.asarray(values, dtype=object if isinstance(values[0], str) else float)
        rng = (", ".join(map(str, values)) if len(v) <= 6 or v.dtype.kind == "O"
               else f"{v.min():g} … {v.max():g}")
        lines.append(f"  axis {name}: {len(v)} values [{rng}]")
    state = "complete" if d["complete"] else "incomplete (resume with " \
        "`jaxsim sweep STUDY --resume -o FILE`)"
    lines.append(f"  cells done: {d['cells_done']} of {d['cells']} — {state}")
    if d.get("maps") is not None:
        version = (f"layout {d['layout_version']}" if d.get("layout_version") else
                   "layout 0: written before the maps were recorded")
        lines.append(f"  maps: {', '.join(d['maps'])} ({version})")
    if d["cells_done"]:
        lines.append(f"  stable fraction over done cells: {d['stable_fraction_done']:.3f}")
    lines += ["  " + s for s in certainty_lines(d["certainty"])]
    if d["warning"]:
        lines.append("  " + d["warning"])
    return lines


def certainty_data(f) -> dict[str, Any]:
    """How sure the maps of an open sweep file are: the widest stable-fraction interval over
    the done cells, and where an adaptive study spent its trials."""
    a = f.attrs
    if "stable_fraction_lo" not in f:
        return {"intervals": False, "confidence": None, "cell_confidence": None,
                "bonferroni": False, "adaptive": None, "widest": None}
    done = f["done"][()].astype(bool)
    axes = store.axis_values(f)
    conf = float(a["confidence"])
    d: dict[str, Any] = {"intervals": True, "confidence": conf,
                         "cell_confidence": float(a.get("cell_confidence", conf)),
                         "bonferroni": bool(a.get("bonferroni")), "adaptive": None,
                         "widest": None}
    adaptive = _text(a.get("adaptive"))
    n = f["n_trials"][()] if adaptive else np.where(done, int(a["trials_per_cell"]), 0)
    if adaptive:
        ran = n[n > 0]
        rule = {"rule": adaptive, "round": int(a["adaptive_round"]),
                "max_trials_per_cell": int(a["trials_per_cell"]), "trials_run": int(n.sum()),
                "trials_per_cell_min": int(ran.min()) if ran.size else None,
                "trials_per_cell_max": int(ran.max()) if ran.size else None}
        for k in ("half_width", "decide", "indifference", "alpha", "beta"):
            rule[k] = float(a[f"adaptive_{k}"]) if f"adaptive_{k}" in a else None
        rule["decisions"] = None
        if adaptive == "decide":
            dec = f["decision"][()][done]
            rule["decisions"] = {"above": int((dec > 0).sum()), "below": int((dec < 0).sum()),
                                 "undecided": int((dec == 0).sum()), "of": int(done.sum())}
        d["adaptive"] = rule
    if not done.any():
        return d
    lo, hi = f["stable_fraction_lo"][()], f["stable_fraction_hi"][()]
    width = np.where(done, hi - lo, -np.inf)
    i = np.unravel_index(int(np.argmax(width)), width.shape) if width.ndim else ()
    d["widest"] = {"stable_fraction": float(f["stable_fraction"][()][i]), "lo": float(lo[i]),
                   "hi": float(hi[i]), "trials": int(n[i]),
                   "at": {ax: v[k] for (ax, v), k in zip(axes.items(), i)}}
    return d


def certainty_lines(d: Mapping[str, Any]) -> list[str]:
    if not d["intervals"]:
        return ["no confidence intervals (written by a jaxsim from before they were added)"]
    lines = []
    ad = d["adaptive"]
    if ad:
        rule = (f"half_width {ad['half_width']:g}" if ad["rule"] == "half_width"
                else f"decide {ad['decide']:g} ± {ad['indifference']:g}, alpha "
                f"{ad['alpha']:g}, beta {ad['beta']:g}")
        lines.append(f"adaptive ({rule}; rounds of {ad['round']}, at most "
                     f"{ad['max_trials_per_cell']} per cell): {ad['trials_run']} trials run, "
                     + (f"{ad['trials_per_cell_min']}–{ad['trials_per_cell_max']} per cell"
                        if ad["trials_per_cell_min"] is not None else "none yet"))
        if ad["decisions"] is not None:
            c = ad["decisions"]
            lines.append(f"decisions: {c['above']} above, {c['below']} below, "
                         f"{c['undecided']} undecided (of {c['of']} done cells)")
    w = d["widest"]
    if w is None:
        return lines
    where = ", ".join(f"{a} = {_value(v) if isinstance(v, str) else f'{v:g}'}"
                      for a, v in w["at"].items())
    joint = (f" (Bonferroni: each cell at {100 * d['cell_confidence']:.4g} %, so all hold "
             f"together)" if d["bonferroni"] else "")
    lines.append(f"widest {100 * d['confidence']:g} % interval{joint}: stable fraction "
                 f"{w['stable_fraction']:.3f} in [{w['lo']:.3f}, {w['hi']:.3f}]"
                 + (f" at {where}" if where else "") + f" ({w['trials']} trials)")
    return lines


def certainty(f) -> list[str]:
    return certainty_lines(certainty_data(f))


# --- the summary of a sweep -----------------------------------------------------------------

def sweep_data(out: Path) -> dict[str, Any]:
    """The overall stable fraction, then where the loop is stable (fraction ≥ 0.5): along
    the last axis, for every value of the others (no averaging over an axis, nothing cut)."""
    with store.open_jaxsim(out, "sweep") as f:
        sf = f["stable_fraction"][()]
        done = f["done"][()].astype(bool)
        axes = store.axis_values(f)
        sure = certainty_data(f)
        warning = unexcited_warning(f)
    d: dict[str, Any] = {
        "output": str(out),
        "stable_fraction": (float(np.mean(sf[done])) if done.any() else math.nan),
        "cells_done": int(done.sum()), "cells": int(done.size), "certainty": sure,
        "warning": warning, "along": None, "stable": []}
    if not axes:
        return d
    names = list(axes)
    along, others = names[-1], names[:-1]
    d["along"] = along
    for index in np.ndindex(*sf.shape[:-1]):
        d["stable"].append({"at": {a: axes[a][i] for a, i in zip(others, index)},
                            **_runs(axes[along], sf[index] >= 0.5, done[index])})
    return d


def sweep_text(d: Mapping[str, Any]) -> str:
    lines = [f"stable fraction overall: {d['stable_fraction']:.3f} "
             f"({d['cells_done']} of {d['cells']} cells done)", *certainty_lines(d["certainty"])]
    if d["warning"]:
        lines.append(d["warning"])
    if d["along"] is None:
        return "\n".join(lines)
    head = f"stable (stable fraction ≥ 0.5) for {d['along']} in:"
    rows = d["stable"]
    if len(rows) == 1 and not rows[0]["at"]:
        return "\n".join(lines + [f"{head} {_ranges_text(rows[0])}"])
    lines.append(head)
    for row in rows:
        where = ", ".join(f"{a} = {_value(v)}" for a, v in row["at"].items())
        lines.append(f"  {where}: {_ranges_text(row)}")
    return "\n".join(lines)


def sweep_summary(out: Path) -> str:
    return sweep_text(sweep_data(out))


def _value(v) -> str:
    return str(v) if isinstance(v, str) else f"{float(v):g}"


def _runs(values, stable, done) -> dict[str, Any]:
    """Runs of consecutive done, stable values as [first, last], and the cells not yet run."""
    inside = np.asarray(done, bool) & np.asarray(stable, bool)
    step = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    runs = [[values[a], values[b]] for a, b in zip(np.flatnonzero(step == 1),
                                                    np.flatnonzero(step == -1) - 1)]
    return {"ranges": runs, "not_run": int(np.sum(~np.asarray(done)))}


def _ranges(values, stable, done) -> str:
    """Runs of consecutive stable values as "a–b", unfinished cells named as such."""
    return _ranges_text(_runs(values, stable, done))


def _ranges_text(row: Mapping[str, Any]) -> str:
    """Runs as "a–b" (one value alone as "a"), unfinished cells named as such."""
    runs = [_value(a) if a == b else f"{_value(a)}–{_value(b)}"
            for a, b in row["ranges"]]
    text = ", ".join(runs) if runs else "none"
    if row["not_run"]:
        text += f" ({row['not_run']} cells not yet run)"
    return text


def parameters_text() -> str:
    """Every parameter, one per line: name, unit, default, allowed, meaning (the same source
    as docs/parameters.md)."""
    rows = []
    for k, spec in P.SPECS.items():
        default = P.derived_default(k) if k in P.DERIVED else (
            f"{spec.default:.6g}" if isinstance(spec.default, float) else str(spec.default))
        rows.append((k, spec.unit, default, spec.allowed(), spec.doc))
    rows.append(("L", "1/s", "—", "as L1", "sets L1, L2 and L3 at once"))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    head = f"{'name':<{w[0]}}  {'unit':<{w[1]}}  {'default':<{w[2]}}  allowed; meaning"
    return "\n".join([head] + [f"{a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}; {e}"
                                for a, b, c, d, e in rows])


# --- edge and falsify files -----------------------------------------------------------------

def edge_data(f) -> dict[str, Any]:
    a = f.attrs
    axes = store.axis_values(f)
    found, edge = f["found"][()], f["edge"][()]
    lo, hi, mono = f["edge_lo"][()], f["edge_hi"][()], f["monotone"][()]
    names = list(axes)
    cells = [{"at": {k: axes[k][i] for k, i in zip(names, idx)}, "found": bool(found[idx]),
              "edge": float(edge[idx]) if found[idx] else None,
              "lo": float(lo[idx]) if found[idx] else None,
              "hi": float(hi[idx]) if found[idx] else None,
              "monotone": bool(mono[idx]) if found[idx] else None}
             for idx in np.ndindex(found.shape)]
    return {"study": _text(a["study_name"]), "criterion": _text(a["edge_criterion"]),
            "level": float(a["edge_level"]), "along": _text(a["edge_along"]),
            "lo": float(a["edge_lo"]), "hi": float(a["edge_hi"]), "log": bool(a["edge_log"]),
            "rtol": float(a["edge_rtol"]), "probes": int(a["edge_probes"]),
            "trials_per_cell": int(a["trials_per_cell"]), "complete": bool(a.get("complete")),
            "found": int(found.sum()), "base_cells": int(np.prod(found.shape)),
            "trials": int(f["trials"][()].sum()), "rounds": int(f["round_done"][()].sum()),
            "edges": cells}


def edge_lines(d: Mapping[str, Any]) -> list[str]:
    state = "complete" if d["complete"] else "incomplete (resume with " \
        "`jaxsim edge STUDY --resume -o FILE`)"
    lines = [f"study {d['study']!r}: edge of {d['criterion']!r} (level {d['level']:g}) along "
             f"{d['along']} in [{d['lo']:g}, {d['hi']:g}]{' (log)' if d['log'] else ''}, "
             f"rtol {d['rtol']:g}, {d['probes']} probes × {d['trials_per_cell']} trials — "
             f"{state}",
             f"found in {d['found']} of {d['base_cells']} base cells; {d['trials']} trials in "
             f"{d['rounds']} rounds"]
    for c in d["edges"]:
        where = ", ".join(f"{k} = {fmt(v)}" for k, v in c["at"].items()) or "edge"
        if c["found"]:
            flag = "" if c["monotone"] else "  (not monotone)"
            lines.append(f"  {where}: {d['along']} = {c['edge']:.6g}  [{c['lo']:.6g}, "
                         f"{c['hi']:.6g}]{flag}")
        else:
            lines.append(f"  {where}: no change of the criterion in [lo, hi]")
    return lines


def edge_summary(out: Path) -> str:
    """Each base cell's edge and bracket."""
    with store.open_jaxsim(out, "edge") as f:
        return "\n".join(edge_lines(edge_data(f)))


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
        for member in P.members(axis):
            values[member] = cell_values
    P.derive(values, set(axes) | {k for k in P.SPECS if k in f.attrs})
    quiet = ~np.broadcast_to(excited(values), tuple(len(v) for v in axes.values()))
    if not quiet.any():
        return None
    return (f"warning: {int(quiet.sum())} of {quiet.size} cells cannot excite the observer "
            f"(no noise, τ̂ ≡ τ, no initial estimation error): the observer error stays zero "
            f"there, so their stability says nothing about L·τ")


def falsify_data(f) -> dict[str, Any]:
    """The search of a falsify file: what it maximised, how far it got, its best cases."""
    a = f.attrs
    done = f["generations_done"][()]
    threshold = float(a.get("threshold", float("nan")))
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["param"][()]]
    cases = []
    for r in range(done.size):
        if done[r] == 0:
            continue
        crossed = bool(f["falsified"][r]) if math.isfinite(threshold) else None
        cases.append({"case": r, "objective": float(f["best_objective"][r]),
                      "params": dict(zip(names, (float(v) for v in f["best_params"][r]))),
                      "falsified": crossed,
                      "trials_to_falsify": int(f["trials_to_falsify"][r]) if crossed else None})
    return {"study": _text(a["study_name"]), "maximize": _text(a["maximize"]),
            "optimizer": _text(a["optimizer"]), "budget": int(a["budget"]),
            "population": int(a["population"]), "restarts": int(a["restarts"]),
            "noise": _text(a["noise"]), "threshold": threshold,
            "generations_done": int(done.sum()),
            "generations": int(done.size * f["generation"].shape[0]),
            "complete": bool(a.get("complete")), "cases": cases}


def falsify_lines(d: Mapping[str, Any]) -> list[str]:
    lines = [f"  study {d['study']!r}: maximize {d['maximize']} by {d['optimizer']}, "
             f"budget {d['budget']} trials, population {d['population']}, "
             f"{d['restarts']} restart(s), noise {d['noise']}",
             f"  generations done: {d['generations_done']} of {d['generations']}"
             f" — {'complete' if d['complete'] else 'incomplete (resume with --resume)'}"]
    for c in d["cases"]:
        params = ", ".join(f"{n} = {v:.6g}" for n, v in c["params"].items())
        crossed = ""
        if c["falsified"] is not None:
            crossed = (f"; > {d['threshold']:g} after {c['trials_to_falsify']} trials"
                       if c["falsified"] else f"; never > {d['threshold']:g}")
        lines.append(f"  case {c['case']}: {d['maximize']} = {fmt(c['objective'])}"
                     + (f" ({params})" if params else "") + crossed)
    return lines
