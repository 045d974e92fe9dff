"""``jaxsim falsify``: the worst case of a metric within bounds, by a search, to HDF5 (by
:func:`jaxsim.api.run_falsify`, what ``jaxsim.falsify`` runs)."""

from __future__ import annotations

import sys
from pathlib import Path

from .. import api
from ..analysis.summary import falsify_data
from ..engine import falsify, store
from ..engine.progress import Interrupt
from . import guard, jsonout, resumable
from .args import parse_sets


def cmd_falsify(args) -> int:
    overrides = parse_sets(args.set)
    pb = falsify.load(args.study, overrides, origin="--set")
    out = args.output or Path("results") / f"{pb.study.name}.h5"
    progress = not args.quiet and sys.stderr.isatty()
    intr = Interrupt()
    complete = api.run_falsify(
        pb, out, overrides, resume=args.resume, overwrite=args.overwrite, progress=progress,
        interrupt=intr,
        stops=lambda: resumable.stops("falsify", args, out, intr, progress, "generation",
                                      "generation"),
        check=lambda: resumable.check_output(out, args, "falsify"), words=resumable.WORDS,
        on_start=lambda: resumable.starting(out, args))  # "writing …", as sweep and edge say
    if not complete:
        return resumable.stop_here("falsify", args, out, intr, "generation")
    if args.json:
        with store.open_jaxsim(out, "falsify") as f:
            jsonout.emit("falsify", {"output": str(out), **falsify_data(f)})
    elif not args.quiet:
        with store.open_jaxsim(out, "falsify") as f:
            report = _report(f, pb)
        print(report)
    if not args.quiet:
        (guard.say if args.json else print)(f"wrote {out}")
    return 0


def _report(f, pb) -> str:
    s = pb.search
    lines = [f"maximize {s.maximize} by {s.optimizer}: {int(f.attrs['trials_used_total'])} "
             f"trials in {s.restarts} restart(s)"]
    for r in range(s.restarts):
        params = ", ".join(f"{k} = {v:.6g}" for k, v in zip(pb.param_names,
                                                              f["best_params"][r]))
        lines.append(f"  restart {r}: best {float(f['best_objective'][r]):.6g}"
                     + (f" ({params})" if params else ""))
    r = int(f.attrs["overall_restart"])
    lines.append(f"overall best {float(f['overall_objective'][()]):.6g} (case {r})")
    if s.threshold is not None:
        n = int(f["falsified"][()].sum())
        lines.append(f"requirement {s.maximize} ≤ {s.threshold:g}: "
                     + (f"falsified in {n} of {s.restarts} restart(s)" if n
                        else "not falsified"))
    return "\n".join(lines)
