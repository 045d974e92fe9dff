"""The sweep engine: a plan's blocks over the local devices (or an executor such as Dask),
streamed into a resumable HDF5 file.

Data path: study → :mod:`plan` (resolved parameters, work list, blocks) → :mod:`blocks`
(batched :class:`Params`, sharded :func:`jaxsim.model.loop.run`) → per-trial outcomes →
:func:`write` → HDF5 (:mod:`store`). Every trial's noise key depends on (seed, global
trial index) alone and every compiled block is a multiple of the lane width, so results do
not depend on the block size, the number of devices, or on which blocks a resumed run
recomputes.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from ..errors import JaxsimError
from ..model.maps import cell_maps
from ..model.metrics import OUTCOME_FIELDS
from . import blocks as B
from . import store
from .plan import Plan, blocks, study_attrs, work
from .progress import Interrupt, Progress


def execute(pl: Plan, out: Path, resume: bool, per_device: int, n_devices: int,
            progress: bool, interrupt: Interrupt | None = None, executor=None) -> bool:
    """Run the plan into ``out``; returns True when the file is complete.

    ``executor``, if given, runs and writes the work list instead of the local devices:
    ``executor(f, pl, todo, per_device, n_devices, bar, interrupt)`` returns False when
    interrupted (:class:`jaxsim.engine.cluster.DaskExecutor`)."""
    s = pl.study
    tpc = s.trials_per_cell
    dtype = np.dtype(pl.base["dtype"])
    if not resume:
        store.create_sweep(out, pl.axes, tpc, dtype, study_attrs(pl))
    f = store.open_jaxsim(out, "sweep", mode="r+")
    with f:
        if f.attrs.get("fingerprint") != pl.fingerprint():
            raise JaxsimError(f"{out}: made by another study or other parameters (study "
                              f"{f.attrs.get('study_name')!r}); refusing to resume it with "
                              f"{s.source}. Use --overwrite or another -o")
        done = f["done"][()].astype(bool)
        todo = work(pl, done)
        bar = Progress(int(sum(len(c) for _, c in todo)) * tpc, progress)
        size = per_device * n_devices
        if executor is not None:  # another engine runs and writes the blocks
            finished = executor(f, pl, todo, per_device, n_devices, bar, interrupt)
            todo = []
            if not finished:
                bar.close()
                return False
        for combo, cells in todo:
            pending = None
            for trials in itertools.chain(blocks(cells, tpc, size), [None]):
                # dispatch the next block before writing the previous one (async dispatch)
                nxt = None if trials is None else (
                    trials, B.dispatch(B.inputs(pl, combo, trials, size), n_devices))
                if pending is not None:
                    write(f, pl, *pending)
                    bar.update(len(pending[0]))
                    if interrupt is not None and interrupt.requested:
                        if nxt is not None:  # the block in flight is finished and kept
                            write(f, pl, *nxt)
                            bar.update(len(nxt[0]))
                        break
                pending = nxt
            if interrupt is not None and interrupt.requested:
                break
        bar.close()
        complete = bool(f["done"][()].all())
        f.attrs["complete"] = complete
        f.flush()
        return complete


def write(f, pl: Plan, trials: np.ndarray, result) -> None:
    """Write a finished block: per-trial data, then maps of completed cells, then ``done``.
    Each stage is flushed before the next, so ``done`` never claims unwritten data.

    A cell split over blocks is completed by its last block, which reads the earlier trials
    back from the file: the blocks of one cell must be written in order (the local loop and
    the Dask executor both keep that order)."""
    tpc = pl.study.trials_per_cell
    n = len(trials)
    outcome = {k: np.asarray(getattr(result, k))[:n] for k in OUTCOME_FIELDS}
    cells, j = trials // tpc, trials % tpc
    starts = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
    ends = np.r_[starts[1:], n]
    completed = []
    for a, b in zip(starts, ends):
        idx = np.unravel_index(cells[a], pl.shape) if pl.axes else ()
        sl = tuple(int(i) for i in idx) + (slice(int(j[a]), int(j[b - 1]) + 1),)
        for k in OUTCOME_FIELDS:
            f[k][sl] = outcome[k][a:b]
        if j[b - 1] == tpc - 1:
            completed.append((idx, a, b, j[a] == 0))
    f.flush()
    for idx, a, b, whole in completed:
        key = tuple(int(i) for i in idx)
        cell = ({k: outcome[k][a:b] for k in ("stable", "diverged", "t_conv", "t_tau")} if whole
                else {k: f[k][key] for k in ("stable", "diverged", "t_conv", "t_tau")})
        for k, v in cell_maps(cell).items():
            f[k][key] = v
    f.flush()
    for idx, *_ in completed:
        f["done"][tuple(int(i) for i in idx)] = True
    f.flush()
