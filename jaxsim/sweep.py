"""The sweep engine: a study's cells × trials in fixed-size blocks over all local devices,
streamed into a resumable HDF5 file.

Data path: study → resolved parameters → a block's batched :class:`Params` (a scalar leaf for
every fixed parameter, a [B] leaf for every axis) → :func:`jaxsim.loop.run` sharded over
devices → per-trial outcomes → HDF5. Every trial is identified by its global index
g = cell · trials_per_cell + j; its noise key depends on (seed, g) alone, and every compiled
block is a multiple of :data:`~jaxsim.loop.LANES`, so results do not depend on the block size,
the number of devices, or on which blocks a resumed run recomputes.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import signal
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from . import params as P
from . import store
from .errors import JaxsimError
from .metrics import OUTCOME_FIELDS
from .study import Study

DEFAULT_BLOCK = 1024  # trials per device per block: the fastest on this machine (README)
DEFAULT_MAX_TRIALS = 100_000_000
MAX_LINE_BYTES = 2 << 30  # delay-line memory of one block


# --- planning ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Plan:
    study: Study
    axes: dict[str, np.ndarray]
    static_axes: tuple[str, ...]  # choice-valued axes: one compilation per combination
    base: dict[str, Any]  # resolved fixed parameters
    statics: dict[tuple, P.Static]  # static-axis values → Static

    @property
    def shape(self) -> tuple[int, ...]:
        return self.study.shape

    def fingerprint(self) -> str:
        """Identifies the study's numbers; a file resumes only under the same fingerprint."""
        doc = {"name": self.study.name, "seed": self.study.seed,
               "trials_per_cell": self.study.trials_per_cell,
               "base": {k: v for k, v in sorted(self.base.items()) if k not in self.axes},
               "axes": {k: [str(x) if isinstance(x, str) else float(x) for x in v]
                        for k, v in self.axes.items()}}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def plan(study: Study, max_trials: int = DEFAULT_MAX_TRIALS, block: int = DEFAULT_BLOCK) -> Plan:
    if study.n_trials > max_trials:
        raise JaxsimError(f"{study.source}: {study.n_cells} cells × {study.trials_per_cell} "
                          f"trials = {study.n_trials} trials is more than --max-trials "
                          f"{max_trials}; shrink the grid or raise --max-trials")
    base = dict(study.resolved)
    axes = dict(study.grid)
    static_axes = tuple(a for a in axes if a in P.STATIC_KEYS)
    probe = dict(base)
    for a, v in axes.items():
        if a not in static_axes:
            for m in P.ALIASES.get(a, (a,)):
                probe[m] = v.astype(float)
    statics = {}
    for combo in itertools.product(*(axes[a] for a in static_axes)):
        statics[combo] = P.static_for({**probe, **dict(zip(static_axes, combo))})
    slots = next(iter(statics.values())).slots
    itemsize = max(np.dtype(st.dtype).itemsize for st in statics.values())
    line_bytes = slots * block * 7 * itemsize
    if line_bytes > MAX_LINE_BYTES:
        raise JaxsimError(f"{study.source}: the longest delay needs delay lines of {slots} "
                          f"slots, {line_bytes / 2**30:.1f} GiB per block of {block} trials "
                          f"(limit {MAX_LINE_BYTES / 2**30:.0f} GiB); raise dt, lower the "
                          f"delays, or use a smaller --block")
    return Plan(study, axes, static_axes, base, statics)


def block_params(pl: Plan, cells: np.ndarray) -> P.Params:
    """The batched parameters of trials in ``cells`` (flat cell indices, one per trial)."""
    values: dict[str, Any] = {k: pl.base[k] for k in P.TRACED_KEYS}
    index = np.unravel_index(cells, pl.shape) if pl.axes else ()
    for i, (axis, axis_values) in enumerate(pl.axes.items()):
        if axis in pl.static_axes:
            continue
        v = np.asarray(axis_values, dtype=float)[index[i]]
        for m in P.ALIASES.get(axis, (axis,)):
            values[m] = v
        if axis == "tau_max" and "hold_until" not in pl.study.params:
            values["hold_until"] = v
    dtype = np.dtype(pl.base["dtype"])
    return P.Params(*(np.asarray(values[k], dtype) for k in P.TRACED_KEYS))


# --- running a block --------------------------------------------------------------------

TRACES = {"count": 0}  # incremented each time the block function is traced (tests read it)


@lru_cache(maxsize=None)
def _compiled(static: P.Static, n_devices: int, shared: tuple[bool, ...]):
    """The jitted block function for one static configuration, sharded over devices."""
    import jax
    from jax.sharding import Mesh, PartitionSpec as PS

    from . import devices, loop

    mesh = Mesh(np.array(devices.local(n_devices)), ("trials",))
    spec = P.Params(*(PS() if s else PS("trials") for s in shared))

    def run(p, keys):
        TRACES["count"] += 1
        return loop.run(static, p, keys)

    sharded = jax.shard_map(run, mesh=mesh, in_specs=(spec, PS("trials")),
                            out_specs=PS("trials"), check_vma=False)
    return jax.jit(sharded)


def block_inputs(pl: Plan, combo: tuple, trials: np.ndarray, per_device: int, n_devices: int):
    """(jitted function, params, keys) of one block: global trial indices padded to
    per_device × n_devices by repeating the last trial."""
    import jax.numpy as jnp

    from . import noise

    size = per_device * n_devices
    padded = np.concatenate([trials, np.full(size - len(trials), trials[-1])])
    p = block_params(pl, padded // pl.study.trials_per_cell)
    shared = tuple(np.ndim(leaf) == 0 for leaf in p)
    keys = noise.trial_key(pl.study.seed, jnp.asarray(padded, jnp.uint32))
    return _compiled(pl.statics[combo], n_devices, shared), p, keys


def run_block(pl: Plan, combo: tuple, trials: np.ndarray, per_device: int, n_devices: int):
    """Dispatch one block; returns the not-yet-materialised outcome (async dispatch)."""
    fn, p, keys = block_inputs(pl, combo, trials, per_device, n_devices)
    return fn(p, keys)


# --- the work list and its blocks -------------------------------------------------------

def work(pl: Plan, done: np.ndarray) -> list[tuple[tuple, np.ndarray]]:
    """For each static combination, the flat indices of its cells not yet done, in order."""
    flat_done = done.reshape(-1)
    n = pl.study.n_cells
    cells = np.arange(n)
    index = np.unravel_index(cells, pl.shape) if pl.axes else ()
    out = []
    for combo in pl.statics:
        mask = ~flat_done
        for a, value in zip(pl.static_axes, combo):
            i = list(pl.axes).index(a)
            mask &= np.asarray(pl.axes[a])[index[i]] == value
        if mask.any():
            out.append((combo, cells[mask]))
    return out


def blocks(cells: np.ndarray, tpc: int, size: int) -> Iterator[np.ndarray]:
    """Global trial indices of the given cells, in order, in chunks of ``size``."""
    total = len(cells) * tpc
    for start in range(0, total, size):
        pos = np.arange(start, min(start + size, total))
        yield cells[pos // tpc] * tpc + pos % tpc


# --- maps -------------------------------------------------------------------------------

def quantile(x: np.ndarray, q: float, axis=-1) -> np.ndarray:
    """An order statistic (no interpolation: well defined with +inf = "never")."""
    return np.quantile(x, q, axis=axis, method="inverted_cdf")


def cell_maps(outcome: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-cell maps from per-trial outcomes with trials on the last axis."""
    return {
        "stable_fraction": np.mean(outcome["stable"], axis=-1),
        "diverged_fraction": np.mean(outcome["diverged"], axis=-1),
        "t_conv_median": quantile(outcome["t_conv"], 0.5),
        "t_conv_p90": quantile(outcome["t_conv"], 0.9),
        "t_tau_median": quantile(outcome["t_tau"], 0.5),
    }


# --- the driver -------------------------------------------------------------------------

def study_attrs(pl: Plan) -> dict[str, Any]:
    s = pl.study
    attrs = {k: v for k, v in pl.base.items() if k not in pl.axes
             and not any(k in P.ALIASES.get(a, ()) for a in pl.axes)}
    if "tau_max" in pl.axes and "hold_until" not in s.params:
        attrs.pop("hold_until", None)
    attrs.update(study_name=s.name, study_description=s.description, study_text=s.text,
                 seed=s.seed, trials_per_cell=s.trials_per_cell, axes=",".join(pl.axes),
                 fingerprint=pl.fingerprint())
    return attrs


class Interrupt:
    """Ctrl-C sets a flag; the sweep stops after the block in flight."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, *_):
        if self.requested:  # a second Ctrl-C: stop now (the file stays valid)
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._old)


class Progress:
    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.done, self.t0 = total, enabled, 0, time.perf_counter()

    def update(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        dt = max(time.perf_counter() - self.t0, 1e-9)
        rate = self.done / dt
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        frac = self.done / max(self.total, 1)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r[{bar:<30}] {self.done}/{self.total} trials  {rate:,.0f} trials/s"
                         f"  ETA {_duration(eta)}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    m, s = divmod(int(s), 60)
    return f"{m}:{s:02d}"


def execute(pl: Plan, out: Path, resume: bool, per_device: int, n_devices: int,
            progress: bool, interrupt: Interrupt | None = None, executor=None) -> bool:
    """Run the plan into ``out``; returns True when the file is complete.

    ``executor``, if given, runs and writes the work list instead of the local devices:
    ``executor(f, pl, todo, per_device, n_devices, bar, interrupt)`` returns False when
    interrupted (:class:`jaxsim.cluster.DaskExecutor`)."""
    s = pl.study
    tpc = s.trials_per_cell
    dtype = np.dtype(pl.base["dtype"])
    if not resume:
        store.create_sweep(out, pl.axes, tpc, OUTCOME_FIELDS, dtype, study_attrs(pl))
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
                nxt = None if trials is None else (trials, run_block(pl, combo, trials,
                                                                      per_device, n_devices))
                if pending is not None:
                    _write(f, pl, *pending)
                    bar.update(len(pending[0]))
                    if interrupt is not None and interrupt.requested:
                        if nxt is not None:  # the block in flight is finished and kept
                            _write(f, pl, *nxt)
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


def _write(f, pl: Plan, trials: np.ndarray, result) -> None:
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


def summary(out: Path) -> str:
    """Overall stable fraction and, per axis, where stability is lost."""
    import h5py

    with h5py.File(out, "r") as f:
        sf = f["stable_fraction"][()]
        done = f["done"][()].astype(bool)
        axes = [a for a in str(f.attrs["axes"]).split(",") if a]
        lines = [f"stable fraction overall: {np.nanmean(np.where(done, sf, np.nan)):.3f} "
                 f"({int(done.sum())} of {done.size} cells done)"]
        for i, a in enumerate(axes):
            vals = f[a][()]
            other = tuple(x for x in range(len(axes)) if x != i)
            with np.errstate(invalid="ignore"):
                marg = np.nanmean(np.where(done, sf, np.nan), axis=other) if other else sf
            lost = [str(v.decode() if isinstance(v, bytes) else v) if vals.dtype.kind in "OSU"
                    else f"{v:g}" for v, m in zip(vals, marg) if m < 0.5]
            msg = (f"stable fraction < 0.5 at {a} = " + ", ".join(lost[:8])
                   + (" …" if len(lost) > 8 else "")) if lost else "stable fraction ≥ 0.5 "\
                "at every value"
            lines.append(f"  {a}: {msg}")
        return "\n".join(lines)


def main(args) -> int:
    """``jaxsim sweep``: see the README."""
    from . import cli, devices, study

    overrides = cli.parse_sets(args.set)
    s = study.load(args.study, overrides)
    out = args.output or Path("results") / f"{s.name}.h5"
    dask = getattr(args, "dask", None)  # --dask: blocks of --devices (default 1) per worker
    n_devices = (args.devices or 1) if dask else len(devices.local(args.devices))
    per_device = block_size(s.n_trials, n_devices, args.block)
    pl = plan(s, args.max_trials or DEFAULT_MAX_TRIALS, per_device)
    if out.exists() and not (args.resume or args.overwrite):
        raise JaxsimError(f"{out}: exists; use --resume to continue it or --overwrite to "
                          f"replace it")
    if args.resume and not out.exists():
        raise JaxsimError(f"{out}: no such file to resume")
    if args.resume:
        store.open_jaxsim(out, "sweep").close()
    engine = contextlib.nullcontext()
    if dask:
        from . import cluster

        engine = cluster.connect(dask, n_devices)
    progress = not args.quiet and sys.stderr.isatty()
    with engine as executor, Interrupt() as intr:
        complete = execute(pl, out, args.resume, per_device, n_devices, progress, intr,
                           executor)
    if not complete:
        print(f"interrupted: {out} holds every finished cell; continue with\n"
              f"  jaxsim sweep {args.study} -o {out} --resume", file=sys.stderr)
        return cli.EXIT_INTERRUPTED
    if not args.quiet:
        print(summary(out))
        print(f"wrote {out}")
    return 0


def block_size(n_trials: int, n_devices: int, block: int | None = None) -> int:
    """Trials per device per block: ``block`` (default DEFAULT_BLOCK, but no more than a
    small study needs, so that padding does not dominate), rounded up to whole LANES.
    Results do not depend on it."""
    from .loop import padded

    return padded(block or min(DEFAULT_BLOCK, -(-n_trials // n_devices)))
