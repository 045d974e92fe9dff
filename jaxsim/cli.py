"""The command line: ``jaxsim simulate | reproduce | sweep | info | plot | bench``.

Bad input exits with status 2 and one line on stderr; nothing else here raises to the user.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from .errors import JaxsimError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def _kv(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--set {text!r}: expected KEY=VALUE")
    key, value = text.split("=", 1)
    return key.strip(), value


def parse_sets(pairs: Sequence[tuple[str, str]]) -> dict[str, Any]:
    from . import params

    out: dict[str, Any] = {}
    for key, text in pairs:
        out[key] = params.parse_value(key, text, where="--set")
    return out


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="jaxsim", description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="version", version=_version())
    sub = ap.add_subparsers(dest="command", required=True)
    setter = dict(action="append", type=_kv, default=[], metavar="KEY=VALUE",
                  help="set a parameter (SPEC §10 names; `L` sets L1, L2, L3)")

    s = sub.add_parser("simulate", help="run one trial and record its time series")
    s.add_argument("study", nargs="?", type=Path, help="study file whose [params] to use")
    s.add_argument("--set", **setter)
    s.add_argument("-o", "--output", type=Path, default=Path("results/simulate.h5"))
    s.add_argument("--every", type=_positive_int, default=None,
                   help="record every N steps (default: every 10 ms)")

    r = sub.add_parser("reproduce", help="the paper's scenario: data, figures, outcomes")
    r.add_argument("-o", "--output", type=Path, default=Path("results/paper"))
    r.add_argument("--set", **setter)

    w = sub.add_parser("sweep", help="run a study: many trials across a grid, maps to HDF5")
    w.add_argument("study", type=Path)
    w.add_argument("-o", "--output", type=Path, default=None,
                   help="output file (default: results/<name>.h5)")
    w.add_argument("--set", **setter)
    g = w.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue an interrupted file")
    g.add_argument("--overwrite", action="store_true", help="replace an existing file")
    w.add_argument("--block", type=_positive_int, default=None,
                   help="trials per device per block (rounded up to a multiple of 16)")
    w.add_argument("--devices", type=_positive_int, default=None,
                   help="number of local devices to use (default: all)")
    w.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    w.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run the blocks on a Dask cluster: a scheduler address "
                   "(tcp://host:8786), or local:N for N local worker processes")
    w.add_argument("--max-trials", type=_positive_int, default=None,
                   help="refuse studies with more trials than this (default 1e8)")

    i = sub.add_parser("info", help="describe a result file")
    i.add_argument("file", type=Path)

    p = sub.add_parser("plot", help="stability and convergence-time maps of a sweep")
    p.add_argument("file", type=Path)
    p.add_argument("-o", "--output", type=Path, default=None)
    p.add_argument("--metric", default="stable_fraction")
    p.add_argument("--select", action="append", type=_kv, default=[], metavar="AXIS=VALUE")

    b = sub.add_parser("bench", help="throughput against NumPy and Numba baselines")
    b.add_argument("--trials", type=_positive_int, default=4096)
    b.add_argument("--duration", type=float, default=10.0)
    b.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    b.add_argument("--noise", choices=("on", "off"), default="on")
    b.add_argument("--repeats", type=_positive_int, default=3)
    return ap


def _version() -> str:
    from . import __version__

    return f"jaxsim {__version__}"


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(COMMANDS[args.command](args) or 0)
    except JaxsimError as e:
        print(f"jaxsim {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"jaxsim {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def cmd_simulate(args) -> int:
    from . import params, simulate, store, study, summary

    given: dict[str, Any] = {}
    if args.study is not None:
        s = study.load(args.study)
        given = {**s.params, "seed": s.seed}
        if s.grid:
            print(f"note: simulate runs [params] of {args.study} only; its [grid] is ignored",
                  file=sys.stderr)
    given.update(parse_sets(args.set))
    resolved = params.resolve(given)
    every = args.every or max(1, round(0.01 / resolved["dt"]))
    outcome, series = simulate.simulate(resolved, every)
    store.write_run(args.output, series, resolved, outcome, every)
    print(summary.outcome_table(outcome))
    print(f"wrote {args.output}")
    return 0


def cmd_reproduce(args) -> int:
    from . import reproduce

    return reproduce.main(args.output, parse_sets(args.set))


def cmd_sweep(args) -> int:
    from . import sweep

    return sweep.main(args)


def cmd_info(args) -> int:
    from . import summary

    print(summary.info(args.file))
    return 0


def cmd_plot(args) -> int:
    from . import plots

    out = plots.main(args.file, args.output, args.metric, dict(args.select))
    print(f"wrote {out}")
    return 0


def cmd_bench(args) -> int:
    from . import bench

    return bench.main(args)


COMMANDS = {"simulate": cmd_simulate, "reproduce": cmd_reproduce, "sweep": cmd_sweep,
            "info": cmd_info, "plot": cmd_plot, "bench": cmd_bench}
