"""Worker processes for ``jaxsim sweep``, started first, as the command begins.

A worker imports JAX and loads or compiles its block (about 1 s with a warm compilation
cache, 3.5 s with an empty one); started first, its start overlaps this process's own (the
imports of NumPy and h5py, the plan, the file, the first blocks' inputs) instead of following
it (docs/performance.md, start-up). Nothing here imports JAX, and a sweep on workers never
does in this process: a study file, its plan and its blocks' inputs are NumPy.
"""

from __future__ import annotations

from ..engine import study, workers
from ..engine.plan import block_size, configurations
from .args import parse_sets


def n_workers(s: study.Study, args) -> int:
    """Worker processes for this sweep: ``--workers``, or by default one per core for a
    study worth their start (1.5–4 s: small studies run in this process); 0 with
    ``--dask`` or ``--devices``."""
    if args.dask or args.devices:
        return 0
    if args.workers is not None:
        return args.workers
    if s.adaptive is not None:  # rounds run on the local devices (engine.sweep.rounds)
        return 0
    steps = max(st.n_steps for st in configurations(s)[2].values())
    return workers.default_workers() if s.n_trials * steps >= workers.MIN_TRIAL_STEPS else 0


def executor(s: study.Study, n: int, block: int | None) -> workers.ProcessExecutor:
    """The executor for ``n`` workers: no more workers than the study has blocks."""
    per_device = block_size(s.n_trials, n, block, "cpu")
    return workers.ProcessExecutor(min(n, -(-s.n_trials // per_device)))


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
    return executor(s, n, args.block).start() if n else None
