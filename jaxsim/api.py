"""jaxsim as a library: :func:`sweep`, :func:`edge`, :func:`falsify`, :func:`simulate` and
:func:`converge` (``docs/api.md``).

Each public function runs what its command runs, by the same code: the command line's
``jaxsim sweep`` calls :func:`run_sweep`, ``jaxsim edge`` :func:`run_edge`, ``jaxsim falsify``
:func:`run_falsify`, ``jaxsim simulate`` :func:`simulation` and :func:`record`, ``jaxsim converge``
:func:`run_converge`, so a result is bit-identical whichever way it was asked for. The public
functions install no signal handler, never call ``sys.exit`` and print nothing unless asked
(``progress=True``); bad input is a :class:`jaxsim.JaxsimError` whose message names the key
and the value (``overrides: duration=-1 is out of range; …``).

They return :class:`xarray.Dataset` objects, in memory (the file closed), so they need the
``xarray`` extra (``pip install 'jaxsim[xarray]'``: xarray and h5netcdf), imported only when
a Dataset is made. Importing this module loads no JAX: a sweep on worker processes never
imports it in the calling process (``tests/test_workers.py``).

Like the rest of jaxsim, these functions change nothing global: they use the XLA devices
JAX already has (call :func:`jaxsim.configure_cpu_devices` first for one per core, as the
command line does), and a sweep large enough for worker processes starts them itself.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping

from .engine import cluster, falsify_file, outputs, store, study as study_mod
from .engine import workers as workers_mod
from .engine.plan import DEFAULT_MAX_TRIALS, block_size, configurations, plan
from .engine.progress import Interrupt, Progress
from .errors import JaxsimError

OVERRIDES = study_mod.OVERRIDES  # what messages call the values of ``overrides=``

# how messages name the options that decide what happens to an existing output
WORDS = {"resume": "resume=True", "overwrite": "overwrite=True", "out": "out",
         "devices": "devices="}

__all__ = ["converge", "edge", "falsify", "simulate", "sweep"]


# --- the public functions ---------------------------------------------------------------

def sweep(study, *, out=None, overrides: Mapping[str, Any] | None = None,
          workers: int | None = None, progress: bool = False, resume: bool = False,
          overwrite: bool = False, devices: int | None = None, block: int | None = None,
          max_trials: int | None = None):
    """Run a study (every cell × trial) and return its file as an :class:`xarray.Dataset`.

    ``study``: a study file's path, or a dict with the structure of one (``name``, ``seed``,
    ``trials_per_cell``, ``params``, ``grid``, …, as TOML would give it). ``overrides``:
    parameter values over ``[params]``, as ``jaxsim sweep --set`` (messages say
    ``overrides:``). ``out=None`` writes a temporary file, loads it into memory and removes
    it; with ``out`` the file stays (``resume=True`` continues an interrupted one,
    ``overwrite=True`` replaces one). Either way the Dataset returned is in memory.
    ``workers``: worker processes, as ``--workers`` (default: one per core for a study of
    more than 5e7 trial-steps; 0: this process); ``devices`` and ``block`` as ``--devices``
    and ``--block``. ``progress=True`` draws the progress bar on stderr.

    A KeyboardInterrupt stops the sweep; a kept ``out`` then holds every finished cell."""
    s = load_study(study, overrides)
    return _into_dataset(out, lambda path: run_sweep(
        s, path, resume=resume, overwrite=overwrite, block=block, devices=devices,
        workers=workers, max_trials=max_trials, progress=progress))


def edge(study, *, out=None, overrides: Mapping[str, Any] | None = None,
         progress: bool = False, resume: bool = False, overwrite: bool = False,
         devices: int | None = None, block: int | None = None, max_trials: int | None = None):
    """Trace a study's stability edge (its ``[edge]`` table, ``docs/edge.md``) and return the
    edge file as an :class:`xarray.Dataset`; the arguments are those of :func:`sweep`."""
    s = load_study(study, overrides)
    return _into_dataset(out, lambda path: run_edge(
        s, path, resume=resume, overwrite=overwrite, block=block, devices=devices,
        max_trials=max_trials, progress=progress))


def falsify(study, *, out=None, overrides: Mapping[str, Any] | None = None,
            progress: bool = False, resume: bool = False, overwrite: bool = False):
    """Search the worst case of a falsify study (its ``[search]`` table, ``docs/falsify.md``)
    and return the file as an :class:`xarray.Dataset`; ``out``, ``overrides``, ``resume``,
    ``overwrite`` and ``progress`` as for :func:`sweep`."""
    from .engine import falsify as F

    overrides = _overrides(overrides)
    if isinstance(study, Mapping):
        doc, text = _document(study)
        pb = F.from_dict(doc, text=text, overrides=overrides, origin=OVERRIDES)
    else:
        pb = F.load(_path(study), overrides, origin=OVERRIDES)
    return _into_dataset(out, lambda path: run_falsify(
        pb, path, overrides, resume=resume, overwrite=overwrite, progress=progress))


def simulate(overrides: Mapping[str, Any] | None = None, *, study=None,
             every: int | None = None):
    """One recorded trial, as ``jaxsim simulate``: an :class:`xarray.Dataset` over the
    dimension ``t`` (s) with the time series, the parameters and the trial's metrics
    (``metric_<name>``) as attributes. ``overrides``: parameter values (``--set``);
    ``study``: a study whose ``[params]`` and seed to start from (a path or a dict; its grid
    is ignored); ``every``: record every N steps (default: every 10 ms)."""
    base, where = {}, OVERRIDES
    if study is not None:
        s = load_study(study)
        base, where = {**s.params, "seed": s.seed}, f"{s.source}: [params] with {OVERRIDES}"
    if every is not None and (isinstance(every, bool) or not isinstance(every, int)
                              or every < 1):
        raise JaxsimError(f"every={every!r}: must be a whole number of steps ≥ 1")
    resolved, every = simulation(base, _overrides(overrides), every, where=where)
    outcome, series = record(resolved, every)
    tmp = Path(tempfile.mkdtemp(prefix="jaxsim-"))
    try:
        path = tmp / "simulate.h5"
        store.write_run(path, series, resolved, outcome, every)
        return dataset(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def converge(study, *, cells: int = 8, overrides: Mapping[str, Any] | None = None,
             devices: int | None = None, progress: bool = False) -> dict[str, Any]:
    """Is the study's dt fine enough? ``cells`` random cells (drawn from its seed) rerun at
    dt/2 and dt/4, as ``jaxsim converge``; returns its report, the dict that
    ``jaxsim converge -o OUT.json`` writes (``docs/json.md``)."""
    if isinstance(cells, bool) or not isinstance(cells, int) or cells < 1:
        raise JaxsimError(f"cells={cells!r}: must be a whole number ≥ 1")
    s = load_study(study, overrides)
    if progress:
        print(f"jaxsim converge: {min(cells, s.n_cells)} of {s.n_cells} cells of {s.source}, "
              f"{s.trials_per_cell} trials each, at dt, dt/2, dt/4", file=sys.stderr,
              flush=True)
    return run_converge(s, cells, devices)


# --- studies, overrides and Datasets ----------------------------------------------------

def load_study(study, overrides: Mapping[str, Any] | None = None,
               origin: str = OVERRIDES) -> study_mod.Study:
    """A checked :class:`~jaxsim.engine.study.Study` from a study file's path or a dict of
    the same structure; ``overrides`` replace ``[params]`` (messages call them ``origin``)."""
    overrides = _overrides(overrides)
    if isinstance(study, Mapping):
        doc, text = _document(study)
        return study_mod.from_dict(doc, text=text, overrides=overrides, origin=origin)
    return study_mod.load(_path(study), overrides, origin=origin)


def _path(study) -> Path:
    if isinstance(study, (str, os.PathLike)):
        return Path(study)
    raise JaxsimError(f"study={study!r:.60}: give a study file's path or a dict with its "
                      f"tables (name, seed, trials_per_cell, params, grid, …)")


def _overrides(overrides) -> dict[str, Any]:
    if overrides is None:
        return {}
    if not isinstance(overrides, Mapping):
        raise JaxsimError(f"overrides={overrides!r:.60}: must be a dict of parameter names "
                          f"and values")
    return {str(k): _plain(v) for k, v in overrides.items()}


def _plain(v):
    """A value as TOML would give it: NumPy scalars as Python ones, tuples as lists."""
    if hasattr(v, "item") and not isinstance(v, (str, bytes)) and getattr(v, "ndim", 0) == 0:
        return v.item()
    if isinstance(v, (list, tuple)) or (hasattr(v, "tolist") and not isinstance(v, str)):
        return [_plain(x) for x in (v.tolist() if hasattr(v, "tolist") else v)]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


def _document(study: Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """A dict study as the document and text of the study file it stands for: the text is
    stored in the result file (and read back to replay a falsify case), so a dict study's
    file is the file of the same study written as TOML."""
    doc = _plain(study)
    try:
        text = to_toml(doc)
        if tomllib.loads(text) == doc:
            return doc, text
    except (TypeError, ValueError, tomllib.TOMLDecodeError):
        pass
    return doc, ""  # a value TOML cannot hold: refused by the study's own checks


_BARE = re.compile(r"[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
                if math.isinf(v) else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"{v!r} has no TOML form")


def to_toml(doc: Mapping[str, Any]) -> str:
    """A study document (scalars, then tables of values) as TOML text."""
    top = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, Mapping)]
    tables = [f"\n[{_key(k)}]\n" + "".join(f"{_key(a)} = {_value(x)}\n" for a, x in v.items())
              for k, v in doc.items() if isinstance(v, Mapping)]
    return "\n".join(top) + "\n" + "".join(tables)


def dataset(path: Path):
    """The result file at ``path`` as an :class:`xarray.Dataset`, loaded into memory."""
    try:
        import xarray as xr
    except ImportError:
        raise JaxsimError("jaxsim's Python API returns xarray Datasets: install the xarray "
                          "extra, pip install 'jaxsim[xarray]' (xarray and h5netcdf)") from None
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return ds.load()
    except ValueError as e:
        if "h5netcdf" not in str(e):
            raise
        raise JaxsimError("jaxsim's Python API reads its files with h5netcdf: install the "
                          "xarray extra, pip install 'jaxsim[xarray]'") from None


def _into_dataset(out, run: Callable[[Path], bool]):
    """Run into ``out`` (or a temporary file, removed after) and return the file's Dataset."""
    if out is not None:
        out = Path(out)
        run(out)
        return dataset(out)
    tmp = Path(tempfile.mkdtemp(prefix="jaxsim-"))
    try:
        path = tmp / "result.h5"  # not the study's name, which may be longer than a file's
        run(path)
        return dataset(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- outputs ------------------------------------------------------------------------------

def check_output(out: Path, resume: bool, overwrite: bool, kind: str,
                 words: Mapping[str, str] = WORDS) -> None:
    """Refuse, before any work, an output that may not be written: an existing file without
    resume or overwrite, resuming nothing, overwriting another kind, a file a resume would
    refuse (checked read-only: a refused file keeps every byte). ``words``: how messages name
    the options (the command line: ``--resume``, ``--overwrite``)."""
    outputs.check_name(out)
    outputs.check_hdf5_name(out)
    exists = os.path.lexists(out)
    if exists and not (resume or overwrite):
        if not os.path.isfile(out) or os.path.isdir(out):
            outputs.check_output(out, kind, False, words["overwrite"])  # a directory, a device
        raise JaxsimError(f"{out}: exists; use {words['resume']} to continue it or "
                          f"{words['overwrite']} to replace it")
    if resume and not exists:
        raise JaxsimError(f"{out}: no such file to resume")
    if overwrite:
        outputs.check_output(out, kind, True, words["overwrite"])
    if resume:
        store.open_jaxsim(out, kind).close()


# --- what the commands run ----------------------------------------------------------------

def n_workers(s: study_mod.Study, workers: int | None, devices: int | None = None,
              dask: str | None = None) -> int:
    """Worker processes for a sweep: ``workers``, or by default one per core for a study
    worth their start (1.5–4 s: small studies run in this process); 0 with ``dask`` or
    ``devices``, and for an adaptive study (its rounds run on the local devices)."""
    if dask or devices:
        return 0
    if workers is not None:
        return workers
    if s.adaptive is not None:
        return 0
    steps = max(st.n_steps for st in configurations(s)[2].values())
    return (workers_mod.default_workers()
            if s.n_trials * steps >= workers_mod.MIN_TRIAL_STEPS else 0)


def executor(s: study_mod.Study, n: int, block: int | None) -> workers_mod.ProcessExecutor:
    """The executor for ``n`` workers: no more workers than the study has blocks."""
    per_device = block_size(s.n_trials, n, block, "cpu")
    return workers_mod.ProcessExecutor(min(n, -(-s.n_trials // per_device)))


def _devices(n: int | None, word: str) -> int:
    from .engine import devices

    if n is not None:
        have = len(devices.local())
        if not 1 <= n <= have:
            raise JaxsimError(f"{word}{n}: this machine has {have} device(s); choose 1 to "
                              f"{have}")
    return len(devices.local(n))


def _count(value, key: str, lo: int) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                              or value < lo):
        raise JaxsimError(f"{key}={value!r}: must be a whole number ≥ {lo}")


def run_sweep(s: study_mod.Study, out: Path, *, resume: bool = False, overwrite: bool = False,
              block: int | None = None, devices: int | None = None, workers: int | None = None,
              dask: str | None = None, max_trials: int | None = None, progress: bool = False,
              interrupt: Interrupt | None = None, stops=None, on_start=None, started=None,
              check: Callable[[], None] | None = None,
              words: Mapping[str, str] = WORDS) -> bool:
    """Run the study ``s`` into ``out``; True when the file is complete (``jaxsim sweep``).

    The command line passes what it adds: ``interrupt`` and ``stops()`` (its signal
    handling, a context manager), ``on_start()`` (the line naming the file), ``started``
    (worker processes started as it began) and ``check()`` (the output checks, in its words).
    Without them nothing handles a signal: a KeyboardInterrupt (or ``interrupt`` requested
    by the caller) stops the sweep, after which ``out`` holds every finished cell."""
    from .engine.sweep import execute

    for key, value, lo in (("workers", workers, 0), ("devices", devices, 1),
                           ("block", block, 1), ("max_trials", max_trials, 1)):
        _count(value, key, lo)
    if workers is not None and (dask or devices):
        raise JaxsimError(f"workers={workers} with {'dask' if dask else 'devices'}="
                          f"{dask or devices}: choose one (each worker process has one device)")
    out = Path(out)
    n = n_workers(s, workers, devices, dask)
    if dask or n:
        n_devices = devices or 1
    else:
        n_devices = _devices(devices, words["devices"])
    per_device = block_size(s.n_trials, max(n, 1) * n_devices, block,
                            "cpu" if dask or n else _platform())
    pl = plan(s, max_trials or DEFAULT_MAX_TRIALS, per_device)
    check = check or (lambda: check_output(out, resume, overwrite, "sweep", words))
    check()  # before the lock: a refused output gets no lock file beside it
    with outputs.WriterLock(out):  # one writer per file, for the whole run
        check()  # and again as the file is now, under the lock
        intr = interrupt or Interrupt()
        if dask:
            engine = cluster.connect(dask, n_devices)
        elif n:
            engine = started or executor(s, n, block)
        else:
            engine = contextlib.nullcontext()
        with engine as ex, (stops() if stops else contextlib.nullcontext()):
            return execute(pl, out, resume, per_device, n_devices, progress, intr, ex,
                           on_start=on_start or _writing(out, resume, progress))


def _platform() -> str:
    from .engine import devices

    return devices.platform()


def _writing(out: Path, resume: bool, progress: bool):
    def say():
        if progress:
            print(f"{'resuming' if resume else 'writing'} {out}", file=sys.stderr, flush=True)
    return say


def run_edge(s: study_mod.Study, out: Path, *, resume: bool = False, overwrite: bool = False,
             block: int | None = None, devices: int | None = None, dask: str | None = None,
             max_trials: int | None = None, progress: bool = False,
             interrupt: Interrupt | None = None, stops=None, on_start=None,
             check: Callable[[], None] | None = None,
             words: Mapping[str, str] = WORDS) -> bool:
    """Trace the edge of ``s`` into ``out``; True when complete (``jaxsim edge``). The
    command line's additions are those of :func:`run_sweep`."""
    from .engine.trace import edge_plan, execute

    for key, value in (("devices", devices), ("block", block), ("max_trials", max_trials)):
        _count(value, key, 1)
    if s.edge is None:
        raise JaxsimError(f"{s.source}: no [edge] table; `jaxsim edge` needs one with "
                          f"along, lo and hi (see docs/edge.md)")
    out = Path(out)
    n_devices = (devices or 1) if dask else _devices(devices, words["devices"])
    first_round = math.prod(len(v) for v in s.base_grid.values()) * s.edge.probes
    per_device = block_size(first_round * s.trials_per_cell, n_devices, block)
    ep = edge_plan(s, max_trials or DEFAULT_MAX_TRIALS, per_device)
    check = check or (lambda: check_output(out, resume, overwrite, "edge", words))
    check()  # before the lock: a refused output gets no lock file beside it
    with outputs.WriterLock(out):  # one writer per file, for the whole trace
        check()
        intr = interrupt or Interrupt()
        engine = cluster.connect(dask, n_devices) if dask else contextlib.nullcontext()
        with engine as ex, (stops() if stops else contextlib.nullcontext()):
            return execute(ep, out, resume, per_device, n_devices, progress, intr, ex,
                           on_start=on_start or _writing(out, resume, progress))


def run_falsify(pb, out: Path, overrides: Mapping[str, Any], *, resume: bool = False,
                overwrite: bool = False, progress: bool = False,
                interrupt: Interrupt | None = None, stops=None,
                check: Callable[[], None] | None = None,
                words: Mapping[str, str] = WORDS,
                on_start: Callable[[], None] | None = None) -> bool:
    """Search the worst case of the falsify problem ``pb`` into ``out``; True when complete
    (``jaxsim falsify``). The command line's additions are those of :func:`run_sweep`."""
    from .engine import falsify as F

    out = Path(out)
    check = check or (lambda: check_output(out, resume, overwrite, "falsify", words))
    check()  # before the lock: a refused output gets no lock file
    with outputs.WriterLock(out):  # one writer per file, for the whole search
        check()  # and again as the file is now
        if resume:
            with store.open_jaxsim(out, "falsify") as f:
                if f.attrs.get("fingerprint") != pb.fingerprint():
                    raise JaxsimError(
                        f"{out}: made by another study or other settings (study "
                        f"{f.attrs.get('study_name')!r}); refusing to resume it with "
                        f"{pb.study.source}. Use {words['overwrite']} or another "
                        f"{words['out']}")
        else:
            srch = pb.search
            attrs = {k: v for k, v in pb.resolved.items() if k not in srch.bounds}
            attrs.update(study_name=pb.study.name, study_description=pb.study.description,
                         study_text=pb.text, study_source=pb.study.source,
                         study_overrides=json.dumps(dict(overrides)), seed=pb.study.seed,
                         fingerprint=pb.fingerprint(), maximize=srch.maximize,
                         optimizer=srch.optimizer, budget=srch.budget,
                         population=srch.population, restarts=srch.restarts,
                         noise=srch.noise, noise_segments=srch.noise_segments,
                         noise_channels=",".join(srch.noise_channels),
                         threshold=srch.threshold if srch.threshold is not None
                         else float("nan"),
                         bounds=json.dumps(srch.bounds))
            falsify_file.create_falsify(out, pb, attrs)
        if on_start is not None:
            on_start()
        srch = pb.search
        intr = interrupt or Interrupt()
        with store.open_jaxsim(out, "falsify", mode="r+") as f, \
                (stops() if stops else contextlib.nullcontext()):
            left = srch.restarts * srch.generations - int(f["generations_done"][()].sum())
            bar = Progress(left * srch.population, progress)
            complete = F.run(pb, f, intr, lambda r, g: bar.update(srch.population))
            bar.close()
        return complete


def simulation(base: Mapping[str, Any], overrides: Mapping[str, Any], every: int | None,
               *, origin: str = OVERRIDES, where: str | None = None,
               every_word: str = "every=") -> tuple[dict[str, Any], int]:
    """The parameters of one recorded trial (``jaxsim simulate``): ``base`` (a study's
    ``[params]`` and seed) with ``overrides`` (refused as ``origin``'s; the whole checked as
    ``where``'s), and the steps between samples, ``every`` (default every 10 ms).
    :func:`record` runs it."""
    from .model import params

    given = dict(base)
    for key, value in overrides.items():  # an override is refused as the override's
        params.check_value(key, value, origin)
    given.update(overrides)
    resolved = params.resolve(given, where=where or origin)
    n_steps = params.static_for(resolved).n_steps
    if every is not None and every > n_steps:
        raise JaxsimError(f"{every_word}{every}: more than the run's {n_steps} steps; choose "
                          f"1 to {n_steps}")
    return resolved, every or max(1, round(0.01 / resolved["dt"]))


def record(resolved: Mapping[str, Any], every: int) -> tuple[dict, dict]:
    """Run the trial of :func:`simulation`: (outcome, series)."""
    from .engine import record as R

    return R.simulate(resolved, every)


def run_converge(s: study_mod.Study, cells: int, devices: int | None = None) -> dict[str, Any]:
    """The report of ``jaxsim converge`` for ``cells`` random cells of ``s``."""
    from .engine import converge as C

    return C.converge(s, cells, devices)
