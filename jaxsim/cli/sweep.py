"""``jaxsim sweep``: a study file run into a resumable HDF5 file, locally or on Dask (by
:func:`jaxsim.api.run_sweep`, what ``jaxsim.sweep`` runs)."""

from __future__ import annotations

import sys
from pathlib import Path

from .. import api
from ..analysis.summary import sweep_data, sweep_text
from ..engine import study
from ..engine.progress import Interrupt
from ..errors import JaxsimError
from . import guard, jsonout, resumable
from .args import parse_sets


def cmd_sweep(args) -> int:
    s = study.load(args.study, parse_sets(args.set), origin="--set")
    out = args.output or Path("results") / f"{s.name}.h5"
    if args.workers is not None and (args.dask or args.devices):
        raise JaxsimError(f"--workers {args.workers} with --{'dask' if args.dask else 'devices'}: "
                          f"choose one (each worker process has one device)")
    intr = Interrupt()
    progress = not args.quiet and sys.stderr.isatty()
    complete = api.run_sweep(
        s, out, resume=args.resume, overwrite=args.overwrite, block=args.block,
        devices=args.devices, workers=args.workers, dask=args.dask,  # --dask: blocks of
        max_trials=args.max_trials, progress=progress, interrupt=intr,  # --devices (1) each
        stops=lambda: resumable.stops("sweep", args, out, intr, progress, "cell"),
        on_start=lambda: resumable.starting(out, args),
        # started by cli.prestart as the command began, where it ran through main()
        started=getattr(args, "started_workers", None),
        check=lambda: resumable.check_output(out, args, "sweep"), words=resumable.WORDS)
    if intr.requested and not complete:
        return resumable.stop_here("sweep", args, out, intr, "cell")
    if intr.requested and not args.quiet:  # the work was done: say so, then as usual
        guard.say(f"jaxsim sweep: the last block ended before the stop; {out} is complete")
    if args.json:
        jsonout.emit("sweep", sweep_data(out))
    elif not args.quiet:
        print(sweep_text(sweep_data(out)))
    if not args.quiet:
        (guard.say if args.json else print)(f"wrote {out}")
    return 0
