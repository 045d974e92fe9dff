"""``jaxsim simulate`` and ``jaxsim reproduce``: one recorded trial, and the paper's scenario."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ..analysis import paper, summary
from ..engine import record, store, study
from ..model import params
from .args import parse_sets


def cmd_simulate(args) -> int:
    given: dict[str, Any] = {}
    if args.study is not None:
        s = study.load(args.study)
        given = {**s.params, "seed": s.seed}
        if s.grid:
            print(f"note: simulate runs [params] of {args.study} only; its [grid] is ignored",
                  file=sys.stderr)
    given.update(parse_sets(args.set))
    resolved = params.resolve(given)
    every = args.every or max(1, round(0.01 / resolved["dt"]))
    outcome, series = record.simulate(resolved, every)
    store.write_run(args.output, series, resolved, outcome, every)
    print(summary.outcome_table(outcome))
    print(f"wrote {args.output}")
    return 0


def cmd_reproduce(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    resolved = params.resolve(parse_sets(args.set))
    every = max(1, round(0.002 / resolved["dt"]))  # 2 ms: fine enough for the 1 s zoom
    outcome, series = record.simulate(resolved, every)
    out_dir = Path(args.output)
    store.write_run(out_dir / "paper.h5", series, resolved, outcome, every)
    written = [out_dir / "paper.h5"]
    for name, draw in paper.FIGURES.items():
        fig = draw(series, resolved)
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    print(paper.report(outcome, resolved))
    for p in written:
        print(f"wrote {p}")
    return 0
