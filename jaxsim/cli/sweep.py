"""``jaxsim sweep``: a study file run into a resumable HDF5 file, locally or on Dask."""

from __future__ import annotations

import contextlib
import os
import shlex
import sys
from pathlib import Path

from ..analysis.summary import sweep_summary
from ..engine import cluster, devices, outputs, store, study, workers
from ..engine.plan import DEFAULT_MAX_TRIALS, block_size, configurations, plan
from ..engine.progress import Interrupt
from ..engine.sweep import execute
from ..errors import JaxsimError
from . import guard
from .args import parse_sets


def cmd_sweep(args) -> int:
    s = study.load(args.study, parse_sets(args.set))
    out = args.output or Path("results") / f"{s.name}.h5"
    dask = args.dask  # --dask: blocks of --devices (default 1) per worker
    if args.workers is not None and (dask or args.devices):
        raise JaxsimError(f"--workers {args.workers} with --{'dask' if dask else 'devices'}: "
                          f"choose one (each worker process has one device)")
    n_workers = 0 if dask or args.devices else _workers(s, args)
    if dask or n_workers:
        n_devices = args.devices or 1
    else:
        n_devices = len(devices.local(args.devices))
    per_device = block_size(s.n_trials, max(n_workers, 1) * n_devices, args.block,
                            "cpu" if dask or n_workers else devices.platform())
    pl = plan(s, args.max_trials or DEFAULT_MAX_TRIALS, per_device)
    _check_output(out, args)  # before the lock: a refused output gets no lock file beside it
    with outputs.WriterLock(out):  # one writer per file, for the whole run
        _check_output(out, args)  # and again as the file is now, under the lock
        intr = Interrupt()
        if dask:
            engine = cluster.connect(dask, n_devices)
        elif n_workers:
            engine = workers.ProcessExecutor(min(n_workers, -(-s.n_trials // per_device)))
        else:
            engine = contextlib.nullcontext()
        progress = not args.quiet and sys.stderr.isatty()
        stops = (guard.soft(intr.request, lambda: _stopped(out, args)) if guard.active()
                 else intr)
        with engine as executor, stops:
            complete = execute(pl, out, args.resume, per_device, n_devices, progress, intr,
                               executor)
        if intr.requested:
            signum = intr.signum or 2
            word = guard.WORD.get(signum, "interrupted")
            what = f"{out} is complete" if complete else _stopped(out, args)
            guard.say(f"jaxsim sweep: {word}: {what}")
            return guard.status(signum)
        if not args.quiet:
            print(sweep_summary(out))
            print(f"wrote {out}")
    return 0


def _check_output(out: Path, args) -> None:
    outputs.check_name(out)
    exists = os.path.lexists(out)
    if exists and not (args.resume or args.overwrite):
        if not os.path.isfile(out) or os.path.isdir(out):
            outputs.check_output(out, "sweep", False)  # a directory or special file
        raise JaxsimError(f"{out}: exists; use --resume to continue it or --overwrite to "
                          f"replace it")
    if args.resume and not exists:
        raise JaxsimError(f"{out}: no such file to resume")
    if args.overwrite:
        outputs.check_output(out, "sweep", True)
    if args.resume:
        store.open_jaxsim(out, "sweep").close()  # read-only: refused files keep every byte


def resume_command(args, out: Path) -> str:
    """The command that continues this sweep, runnable as printed: every option that shapes
    the results (``--set``, ``--max-trials``) or the run, paths quoted for the shell."""
    prog = (["jaxsim"] if Path(sys.argv[0]).name == "jaxsim"
            else [sys.executable, "-m", "jaxsim"])
    words = prog + ["sweep", str(args.study), "-o", str(out)]
    for key, value in args.set:
        words += ["--set", f"{key}={value}"]
    for flag, value in (("--block", args.block), ("--devices", args.devices),
                        ("--workers", args.workers), ("--dask", args.dask),
                        ("--max-trials", args.max_trials)):
        if value is not None:
            words += [flag, str(value)]
    if args.quiet:
        words.append("--quiet")
    return " ".join(shlex.quote(w) for w in words + ["--resume"])


def _stopped(out: Path, args) -> str:
    return (f"{out} holds every finished cell; continue with: "
            f"{resume_command(args, out)}")


def _workers(s: study.Study, args) -> int:
    """Worker processes for this sweep: ``--workers``, or by default one per core for a
    study worth their start (about 2 s: small studies run in this process)."""
    if args.workers is not None:
        return args.workers
    if s.adaptive is not None:  # rounds run on the local devices (engine.sweep.rounds)
        return 0
    steps = max(st.n_steps for st in configurations(s)[2].values())
    return workers.default_workers() if s.n_trials * steps >= workers.MIN_TRIAL_STEPS else 0
