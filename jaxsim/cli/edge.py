"""``jaxsim edge``: a study's stability edge traced by k-section into a resumable HDF5 file,
locally or on Dask (the options and their behaviour are those of ``jaxsim sweep``; run by
:func:`jaxsim.api.run_edge`, what ``jaxsim.edge`` runs)."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from .. import api
from ..analysis.summary import edge_summary
from ..engine import study
from ..engine.progress import Interrupt
from . import guard, resumable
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
    if intr.requested or not complete:
        signum = intr.signum or signal.SIGINT
        what = f"{out} is complete" if complete else resumable.stopped("edge", args, out, "round")
        guard.say(f"jaxsim edge: {guard.WORD.get(signum, 'interrupted')}: {what}")
        return guard.status(signum)
    if not args.quiet:
        print(edge_summary(out))
        print(f"wrote {out}")
    return 0
