"""``jaxsim edge``: a study's stability edge traced round by round into a resumable HDF5 file.

Data path: study with ``[edge]`` → a :class:`~jaxsim.engine.plan.Plan` of the base cells (the
grid without ``along``) → per round, the probe values of every open cell (:mod:`edge`) → the
round's trials (open cells × probes × trials) as blocks through :mod:`blocks`, locally or on
Dask → per probe, the trials and those that count for the criterion → the brackets → HDF5
(:func:`jaxsim.engine.edge_file.create_edge`).

A trial's noise key is ``keys.trial_key(seed, g)`` with g the global index of (base cell,
round, probe, trial) (:func:`edge.trial_index`), and every block is a multiple of the lane
width: results do not depend on the block size, the devices or the executor. A round is
written whole (its probes, then the brackets, then ``round_done``), so an interrupted or
killed trace resumes at its first unfinished round and ends bit-identical to an
uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import JaxsimError
from ..model.maps import INTERVAL_FIELDS, cell_maps
from ..model.outcomes import MAP_INPUTS
from . import blocks as B
from . import edge as E
from . import edge_file, store
from .plan import DEFAULT_MAX_TRIALS, Plan, plan, study_attrs
from .progress import Interrupt, Progress
from .study import Study


@dataclasses.dataclass(frozen=True)
class EdgePlan:
    plan: Plan  # of the base cells
    spec: E.EdgeSpec
    rounds: int  # the most rounds any cell can need (the file's round axis)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.plan.shape

    def fingerprint(self) -> str:
        doc = {"plan": self.plan.fingerprint(), "edge": dataclasses.asdict(self.spec)}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def attrs(self) -> dict[str, Any]:
        a = study_attrs(self.plan)
        a.update(self.spec.as_attrs())
        a["fingerprint"] = self.fingerprint()
        return a


def edge_plan(study: Study, max_trials: int = DEFAULT_MAX_TRIALS, block: int = 1024) -> EdgePlan:
    spec = study.edge
    if spec is None:
        raise JaxsimError(f"{study.source}: no [edge] table; `jaxsim edge` needs one "
                          f"(along, lo, hi, ...)")
    base = dataclasses.replace(study, grid=study.base_grid)
    rounds = E.max_rounds(spec)
    most = base.n_cells * rounds * spec.probes * study.trials_per_cell
    if most > max_trials:
        raise JaxsimError(f"{study.source}: up to {base.n_cells} cells × {rounds} rounds × "
                          f"{spec.probes} probes × {study.trials_per_cell} trials = {most} "
                          f"trials is more than --max-trials {max_trials}; shrink the grid, "
                          f"raise rtol, or raise --max-trials")
    pl = plan(base, max_trials=max(max_trials, base.n_trials), block=block,
              extra={spec.along: np.array([spec.lo, spec.hi])})
    return EdgePlan(pl, spec, rounds)


def round_work(ep: EdgePlan, b: E.Brackets, round_: int):
    """The trials of a round: for each static combination, (global trial indices, flat base
    cells, probe values, flat probe slot) of its open cells, in order."""
    spec, tpc = ep.spec, ep.plan.study.trials_per_cell
    values = E.probe_values(b, round_, spec).reshape(-1, spec.probes)
    open_ = b.open.reshape(-1)
    n = open_.size
    cells = np.arange(n)
    index = np.unravel_index(cells, ep.shape) if ep.plan.axes else ()
    out = []
    for combo in ep.plan.statics:
        mask = open_.copy()
        for a, value in zip(ep.plan.static_axes, combo):
            i = list(ep.plan.axes).index(a)
            mask &= np.asarray(ep.plan.axes[a])[index[i]] == value
        c = cells[mask]
        if not len(c):
            continue
        cc, pp, tt = (x.reshape(-1) for x in np.meshgrid(c, np.arange(spec.probes),
                                                         np.arange(tpc), indexing="ij"))
        g = E.trial_index(cc, round_, pp, tt, ep.rounds, spec.probes, tpc)
        out.append((combo, g, cc, values[cc, pp], pp))
    return out


def _run_local(specs, n_devices, interrupt, bar):
    """Run blocks on the local devices, dispatching the next before reading the last; None
    when interrupted (after the block in flight)."""
    results, pending = [], None
    for b in [*specs, None]:
        nxt = None if b is None else (b, B.dispatch(b, n_devices))
        if pending is not None:
            pb, out = pending
            results.append(type(out)(*(np.asarray(x)[:pb.n] for x in out)))
            bar.update(pb.n)
            if interrupt is not None and interrupt.requested:
                return None
        pending = nxt
    return results


def execute(ep: EdgePlan, out: Path, resume: bool, per_device: int, n_devices: int,
            progress: bool, interrupt: Interrupt | None = None, executor=None,
            on_start=None) -> bool:
    """Trace the edge into ``out``; True when the file is complete. ``executor``, if given,
    runs a round's blocks instead of the local devices (``executor.run_blocks``);
    ``on_start()``, if given, is called once the file is laid out or checked."""
    spec, shape = ep.spec, ep.shape
    if not resume:
        edge_file.create_edge(out, ep.plan.axes, ep.rounds, spec.probes, ep.attrs())
    f = store.open_jaxsim(out, "edge", mode="r+")
    size = per_device * n_devices
    with f:
        if f.attrs.get("fingerprint") != ep.fingerprint():
            raise JaxsimError(f"{out}: made by another study or other parameters (study "
                              f"{f.attrs.get('study_name')!r}); refusing to resume it with "
                              f"{ep.plan.study.source}. Use --overwrite or another -o")
        if on_start is not None:
            on_start()
        done = f["round_done"][()]
        first = int(np.argmin(done)) if not done.all() else len(done)
        values = f["probe_value"][()]
        passed = E.passes(f["probe_successes"][()], f["probe_trials"][()], spec.level)
        b = E.replay(shape, spec, values, passed, first)
        counts = f["probe_trials"][()][..., :first, :]  # what the finished rounds ran
        trials = counts.sum(axis=(-2, -1))
        used = (counts.sum(axis=-1) > 0).sum(axis=-1)
        per_round = spec.probes * ep.plan.study.trials_per_cell  # trials per open cell
        # one bar over the whole trace: its total is what is run plus what is left, exact
        # from round 1 on (before, the bound on rounds)
        bar = Progress(int(E.rounds_left(b, first, spec).sum()) * per_round, progress)
        for r in range(first, ep.rounds):
            if not b.open.any():
                break
            work = round_work(ep, b, r)
            specs, where = [], []
            for combo, g, cc, vv, pp in work:
                for s in range(0, len(g), size):
                    sl = slice(s, s + size)
                    specs.append(B.inputs(ep.plan, combo, g[sl], size, cells=cc[sl],
                                          extra={spec.along: vv[sl]}))
                    where.append((cc[sl], pp[sl]))
            results = (executor.run_blocks(specs, n_devices, bar, interrupt)
                       if executor is not None else _run_local(specs, n_devices, interrupt, bar))
            if results is None:  # interrupted: this round is recomputed on resume
                bar.close()
                return False
            n_cells = int(np.prod(shape, dtype=np.int64))
            succ = np.zeros((n_cells, spec.probes), np.int64)
            count = np.zeros((n_cells, spec.probes), np.int64)
            for (cc, pp), res in zip(where, results):
                ok = E.successes(spec.criterion, {k: np.asarray(getattr(res, k))
                                                  for k in res._fields})
                np.add.at(succ, (cc, pp), ok.astype(np.int64))
                np.add.at(count, (cc, pp), 1)
            if "stable_fraction_lo" in f:
                _write_intervals(f, ep, r, where, results)
            vals = E.probe_values(b, r, spec)
            succ, count = succ.reshape(shape + (-1,)), count.reshape(shape + (-1,))
            opened = b.open
            b = E.update(b, r, vals, E.passes(succ, count, spec.level), spec)
            trials = trials + count.sum(axis=-1)
            used = used + opened
            bar.total = bar.done + int(E.rounds_left(b, r + 1, spec).sum()) * per_round
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.where(count > 0, succ / np.maximum(count, 1), np.nan)
            sel = (Ellipsis, r, slice(None))
            f["probe_value"][sel] = vals
            f["probe_fraction"][sel] = frac
            f["probe_trials"][sel] = count
            f["probe_successes"][sel] = succ
            f.flush()
            _write_brackets(f, b, spec, trials, used)
            f.flush()
            f["round_done"][r] = True
            f.flush()
            if interrupt is not None and interrupt.requested:
                bar.close()
                return False
        bar.close()
        _write_brackets(f, b, spec, trials, used)
        f.attrs["complete"] = True
        f.flush()
        return True


def _write_intervals(f, ep: EdgePlan, r: int, where, results) -> None:
    """Each probe's intervals of round ``r`` (the maps' intervals of a sweep file, over the
    probe's trials; written, not flushed, with the round's other probe data)."""
    probes = ep.spec.probes
    key = np.concatenate([cc * probes + pp for cc, pp in where])
    order = np.argsort(key, kind="stable")
    groups, n = np.unique(key[order], return_counts=True)
    if not len(groups) or not (n == n[0]).all():  # every probe of a round has tpc trials
        return
    data = {k: np.concatenate([np.asarray(getattr(res, k)) for res in results])[order]
            .reshape(len(groups), n[0]) for k in MAP_INPUTS}
    maps = cell_maps(data, ep.plan.cell_confidence, ())  # an edge file holds no maps
    for name in INTERVAL_FIELDS:
        full = f[name][(Ellipsis, r, slice(None))].reshape(-1)
        full[groups] = maps[name]
        f[name][(Ellipsis, r, slice(None))] = full.reshape(ep.shape + (probes,))


def _write_brackets(f, b: E.Brackets, spec: E.EdgeSpec, trials, used) -> None:
    found = b.found
    f["edge"][...] = b.edge(spec)
    f["edge_lo"][...] = np.where(found, b.lo, np.nan)
    f["edge_hi"][...] = np.where(found, b.hi, np.nan)
    f["found"][...] = found
    f["monotone"][...] = b.monotone
    f["trials"][...] = trials
    f["rounds"][...] = used
