"""The command line: ``jaxsim simulate | reproduce | sweep | edge | falsify | converge | info |
plot | bench | params``.

Every error path prints one line on stderr and exits with a documented status (see
``docs/failures.md``): 2 bad input, 1 the system refused a write, 3 a worker process died
and could not be replaced, 129 SIGHUP, 130 SIGINT, 143 SIGTERM, 141 stdout closed by its
reader. :func:`run` is the program (``jaxsim``, ``python -m jaxsim``):
it installs the signal handling of :mod:`guard` before anything heavy is imported and ends
the process itself; :func:`main` is the same commands in-process, for library code and tests.
The commands' modules are imported only after the XLA CPU devices are configured, because
JAX reads that configuration once, when it starts.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import Sequence

from ..engine import outputs
from ..engine.devices import configure_cpu_devices
from ..errors import JaxsimError, ResourceFailure, WorkerFailure
from ..version import __version__
from . import guard
from .args import (EXIT_BAD_INPUT, EXIT_BROKEN_PIPE, EXIT_FAILED, EXIT_INTERRUPTED,
                   EXIT_TERMINATED, EXIT_WORKER, key_value, nonnegative_int, parse_sets,
                   positive_int)

__all__ = ["EXIT_BAD_INPUT", "EXIT_BROKEN_PIPE", "EXIT_FAILED", "EXIT_INTERRUPTED",
           "EXIT_TERMINATED", "EXIT_WORKER", "build_parser", "main", "parse_sets", "run"]

# command → (module, function): each command's code lives in its own module
COMMANDS = {"simulate": ("run", "cmd_simulate"), "reproduce": ("run", "cmd_reproduce"),
            "sweep": ("sweep", "cmd_sweep"), "edge": ("edge", "cmd_edge"),
            "falsify": ("falsify", "cmd_falsify"),
            "converge": ("converge", "cmd_converge"),
            "info": ("files", "cmd_info"), "plot": ("files", "cmd_plot"),
            "bench": ("bench", "cmd_bench"), "params": ("files", "cmd_params")}


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (``jaxsim sweep: error: ...``), status 2."""

    def error(self, message: str):
        guard.say(f"{self.prog}: error: {message} ({self.prog} --help lists the "
                  f"{'commands' if self.prog == 'jaxsim' else 'options'})")
        raise SystemExit(EXIT_BAD_INPUT)

    def parse_args(self, args=None, namespace=None):
        """An unknown option is refused by the command it was given to (``jaxsim sweep:
        error: unrecognized arguments: --bogus``), not by ``jaxsim``."""
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            commands = getattr(self, "commands", {})
            parser = commands.get(getattr(ns, "command", None), self)
            parser.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns


DESCRIPTION = ("jaxsim: Monte-Carlo robustness analysis of a unicycle robot's output-feedback "
               "controller under a delayed measurement: where the closed loop stays stable "
               "and how fast it converges. `jaxsim COMMAND --help` gives a command's options; "
               "every failure is one line on stderr with a documented exit status "
               "(docs/failures.md).")

# commands that start JAX (their start-up failures become one line before any work)
USES_JAX = {"simulate", "reproduce", "sweep", "edge", "bench"}


def components_option(then: str) -> dict:
    """``--components MODULE`` (simulate, params): modules to import before the parameters."""
    return dict(action="append", default=[], metavar="MODULE",
                help="import this installed module (a dotted name, as a study's "
                f"`components`) first, so that the parameters of what it registers are {then}; "
                "repeatable. Importing a module runs its code")


def build_parser() -> argparse.ArgumentParser:
    # here, not at the top: importing the command line stays cheap (no NumPy) until
    # run() has taken the signals (tests/test_package.py)
    from ..model.maps import INTERVAL_FIELDS, MAP_FIELDS
    from ..model.outcomes import OUTCOME_FIELDS
    from ..model.params import SPECS

    ap = _Parser(prog="jaxsim", description=DESCRIPTION)
    ap.add_argument("-V", "--version", action="version", version=f"jaxsim {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    setter = dict(action="append", type=key_value, default=[], metavar="KEY=VALUE",
                  help="set a parameter (any name of the parameter table; `L` sets L1, L2, L3)")

    s = sub.add_parser("simulate", help="run one trial and record its time series")
    s.add_argument("study", nargs="?", type=Path, help="study file whose [params] to use")
    s.add_argument("--set", **setter)
    s.add_argument("-o", "--output", type=Path, default=Path("results/simulate.h5"),
                   help="output file (default: results/simulate.h5)")
    s.add_argument("--every", type=positive_int, default=None,
                   help="record every N steps (default: every 10 ms)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing run file")
    s.add_argument("--case", metavar="FILE.h5[:K]", default=None,
                   help="replay case K (a restart; default the overall best) of a falsify file")
    s.add_argument("--json", action="store_true", help="the metrics as one JSON document on "
                   "stdout (docs/json.md)")
    s.add_argument("--components", **components_option("known to --set"))

    r = sub.add_parser("reproduce", help="the paper's scenario: data, figures, outcomes")
    r.add_argument("-o", "--output", type=Path, default=Path("results/paper"),
                   help="output directory (default: results/paper)")
    r.add_argument("--set", **setter)
    r.add_argument("--overwrite", action="store_true",
                   help="replace the existing paper.h5 and figures")

    w = sub.add_parser("sweep", help="run a study: many trials across a grid, maps to HDF5")
    w.add_argument("study", type=Path, help="study file (TOML)")
    w.add_argument("-o", "--output", type=Path, default=None,
                   help="output file (default: results/<name>.h5)")
    w.add_argument("--set", **setter)
    g = w.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue an interrupted file")
    g.add_argument("--overwrite", action="store_true", help="replace an existing file")
    w.add_argument("--block", type=positive_int, default=None,
                   help="trials per device per block (rounded up to a multiple of 16)")
    w.add_argument("--devices", type=positive_int, default=None,
                   help="run in this process over N local devices (default: all, or worker "
                   "processes for a large study, see --workers)")
    w.add_argument("--workers", type=nonnegative_int, default=None,
                   help="N worker processes, each pinned to a core with one device (default: "
                   "one per core for a study of more than 5e7 trial-steps; 0: in this process)")
    w.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    w.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run the blocks on a Dask cluster: a scheduler address "
                   "(tcp://host:8786), or local:N for N local worker processes")
    w.add_argument("--max-trials", type=positive_int, default=None,
                   help="refuse studies with more trials than this (default 1e8)")
    w.add_argument("--json", action="store_true", help="the summary as one JSON document on "
                   "stdout (docs/json.md); progress and messages stay on stderr")

    e = sub.add_parser("edge", help="trace a study's stability edge by k-section (its [edge] "
                       "table) into HDF5")
    e.add_argument("study", type=Path, help="study file (TOML) with an [edge] table "
                   "(along, lo, hi; docs/edge.md)")
    e.add_argument("-o", "--output", type=Path, default=None,
                   help="output file (default: results/<name>.h5)")
    e.add_argument("--set", **setter)
    g = e.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue an interrupted file")
    g.add_argument("--overwrite", action="store_true", help="replace an existing file")
    e.add_argument("--block", type=positive_int, default=None,
                   help="trials per device per block (rounded up to a multiple of 16)")
    e.add_argument("--devices", type=positive_int, default=None,
                   help="number of local devices to use (default: all)")
    e.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    e.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run the blocks on a Dask cluster: a scheduler address "
                   "(tcp://host:8786), or local:N for N local worker processes")
    e.add_argument("--max-trials", type=positive_int, default=None,
                   help="refuse edges that may need more trials than this (default 1e8)")
    e.add_argument("--json", action="store_true", help="the traced edge as one JSON document "
                   "on stdout (docs/json.md); progress and messages stay on stderr")
    fz = sub.add_parser("falsify", help="search the worst case of a metric within bounds")
    fz.add_argument("study", type=Path, help="study file with a [search] table")
    fz.add_argument("-o", "--output", type=Path, default=None,
                    help="output file (default: results/<name>.h5)")
    fz.add_argument("--set", **setter)
    g = fz.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue an interrupted search")
    g.add_argument("--overwrite", action="store_true", help="replace an existing file")
    fz.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    fz.add_argument("--json", action="store_true", help="the best cases as one JSON document "
                    "on stdout (docs/json.md); progress and messages stay on stderr")

    c = sub.add_parser("converge", help="is a study's dt fine enough? some cells rerun at "
                       "dt/2 and dt/4, outcomes compared")
    c.add_argument("study", type=Path, help="study file (TOML)")
    c.add_argument("--cells", type=positive_int, default=8,  # engine.converge.DEFAULT_CELLS
                   help="how many random cells (drawn from the study's seed) to rerun "
                   "(default 8)")
    c.add_argument("-o", "--output", type=Path, default=None, metavar="OUT.json",
                   help="also write the report as JSON")
    c.add_argument("--overwrite", action="store_true", help="replace an existing report")
    c.add_argument("--set", **setter)
    c.add_argument("--devices", type=positive_int, default=None,
                   help="number of local devices to use (default: all)")
    c.add_argument("--quiet", action="store_true", help="no progress line")
    c.add_argument("--json", action="store_true", help="the report as one JSON document on "
                   "stdout (docs/json.md); the progress line and `wrote` go to stderr")

    i = sub.add_parser("info", help="describe a result file")
    i.add_argument("file", type=Path, help="a jaxsim result file (.h5)")
    i.add_argument("--json", action="store_true", help="the description as one JSON document "
                   "(docs/json.md)")

    p = sub.add_parser("plot", help="stability and convergence-time maps of a sweep, the "
                       "traced edge of an edge file, or the time series of a run file")
    p.add_argument("file", type=Path, help="a jaxsim sweep, edge or run file (.h5)")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="figure file (default: beside the input, FILE.png or FILE_METRIC.png)")
    p.add_argument("--metric", default="stable_fraction",
                   help="what to draw: a map (" + ", ".join(MAP_FIELDS) + ", or one a metric "
                   "registered from outside wrote to the file), an end of its "
                   "confidence interval (" + ", ".join(INTERVAL_FIELDS) + "), n_trials (adaptive "
                   "studies), or a per-trial outcome, drawn as its median over trials ("
                   + ", ".join(OUTCOME_FIELDS) + "); default stable_fraction")
    p.add_argument("--select", action="append", type=key_value, default=[], metavar="AXIS=VALUE",
                   help="fix an axis at one of its values (repeatable), to draw the others")
    p.add_argument("--overwrite", action="store_true", help="replace an existing figure")
    p.add_argument("--over", type=Path, default=None, metavar="MAP.h5",
                   help="with an edge file: draw the edge over this sweep's map (--metric), "
                   "whose axes are the edge's base axes and, for one base axis, its along")

    b = sub.add_parser("bench", help="throughput against NumPy and Numba baselines")
    b.add_argument("--trials", type=positive_int, default=4096, help="trials (default 4096)")
    b.add_argument("--duration", type=float, default=10.0,
                   help="simulated seconds per trial (default 10)")
    b.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                   help="floating-point type (default float32)")
    b.add_argument("--noise", choices=("on", "off"), default="on",
                   help="measurement noise on or off (default on)")
    b.add_argument("--repeats", type=positive_int, default=3,
                   help="interleaved repeats; medians are reported (default 3)")
    b.add_argument("--axis", choices=("none", "tau", "G"), default="none",
                   help="what the trials differ in besides their noise: nothing, their "
                        "delay τ or their gain G (16 values, as the cells of a sweep)")
    b.add_argument("--trajectory", choices=SPECS["trajectory"].choices, default="bezier",
                   help="the reference path (default bezier)")
    b.add_argument("--rows", default=None, metavar="IMPL,...",
                   help="only these rows, by name (jaxsim-workers, numba-tuned-hash, …: "
                        "docs/performance.md); default every row this machine can run")
    b.add_argument("--json", action="store_true", help="the measurements as one JSON document "
                   "on stdout (docs/json.md); the header and notes go to stderr")

    m = sub.add_parser("params", help="every parameter: unit, default, allowed range, meaning")
    m.add_argument("--markdown", action="store_true",
                   help="the table of docs/parameters.md instead of plain text")
    m.add_argument("--components", **components_option("listed too"))
    ap.commands = dict(sub.choices)  # for an unknown option's message (parse_args)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command in this process; returns its exit status."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, --version, or a usage error (already one line)
        return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
    guard.name(args.command)
    started = None
    try:
        configure_cpu_devices()  # one XLA CPU device per core, before JAX starts
        if args.command == "sweep":  # its workers start before anything else
            from .prestart import start as start_workers

            started = args.started_workers = start_workers(args)
        # a sweep on worker processes computes nothing here: this process only plans, feeds
        # the workers and writes the file, all NumPy and HDF5, so it never imports JAX
        if args.command in USES_JAX and started is None:
            from ..engine.devices import compilation_cache, start

            start()
            compilation_cache()
        module, name = COMMANDS[args.command]
        command = getattr(importlib.import_module(f".{module}" if not module.startswith(".")
                                                  else module, __name__), name)
        return int(command(args) or 0)
    except ResourceFailure as e:
        guard.say(f"jaxsim {args.command}: error: {e}")
        return EXIT_FAILED
    except WorkerFailure as e:
        guard.say(f"jaxsim {args.command}: error: {e}")
        return EXIT_WORKER
    except JaxsimError as e:
        guard.say(f"jaxsim {args.command}: error: {e}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        guard.say(f"jaxsim {args.command}: interrupted")
        return EXIT_INTERRUPTED
    finally:
        if started is not None:  # unused (an error before the sweep), or already closed
            started.abandon()


def run() -> None:
    """The program: ``jaxsim ARGS`` / ``python -m jaxsim ARGS``. Never returns.

    Output into a closed pipe ends quietly (status 141); anything unforeseen still ends in
    one line (status 1; ``JAXSIM_DEBUG=1`` shows the traceback instead)."""
    guard.install(next((a for a in sys.argv[1:2] if a in COMMANDS), "jaxsim"))
    guard.on_exit(outputs.release_all)  # a signal's stop removes temporaries, frees locks
    try:
        code = main()
    except BrokenPipeError:
        guard.quiet_stdout()
        code = EXIT_BROKEN_PIPE
    except Exception as e:
        if os.environ.get("JAXSIM_DEBUG"):
            raise
        guard.say(f"jaxsim: error: unexpected {type(e).__name__}: {e} (JAXSIM_DEBUG=1 shows "
                  f"where; please report it)".replace("\n", " "))
        code = EXIT_FAILED
    guard.finish(code)
