"""The numbers of the docs, generated from the committed result files.

A table in a markdown page is written between two markers that say what it shows::

    <!-- table results/tau_L.h5 stable_fraction rows=L -->
    | L \\ tau | 0.02 | … |
    <!-- end table -->

The opening marker names a sweep file (relative to the repository root), a map or per-trial
outcome (drawn as its median over trials), and optionally ``rows=AXIS`` (default: the first
axis; the other axis makes the columns) and ``select=AXIS:VALUE`` (repeatable, to cut a file
of more than two axes). ``<!-- table results/paper/paper.h5 outcome -->`` is the outcome table
of a recorded run. ``python -m jaxsim.analysis.tables`` rewrites every table of README.md and
docs/*.md from the files; ``--check`` only says which are stale (tests/test_docs.py runs it).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

from ..engine import store
from ..model.maps import MAP_FIELDS, quantile
from .summary import fmt_value

MARKER = re.compile(r"<!-- table (?P<args>[^>]*?) -->\n(?P<body>.*?)<!-- end table -->",
                    re.S)


def _cell(metric: str, v: float) -> str:
    if not math.isfinite(v):
        return "never" if v == math.inf else "—"
    if metric.endswith("fraction") or metric in ("stable", "diverged"):
        return f"{v:.2f}"
    return f"{v:.2f} s" if metric.startswith("t_") else f"{v:.3g}"


def map_table(path: Path, metric: str, rows: str | None = None,
              select: dict[str, str] | None = None) -> str:
    """A markdown table of ``metric`` over the (at most two) axes left after ``select``."""
    with store.open_jaxsim(path, "sweep") as f:
        axes = store.axis_values(f)
        data = f[metric][()]
        done = f["done"][()].astype(bool)
    if metric not in MAP_FIELDS:
        data = quantile(data.astype(float), 0.5)
    data = np.where(done, data, np.nan)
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
    return map_table(path, what, opts.get("rows"), select)


def refresh(text: str, root: Path) -> str:
    """``text`` with every table regenerated."""
    return MARKER.sub(lambda m: f"<!-- table {m['args']} -->\n{render(m['args'], root)}\n"
                                f"<!-- end table -->", text)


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
