"""HDF5 files: the recorded run of ``simulate``/``reproduce`` and the maps of ``sweep``.

Every file carries its provenance as root attributes: every resolved parameter under its
parameter name, the jaxsim and jax versions, and ``jaxsim_kind`` ("run" or "sweep"), by
which jaxsim recognises its own files. No creation time: the same run gives the same bytes.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from ..errors import JaxsimError
from ..model import params as P
from ..model.maps import INTERVAL_FIELDS, MAP_FIELDS, MAP_META
from ..model.metrics import OUTCOME_FIELDS, OUTCOME_META
from ..version import __version__


def provenance(kind: str) -> dict[str, Any]:
    import jax

    # no wall-clock time: the same study gives the same bytes, so a regenerated result that
    # did not change leaves a checkout clean
    return {"jaxsim_kind": kind, "jaxsim_version": __version__, "jax_version": jax.__version__}


# (units, long name) of the time series of a run file
SERIES_META = {
    "t": ("s", "time"), "x": ("m", "x"), "y": ("m", "y"), "theta": ("rad", "heading θ"),
    "x_ref": ("m", "reference x_r"), "y_ref": ("m", "reference y_r"),
    "theta_ref": ("rad", "reference heading θ_r"), "x_hat": ("m", "estimate x̂"),
    "y_hat": ("m", "estimate ŷ"), "theta_hat": ("rad", "estimated heading θ̂"),
    "v": ("m/s", "linear velocity v"), "w": ("rad/s", "angular velocity w"),
    "v_ref": ("m/s", "reference v_r"), "w_ref": ("rad/s", "reference w_r"),
    "tau_hat": ("s", "delay estimate τ̂"), "z_x": ("m", "measured x (delayed, noisy)"),
    "z_y": ("m", "measured y (delayed, noisy)"), "z_theta": ("rad", "measured θ (delayed, noisy)"),
}


def meta(name: str) -> tuple[str, str] | None:
    """(units, long name) of a dataset of a jaxsim file (CF conventions), or None."""
    for table in (OUTCOME_META, MAP_META, SERIES_META):
        if name in table:
            return table[name]
    if name == "trial":
        return "1", "trial index within the cell"
    key = P.ALIASES.get(name, (name,))[0]
    if key in P.SPECS:
        unit = P.SPECS[key].unit
        unit = {"-": "1", "deg": "degree"}.get(unit, unit)
        return unit, f"{name}: {P.SPECS[key].doc}" if name in P.ALIASES else P.SPECS[key].doc
    return None


def describe(f: h5py.File) -> None:
    """Label every dataset of ``f`` with ``units`` and ``long_name`` where known."""
    for name, d in f.items():
        m = meta(name)
        if m is not None:
            d.attrs["units"], d.attrs["long_name"] = m


def write_attrs(obj, values: Mapping[str, Any]) -> None:
    for k, v in values.items():
        obj.attrs[k] = v if isinstance(v, (str, bool, int, float, np.ndarray)) else str(v)


@contextmanager
def atomic_create(path: Path) -> Iterator[h5py.File]:
    """Write a new HDF5 file under a temporary name and move it into place only when
    complete, so that no half-written file is ever left at ``path``."""
    path = Path(path)
    if path.is_dir():
        raise JaxsimError(f"{path}: is a directory; give a file name")
    tmp = path.with_name(path.name + ".part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(tmp, "w")
    except OSError as e:
        raise JaxsimError(f"{path}: cannot write here ({e.strerror or e})") from None
    try:
        with f:
            yield f
        try:
            os.replace(tmp, path)
        except OSError as e:
            raise JaxsimError(f"{path}: cannot write here ({e.strerror or e})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_run(path: Path, series: Mapping[str, np.ndarray], resolved: Mapping[str, Any],
              outcome: Mapping[str, Any], every: int) -> None:
    """The file of one recorded trial: 1-D root datasets over time, parameters as attributes."""
    with atomic_create(path) as f:
        for name, values in series.items():
            f.create_dataset(name, data=np.asarray(values))
        f["t"].make_scale("t")  # the dimension of every series (xarray opens it as such)
        for name in series:
            if name != "t":
                f[name].dims[0].attach_scale(f["t"])
        describe(f)
        write_attrs(f, provenance("run"))
        write_attrs(f, resolved)
        f.attrs["every"] = every
        write_attrs(f, {f"metric_{k}": v for k, v in outcome.items()})


def open_jaxsim(path: Path, kind: str | None = None, mode: str = "r") -> h5py.File:
    """Open a file that jaxsim wrote, or raise a one-line JaxsimError saying why not."""
    path = Path(path)
    if not path.exists():
        raise JaxsimError(f"{path}: no such file")
    if not h5py.is_hdf5(path):
        raise JaxsimError(f"{path}: not an HDF5 file")
    try:
        f = h5py.File(path, mode)
    except OSError as e:
        raise JaxsimError(f"{path}: cannot open the HDF5 file ({e})") from None
    found = f.attrs.get("jaxsim_kind")
    if found is None or (kind is not None and found != kind):
        f.close()
        what = "a jaxsim result" if kind is None else f"a jaxsim {kind} file"
        raise JaxsimError(f"{path}: not {what} (no jaxsim_kind={kind or 'run|sweep|edge'} attribute)")
    problem = _damage(f, found)
    if problem:
        f.close()
        raise JaxsimError(f"{path}: damaged jaxsim {found} file: {problem}; rerun it with "
                          f"--overwrite")
    return f


def _damage(f: h5py.File, kind: str) -> str | None:
    """What is missing or misshapen in a file that says jaxsim wrote it (None: intact)."""
    if kind == "run":
        missing = [k for k in ("t", "x", "y", "theta", "tau_hat") if k not in f]
        return f"no dataset {missing[0]!r}" if missing else None
    if kind == "edge":
        return _edge_damage(f)
    for a in ("axes", "trials_per_cell", "seed", "study_name"):
        if a not in f.attrs:
            return f"no attribute {a!r}"
    axes = axis_names(f)
    shape = []
    for a in axes:
        if a not in f or f[a].ndim != 1:
            return f"no 1-D axis dataset {a!r}"
        shape.append(f[a].shape[0])
    trials = int(f.attrs["trials_per_cell"])
    maps = list(MAP_FIELDS) + map_extras(f.attrs)
    for name, shp in ([("done", tuple(shape))] + [(m, tuple(shape)) for m in maps]
                      + [(k, tuple(shape) + (trials,)) for k in OUTCOME_FIELDS]):
        if name not in f:
            return f"no dataset {name!r}"
        if f[name].shape != shp:
            return f"dataset {name!r} has shape {f[name].shape}, expected {shp}"
    return None


# --- sweep files -------------------------------------------------------------------------
# Flat at the root, readable as a labelled xarray Dataset (engine="h5netcdf"): one coordinate
# dataset per axis (a dimension scale named as the parameter) and `trial`; per-trial
# variables over (*axes, trial); maps and `done` over (*axes). All datasets are contiguous and
# allocated when the file is created, so writing results later changes raw data only, never
# the file's structure: a sweep killed at any moment leaves a readable file.

PER_TRIAL_BOOL = ("stable", "diverged")
# An adaptive sweep's per-cell state: trials run (the first n_trials of the trial axis; the
# rest stay NaN, and False for the booleans) and, for the decide rule, the SPRT's answer.
ADAPTIVE_FIELDS = {"n_trials": np.int32, "decision": np.int8}


def map_extras(attrs: Mapping[str, Any]) -> list[str]:
    """The per-cell datasets a sweep file has beyond MAP_FIELDS and ``done``, from its
    attributes: intervals when it has a ``confidence`` (files written before intervals have
    none), ``n_trials`` (and ``decision``) when it is adaptive."""
    extras = list(INTERVAL_FIELDS) if "confidence" in attrs else []
    rule = attrs.get("adaptive")
    if rule:
        extras += ["n_trials"] + (["decision"] if rule == "decide" else [])
    return extras


def axis_names(f: h5py.File) -> list[str]:
    """The grid's axes of a sweep file, in order (the one reader of the ``axes`` attribute)."""
    return [a for a in str(f.attrs["axes"]).split(",") if a]


def axis_values(f: h5py.File) -> dict[str, np.ndarray]:
    """Each axis's values: floats, or an object array of str for a choice-valued axis."""
    out = {}
    for a in axis_names(f):
        v = f[a][()]
        if v.dtype.kind in "OS":
            v = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in v], dtype=object)
        out[a] = v
    return out


def _early(fill) -> h5py.h5p.PropDCID:
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_ALLOC)
    return dcpl


def create_sweep(path: Path, axes: Mapping[str, np.ndarray], trials: int, dtype,
                 attrs: Mapping[str, Any]) -> None:
    """Lay out a sweep file with every dataset allocated; ``done`` all false."""
    shape = tuple(len(v) for v in axes.values())
    dims = tuple(axes) + ("trial",)
    with atomic_create(path) as f:
        scales = {}
        for name, values in {**axes, "trial": np.arange(trials)}.items():
            values = np.asarray(values)
            if values.dtype.kind == "O":
                values = values.astype(h5py.string_dtype())
            scales[name] = f.create_dataset(name, data=values)
            scales[name].make_scale(name)

        def make(name, shp, dt, fill, dim_names):
            d = f.create_dataset(name, shape=shp, dtype=dt, fillvalue=fill, dcpl=_early(fill))
            for i, dn in enumerate(dim_names):
                d.dims[i].attach_scale(scales[dn])
            return d

        for name in OUTCOME_FIELDS:
            boolean = name in PER_TRIAL_BOOL
            make(name, shape + (trials,), np.bool_ if boolean else dtype,
                 False if boolean else np.nan, dims)
        for name in MAP_FIELDS:
            make(name, shape, dtype, np.nan, dims[:-1])
        for name in map_extras(attrs):
            if name in ADAPTIVE_FIELDS:
                make(name, shape, ADAPTIVE_FIELDS[name], 0, dims[:-1])
            else:
                make(name, shape, dtype, np.nan, dims[:-1])
        make("done", shape, np.bool_, False, dims[:-1])
        describe(f)
        write_attrs(f, provenance("sweep"))
        write_attrs(f, attrs)
        f.attrs["complete"] = False


# --- edge files ---------------------------------------------------------------------------
# Flat at the root and xarray-readable like a sweep file: one coordinate per base axis, plus
# `round` and `probe`; the traced edge and its bracket over the base axes; every probe over
# (*base axes, round, probe). Allocated in full when the file is created (the number of rounds
# is bounded in advance), so a trace killed at any moment leaves a readable file; `round_done`
# says which rounds are in it.

EDGE_MAPS = ("edge", "edge_lo", "edge_hi")  # float, NaN where not found
EDGE_FLAGS = ("found", "monotone")  # bool
EDGE_COUNTS = ("trials", "rounds")  # int64: trials run and rounds used, per base cell
# per probe: the value tried, its fraction of counting trials, and the two counts behind it
# (the hook for per-probe confidence intervals)
PROBE_FIELDS = ("probe_value", "probe_fraction", "probe_trials", "probe_successes")


def _edge_damage(f: h5py.File) -> str | None:
    for a in ("axes", "trials_per_cell", "seed", "study_name", "edge_along"):
        if a not in f.attrs:
            return f"no attribute {a!r}"
    shape = []
    for a in axis_names(f):
        if a not in f or f[a].ndim != 1:
            return f"no 1-D axis dataset {a!r}"
        shape.append(f[a].shape[0])
    for a in ("round", "probe"):
        if a not in f or f[a].ndim != 1:
            return f"no 1-D axis dataset {a!r}"
    probe_shape = tuple(shape) + (f["round"].shape[0], f["probe"].shape[0])
    intervals = list(INTERVAL_FIELDS) if "confidence" in f.attrs else []  # (older: none)
    for name, shp in ([(k, tuple(shape)) for k in EDGE_MAPS + EDGE_FLAGS + EDGE_COUNTS]
                      + [(k, probe_shape) for k in PROBE_FIELDS + tuple(intervals)]
                      + [("round_done", (f["round"].shape[0],))]):
        if name not in f:
            return f"no dataset {name!r}"
        if f[name].shape != shp:
            return f"dataset {name!r} has shape {f[name].shape}, expected {shp}"
    return None


EDGE_META = {
    "edge": "the edge: midpoint of the final bracket (NaN: not found in [lo, hi])",
    "edge_lo": "lower end of the final bracket", "edge_hi": "upper end of the final bracket",
    "found": "the criterion changes inside [lo, hi]",
    "monotone": "no round saw the criterion flip more than once across its probes",
    "trials": "trials run for the base cell", "rounds": "rounds used for the base cell",
    "probe_value": "value tried",
    "probe_fraction": "fraction of the probe's trials meeting the criterion",
    "probe_trials": "trials of the probe", "probe_successes": "trials meeting the criterion",
    "round_done": "round finished", "round": "round of the k-section",
    "probe": "probe within the round",
}


def create_edge(path: Path, axes: Mapping[str, np.ndarray], rounds: int, probes: int,
                attrs: Mapping[str, Any]) -> None:
    """Lay out an edge file with every dataset allocated; no round done."""
    with atomic_create(path) as f:
        scales = {}
        for name, values in {**axes, "round": np.arange(rounds),
                             "probe": np.arange(probes)}.items():
            values = np.asarray(values)
            if values.dtype.kind == "O":
                values = values.astype(h5py.string_dtype())
            scales[name] = f.create_dataset(name, data=values)
            scales[name].make_scale(name)
        base_dims = tuple(axes)
        probe_dims = base_dims + ("round", "probe")

        def make(name, dims, dt, fill):
            shp = tuple(len(scales[d]) for d in dims)
            d = f.create_dataset(name, shape=shp, dtype=dt, fillvalue=fill, dcpl=_early(fill))
            for i, dn in enumerate(dims):
                d.dims[i].attach_scale(scales[dn])
            return d

        for name in EDGE_MAPS:
            make(name, base_dims, np.float64, np.nan)
        for name in EDGE_FLAGS:
            make(name, base_dims, np.bool_, False)
        for name in EDGE_COUNTS:
            make(name, base_dims, np.int64, 0)
        make("probe_value", probe_dims, np.float64, np.nan)
        make("probe_fraction", probe_dims, np.float64, np.nan)
        make("probe_trials", probe_dims, np.int64, 0)
        make("probe_successes", probe_dims, np.int64, 0)
        if "confidence" in attrs:  # each probe's intervals, as a sweep file's cells have
            for name in INTERVAL_FIELDS:
                make(name, probe_dims, np.float64, np.nan)
        make("round_done", ("round",), np.bool_, False)
        describe(f)
        along = meta(str(attrs.get("edge_along", "")))
        for name, text in EDGE_META.items():
            unit = along[0] if name in ("edge", "edge_lo", "edge_hi", "probe_value") and along \
                else "1"
            f[name].attrs["units"], f[name].attrs["long_name"] = unit, text
        write_attrs(f, provenance("edge"))
        write_attrs(f, attrs)
        f.attrs["complete"] = False
