"""The sweep engine: a plan's blocks over the local devices (or an executor such as Dask),
streamed into a resumable HDF5 file.

Data path: study → :mod:`plan` (resolved parameters, work list, blocks) → :mod:`blocks`
(batched :class:`Params`, sharded :func:`jaxsim.model.loop.run`) → per-trial outcomes →
:func:`write` → HDF5 (:mod:`store`). Every trial's noise key depends on (seed, global
trial index) alone and every compiled block is a multiple of the lane width, so results do
not depend on the block size, the number of devices, or on which blocks a resumed run
recomputes.

An adaptive study (``[adaptive]``) runs in rounds instead (:func:`rounds`): every open cell
gets ``round`` more trials, then each cell's rule is checked and the cells that meet it close.
Trial j of a cell keeps its global index g = cell · max_trials_per_cell + j, so which round
runs it changes nothing.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np

from ..errors import JaxsimError
from ..model import confidence as C
from ..model.lanes import LANES
from ..model import registry
from ..model.maps import INTERVAL_FIELDS, cell_maps, map_inputs
from ..model.outcomes import OUTCOME_FIELDS
from . import blocks as B
from . import outputs, store, sweep_file
from .plan import Plan, blocks, chunks, round_trials, study_attrs, work
from .progress import Interrupt, Progress
from ..model import params as P
from ..model.params import SPECS as _SPECS

P_KEYS = set(_SPECS)  # parameter names (attributes of a sweep file)


def execute(pl: Plan, out: Path, resume: bool, per_device: int, n_devices: int,
            progress: bool, interrupt: Interrupt | None = None, executor=None,
            on_start=None) -> bool:
    """Run the plan into ``out``; returns True when the file is complete. ``on_start()``, if
    given, is called once the file is laid out or checked, before the first block.

    ``executor``, if given, runs and writes the work list instead of the local devices:
    ``executor(f, pl, todo, per_device, n_devices, bar, interrupt)`` returns False when
    interrupted (:class:`jaxsim.engine.cluster.DaskExecutor`)."""
    s = pl.study
    tpc = s.trials_per_cell
    dtype = np.dtype(pl.base["dtype"])
    if s.adaptive is not None and executor is not None:
        raise JaxsimError(f"{s.source}: an [adaptive] study runs on the local devices only; "
                          f"drop --dask / --workers")
    if not resume:
        sweep_file.create_sweep(out, pl.axes, tpc, dtype, study_attrs(pl))
    else:  # every check read-only: a file that is refused keeps every byte
        check_resumable(out, pl)
    f = store.open_jaxsim(out, "sweep", mode="r+")
    with outputs.refusals(out, "cannot write the results"), f:
        if "confidence" not in f.attrs:
            raise JaxsimError(f"{out}: written by a jaxsim from before confidence intervals; "
                              f"it cannot be resumed. Use --overwrite or another -o")
        check_metrics(out, f)
        if on_start is not None:
            on_start()
        if s.adaptive is not None:
            return rounds(f, pl, per_device, n_devices, progress, interrupt)
        done = f["done"][()].astype(bool)
        todo = work(pl, done)
        size = per_device * n_devices
        bar = Progress(int(sum(len(c) for _, c in todo)) * tpc, progress, block=size,
                       blocks=sum(-(-len(c) * tpc // size) for _, c in todo))
        if executor is not None:  # another engine runs and writes the blocks
            finished = executor(f, pl, todo, per_device, n_devices, bar, interrupt)
            todo = []
            if not finished:
                bar.close()
                return False
        for combo, cells in todo:
            for trials, result in pipelined(pl, combo, blocks(cells, tpc, size), size,
                                            n_devices, interrupt):
                write(f, pl, trials, result)  # the block in flight is finished and kept
                bar.update(len(trials))
            if interrupt is not None and interrupt.requested:
                break
        bar.close()
        complete = bool(f["done"][()].all())
        f.attrs["complete"] = complete
        f.flush()
        return complete


def check_metrics(out: Path, f) -> None:
    """Every map the file was laid out with has its metric registered here (a file resumes
    with its own maps, :func:`sweep_file.map_names`: one a module registered needs that module)."""
    metrics = registry.components("metric")
    for name in sweep_file.map_names(f.attrs):
        if name not in metrics:
            raise JaxsimError(f"{out}: maps={name!r} (a map of the file) is not a registered "
                              f"metric; registered: {', '.join(metrics)}; name the module "
                              f"that registers it in the study's `components`")


def check_resumable(out: Path, pl: Plan) -> None:
    """Refuse (one line) to resume a file that is damaged or was made by another study or
    other parameters; opens it read-only."""
    # every write lands inside the file (it is allocated whole), so a file larger than the
    # file-size limit cannot be resumed under it: said before anything is written
    outputs.check_room(out, os.path.getsize(out), grows=False)
    with store.open_jaxsim(out, "sweep") as f:
        if f.attrs.get("fingerprint") != pl.fingerprint():
            diff = differences(f, pl)
            made = f.attrs.get("study_overrides", "")
            made = f", made with --set {made}" if isinstance(made, str) and made else ""
            raise JaxsimError(f"{out}: made by another study or other parameters (study "
                              f"{f.attrs.get('study_name')!r}{made}"
                              f"{': ' + '; '.join(diff) if diff else ''}); refusing to resume "
                              f"it with {pl.study.source}. Use --overwrite or another -o")


def _same(a, b) -> bool:
    try:
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype.kind in "fiub" and b.dtype.kind in "fiub":
            return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
        return a.shape == b.shape and [str(x) for x in a.ravel()] == [str(x) for x in b.ravel()]
    except Exception:
        return False


def _show(v) -> str:
    v = np.asarray(v)
    if v.ndim == 0:
        x = v.item()
        return x.decode() if isinstance(x, bytes) else f"{x:g}" if isinstance(x, float) else str(x)
    vals = [_show(x) for x in v.ravel()[:6]]
    return "[" + ", ".join(vals) + (", …" if v.size > 6 else "") + "]"


def differences(f, pl: Plan) -> list[str]:
    """What differs between a sweep file and a plan: ``duration: the file has 1, this run
    10``, for the study's settings, its fixed parameters and its axes (names and values)."""
    want = study_attrs(pl)
    out = []
    skip = {"fingerprint", "study_text", "study_description", "study_overrides",
            "cell_confidence"}
    for k in sorted(set(want) | {k for k in f.attrs if k in P_KEYS}):
        if k in skip or k == "axes":
            continue
        have = f.attrs.get(k)
        if have is None and k in want and P.quiet_default(k, want[k]):
            continue  # a file from before the parameter existed: it ran at this value
        if k in want and have is None:
            if k in P_KEYS:  # swept in the file, fixed here
                out.append(f"{k}: swept in the file, {_show(want[k])} in this run")
            continue
        if k not in want:
            if k in P_KEYS and k not in pl.axes:
                out.append(f"{k}: the file has {_show(have)}, this run sweeps or derives it")
            continue
        if not _same(have, want[k]):
            out.append(f"{k}: the file has {_show(have)}, this run {_show(want[k])}")
    axes = [a for a in str(f.attrs.get("axes", "")).split(",") if a]
    if axes != list(pl.axes):
        out.append(f"axes: the file has {', '.join(axes) or 'none'}, this run "
                   f"{', '.join(pl.axes) or 'none'}")
    else:
        for a in axes:
            if a in f and not _same(f[a][()], pl.axes[a]):
                out.append(f"[grid] {a}: the file has {_show(f[a][()])}, this run "
                           f"{_show(pl.axes[a])}")
    return out


def write(f, pl: Plan, trials: np.ndarray, result) -> None:
    """Write a finished block: per-trial data, then maps of completed cells, then ``done``.
    Each stage is flushed before the next, so ``done`` never claims unwritten data. Every
    stage is a few hyperslab writes per dataset (:func:`store.write_flat`) and the maps of
    all the cells the block completes are one :func:`cell_maps` call, whatever the number of
    cells.

    A cell split over blocks is completed by its last block, which reads the earlier trials
    back from the file: the blocks of one cell must be written in order (the local loop and
    the Dask executor both keep that order)."""
    tpc = pl.study.trials_per_cell
    outcome = write_trials(f, pl, trials, result)
    f.flush()
    last = np.flatnonzero(trials % tpc == tpc - 1)  # where the block completes a cell
    if not last.size:
        return
    cells = trials[last] // tpc
    first = last - (tpc - 1)  # a cell whose first trial is in the block too lies in it whole
    whole = first >= 0
    whole[whole] = trials[first[whole]] == cells[whole] * tpc
    own = sweep_file.map_names(f.attrs)  # the file's maps, whatever is registered now
    names = map_inputs(own)
    maps: dict[str, np.ndarray] = {}
    for sel, data in (
            (whole, {k: outcome[k][first[whole, None] + np.arange(tpc)] for k in names}),
            (~whole, {k: np.array([f[k][np.unravel_index(int(c), pl.shape) if pl.axes else ()]
                                   for c in cells[~whole]]).reshape(-1, tpc) for k in names})):
        if sel.any():
            for k, v in cell_maps(data, pl.cell_confidence, own).items():
                maps.setdefault(k, np.empty(len(cells), np.float64))[sel] = v
    for k, v in maps.items():
        store.write_flat(f[k], cells, v)
    f.flush()
    store.write_flat(f["done"], cells, True)
    f.flush()


def write_trials(f, pl: Plan, trials: np.ndarray, result) -> dict[str, np.ndarray]:
    """Write a block's per-trial data (not flushed); returns its outcome as NumPy arrays. A
    trial's global index is its flat position in the per-trial datasets (*axes, trial)."""
    n = len(trials)
    outcome = {k: np.asarray(getattr(result, k))[:n] for k in OUTCOME_FIELDS}
    for k in OUTCOME_FIELDS:
        store.write_flat(f[k], trials, outcome[k])
    return outcome


# --- adaptive studies ---------------------------------------------------------------------

def rounds(f, pl: Plan, per_device: int, n_devices: int, progress: bool,
           interrupt: Interrupt | None = None) -> bool:
    """Run an adaptive study in rounds into the open file ``f``; True when every cell closed.

    A round writes its blocks' per-trial data, then ``n_trials``, then the cells' maps and
    decisions, then ``done`` (a cell that met its rule or reached max_trials_per_cell), each
    flushed before the next. The per-cell state therefore never claims unwritten trials; a run
    killed mid-round resumes by running that round again (the same trials, the same keys), and
    one killed between ``n_trials`` and ``done`` by settling its cells again from the file."""
    ad = pl.study.adaptive
    tpc = pl.study.trials_per_cell  # the study's max_trials_per_cell
    n_run = f["n_trials"][()].reshape(-1).astype(np.int64)
    done = f["done"][()].reshape(-1).astype(bool)
    stale = np.flatnonzero(~done & (n_run > 0))
    if stale.size:
        settle(f, pl, stale, n_run)
        done = f["done"][()].reshape(-1).astype(bool)
    # at most (cells close early), in rounds of at least one block each
    bar = Progress(int((tpc - n_run[~done]).sum()), progress)
    finished = True
    while finished and not done.all():
        target = np.where(done, n_run, np.minimum(n_run + ad.round, tpc))
        for combo, cells in work(pl, done.reshape(pl.shape)):
            trials = round_trials(cells, n_run, target, tpc)
            size = round_block(len(trials), per_device, n_devices) * n_devices
            finished = _stream(f, pl, combo, trials, size, n_devices, bar, interrupt)
            if not finished:
                break
        else:
            f.flush()
            opened = np.flatnonzero(~done)
            n_run = target
            f["n_trials"][...] = n_run.reshape(pl.shape).astype(np.int32)
            f.flush()
            settle(f, pl, opened, n_run)
            done = f["done"][()].reshape(-1).astype(bool)
    bar.close()
    complete = bool(done.all())
    f.attrs["complete"] = complete
    f.flush()
    return complete


def round_block(n_trials: int, per_device: int, n_devices: int) -> int:
    """Trials per device per block for a round of ``n_trials``: ``per_device``, halved while
    half still holds the round, so that the last rounds of a few open cells are not padded to
    a full block (at most log2(per_device / LANES) extra compilations; results do not depend
    on it)."""
    per = per_device
    while per % (2 * LANES) == 0 and (per // 2) * n_devices >= n_trials:
        per //= 2
    return per


def pipelined(pl: Plan, combo, chunks, size: int, n_devices: int, interrupt):
    """Run the blocks of trials ``chunks`` and yield each (trials, result) as it is needed,
    the next block dispatched before the previous one is handed over (JAX's asynchronous
    dispatch keeps the devices busy while the caller writes). Once a stop is asked for
    nothing more is dispatched, and a block dispatched behind the one handed over is dropped
    (it runs again on resume, with the same numbers)."""
    def stopped() -> bool:
        return interrupt is not None and interrupt.requested

    pending = None
    for trials in itertools.chain(chunks, [None]):
        nxt = None if trials is None or stopped() else (
            trials, B.dispatch(B.inputs(pl, combo, trials, size), n_devices))
        if pending is not None:
            yield pending
        if stopped():
            return
        pending = nxt


def _stream(f, pl: Plan, combo, trials: np.ndarray, size: int, n_devices: int, bar,
            interrupt) -> bool:
    """Run and write the per-trial data of ``trials`` in blocks (:func:`pipelined`); False
    when interrupted (after the block in flight is written)."""
    for chunk, result in pipelined(pl, combo, chunks(trials, size), size, n_devices,
                                   interrupt):
        write_trials(f, pl, chunk, result)
        bar.update(len(chunk))
    f.flush()
    return not (interrupt is not None and interrupt.requested)


def settle(f, pl: Plan, cells: np.ndarray, n_run: np.ndarray) -> None:
    """Maps, intervals, decision and ``done`` of the flat ``cells`` from their first
    ``n_run[c]`` trials in the file, written and flushed in that order."""
    s = pl.study
    ad = s.adaptive
    tpc = s.trials_per_cell
    confidence = pl.cell_confidence
    own = sweep_file.map_names(f.attrs)  # the file's maps, whatever is registered now
    names = own + INTERVAL_FIELDS
    maps = {k: f[k][()].reshape(-1) for k in names}
    done = f["done"][()].reshape(-1)
    decision = f["decision"][()].reshape(-1) if ad.rule == "decide" else None
    for m in np.unique(n_run[cells]):
        sel = cells[n_run[cells] == m]
        data = {k: f[k][(Ellipsis, slice(0, int(m)))].reshape(-1, int(m))[sel]
                for k in map_inputs(own)}
        for k, v in cell_maps(data, confidence, own).items():
            maps[k][sel] = v
        k_stable = data["stable"].sum(axis=-1)
        if ad.rule == "half_width":
            met = C.half_width_met(k_stable, m, confidence, ad.half_width)
        else:  # Bonferroni spreads the error rates over the cells, as it does the intervals
            split = s.n_cells if s.bonferroni else 1
            decision[sel] = C.sprt(k_stable, m, ad.decide, ad.indifference, ad.alpha / split,
                                   ad.beta / split)
            met = decision[sel] != 0
        done[sel] = met | (m >= tpc)
    for k in names:
        f[k][...] = maps[k].reshape(pl.shape)
    f.flush()
    if decision is not None:
        f["decision"][...] = decision.reshape(pl.shape)
        f.flush()
    f["done"][...] = done.reshape(pl.shape)
    f.flush()
