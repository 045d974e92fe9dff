"""``jaxsim sweep``: a study file run into a resumable HDF5 file, locally or on Dask."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from ..analysis.summary import sweep_data, sweep_text
from ..engine import cluster, devices, outputs, study
from ..engine.plan import DEFAULT_MAX_TRIALS, block_size, plan
from ..engine.progress import Interrupt
from ..engine.sweep import execute
from ..errors import JaxsimError
from . import guard, jsonout, prestart, resumable
from .args import parse_sets


def cmd_sweep(args) -> int:
    s = study.load(args.study, parse_sets(args.set), origin="--set")
    out = args.output or Path("results") / f"{s.name}.h5"
    dask = args.dask  # --dask: blocks of --devices (default 1) per worker
    if args.workers is not None and (dask or args.devices):
        raise JaxsimError(f"--workers {args.workers} with --{'dask' if dask else 'devices'}: "
                          f"choose one (each worker process has one device)")
    n_workers = prestart.n_workers(s, args)
    if dask or n_workers:
        n_devices = args.devices or 1
    else:
        n_devices = len(devices.local(args.devices))
    per_device = block_size(s.n_trials, max(n_workers, 1) * n_devices, args.block,
                            "cpu" if dask or n_workers else devices.platform())
    pl = plan(s, args.max_trials or DEFAULT_MAX_TRIALS, per_device)
    resumable.check_output(out, args, "sweep")  # before the lock: a refused output gets no lock file beside it
    with outputs.WriterLock(out):  # one writer per file, for the whole run
        resumable.check_output(out, args, "sweep")  # and again as the file is now, under the lock
        intr = Interrupt()
        if dask:
            engine = cluster.connect(dask, n_devices)
        elif n_workers:
            # started by cli.prestart as the command began, where it ran through main()
            engine = (getattr(args, "started_workers", None)
                      or prestart.executor(s, n_workers, args.block))
        else:
            engine = contextlib.nullcontext()
        progress = not args.quiet and sys.stderr.isatty()
        stops = resumable.stops("sweep", args, out, intr, progress, "cell")
        with engine as executor, stops:
            complete = execute(pl, out, args.resume, per_device, n_devices, progress, intr,
                               executor, on_start=lambda: resumable.starting(out, args))
        if intr.requested and not complete:
            signum = intr.signum or 2
            word = guard.WORD.get(signum, "interrupted")
            guard.say(f"jaxsim sweep: {word}: {resumable.stopped('sweep', args, out, 'cell')}")
            return guard.status(signum)
        if intr.requested and not args.quiet:  # the work was done: say so, then as usual
            guard.say(f"jaxsim sweep: the last block ended before the stop; {out} is complete")
        if args.json:
            jsonout.emit("sweep", sweep_data(out))
        elif not args.quiet:
            print(sweep_text(sweep_data(out)))
        if not args.quiet:
            (guard.say if args.json else print)(f"wrote {out}")
    return 0


