"""``jaxsim simulate`` and ``jaxsim reproduce``: one recorded trial, and the paper's scenario."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from .. import api
from ..analysis import paper, summary
from ..engine import falsify, outputs, record, store, study
from ..errors import JaxsimError
from ..model import params, registry
from . import guard, jsonout
from .args import parse_sets


def cmd_simulate(args) -> int:
    if args.case is not None:
        return _simulate_case(args)
    registry.import_modules(args.components, "--components")  # before any parameter
    given: dict[str, Any] = {}
    if args.study is not None:
        s = study.load(args.study)
        given = {**s.params, "seed": s.seed}
        if s.grid:
            print(f"note: simulate runs [params] of {args.study} only; its [grid] is ignored",
                  file=sys.stderr)
    sets = parse_sets(args.set)
    where = "--set" if args.study is None else (
        f"{args.study}: [params]" + (" with --set" if sets else ""))
    # the trial's computation is jaxsim.simulate's; a --set value is refused as --set's
    resolved, every = api.simulation(given, sets, args.every, origin="--set", where=where,
                                     every_word="--every ")
    outputs.check_output(args.output, "run", args.overwrite)
    with outputs.WriterLock(args.output):
        outputs.check_output(args.output, "run", args.overwrite)  # as it is now, locked
        outcome, series = api.record(resolved, every)
        store.write_run(args.output, series, resolved, outcome, every)
    report(args, summary.run_data(args.output, every, outcome))
    return 0


def report(args, data: dict) -> None:
    """The run's metrics on stdout, as text or (``--json``) as the one JSON document."""
    if args.json:
        jsonout.emit("simulate", data)
        guard.say(f"wrote {data['output']}")
        return
    print(summary.run_text(data))
    print(f"wrote {data['output']}")


def _simulate_case(args) -> int:
    """Replay a falsify case: its metrics from the search's own program (so the objective is
    the stored one exactly), its time series from the recorder."""
    if args.study is not None or args.set:
        raise JaxsimError(f"--case {args.case}: replays a stored case as it was searched; "
                          f"give no STUDY file and no --set with it")
    text, k = args.case, None
    head, sep, tail = text.rpartition(":")
    if sep and tail.isdigit():
        text, k = head, int(tail)
    elif sep and tail and not Path(text).exists():
        raise JaxsimError(f"--case {args.case}: K={tail!r} must be a case number (0, 1, …)")
    with store.open_jaxsim(Path(text), "falsify") as f:
        pb, k, x, stored = falsify.case(f, k)
    resolved, table = falsify.resolved_case(pb, x)
    outcome = falsify.outcome_of(pb, x)
    metric = pb.search.maximize
    every = args.every or max(1, round(0.01 / resolved["dt"]))
    _, series = record.simulate(resolved, every, table, pb.static)
    extra = {"case_file": text, "case": k, "case_objective": stored, "maximize": metric,
             "case_noise": "random" if table is None else "adversarial"}
    outputs.check_output(args.output, "run", args.overwrite)
    with outputs.WriterLock(args.output):
        outputs.check_output(args.output, "run", args.overwrite)
        store.write_run(args.output, series, {**resolved, **extra}, outcome, every)
    report(args, summary.run_data(args.output, every, outcome, {
        "file": text, "case": k, "maximize": metric, "objective": stored}))
    return 0


def cmd_reproduce(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    resolved = params.resolve(parse_sets(args.set))
    every = max(1, round(0.002 / resolved["dt"]))  # 2 ms: fine enough for the 1 s zoom
    out_dir = Path(args.output)
    if out_dir.exists() and not out_dir.is_dir():
        raise JaxsimError(f"{out_dir}: is not a directory; -o names the directory of "
                          f"paper.h5 and the figures")
    data = out_dir / "paper.h5"
    figures = {out_dir / f"{name}.png": draw for name, draw in paper.FIGURES.items()}
    for path, kind in [(data, "run")] + [(p, "png") for p in figures]:
        outputs.check_output(path, kind, args.overwrite)  # all refused before any work
    with outputs.WriterLock(data):
        outcome, series = record.simulate(resolved, every)
        store.write_run(data, series, resolved, outcome, every)
        written = [data]
        for path, draw in figures.items():
            fig = draw(series, resolved)
            try:
                outputs.atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
            finally:
                plt.close(fig)
            written.append(path)
    print(paper.report(outcome, resolved))
    for p in written:
        print(f"wrote {p}")
    return 0
