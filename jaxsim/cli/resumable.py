"""What the commands that write a resumable file share (``sweep``, ``edge``): the output
checks before any work, and the command that continues an interrupted run."""

from __future__ import annotations

import shlex
import signal
import sys
from pathlib import Path

from .. import api
from . import guard

# options that shape a run, in the order the resume command repeats them
RUN_OPTIONS = ("block", "devices", "workers", "dask", "max_trials")
# how messages of the Python API's run_* functions name their options on the command line
WORDS = {"resume": "--resume", "overwrite": "--overwrite", "out": "-o",
         "devices": "--devices "}


def check_output(out: Path, args, kind: str) -> None:
    """Refuse, before any work, an output that may not be written: an existing file without
    ``--resume``/``--overwrite``, ``--resume`` of nothing, ``--overwrite`` of another kind, a
    file ``--resume`` would refuse (checked read-only: a refused file keeps every byte)."""
    api.check_output(out, args.resume, args.overwrite, kind, WORDS)


def starting(out: Path, args) -> None:
    """The line that starts a run on stderr, unless ``--quiet``: the file it writes, once it
    is laid out or checked (so that a refusal stays one line), before the first block; shown
    whether or not stderr is a terminal, so that a log names it."""
    if not args.quiet:
        sys.stderr.write(f"{'resuming' if args.resume else 'writing'} {out}\n")
        sys.stderr.flush()


def resume_command(command: str, args, out: Path) -> str:
    """The command that continues this run, runnable as printed: every option that shapes
    the results (``--set``, ``--max-trials``) or the run, paths quoted for the shell."""
    prog = (["jaxsim"] if Path(sys.argv[0]).name == "jaxsim"
            else [sys.executable, "-m", "jaxsim"])
    words = prog + [command, str(args.study), "-o", str(out)]
    for key, value in args.set:
        words += ["--set", f"{key}={value}"]
    for name in RUN_OPTIONS:
        value = getattr(args, name, None)
        if value is not None:
            words += ["--" + name.replace("_", "-"), str(value)]
    if args.quiet:
        words.append("--quiet")
    return " ".join(shlex.quote(w) for w in words + ["--resume"])


def stop_here(command: str, args, out: Path, intr, unit: str) -> int:
    """End an interrupted run: its one line (what the file holds, how to continue) and the
    status of the signal that stopped it."""
    signum = intr.signum or signal.SIGINT
    guard.last_word(f"jaxsim {command}: {guard.WORD.get(signum, 'interrupted')}: "
                    f"{stopped(command, args, out, unit)}")
    return guard.status(signum)


def stopped(command: str, args, out: Path, unit: str) -> str:
    """What an interrupted run says: what the file holds and how to continue it."""
    return (f"{out} holds every finished {unit}; continue with: "
            f"{resume_command(command, args, out)}")


def stops(command: str, args, out: Path, intr, progress: bool, holds: str,
          unit: str = "block"):
    """How a resumable run hears signals. Under the command line the first signal asks it to
    stop after the ``unit`` in flight (said at once, unless ``--quiet``) and a second stops
    at once, saying what the file ``holds`` and how to resume; in-process the Interrupt
    ``intr`` takes the signals itself."""
    if not guard.active():
        return intr
    ack = None if args.quiet else guard.acknowledgement(command, progress, unit)
    return guard.soft(intr.request, lambda: stopped(command, args, out, holds), ack)
