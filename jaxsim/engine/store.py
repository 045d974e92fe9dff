"""HDF5 files: the recorded run of ``simulate``/``reproduce`` and the maps of ``sweep``.

Every file carries its provenance as root attributes: every resolved parameter under its
parameter name, the jaxsim and jax versions, and ``jaxsim_kind`` ("run", "sweep", "edge" or
"falsify"), by which jaxsim recognises its own files. No creation time: the same run gives the
same bytes.
"""

from __future__ import annotations

import json
import math
import os
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import h5py
import numpy as np

from ..errors import JaxsimError
from ..model import params as P, registry
from ..model.maps import (INTERVAL_FIELDS, LAYOUT_VERSION, LEGACY_MAPS, MAP_META, map_fields,
                          map_meta)
from ..model.outcomes import OUTCOME_FIELDS, OUTCOME_META
from ..version import __version__
from . import outputs


def provenance(kind: str, values: Mapping[str, Any] | None = None,
               axes: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What every file says of where it came from. JAX's version from its package metadata (a
    sweep's parent writes the file without importing JAX). With the run's parameters
    (``values`` fixed, ``axes`` swept), also ``components``: the components that made it, each
    with its module and version (JSON text, :func:`jaxsim.model.registry.used`)."""
    from importlib.metadata import version

    out = {"jaxsim_kind": kind, "jaxsim_version": __version__, "jax_version": version("jax"),
           "created": created()}
    if values is not None:
        out["components"] = json.dumps(registry.used(values, axes or {}))
    return out


def components_of(f: h5py.File) -> list[dict[str, str]] | None:
    """The components a file records (attribute ``components``), None for a file made
    before they were recorded (or one whose attribute is not jaxsim's JSON)."""
    text = f.attrs.get("components")
    if isinstance(text, bytes):
        text = text.decode()
    try:
        out = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        return None
    return out if isinstance(out, list) else None


def created() -> str:
    """When a file is created, ISO 8601 in UTC to the second: now, or the time
    ``SOURCE_DATE_EPOCH`` names where it is set (the reproducible-builds convention:
    benchmarks/make_results.sh sets it to the last commit of the code and the studies, so
    that a regenerated result that did not change is the same bytes)."""
    import time

    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    t = int(epoch) if epoch.isdigit() else int(time.time())
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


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
    if map_meta(name) is not None:  # a metric registered from outside the package
        return map_meta(name)
    if name == "trial":
        return "1", "trial index within the cell"
    key = P.members(name)[0]
    if key in P.SPECS:
        unit = P.SPECS[key].unit
        unit = {"-": "1", "deg": "degree"}.get(unit, unit)
        if name in P.ALIASES:  # L sets L1, L2, L3: say so, not L1's meaning alone
            members = P.ALIASES[name]
            return unit, (f"{name}: sets {', '.join(members)} to one value ("
                          + "; ".join(f"{m}: {P.SPECS[m].doc}" for m in members) + ")")
        return unit, P.SPECS[key].doc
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
    """Write a new HDF5 file under a hidden temporary name and move it into place only when
    complete, so that no half-written file is ever left at ``path``. The caller has applied
    the output rule (:func:`jaxsim.engine.outputs.check_output`)."""
    path = Path(path)
    outputs.check_name(path)
    if path.is_dir():
        raise JaxsimError(f"{path}: is a directory; give a file name")
    with outputs.temporary(path) as tmp:
        with outputs.refusals(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            f = h5py.File(tmp, "w")
        with outputs.refusals(path), f:
            yield f
        outputs.place(tmp, path)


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
        write_attrs(f, provenance("run", resolved))
        write_attrs(f, resolved)
        f.attrs["every"] = every
        write_attrs(f, {f"metric_{k}": v for k, v in outcome.items()})


def open_jaxsim(path: Path, kind: str | None = None, mode: str = "r") -> h5py.File:
    """Open a file that jaxsim wrote, or raise a one-line JaxsimError saying why not.

    Read-only opens take no HDF5 file lock, so a file that a sweep is writing can be read (its
    ``done`` flags are written last); everything a reader reads is checked first
    (:func:`_damage`): structure, shapes, dtypes, attribute types, and that every cell marked
    done holds data. Any other failure of HDF5 on a damaged file is the same one line."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise JaxsimError(f"{path}: no such file") from None
    except OSError as e:
        raise outputs.os_error(path, e, "cannot read it") from None
    if stat.S_ISDIR(st.st_mode):
        raise JaxsimError(f"{path}: is a directory, not an HDF5 file")
    if not stat.S_ISREG(st.st_mode):
        raise JaxsimError(f"{path}: is not a regular file (a FIFO, device or socket)")
    if not os.access(path, os.R_OK):
        raise JaxsimError(f"{path}: cannot read it (permission denied)")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(8)
    except OSError as e:
        raise outputs.os_error(path, e, "cannot read it") from None
    if magic != b"\x89HDF\r\n\x1a\n" and not h5py.is_hdf5(path):
        raise JaxsimError(f"{path}: not an HDF5 file")
    try:
        f = h5py.File(path, mode, locking=False) if mode == "r" else h5py.File(path, mode)
    except OSError as e:
        raise JaxsimError(f"{path}: cannot open the HDF5 file "
                          f"({' '.join(str(e).split())[:200]})") from None
    except Exception as e:
        raise JaxsimError(f"{path}: damaged HDF5 file ({type(e).__name__}: "
                          f"{' '.join(str(e).split())[:200]})") from None
    try:
        try:
            odd = _odd_types(f)
            if odd:
                raise JaxsimError(f"{path}: damaged HDF5 file ({odd})")
            found = _text_attr(f, "jaxsim_kind")
        except JaxsimError:
            raise
        except Exception as e:  # HDF5 failing on damaged metadata, in whatever way
            found = None
            problem = f"{type(e).__name__}: {' '.join(str(e).split())[:200]}"
            raise JaxsimError(f"{path}: damaged HDF5 file ({problem})") from None
        if found not in ("run", "sweep", "edge", "falsify") or (kind is not None
                                                                and found != kind):
            what = "a jaxsim result" if kind is None else f"a jaxsim {kind} file"
            raise JaxsimError(f"{path}: not {what} (no jaxsim_kind="
                              f"{kind or 'run|sweep|edge|falsify'} attribute)")
        try:
            problem = _damage(f, found)
        except Exception as e:  # HDF5 failing on damaged metadata, in whatever way
            problem = f"{type(e).__name__}: {' '.join(str(e).split())[:200]}"
        if problem:
            raise JaxsimError(f"{path}: damaged jaxsim {found} file: {problem}; rerun it with "
                              f"--overwrite")
    except BaseException:
        f.close()
        raise
    return f


@contextmanager
def reading(path: Path) -> Iterator[None]:
    """Around code that reads a validated file: what HDF5 raises on damage that the checks
    could not see (a data block that cannot be read) becomes the one-line JaxsimError."""
    try:
        yield
    except JaxsimError:
        raise
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, IndexError) as e:
        raise JaxsimError(f"{path}: damaged file ({type(e).__name__}: "
                          f"{' '.join(str(e).split())[:200]})") from None


# the HDF5 type classes jaxsim writes: reading another class (a damaged type message can turn a
# string into a variable-length sequence) can crash HDF5's conversion code, so it is refused
# from the type alone, before any value is read
_CLASSES = {h5py.h5t.INTEGER, h5py.h5t.FLOAT, h5py.h5t.STRING, h5py.h5t.ENUM}


def _odd_types(f: h5py.File) -> str | None:
    for name in f.attrs:
        aid = h5py.h5a.open(f.id, name.encode())
        if aid.get_type().get_class() not in _CLASSES:
            return f"attribute {name!r} has an HDF5 type jaxsim never writes"
    for name in f:
        if f.get(name, getclass=True) is not h5py.Dataset:
            continue  # each kind's checks say which groups it has
        if f[name].id.get_type().get_class() not in _CLASSES:
            return f"dataset {name!r} has an HDF5 type jaxsim never writes"
    return None


def _text_attr(f: h5py.File, name: str) -> str | None:
    v = f.attrs.get(name)
    return v if isinstance(v, str) else None


# attribute → the Python/NumPy types jaxsim writes (another tool saving the file back may
# change them, and a reader must not have to guess)
_SWEEP_ATTRS = {"axes": (str,), "study_name": (str,), "fingerprint": (str,),
                "trials_per_cell": (int, np.integer), "seed": (int, np.integer),
                "complete": (bool, np.bool_)}
_RUN_ATTRS = {"every": (int, np.integer), "trajectory": (str,)}
_RUN_SERIES = ("t", "x", "y", "theta", "tau_hat")


def _attr_problem(f: h5py.File, name: str, types: tuple) -> str | None:
    return _attr_problem_of(f.attrs, name, types)


def _attr_problem_of(attrs, name: str, types: tuple) -> str | None:
    if name not in attrs:
        return f"no attribute {name!r}"
    v = attrs[name]
    if not isinstance(v, types) or (types[0] is int and isinstance(v, (bool, np.bool_))):
        return (f"attribute {name!r} is {type(v).__name__} {v!r:.40}, expected "
                f"{types[0].__name__} (was the file saved by another tool?)")
    return None


def _param_problems(f: h5py.File) -> str | None:
    """Parameter attributes: a choice is text, anything else a real number."""
    from ..model import params as P

    for k, spec in P.SPECS.items():
        if k not in f.attrs:
            continue
        v = f.attrs[k]
        ok = (isinstance(v, str) if spec.is_choice else
              isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool))
        if not ok:
            return f"attribute {k!r} is {type(v).__name__} {v!r:.40}"
    return None


def _damage(f: h5py.File, kind: str) -> str | None:
    """What is missing, misshapen or of the wrong type in a file that says jaxsim wrote it, or
    what a cell marked done lacks (None: intact)."""
    if kind == "run":
        missing = [k for k in _RUN_SERIES if k not in f]
        if missing:
            return f"no dataset {missing[0]!r}"
        n = None
        for k in f:
            d = f[k]
            if not isinstance(d, h5py.Dataset) or d.ndim != 1 or d.dtype.kind not in "fiub":
                return f"{k!r} is not a 1-D numeric dataset"
            n = d.shape[0] if n is None else n
            if d.shape[0] != n:
                return f"dataset {k!r} has {d.shape[0]} samples, expected {n}"
        if not n:
            return "no samples"
        for name, types in _RUN_ATTRS.items():
            problem = _attr_problem(f, name, types)
            if problem:
                return problem
        for k in f.attrs:
            if k.startswith("metric_") and not isinstance(
                    f.attrs[k], (bool, int, float, np.bool_, np.integer, np.floating)):
                return f"attribute {k!r} is not a number"
        return _param_problems(f)
    if kind == "edge":
        return _edge_damage(f)
    if kind == "falsify":
        for a in ("study_text", "study_overrides", "fingerprint"):
            if a not in f.attrs:
                return f"no attribute {a!r}"
        missing = [k for k in ("x", "objective", "generations_done", "best_x",
                               "best_objective") if k not in f]
        return f"no dataset {missing[0]!r}" if missing else None
    for name, types in _SWEEP_ATTRS.items():
        if name == "fingerprint" and name not in f.attrs:
            continue  # the resume check names a missing fingerprint itself
        problem = _attr_problem(f, name, types)
        if problem:
            return problem
    problem = _param_problems(f)
    if problem:
        return problem
    axes = axis_names(f)
    if len(set(axes)) != len(axes):
        return f"attribute 'axes' repeats an axis: {f.attrs['axes']!r}"
    trials = int(f.attrs["trials_per_cell"])
    if trials < 1:
        return f"attribute 'trials_per_cell' is {trials}"
    shape = []
    for a in axes:
        if a not in f or not isinstance(f[a], h5py.Dataset) or f[a].ndim != 1:
            return f"no 1-D axis dataset {a!r}"
        if f[a].dtype.kind not in "fiuOS" or f[a].shape[0] < 1:
            return f"axis dataset {a!r} is empty or not numbers or text"
        if f[a].dtype.kind in "fiu" and not np.all(np.isfinite(f[a][()])):
            return f"axis dataset {a!r} holds a value that is not finite"
        shape.append(f[a].shape[0])
    shape = tuple(shape)
    problem = layout_problem(f.attrs)
    if problem:
        return problem
    extras = map_extras(f.attrs)
    for name, shp in ([("done", shape)] + [(m, shape) for m in list(map_names(f.attrs)) + extras]
                      + [(k, shape + (trials,)) for k in OUTCOME_FIELDS]):
        if name not in f or not isinstance(f[name], h5py.Dataset):
            return f"no dataset {name!r}"
        if f[name].shape != shp:
            return f"dataset {name!r} has shape {f[name].shape}, expected {shp}"
        want = "b" if name == "done" or name in PER_TRIAL_BOOL else "f"
        if name not in extras and f[name].dtype.kind != want:
            return f"dataset {name!r} has dtype {f[name].dtype}, expected " \
                   f"{'bool' if want == 'b' else 'floats'}"
    done = f["done"][()]
    if bool(f.attrs["complete"]) and not done.all():
        return "attribute 'complete' is true but not every cell is done"
    if done.any():  # a done cell holds its maps, and its first and last trial
        for m in ("stable_fraction", "diverged_fraction"):
            v = f[m][()][done] if m in f else None
            if v is not None and not np.all((v >= 0) & (v <= 1)):
                return f"a cell marked done has no {m} (dataset {m!r} not written)"
        # its first and last trial run: the last of the trial axis, or of an adaptive cell's
        # n_trials (the trials after them were never run and stay NaN)
        last = (np.clip(f["n_trials"][()].astype(np.int64), 1, trials) - 1 if "n_trials" in f
                else np.full(done.shape, trials - 1))
        for k in OUTCOME_FIELDS:
            if k in PER_TRIAL_BOOL:
                continue
            first = f[k][..., 0]
            v = (f[k][()] if "n_trials" in f or trials == 1
                 else f[k][..., [0, trials - 1]])  # h5py: strictly increasing indices
            lastv = (np.take_along_axis(v, last[..., None], axis=-1)[..., 0] if "n_trials" in f
                     else v[..., -1])
            if np.isnan(first[done]).any() or np.isnan(lastv[done]).any():
                return f"a cell marked done has no per-trial data (dataset {k!r} not written)"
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


def map_names(attrs: Mapping[str, Any]) -> tuple[str, ...]:
    """The map datasets of a sweep file: the names it was laid out with (attribute ``maps``,
    a JSON list, :data:`~jaxsim.model.maps.LAYOUT_VERSION` ≥ 1), or for a file written before
    the layout was versioned (no ``maps``) the frozen
    :data:`~jaxsim.model.maps.LEGACY_MAPS`. Every reader, checker and writer of a sweep file's
    maps takes this list, never the metric registry: a metric added later (built-in or from
    outside) leaves older files intact, and a resumed file keeps its own maps. (The attribute
    is checked by :func:`layout_problem`; a malformed one reads as the legacy list here.)"""
    if "maps" not in attrs:
        return LEGACY_MAPS
    names = _json_names(attrs["maps"])
    return LEGACY_MAPS if names is None else names


def _json_names(text) -> tuple[str, ...] | None:
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    try:
        names = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        return None
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        return None
    return tuple(names)


def layout_problem(attrs: Mapping[str, Any]) -> str | None:
    """What is wrong with a sweep file's ``maps`` and ``layout_version`` attributes (None:
    both well formed, or both absent as in a file written before them)."""
    if "maps" not in attrs and "layout_version" not in attrs:
        return None
    for name, other in (("maps", "layout_version"), ("layout_version", "maps")):
        if name not in attrs:
            return f"no attribute {name!r} (but one {other!r})"
    problem = _attr_problem_of(attrs, "layout_version", (int, np.integer))
    if problem:
        return problem
    version = int(attrs["layout_version"])
    if version < 1 or version > LAYOUT_VERSION:
        return (f"attribute 'layout_version' is {version}; this jaxsim reads layouts 1 to "
                f"{LAYOUT_VERSION} (a newer jaxsim wrote it?)")
    names = _json_names(attrs["maps"])
    if names is None:
        return f"attribute 'maps' is {attrs['maps']!r:.60}, expected a JSON list of names"
    if len(set(names)) != len(names):
        return f"attribute 'maps' repeats a name: {attrs['maps']!r:.60}"
    return None


def map_extras(attrs: Mapping[str, Any]) -> list[str]:
    """The per-cell datasets a sweep file has beyond its maps (:func:`map_names`) and
    ``done``, from its
    attributes: intervals when it has a ``confidence`` (files written before intervals have
    none), ``n_trials`` (and ``decision``) when it is adaptive."""
    extras = list(INTERVAL_FIELDS) if "confidence" in attrs else []
    rule = attrs.get("adaptive")
    if rule:
        extras += ["n_trials"] + (["decision"] if rule == "decide" else [])
    return extras


def axis_names(f: h5py.File) -> list[str]:
    """The grid's axes of a sweep file, in order (the one reader of the ``axes`` attribute)."""
    axes = f.attrs["axes"]
    if isinstance(axes, bytes):
        axes = axes.decode(errors="replace")
    return [a for a in str(axes).split(",") if a]


def axis_values(f: h5py.File) -> dict[str, np.ndarray]:
    """Each axis's values: floats, or an object array of str for a choice-valued axis."""
    out = {}
    for a in axis_names(f):
        v = f[a][()]
        if v.dtype.kind in "OS":
            v = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in v], dtype=object)
        out[a] = v
    return out


def boxes(start: int, stop: int, shape: tuple[int, ...]) -> list[tuple[tuple, int, int]]:
    """The flat C-order range [start, stop) of an array of ``shape`` as at most
    2·len(shape) − 1 boxes ``(index, a, b)``: ``index`` a tuple of slices selecting the
    elements at flat positions start + a … start + b − 1, which lie contiguous in C order
    (the box's shape is theirs, reshaped)."""
    if not shape:
        return [((), 0, 1)] if stop > start else []
    inner = math.prod(shape[1:])
    first, last = start // inner, (stop - 1) // inner
    if first == last:  # inside one row of the first axis: the rest of the axes decide
        return [((slice(first, first + 1),) + index, a, b)
                for index, a, b in boxes(start - first * inner, stop - first * inner,
                                         shape[1:])]
    out = []
    head = -(-start // inner) * inner  # the first whole row's flat start
    if head > start:
        out += boxes(start, head, shape)
    tail = stop // inner * inner  # the end of the last whole row
    if tail > head:
        full = tuple(slice(None) for _ in shape[1:])
        out.append(((slice(head // inner, tail // inner),) + full, head - start, tail - start))
    if stop > tail:
        out += [(index, a + tail - start, b + tail - start)
                for index, a, b in boxes(tail, stop, shape)]
    return out


def write_flat(d: h5py.Dataset, flat: np.ndarray, values) -> None:
    """``d`` at the flat C-order positions ``flat`` (a trial's global index in a per-trial
    dataset, a cell's flat index in a map) takes ``values`` (one per position, or a scalar):
    one hyperslab write per box of each run of consecutive positions (:func:`boxes`), so a
    block of cells is a few writes, not one per cell."""
    flat = np.asarray(flat, np.int64).reshape(-1)
    if not flat.size:
        return
    values = np.broadcast_to(np.asarray(values), flat.shape)
    breaks = np.flatnonzero(np.diff(flat) != 1) + 1
    for r0, r1 in zip(np.r_[0, breaks], np.r_[breaks, len(flat)]):
        start = int(flat[r0])
        for index, a, b in boxes(start, start + int(r1 - r0), d.shape):
            box = tuple(len(range(*s.indices(n))) for s, n in zip(index, d.shape))
            d[index] = values[r0 + a:r0 + b].reshape(box)


def _early(fill) -> h5py.h5p.PropDCID:
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_ALLOC)
    return dcpl


def lay_out(f: h5py.File, coords: Mapping[str, Any]) -> Callable[..., h5py.Dataset]:
    """The layout every kind of file shares: ``coords`` written as dimension scales at the
    root (strings as HDF5 strings), and ``make(name, dims, dtype, fill)``, which creates a
    dataset over those dimensions, allocated and filled when the file is created (a run killed
    at any moment leaves a readable file), each dimension attached to its scale (xarray reads
    the file as a labelled Dataset)."""
    scales = {}
    for name, values in coords.items():
        values = np.asarray(values)
        if values.dtype.kind == "O":
            values = values.astype(h5py.string_dtype())
        scales[name] = f.create_dataset(name, data=values)
        scales[name].make_scale(name)

    def make(name: str, dims: tuple[str, ...], dtype, fill) -> h5py.Dataset:
        shape = tuple(len(scales[d]) for d in dims)
        d = f.create_dataset(name, shape=shape, dtype=dtype, fillvalue=fill, dcpl=_early(fill))
        for i, dn in enumerate(dims):
            d.dims[i].attach_scale(scales[dn])
        return d
    return make


METADATA_BYTES = 2**16  # a sweep file's headers, attributes and scales, about (≤ 40 kB seen)


def sweep_bytes(shape: tuple[int, ...], trials: int, dtype, attrs: Mapping[str, Any],
                maps=None) -> int:
    """The bytes of a sweep file's data (all allocated when it is created; its metadata
    adds a few kB more); ``maps`` as :func:`create_sweep`'s."""
    maps = map_fields() if maps is None else tuple(maps)
    cells = int(np.prod(shape, dtype=object)) if shape else 1
    item = np.dtype(dtype).itemsize
    per_trial = sum(1 if k in PER_TRIAL_BOOL else item for k in OUTCOME_FIELDS)
    per_cell = 1 + item * len(maps) + sum(
        np.dtype(ADAPTIVE_FIELDS.get(k, dtype)).itemsize for k in map_extras(attrs))
    return cells * (trials * per_trial + per_cell) + METADATA_BYTES


def create_sweep(path: Path, axes: Mapping[str, np.ndarray], trials: int, dtype,
                 attrs: Mapping[str, Any], maps=None) -> None:
    """Lay out a sweep file with every dataset allocated; ``done`` all false. ``maps``: the
    map datasets, default every registered metric (:func:`jaxsim.model.maps.map_fields`),
    recorded in the file (attributes ``maps``, JSON, and ``layout_version``)."""
    maps = map_fields() if maps is None else tuple(maps)
    shape = tuple(len(v) for v in axes.values())
    dims = tuple(axes) + ("trial",)
    outputs.check_room(path, sweep_bytes(shape, trials, dtype, attrs, maps))
    with atomic_create(path) as f:
        make = lay_out(f, {**axes, "trial": np.arange(trials)})
        for name in OUTCOME_FIELDS:
            boolean = name in PER_TRIAL_BOOL
            make(name, dims, np.bool_ if boolean else dtype, False if boolean else np.nan)
        for name in maps:
            make(name, dims[:-1], dtype, np.nan)
        for name in map_extras(attrs):
            if name in ADAPTIVE_FIELDS:
                make(name, dims[:-1], ADAPTIVE_FIELDS[name], 0)
            else:
                make(name, dims[:-1], dtype, np.nan)
        make("done", dims[:-1], np.bool_, False)
        describe(f)
        write_attrs(f, provenance("sweep", attrs, axes))
        write_attrs(f, attrs)
        f.attrs["maps"] = json.dumps(list(maps))
        f.attrs["layout_version"] = LAYOUT_VERSION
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
        make = lay_out(f, {**axes, "round": np.arange(rounds), "probe": np.arange(probes)})
        base_dims = tuple(axes)
        probe_dims = base_dims + ("round", "probe")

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
        write_attrs(f, provenance("edge", attrs, axes))
        write_attrs(f, attrs)
        f.attrs["complete"] = False


# --- falsify files ------------------------------------------------------------------------
# Flat at the root, readable as an xarray Dataset: dimension scales `restart`, `generation`,
# `member` (a candidate of a generation), `dim` (the searched numbers, named), `param` (the
# bounded parameters), `channel`, `segment`. Every dataset is allocated when the file is
# created; a generation writes its rows, then `generations_done` (last), so a killed search
# leaves a file that resumes from its last whole generation.

# (units, long name) of the datasets of a falsify file; "objective": the maximised metric's
FALSIFY_META = {
    "restart": ("1", "independent search"), "generation": ("1", "generation of the search"),
    "member": ("1", "candidate within a generation"), "dim": ("1", "searched number"),
    "param": ("1", "bounded parameter"), "channel": ("1", "noise channel"),
    "segment": ("1", "piecewise-constant noise segment"),
    "x": ("1", "candidate in the unit cube of the search space"),
    "objective": ("objective", "METRIC of each candidate"),
    "gradient": ("objective", "gradient of METRIC in the unit cube"),
    "generation_best": ("objective", "best METRIC of the generation"),
    "generation_median": ("objective", "median METRIC of the generation"),
    "best_so_far": ("objective", "best METRIC of the restart so far"),
    "generations_done": ("1", "generations finished"), "trials_used": ("1", "trials run"),
    "best_x": ("1", "best case of the restart in the unit cube"),
    "best_objective": ("objective", "METRIC of the restart's best case"),
    "best_params": ("1", "bounded parameters of the restart's best case (units: see param)"),
    "best_generation": ("1", "generation of the restart's best case"),
    "best_member": ("1", "member of the restart's best case"),
    "falsified": ("1", "the restart found a case above the threshold"),
    "trials_to_falsify": ("1", "trials to the first case above the threshold (-1: none)"),
    "best_noise": ("m, rad", "adversarial noise of the restart's best case"),
    "overall_noise": ("m, rad", "adversarial noise of the overall best case"),
    "overall_params": ("1", "bounded parameters of the overall best case (units: see param)"),
    "overall_objective": ("objective", "METRIC of the overall best case"),
}


def create_falsify(path: Path, pb, attrs: Mapping[str, Any]) -> None:  # pb: falsify.Problem
    """Lay out a falsify file for the problem ``pb`` (:class:`jaxsim.engine.falsify.Problem`)."""
    s = pb.search
    R, G, M = s.restarts, s.generations, s.population
    coords = {"restart": np.arange(R), "generation": np.arange(G), "member": np.arange(M),
              "dim": np.array(pb.dim_names(), dtype=object),
              "param": np.array(pb.param_names, dtype=object)}
    if s.adversarial:
        coords["channel"] = np.array(["x", "y", "theta"], dtype=object)
        coords["segment"] = np.arange(s.noise_segments)
    with atomic_create(path) as f:
        make = lay_out(f, coords)

        f64 = np.float64
        make("x", ("restart", "generation", "member", "dim"), f64, np.nan)
        make("objective", ("restart", "generation", "member"), f64, np.nan)
        if s.optimizer in ("gradient", "auto"):  # auto: its refinement generations
            make("gradient", ("restart", "generation", "member", "dim"), f64, np.nan)
        make("generation_best", ("restart", "generation"), f64, np.nan)
        make("generation_median", ("restart", "generation"), f64, np.nan)
        make("best_so_far", ("restart", "generation"), f64, np.nan)
        make("generations_done", ("restart",), np.int64, 0)
        make("trials_used", ("restart",), np.int64, 0)
        make("best_x", ("restart", "dim"), f64, np.nan)
        make("best_objective", ("restart",), f64, np.nan)
        make("best_params", ("restart", "param"), f64, np.nan)
        make("best_generation", ("restart",), np.int64, -1)
        make("best_member", ("restart",), np.int64, -1)
        make("falsified", ("restart",), np.bool_, False)
        make("trials_to_falsify", ("restart",), np.int64, -1)
        if s.adversarial:
            make("best_noise", ("restart", "channel", "segment"), f64, np.nan)
            make("overall_noise", ("channel", "segment"), f64, np.nan)
        make("overall_params", ("param",), f64, np.nan)
        f.create_dataset("overall_objective", data=np.nan)
        unit = OUTCOME_META.get(s.maximize, ("1", ""))[0]
        for name, (u, text) in FALSIFY_META.items():
            if name in f:
                f[name].attrs["units"] = unit if u == "objective" else u
                f[name].attrs["long_name"] = text.replace("METRIC", s.maximize)
        write_attrs(f, provenance("falsify", {**pb.resolved, **attrs}))
        write_attrs(f, attrs)
        f.attrs["complete"] = False
        f.attrs["falsified_any"] = False
        f.attrs["overall_restart"] = -1
        f.attrs["trials_used_total"] = 0


def write_generation(f: h5py.File, r: int, g: int, X, objective, gradient, threshold,
                     decode_best) -> None:
    """Store generation g of restart r and update that restart's best case and counters;
    ``decode_best(x)`` gives (bounded parameter values, noise table or None) of a candidate."""
    M = len(X)
    objective = np.asarray(objective, np.float64)
    f["x"][r, g] = X
    f["objective"][r, g] = objective
    if gradient is not None:
        f["gradient"][r, g] = gradient
    rank = np.nan_to_num(objective, nan=-np.inf)
    best = int(np.argmax(rank))
    f["generation_best"][r, g] = objective[best]
    f["generation_median"][r, g] = float(np.median(objective))
    previous = float(f["best_objective"][r])
    if g == 0 or not rank[best] <= previous:  # first, or strictly better (inf beats finite)
        previous = float(objective[best])
        f["best_objective"][r] = previous
        f["best_x"][r] = X[best]
        f["best_generation"][r] = g
        f["best_member"][r] = best
        values, table = decode_best(X[best])
        if len(values):
            f["best_params"][r] = values
        if table is not None:
            f["best_noise"][r] = table
    f["best_so_far"][r, g] = previous
    if threshold is not None and int(f["trials_to_falsify"][r]) < 0:
        over = np.flatnonzero(rank > threshold)
        if over.size:
            f["trials_to_falsify"][r] = g * M + int(over[0]) + 1
            f["falsified"][r] = True
    f["trials_used"][r] = (g + 1) * M
    f.flush()
    f["generations_done"][r] = g + 1
    f.flush()


def finish_falsify(f: h5py.File) -> None:
    """The overall best case and the totals, once every restart is complete."""
    best = np.nan_to_num(f["best_objective"][()], nan=-np.inf)
    r = int(np.argmax(best))
    f.attrs["overall_restart"] = r
    f["overall_objective"][()] = f["best_objective"][r]
    f["overall_params"][:] = f["best_params"][r]
    if "overall_noise" in f:
        f["overall_noise"][:] = f["best_noise"][r]
    f.attrs["falsified_any"] = bool(f["falsified"][()].any())
    f.attrs["trials_used_total"] = int(f["trials_used"][()].sum())
    f.attrs["complete"] = True
    f.flush()
