"""``--json``: one JSON document on stdout, and the schema that documents it (docs/json.md is
generated from :data:`SCHEMAS`; tests check every document against it).

A document is the same dict the command's text is rendered from (``jaxsim.analysis.summary``,
``jaxsim.bench.throughput.report``) with a ``"schema"`` key in front, ``jaxsim.<command>/<N>``;
N grows when a key changes meaning or goes away (new keys may appear without it). Numbers are
JSON numbers (NumPy scalars and arrays become numbers and lists); NaN and ±inf, which JSON
cannot hold, become ``null``."""

from __future__ import annotations

import json
import math
import sys
from typing import Any, Iterable

import numpy as np

from ..model import registry
from ..model.outcomes import OUTCOME_META

VERSION = 1

# (path, type, unit, meaning): a path is keys joined by ".", "[]" an item of a list, "*" any
# key of an object whose keys are names (axes, metrics, parameters)
Entry = tuple[str, str, str, str]

_FILE = [("jaxsim_version", "string", "", "the jaxsim that wrote the file"),
         ("jax_version", "string", "", "the JAX it ran on"),
         ("created", "string|null", "", "when the file was created (ISO 8601), if recorded"),
         ("components", "array|null", "", "the components that made the file (null: a file "
          "from before they were recorded)"),
         ("components[]", "object", "", "one component"),
         ("components[].kind", "string", "", "its kind: " + ", ".join(registry.PARAMETER)),
         ("components[].name", "string", "", "its name (the parameter's value)"),
         ("components[].module", "string", "", "the module that registered it"),
         ("components[].version", "string", "", "that module's version (`unknown` where it "
          "has none)")]


def _names(kind: str) -> str:
    """The built-in names of a component table, as the schema lists them."""
    table = registry.components(kind)
    return ", ".join(f"`{n}`" for n in table if not table.entry(n).module)


def _outcome(prefix: str) -> list[Entry]:
    rows: list[Entry] = [(prefix, "object", "", "the trial's metrics, one key per metric")]
    for k, (unit, doc) in OUTCOME_META.items():
        kind = "boolean" if unit == "1" else "number|null"
        rows.append((f"{prefix}.{k}", kind, "" if unit == "1" else unit,
                     doc + ("; null where not finite" if kind != "boolean" else "")))
    return rows


def _certainty(p: str) -> list[Entry]:
    return [
        (p, "object", "", "how sure the maps are (docs/confidence.md)"),
        (f"{p}.intervals", "boolean", "", "whether the file holds confidence intervals"),
        (f"{p}.confidence", "number|null", "1", "the study's confidence level"),
        (f"{p}.cell_confidence", "number|null", "1", "each cell's level (Bonferroni-split)"),
        (f"{p}.bonferroni", "boolean", "", "whether the intervals hold jointly"),
        (f"{p}.adaptive", "object|null", "", "an adaptive study's rule and spending; null "
         "for a fixed number of trials per cell"),
        (f"{p}.adaptive.rule", "string", "", "`half_width` or `decide`"),
        (f"{p}.adaptive.round", "integer", "trials", "trials per cell per round"),
        (f"{p}.adaptive.max_trials_per_cell", "integer", "trials", "the cap per cell"),
        (f"{p}.adaptive.trials_run", "integer", "trials", "trials run over all cells"),
        (f"{p}.adaptive.trials_per_cell_min", "integer|null", "trials", "fewest in a cell "
         "that ran (null: none ran)"),
        (f"{p}.adaptive.trials_per_cell_max", "integer|null", "trials", "most in a cell"),
        (f"{p}.adaptive.half_width", "number|null", "1", "target half-width (rule "
         "`half_width`)"),
        (f"{p}.adaptive.decide", "number|null", "1", "decision level (rule `decide`)"),
        (f"{p}.adaptive.indifference", "number|null", "1", "indifference half-width"),
        (f"{p}.adaptive.alpha", "number|null", "1", "error rate above"),
        (f"{p}.adaptive.beta", "number|null", "1", "error rate below"),
        (f"{p}.adaptive.decisions", "object|null", "cells", "rule `decide`: cells decided "
         "`above`, `below`, `undecided`, `of` done cells"),
        (f"{p}.adaptive.decisions.above", "integer", "cells", ""),
        (f"{p}.adaptive.decisions.below", "integer", "cells", ""),
        (f"{p}.adaptive.decisions.undecided", "integer", "cells", ""),
        (f"{p}.adaptive.decisions.of", "integer", "cells", ""),
        (f"{p}.widest", "object|null", "", "the widest stable-fraction interval over the done "
         "cells (null: none done)"),
        (f"{p}.widest.stable_fraction", "number", "1", "its cell's stable fraction"),
        (f"{p}.widest.lo", "number", "1", "lower end"),
        (f"{p}.widest.hi", "number", "1", "upper end"),
        (f"{p}.widest.trials", "integer", "trials", "trials in that cell"),
        (f"{p}.widest.at", "object", "", "the cell: axis name → value"),
        (f"{p}.widest.at.*", "number|string", "axis unit", ""),
    ]


SCHEMAS: dict[str, tuple[str, str, list[Entry]]] = {
    "simulate": ("simulate", "`jaxsim simulate --json`: the trial run and recorded", [
        ("output", "string", "", "the run file written"),
        ("every", "integer", "steps", "steps between recorded samples"),
        *_outcome("outcome"),
        ("case", "object|null", "", "with `--case`: the falsify case replayed; else null"),
        ("case.file", "string", "", "the falsify file"),
        ("case.case", "integer", "", "the case (restart) number"),
        ("case.maximize", "string", "", "the metric the search maximised"),
        ("case.objective", "number|null", "metric unit", "the stored objective"),
        ("case.equal", "boolean", "", "whether the replay's metric equals it exactly"),
    ]),
    "sweep": ("sweep", "`jaxsim sweep --json`: the summary of the finished file", [
        ("output", "string", "", "the sweep file written"),
        ("stable_fraction", "number|null", "1", "mean stable fraction over the done cells "
         "(null: none done)"),
        ("cells_done", "integer", "cells", "cells done"),
        ("cells", "integer", "cells", "cells of the grid"),
        *_certainty("certainty"),
        ("warning", "string|null", "", "cells that cannot excite the observer, if any"),
        ("along", "string|null", "", "the last axis, along which stable ranges are given "
         "(null: no axes)"),
        ("stable", "array", "", "for every value of the other axes, where the stable "
         "fraction is ≥ 0.5 along `along`"),
        ("stable[]", "object", "", "one row"),
        ("stable[].at", "object", "", "the other axes' values: axis name → value"),
        ("stable[].at.*", "number|string", "axis unit", ""),
        ("stable[].ranges", "array", "axis unit", "runs of consecutive done, stable values, "
         "each [first, last]"),
        ("stable[].ranges[]", "array", "axis unit", ""),
        ("stable[].ranges[][]", "number|string", "axis unit", ""),
        ("stable[].not_run", "integer", "cells", "cells of the row not yet run"),
    ]),
    "info.run": ("info", "`jaxsim info --json` of a run file (`simulate`, `reproduce`)", [
        ("file", "string", "", "the file described"), ("kind", "string", "", "`run`"), *_FILE,
        ("samples", "integer", "", "recorded samples"),
        ("t_end", "number", "s", "time of the last sample"),
        ("every", "integer", "steps", "steps between samples"),
        ("trajectory", "string", "", "the reference path: " + _names("trajectory")),
        ("changed", "object", "", "parameters other than their defaults: name → value"),
        ("changed.*", "number|string|null", "parameter unit", "(docs/parameters.md; "
         "null: not finite)"),
        ("seed", "integer|null", "", "the trial's seed"),
        ("case", "object|null", "", "a replayed falsify case (`simulate --case`); else null"),
        ("case.file", "string", "", "the falsify file"),
        ("case.case", "integer", "", "the case (restart) number"),
        ("case.maximize", "string", "", "the metric the search maximised"),
        ("case.objective", "number|null", "metric unit", "the stored objective"),
        ("case.noise", "string|null", "", "`adversarial` (the case's searched noise) or "
         "`random`; null in files from before it was recorded"),
        *_outcome("outcome"),
    ]),
    "info.sweep": ("info", "`jaxsim info --json` of a sweep file", [
        ("file", "string", "", "the file described"), ("kind", "string", "", "`sweep`"), *_FILE,
        ("study", "string", "", "the study's name"),
        ("description", "string|null", "", "the study's description"),
        ("cells", "integer", "cells", "cells of the grid"),
        ("trials_per_cell", "integer", "trials", "trials per cell (adaptive: the cap)"),
        ("adaptive", "boolean", "", "whether the study is adaptive"),
        ("seed", "integer", "", "the study's seed"),
        ("changed", "object", "", "fixed parameters other than their defaults: name → value"),
        ("changed.*", "number|string|null", "parameter unit", "(docs/parameters.md; "
         "null: not finite)"),
        ("overrides", "string|null", "", "the `--set` options of the run"),
        ("axes", "object", "", "axis name → its values, in grid order"),
        ("axes.*", "array", "axis unit", ""),
        ("axes.*[]", "number|string", "axis unit", ""),
        ("cells_done", "integer", "cells", "cells done"),
        ("complete", "boolean", "", "every cell done"),
        ("maps", "array", "", "the file's map datasets (its attribute `maps`; a file "
         "without it: the maps every sweep file held before it)"),
        ("maps[]", "string", "", "a map (a metric's name)"),
        ("layout_version", "integer", "", "the file's layout (0: written before it was "
         "recorded)"),
        ("stable_fraction_done", "number|null", "1", "mean stable fraction over the done "
         "cells (null: none done)"),
        *_certainty("certainty"),
        ("warning", "string|null", "", "cells that cannot excite the observer, if any"),
    ]),
    "info.edge": ("info", "`jaxsim info --json` of an edge file (docs/edge.md)", [
        ("file", "string", "", "the file described"), ("kind", "string", "", "`edge`"), *_FILE,
        ("study", "string", "", "the study's name"),
        ("criterion", "string", "", "the edge's criterion"),
        ("level", "number", "1", "its level"),
        ("along", "string", "", "the parameter the edge is traced along"),
        ("lo", "number", "along's unit", "lower end of the search interval"),
        ("hi", "number", "along's unit", "upper end"),
        ("log", "boolean", "", "whether the interval is searched in log scale"),
        ("rtol", "number", "1", "relative tolerance of the bracket"),
        ("probes", "integer", "", "probes per round"),
        ("trials_per_cell", "integer", "trials", "trials per probe"),
        ("complete", "boolean", "", "every base cell traced"),
        ("found", "integer", "cells", "base cells with an edge in [lo, hi]"),
        ("base_cells", "integer", "cells", "base cells"),
        ("trials", "integer", "trials", "trials run"),
        ("rounds", "integer", "", "rounds done"),
        ("edges", "array", "", "one item per base cell, in grid order"),
        ("edges[]", "object", "", "one base cell"),
        ("edges[].at", "object", "", "the base cell: axis name → value"),
        ("edges[].at.*", "number|string", "axis unit", ""),
        ("edges[].found", "boolean", "", "whether the criterion changes in [lo, hi]"),
        ("edges[].edge", "number|null", "along's unit", "the edge (null: not found)"),
        ("edges[].lo", "number|null", "along's unit", "its bracket's lower end"),
        ("edges[].hi", "number|null", "along's unit", "its bracket's upper end"),
        ("edges[].monotone", "boolean|null", "", "whether the probes were monotone"),
    ]),
    "info.falsify": ("info", "`jaxsim info --json` of a falsify file (docs/falsify.md)", [
        ("file", "string", "", "the file described"), ("kind", "string", "", "`falsify`"),
        *_FILE,
        ("study", "string", "", "the study's name"),
        ("maximize", "string", "", "the metric maximised"),
        ("optimizer", "string", "", "the search"),
        ("budget", "integer", "trials", "trials per restart"),
        ("population", "integer", "trials", "trials per generation"),
        ("restarts", "integer", "", "restarts"),
        ("noise", "string", "", "the noise model searched"),
        ("threshold", "number|null", "metric unit", "the falsifying level (null: none)"),
        ("generations_done", "integer", "", "generations done"),
        ("generations", "integer", "", "generations planned"),
        ("complete", "boolean", "", "every restart finished"),
        ("cases", "array", "", "the best case of each restart that ran"),
        ("cases[]", "object", "", "one case"),
        ("cases[].case", "integer", "", "the restart"),
        ("cases[].objective", "number|null", "metric unit", "its best objective"),
        ("cases[].params", "object", "", "the searched parameters: name → value"),
        ("cases[].params.*", "number", "parameter unit", ""),
        ("cases[].falsified", "boolean|null", "", "whether it crossed the threshold (null: "
         "no threshold)"),
        ("cases[].trials_to_falsify", "integer|null", "trials", "trials until it crossed"),
    ]),
    "bench": ("bench", "`jaxsim bench --json`: the measurements, their medians and the "
              "targets", [
        ("trials", "integer", "trials", "trials per run"),
        ("duration", "number", "s", "simulated time per trial"),
        ("dt", "number", "s", "time step"),
        ("dtype", "string", "", "`float32` or `float64`"),
        ("noise", "string", "", "`on` or `off`"),
        ("trajectory", "string", "", "the reference path: " + _names("trajectory")),
        ("axis", "string", "", "what the trials differ in besides noise: `none`, `tau`, `G`"),
        ("cores", "integer", "", "usable cores"),
        ("repeats", "integer", "", "interleaved repeats per row"),
        ("reference", "string", "", "the row `ref_speedup` is relative to"),
        ("numba", "boolean", "", "whether the Numba rows ran"),
        ("gpu", "boolean", "", "whether the GPU row ran"),
        ("rows", "array", "", "one item per implementation"),
        ("rows[]", "object", "", "one implementation"),
        ("rows[].impl", "string", "", "the implementation's name"),
        ("rows[].description", "string", "", "what it is"),
        ("rows[].error", "string|null", "", "the last failure's line, where no run succeeded"),
        ("rows[].rate", "number|null", "trial-steps/s", "median throughput"),
        ("rows[].wall", "number|null", "s", "median wall time, compilation excluded"),
        ("rows[].compile", "number|null", "s", "median compilation time; of the worker row, its "
         "start with an empty compilation cache (start, JAX import, compilation, one block, "
         "less one block's steady time; the warm figure is among the targets)"),
        ("rows[].rss_mb", "number|null", "MiB", "median peak resident memory"),
        ("rows[].stable", "number|null", "1", "median stable fraction (a check that every "
         "row ran the same trials)"),
        ("rows[].ref_speedup", "number|null", "1", "how many times faster the reference is"),
        ("rows[].rates", "array", "trial-steps/s", "every successful repeat's throughput"),
        ("rows[].rates[]", "number", "trial-steps/s", ""),
        ("targets", "array", "", "the performance targets, each with its measured value"),
        ("targets[]", "object", "", "one target"),
        ("targets[].name", "string", "", "what is compared"),
        ("targets[].value", "number", "", "the measured ratio or time"),
        ("targets[].unit", "string", "", "`×` (a ratio) or `s`"),
        ("targets[].op", "string", "", "`≥` or `≤`"),
        ("targets[].target", "number", "", "the target"),
        ("targets[].met", "boolean", "", "whether it is met"),
    ]),
}


def _result_of(info: str, what: str) -> list[Entry]:
    """A command's document of the file it wrote: ``output``, then what ``info`` says of
    that file (less ``file``, ``kind`` and the provenance)."""
    skip = {"file", "kind", *(e[0] for e in _FILE)}
    return [("output", "string", "", what)] + [e for e in SCHEMAS[info][2] if e[0] not in skip]


SCHEMAS["edge"] = ("edge", "`jaxsim edge --json`: the traced edge of the finished file",
                   _result_of("info.edge", "the edge file written"))
SCHEMAS["falsify"] = ("falsify", "`jaxsim falsify --json`: the search's best cases",
                      _result_of("info.falsify", "the falsify file written"))
SCHEMAS["converge"] = ("converge", "`jaxsim converge --json`: the report (the same as `-o`'s "
                       "file, with `output`)", [
    ("output", "string|null", "", "the report file written with `-o` (null: none)"),
    ("study", "string", "", "the study's name"),
    ("source", "string", "", "the study file"),
    ("seed", "integer", "", "the study's seed (it draws the cells)"),
    ("trials_per_cell", "integer", "trials", "trials per cell"),
    ("cells", "array", "", "the flat indices of the cells rerun"),
    ("cells[]", "integer", "", ""),
    ("cell_values", "array", "", "their axis values, in the order of `cells`"),
    ("cell_values[]", "object", "", "axis name → value"),
    ("cell_values[].*", "number|string", "axis unit", ""),
    ("n_trials", "integer", "trials", "trials compared at each dt"),
    ("integrator", "string|array", "", "the study's integrator, " + _names("integrator")
     + " (a list where it is an axis)"),
    ("integrator[]", "string", "", ""),
    ("dt", "number|array", "s", "the dt of each level: dt, dt/2, dt/4 (a list of the dt "
     "axis's values where dt is an axis)"),
    ("dt[]", "number|array", "s", ""),
    ("dt[][]", "number", "s", ""),
    ("comparisons", "array", "", "dt → dt/2, then dt/2 → dt/4"),
    ("comparisons[]", "object", "", "one comparison"),
    ("comparisons[].dt_from", "number|array", "s", "the coarser dt"),
    ("comparisons[].dt_from[]", "number", "s", ""),
    ("comparisons[].dt_to", "number|array", "s", "the finer dt"),
    ("comparisons[].dt_to[]", "number", "s", ""),
    ("comparisons[].stable_changed", "number", "1", "fraction of trials whose `stable` "
     "changes"),
    ("comparisons[].diverged_changed", "number", "1", "fraction whose `diverged` changes"),
    ("comparisons[].t_conv_median_change", "number|null", "s", "median |Δt_conv| over the "
     "trials finite at both (null: none)"),
    ("comparisons[].t_conv_compared", "integer", "trials", "trials with t_conv finite at both"),
    ("comparisons[].t_conv_finite_changed", "number", "1", "fraction whose t_conv turns finite "
     "or infinite"),
    ("comparisons[].t_tau_median_change", "number|null", "s", "median |Δt_tau| (null: none)"),
    ("comparisons[].t_tau_compared", "integer", "trials", "trials with t_tau finite at both"),
    ("comparisons[].t_tau_finite_changed", "number", "1", "fraction whose t_tau turns finite "
     "or infinite"),
    ("thresholds", "object", "", "the verdict's thresholds"),
    ("thresholds.flip_max", "number", "1", "most outcomes that may change"),
    ("thresholds.t_max_s", "number", "s", "largest median change of a time"),
    ("fine_enough", "boolean", "", "whether dt passed (docs/accuracy.md)"),
    ("changes_shrink", "boolean", "", "whether the changes shrink from dt → dt/2 to "
     "dt/2 → dt/4"),
    ("verdict", "string", "", "the verdict, as printed"),
])


def schema_id(name: str) -> str:
    return f"jaxsim.{SCHEMAS[name][0]}/{VERSION}"


def plain(x: Any) -> Any:
    """``x`` as JSON can hold it: NumPy scalars and arrays as Python numbers and lists, tuples
    as lists, NaN and ±inf as None."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [plain(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, bytes):
        return x.decode()
    return x


def document(name: str, data: dict) -> dict:
    """The JSON document of ``data`` under the schema ``name`` (plain values)."""
    return {"schema": schema_id(name), **plain(data)}


def emit(name: str, data: dict) -> None:
    """Print the document as the one thing on stdout."""
    sys.stdout.write(json.dumps(document(name, data), allow_nan=False, ensure_ascii=False,
                                indent=1) + "\n")


# --- checking a document against its schema -------------------------------------------------

_TYPES = {"string": str, "boolean": bool, "object": dict, "array": list}


def _is(value: Any, types: str) -> bool:
    for t in types.split("|"):
        if t == "null" and value is None:
            return True
        if t == "integer" and isinstance(value, int) and not isinstance(value, bool):
            return True
        if t == "number" and isinstance(value, (int, float)) and not isinstance(value, bool):
            return True
        if t in _TYPES and isinstance(value, _TYPES[t]) and not (
                t != "boolean" and isinstance(value, bool)):
            return True
    return False


def schema_of(doc: dict) -> str:
    """The name of the schema a document claims (``info`` documents by their ``kind``)."""
    base = str(doc.get("schema", "")).removeprefix("jaxsim.").split("/")[0]
    name = f"{base}.{doc.get('kind')}" if base == "info" else base
    if name not in SCHEMAS or doc["schema"] != schema_id(name):
        raise ValueError(f"unknown schema {doc.get('schema')!r} (kind {doc.get('kind')!r})")
    return name


def problems(doc: dict) -> list[str]:
    """What in ``doc`` disagrees with its schema: a missing or undocumented key, a value of
    another type. Empty when the document is as documented."""
    entries = {path: types for path, types, _, _ in SCHEMAS[schema_of(doc)][2]}
    entries["schema"] = "string"
    out: list[str] = []

    def children(parent: str) -> Iterable[str]:
        for path in entries:
            head, _, name = path.rpartition(".")
            if head == parent and name != "*" and "[" not in name:
                yield path

    def walk(value: Any, pattern: str, where: str) -> None:
        if pattern:
            if pattern not in entries:
                out.append(f"{where}: not in the schema")
                return
            if not _is(value, entries[pattern]):
                out.append(f"{where}: {value!r} is not {entries[pattern]}")
                return
        if isinstance(value, dict):
            dynamic = f"{pattern}.*" in entries
            if not dynamic:
                for p in children(pattern):
                    if p.rpartition(".")[2] not in value:
                        out.append(f"{where or 'document'}: no key {p.rpartition('.')[2]!r}")
            for k, v in value.items():
                child = f"{pattern}.*" if dynamic else (f"{pattern}.{k}" if pattern else k)
                walk(v, child, f"{where}.{k}" if where else k)
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, pattern + "[]", f"{where}[{i}]")

    walk(doc, "", "")
    return out


# --- docs/json.md -----------------------------------------------------------------------------

PAGE_HEADER = """# JSON output

Every command that prints a result takes `--json` (`simulate`, `sweep`, `edge`, `falsify`,
`converge`, `info`, `bench`): stdout is then exactly one JSON document (nothing else is printed on it: notes, `wrote …` and progress go
to stderr), for scripts and notebooks:

```sh
jaxsim info results/tau_L.h5 --json | python -c "import json, sys; print(json.load(sys.stdin)['axes'])"
```

Every document starts with `"schema": "jaxsim.<command>/<version>"`. The version grows when a
key changes meaning or goes away; new keys may be added within a version. Numbers are JSON
numbers in the units given; a value JSON cannot hold (NaN, ±inf: a time that never came, a
growth rate that diverged) is `null`, as is a value that does not apply. A path below joins
keys with `.`; `[]` is an item of a list, `*` any key of an object keyed by names (axes,
parameters). `jaxsim sweep --json` (and `edge`, `falsify`) prints its document only when the
run completes (an interrupted run prints nothing on stdout and says how to resume on stderr,
status 130); with `--quiet` it still prints it, and nothing on stderr but errors.

This page is generated from `jaxsim/cli/jsonout.py`, which `tests/test_json.py` checks every
command's output against; regenerate it with

    python -c "from jaxsim.cli.jsonout import page; print(page(), end='')" > docs/json.md
"""


def page() -> str:
    cell = lambda text: str(text).replace("|", "\\|")  # noqa: E731
    parts = [PAGE_HEADER]
    for name, (_, title, entries) in SCHEMAS.items():
        parts.append(f"\n## {title}\n\n`\"schema\": \"{schema_id(name)}\"`\n\n"
                     "| key | type | unit | meaning |\n|---|---|---|---|\n"
                     f"| `schema` | string |  | `{schema_id(name)}` |")
        for path, types, unit, meaning in entries:
            parts.append(f"| `{path}` | {cell(types)} | {cell(unit)} | {cell(meaning)} |")
    return "\n".join(parts) + "\n"
