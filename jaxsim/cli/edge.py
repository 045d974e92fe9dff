"""``jaxsim edge``: a study's stability edge traced by k-section into a resumable HDF5 file,
locally or on Dask (the options and their behaviour are those of ``jaxsim sweep``)."""

from __future__ import annotations

import contextlib
import math
import sys
from pathlib import Path

from ..analysis.summary import edge_summary
from ..engine import cluster, devices, store, study
from ..engine.plan import DEFAULT_MAX_TRIALS, block_size
from ..engine.progress import Interrupt
from ..engine.trace import edge_plan, execute
from ..errors import JaxsimError
from .args import EXIT_INTERRUPTED, parse_sets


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
    if out.exists() and not (args.resume or args.overwrite):
        raise JaxsimError(f"{out}: exists; use --resume to continue it or --overwrite to "
                          f"replace it")
    if args.resume and not out.exists():
        raise JaxsimError(f"{out}: no such file to resume")
    if args.resume:
        store.open_jaxsim(out, "edge").close()
    engine = cluster.connect(dask, n_devices) if dask else contextlib.nullcontext()
    progress = not args.quiet and sys.stderr.isatty()
    with engine as executor, Interrupt() as intr:
        complete = execute(ep, out, args.resume, per_device, n_devices, progress, intr,
                           executor)
    if not complete:
        print(f"interrupted: {out} holds every finished round; continue with\n"
              f"  jaxsim edge {args.study} -o {out} --resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    if not args.quiet:
        print(edge_summary(out))
        print(f"wrote {out}")
    return 0
