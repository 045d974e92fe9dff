"""``jaxsim edge``: a study's stability edge traced by k-section into a resumable HDF5 file,
locally or on Dask (the options and their behaviour are those of ``jaxsim sweep``)."""

from __future__ import annotations

import contextlib
import math
import os
import shlex
import signal
import sys
from pathlib import Path

from ..analysis.summary import edge_summary
from ..engine import cluster, devices, outputs, store, study
from ..engine.plan import DEFAULT_MAX_TRIALS, block_size
from ..engine.progress import Interrupt
from ..engine.trace import edge_plan, execute
from ..errors import JaxsimError
from . import guard
from .args import parse_sets


def cmd_edge(args) -> int:
    s = study.load(args.study, parse_sets(args.set))
    if s.edge is None:
        raise JaxsimError(f"{args.study}: no [edge] table; `jaxsim edge` needs one with "
                          f"along, lo and hi (see docs/edge.md)")
    out = args.output or Path("results") / f"{s.name}.h5"
    dask = args.dask
    n_devices = (args.devices or 1) if dask else len(devices.local(args.devices))
    first_round = math.prod(len(v) for v in s.base_grid.values()) * s.edge.probes
    per_device = block_size(first_round * s.trials_per_cell, n_devices, args.block)
    ep = edge_plan(s, args.max_trials or DEFAULT_MAX_TRIALS, per_device)
    _check_output(out, args)  # before the lock: a refused output gets no lock file beside it
    with outputs.WriterLock(out):  # one writer per file, for the whole trace
        _check_output(out, args)
        intr = Interrupt()
        engine = cluster.connect(dask, n_devices) if dask else contextlib.nullcontext()
        progress = not args.quiet and sys.stderr.isatty()
        # under the command line the first signal asks the trace to stop after the block in
        # flight and a second stops at once; in-process the Interrupt takes the signals itself
        stops = (guard.soft(intr.request, lambda: _stopped(out, args)) if guard.active()
                 else intr)
        with engine as executor, stops:
            complete = execute(ep, out, args.resume, per_device, n_devices, progress, intr,
                               executor)
    if intr.requested or not complete:
        signum = intr.signum or signal.SIGINT
        what = f"{out} is complete" if complete else _stopped(out, args)
        guard.say(f"jaxsim edge: {guard.WORD.get(signum, 'interrupted')}: {what}")
        return guard.status(signum)
    if not args.quiet:
        print(edge_summary(out))
        print(f"wrote {out}")
    return 0


def _check_output(out: Path, args) -> None:
    outputs.check_name(out)
    exists = os.path.lexists(out)
    if exists and not (args.resume or args.overwrite):
        if not os.path.isfile(out) or os.path.isdir(out):
            outputs.check_output(out, "edge", False)  # a directory or special file
        raise JaxsimError(f"{out}: exists; use --resume to continue it or --overwrite to "
                          f"replace it")
    if args.resume and not exists:
        raise JaxsimError(f"{out}: no such file to resume")
    if args.overwrite:
        outputs.check_output(out, "edge", True)
    if args.resume:
        store.open_jaxsim(out, "edge").close()  # read-only: refused files keep every byte


def resume_command(args, out: Path) -> str:
    """The command that continues this trace, runnable as printed (paths quoted)."""
    prog = (["jaxsim"] if Path(sys.argv[0]).name == "jaxsim"
            else [sys.executable, "-m", "jaxsim"])
    words = prog + ["edge", str(args.study), "-o", str(out)]
    for key, value in args.set:
        words += ["--set", f"{key}={value}"]
    for flag, value in (("--block", args.block), ("--devices", args.devices),
                        ("--dask", args.dask), ("--max-trials", args.max_trials)):
        if value is not None:
            words += [flag, str(value)]
    if args.quiet:
        words.append("--quiet")
    return " ".join(shlex.quote(w) for w in words + ["--resume"])


def _stopped(out: Path, args) -> str:
    return f"{out} holds every finished round; continue with: {resume_command(args, out)}"
