"""``jaxsim edge``: a study's stability edge traced by k-section into a resumable HDF5 file,
locally or on Dask (the options and their behaviour are those of ``jaxsim sweep``)."""

from __future__ import annotations

import contextlib
import math
import signal
import sys
from pathlib import Path

from ..analysis.summary import edge_data, edge_summary
from ..engine import cluster, devices, outputs, store, study
from ..engine.plan import DEFAULT_MAX_TRIALS, block_size
from ..engine.progress import Interrupt
from ..engine.trace import edge_plan, execute
from ..errors import JaxsimError
from . import guard, jsonout, resumable
from .args import parse_sets


def cmd_edge(args) -> int:
    s = study.load(args.study, parse_sets(args.set), origin="--set")
    if s.edge is None:
        raise JaxsimError(f"{args.study}: no [edge] table; `jaxsim edge` needs one with "
                          f"along, lo and hi (see docs/edge.md)")
    out = args.output or Path("results") / f"{s.name}.h5"
    dask = args.dask
    n_devices = (args.devices or 1) if dask else len(devices.local(args.devices))
    first_round = math.prod(len(v) for v in s.base_grid.values()) * s.edge.probes
    per_device = block_size(first_round * s.trials_per_cell, n_devices, args.block)
    ep = edge_plan(s, args.max_trials or DEFAULT_MAX_TRIALS, per_device)
    resumable.check_output(out, args, "edge")  # before the lock: a refused output gets no lock file beside it
    with outputs.WriterLock(out):  # one writer per file, for the whole trace
        resumable.check_output(out, args, "edge")
        intr = Interrupt()
        engine = cluster.connect(dask, n_devices) if dask else contextlib.nullcontext()
        progress = not args.quiet and sys.stderr.isatty()
        stops = resumable.stops("edge", args, out, intr, progress, "round")
        with engine as executor, stops:
            complete = execute(ep, out, args.resume, per_device, n_devices, progress, intr,
                               executor, on_start=lambda: resumable.starting(out, args))
    if not complete:
        signum = intr.signum or signal.SIGINT
        guard.say(f"jaxsim edge: {guard.WORD.get(signum, 'interrupted')}: "
                  f"{resumable.stopped('edge', args, out, 'round')}")
        return guard.status(signum)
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


