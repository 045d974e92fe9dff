"""Worker processes for ``jaxsim sweep``, started first, as the command begins.

A worker imports JAX and loads or compiles its block (about 1 s with a warm compilation
cache, 3.5 s with an empty one); started first, its start overlaps this process's own (the
imports of NumPy and h5py, the plan, the file, the first blocks' inputs) instead of following
it (docs/performance.md, start-up). Nothing here imports JAX, and a sweep on workers never
does in this process: a study file, its plan and its blocks' inputs are NumPy.
"""

from __future__ import annotations

from .. import api
from ..engine import study, workers
from .args import parse_sets


def n_workers(s: study.Study, args) -> int:
    """Worker processes for this sweep (:func:`jaxsim.api.n_workers` of its options)."""
    return api.n_workers(s, args.workers, args.devices, args.dask)


def start(args) -> workers.ProcessExecutor | None:
    """The started workers ``jaxsim sweep`` will ask for, or None. Whatever is wrong with
    the command (its study, its options) is left to the command to report, as before."""
    if args.workers is not None and (args.dask or args.devices):
        return None
    try:
        s = study.load(args.study, parse_sets(args.set), origin="--set")
        n = n_workers(s, args)
    except Exception:  # reported by the command itself, in its place
        return None
    return api.executor(s, n, args.block).start() if n else None
