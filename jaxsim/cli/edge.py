"""``jaxsim edge``: a study's stability edge traced by k-section into a resumable HDF5 file,
locally or on Dask (the options and their behaviour are those of ``jaxsim sweep``; run by
:func:`jaxsim.api.run_edge`, what ``jaxsim.edge`` runs)."""

from __future__ import annotations

import sys
from pathlib import Path

from .. import api
from ..analysis.summary import edge_data, edge_summary
from ..engine import store, study
from ..engine.progress import Interrupt
from . import guard, jsonout, resumable
from .args import parse_sets


def cmd_edge(args) -> int:
    s = study.load(args.study, parse_sets(args.set), origin="--set")
    out = args.output or Path("results") / f"{s.name}.h5"
    intr = Interrupt()
    progress = not args.quiet and sys.stderr.isatty()
    complete = api.run_edge(
        s, out, resume=args.resume, overwrite=args.overwrite, block=args.block,
        devices=args.devices, dask=args.dask, max_trials=args.max_trials, progress=progress,
        interrupt=intr,
        stops=lambda: resumable.stops("edge", args, out, intr, progress, "round"),
        on_start=lambda: resumable.starting(out, args),
        check=lambda: resumable.check_output(out, args, "edge"), words=resumable.WORDS)
    if not complete:
        return resumable.stop_here("edge", args, out, intr, "round")
    if intr.requested and not args.quiet:  # the work was done: say so, then as usual
        guard.say(f"jaxsim edge: the last round ended before the stop; {out} is complete")
    if args.json:
        with store.open_jaxsim(out, "edge") as f:
            jsonout.emit("edge", {"output": str(out), **edge_data(f)})
    elif not args.quiet:
        print(edge_summary(out))
    if not args.quiet:
        (guard.say if args.json else print)(f"wrote {out}")
    return 0
