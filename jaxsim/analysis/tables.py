"""The numbers of the docs, generated from the committed result files.

A table in a markdown page is written between two markers that say what it shows::

    <!-- table results/tau_L.h5 stable_fraction rows=L -->
    | L \\ tau | 0.02 | … |
    <!-- end table -->

The opening marker names a sweep file (relative to the repository root), a map or per-trial
outcome (drawn as its median over trials), and optionally ``rows=AXIS`` (default: the first
axis; the other axis makes the columns) and ``select=AXIS:VALUE`` (repeatable, to cut a file
of more than two axes). ``<!-- table results/paper/paper.h5 outcome -->`` is the outcome table
of a recorded run. ``<!-- table results/edge_tau_L.h5 edge [pick=0,5,19] [theory] [product] -->``
is the traced edge of an edge file per value of its axis (``pick``: which values, by index),
with the forward-Euler boundary beside an L-edge over τ (``theory``) and the edge times the
axis value (``product``).

A number in the prose is written the same way, inline::

    settles in <!-- value results/G_tau_hat0.h5 t_tau_median range where=G>=0.018 -->0.15–0.29 s<!-- end value -->

with a statistic (``min``, ``max`` or ``range``; of a run file's metric, any) over the done cells left after ``select=`` and
``where=AXIS OP VALUE`` (OP one of ``>= <= > < = !=``; repeatable), and ``pct`` to write fractions
as percentages. A generated markdown file is included whole (the falsification benchmark's
table and the conclusions it draws, written by ``benchmarks/falsify.py``)::

    <!-- include results/falsify_benchmark.md -->
    …
    <!-- end include -->

``python -m jaxsim.analysis.tables`` rewrites every table and value of README.md
and docs/*.md from the files; ``--check`` only says which pages are stale (tests/test_docs.py
runs it).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

from ..engine import layout, store, sweep_file
from ..model.maps import quantile
from . import theory as th
from .summary import fmt_value

MARKER = re.compile(r"<!-- table (?P<args>[^>]*?) -->\n(?P<body>.*?)<!-- end table -->",
                    re.S)
VALUE = re.compile(r"<!-- value (?P<args>[^\n]*?) -->(?P<body>[^<]*)<!-- end value -->")
WHERE = re.compile(r"(?P<axis>\w+)(?P<op>>=|<=|!=|>|<|=)(?P<value>[^\s]+)$")
OPS = {">=": np.greater_equal, "<=": np.less_equal, ">": np.greater, "<": np.less,
       "=": np.isclose, "!=": lambda a, b: ~np.isclose(a, b)}
INCLUDE = re.compile(r"<!-- include (?P<path>[^\s>]+) -->\n(?P<body>.*?)<!-- end include -->",
                     re.S)
STATS = ("min", "max", "range")


def _cell(metric: str, v: float) -> str:
    if not math.isfinite(v):
        return "never" if v == math.inf else "—"
    if metric.endswith("fraction") or metric in ("stable", "diverged"):
        return f"{v:.2f}"
    return f"{v:.2f} s" if metric.startswith("t_") else f"{v:.3g}"


def map_table(path: Path, metric: str, rows: str | None = None,
              select: dict[str, str] | None = None) -> str:
    """A markdown table of ``metric`` over the (at most two) axes left after ``select``."""
    axes, data = _map(path, metric)
    index = []
    for name, values in axes.items():
        if select and name in select:
            text = select[name]
            hit = [i for i, v in enumerate(values) if fmt_value(v) == text
                   or (not isinstance(v, str) and math.isclose(float(v), float(text)))]
            if not hit:
                raise ValueError(f"{path}: select {name}={text}: not on the axis")
            index.append(hit[0])
        else:
            index.append(slice(None))
    data = data[tuple(index)]
    left = [a for a, i in zip(axes, index) if isinstance(i, slice)]
    if len(left) > 2:
        raise ValueError(f"{path}: {len(left)} axes left; select all but two")
    if len(left) == 1:
        (a,) = left
        head = f"| {a} | " + " | ".join(fmt_value(v) for v in axes[a]) + " |"
        line = "|---|" + "---|" * len(axes[a])
        return "\n".join([head, line, f"| {metric} | "
                          + " | ".join(_cell(metric, v) for v in data) + " |"])
    r = rows or left[0]
    c = next(a for a in left if a != r)
    if left.index(r) == 1:
        data = data.T
    out = [f"| {r} \\ {c} | " + " | ".join(fmt_value(v) for v in axes[c]) + " |",
           "|---|" + "---|" * len(axes[c])]
    for v, row in zip(axes[r], data):
        out.append(f"| {fmt_value(v)} | " + " | ".join(_cell(metric, x) for x in row) + " |")
    return "\n".join(out)


def _map(path: Path, metric: str) -> tuple[dict, np.ndarray]:
    """The axes of a sweep file and ``metric`` over them (NaN where a cell is not done); of an
    edge file, its axis and the traced ``edge`` or its ``theory_deviation`` (%, from the
    forward-Euler boundary); of a run file, no axis and the stored metric."""
    with store.open_jaxsim(path) as f:
        kind = f.attrs.get("jaxsim_kind")
    if kind == "edge":
        return _edge(path, metric)
    if kind == "run":
        with store.open_jaxsim(path, "run") as f:
            if f"metric_{metric}" not in f.attrs:
                raise ValueError(f"{path}: a run file stores no metric {metric!r}")
            return {}, np.array(float(f.attrs[f"metric_{metric}"]))
    with store.open_jaxsim(path, "sweep") as f:
        axes = store.axis_values(f)
        if metric not in f:
            raise ValueError(f"{path}: no dataset {metric!r}")
        data = f[metric][()]
        done = f["done"][()].astype(bool)
        own = sweep_file.map_names(f.attrs)  # the file's maps
    if metric not in own:
        data = quantile(data.astype(float), 0.5)
    return axes, np.where(done, data, np.nan)


def _edge(path: Path, metric: str) -> tuple[dict, np.ndarray]:
    with store.open_jaxsim(path, "edge") as f:
        (axis,) = layout.axis_names(f)
        values = f[axis][()]
        edge = np.where(f["found"][()], f["edge"][()], np.nan)
        along, dt = str(f.attrs["edge_along"]), float(f.attrs["dt"])
    if metric == "theory_deviation":
        if not (along.startswith("L") and axis == "tau"):
            raise ValueError(f"{path}: theory_deviation: only for an L-edge over tau")
        edge = 100 * np.abs(edge / th.euler_boundary_L(values, dt) - 1)
    elif metric != "edge":
        raise ValueError(f"{path}: an edge file has `edge` and `theory_deviation`, not {metric!r}")
    return {axis: values}, edge


def value_text(path: Path, metric: str, stat: str, select: dict[str, str],
               where: list[str], pct: bool = False) -> str:
    """One number (or range) of ``metric`` over the cells that ``select`` and ``where`` keep."""
    if stat not in STATS:
        raise ValueError(f"{path}: statistic {stat!r}: choose one of {', '.join(STATS)}")
    axes, data = _map(path, metric)
    keep = np.ones(data.shape, bool)
    conditions = [f"{a}={v}" for a, v in select.items()] + list(where)
    for cond in conditions:
        m = WHERE.match(cond)
        if not m or m["axis"] not in axes:
            raise ValueError(f"{path}: condition {cond!r}: write AXIS>=VALUE with AXIS one of "
                             f"{', '.join(axes)}")
        values = axes[m["axis"]]
        if values.dtype.kind in "OSU":
            if m["op"] not in ("=", "!="):
                raise ValueError(f"{path}: condition {cond!r}: only = or != for a text axis")
            hit = np.array([(fmt_value(v) == m["value"]) == (m["op"] == "=") for v in values])
        else:
            hit = OPS[m["op"]](values.astype(float), float(m["value"]))
        if not hit.any():
            raise ValueError(f"{path}: condition {cond!r} keeps no value of the axis")
        shape = [1] * data.ndim
        shape[list(axes).index(m["axis"])] = len(values)
        keep &= hit.reshape(shape)
    picked = data[keep & ~np.isnan(data)]
    if picked.size == 0:
        raise ValueError(f"{path}: {metric} {' '.join(conditions)}: no done cell")
    lo, hi = float(picked.min()), float(picked.max())

    def one(v: float) -> str:
        if pct and math.isfinite(v):
            return f"{100 * v:.0f}"
        if metric in ("edge", "theory_deviation"):
            return f"{v:.2g}"
        return _cell(metric, v).removesuffix(" s")

    unit = " %" if pct or metric == "theory_deviation" else (" s" if metric.startswith("t_") and math.isfinite(hi) else "")
    if stat == "min":
        return one(lo) + (unit if math.isfinite(lo) else "")
    if stat == "max" or one(lo) == one(hi):
        return one(hi) + (unit if math.isfinite(hi) else "")
    return f"{one(lo)}–{one(hi)}{unit}"


def render_value(args: str, root: Path) -> str:
    words = args.split()
    if len(words) < 3:
        raise ValueError(f"value marker {args!r}: write FILE METRIC STAT [select=A:V] "
                         f"[where=A>=V] [pct]")
    path, metric, stat = root / words[0], words[1], words[2]
    select: dict[str, str] = {}
    where: list[str] = []
    pct = False
    for w in words[3:]:
        key, _, value = w.partition("=")
        if key == "select":
            a, _, v = value.partition(":")
            select[a] = v
        elif key == "where":
            where.append(value)
        elif w == "pct":
            pct = True
        else:
            raise ValueError(f"value marker {args!r}: unknown option {w!r}")
    return value_text(path, metric, stat, select, where, pct)


def outcome_table(path: Path) -> str:
    """The metrics of a recorded run, as stored with it."""
    with store.open_jaxsim(path, "run") as f:
        metrics = {k[7:]: f.attrs[k] for k in f.attrs if k.startswith("metric_")}
    rows = ["| metric | value |", "|---|---|"]
    for k, v in metrics.items():
        v = v.item() if hasattr(v, "item") else v
        text = ("yes" if v else "no") if isinstance(v, bool) else _cell(k, float(v))
        rows.append(f"| `{k}` | {text} |")
    return "\n".join(rows)


def edge_table(path: Path, pick: str | None = None, theory: bool = False,
               product: bool = False) -> str:
    """The traced edge of an edge file, one column per value of its axis."""
    with store.open_jaxsim(path, "edge") as f:
        (axis,) = layout.axis_names(f)
        values = f[axis][()]
        edge = np.where(f["found"][()], f["edge"][()], np.nan)
        along, dt = str(f.attrs["edge_along"]), float(f.attrs["dt"])
    index = [int(i) for i in pick.split(",")] if pick else list(range(len(values)))
    if any(not -len(values) <= i < len(values) for i in index):
        raise ValueError(f"{path}: pick={pick}: the axis has {len(values)} values")

    def row(name: str, xs) -> str:
        return f"| {name} | " + " | ".join("—" if not math.isfinite(x) else f"{x:.4g}"
                                          for x in xs) + " |"

    out = [f"| {axis} | " + " | ".join(fmt_value(values[i]) for i in index) + " |",
           "|---|" + "---|" * len(index), row(f"traced {along}-edge", edge[index])]
    if theory:
        if not (along.startswith("L") and axis == "tau"):
            raise ValueError(f"{path}: theory: only for an L-edge over tau")
        out.append(row("forward-Euler boundary", th.euler_boundary_L(values[index], dt)))
    if product:
        out.append(row(f"{along}·{axis}", edge[index] * values[index].astype(float)))
    return "\n".join(out)


def render(args: str, root: Path) -> str:
    words = args.split()
    path, what = root / words[0], words[1]
    opts: dict[str, str] = {}
    select: dict[str, str] = {}
    for w in words[2:]:
        key, _, value = w.partition("=")
        if key == "select":
            a, _, v = value.partition(":")
            select[a] = v
        else:
            opts[key] = value
    if what == "outcome":
        return outcome_table(path)
    if what == "edge":
        return edge_table(path, opts.get("pick"), "theory" in opts, "product" in opts)
    return map_table(path, what, opts.get("rows"), select)


def refresh(text: str, root: Path) -> str:
    """``text`` with every table, value and included file regenerated."""
    text = INCLUDE.sub(lambda m: f"<!-- include {m['path']} -->\n"
                                 f"{(root / m['path']).read_text(encoding='utf-8').rstrip()}\n"
                                 f"<!-- end include -->", text)
    text = MARKER.sub(lambda m: f"<!-- table {m['args']} -->\n{render(m['args'], root)}\n"
                                f"<!-- end table -->", text)
    return VALUE.sub(lambda m: f"<!-- value {m['args']} -->{render_value(m['args'], root)}"
                               f"<!-- end value -->", text)


def pages(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jaxsim.analysis.tables",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--check", action="store_true", help="only list the stale pages")
    a = ap.parse_args(argv)
    stale = []
    for page in pages(a.root):
        text = page.read_text(encoding="utf-8")
        new = refresh(text, a.root)
        if new != text:
            stale.append(page)
            if not a.check:
                page.write_text(new, encoding="utf-8")
    for page in stale:
        print(f"{'stale' if a.check else 'rewrote'}: {page}")
    return 1 if (a.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
