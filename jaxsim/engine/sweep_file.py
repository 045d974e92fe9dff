"""Sweep files (``jaxsim sweep``): their layout, versioned by the maps they were laid out
with, their size, and their damage check; over the layout every file shares
(:func:`jaxsim.engine.layout.lay_out`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from ..model.maps import (INTERVAL_FIELDS, LAYOUT_VERSION, LEGACY_MAPS, map_fields)
from ..model.outcomes import OUTCOME_FIELDS
from . import layout, outputs

_SWEEP_ATTRS = {"axes": (str,), "study_name": (str,), "fingerprint": (str,),
                "trials_per_cell": (int, np.integer), "seed": (int, np.integer),
                "complete": (bool, np.bool_)}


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
    problem = layout.attr_problem_of(attrs, "layout_version", (int, np.integer))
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
    with layout.atomic_create(path) as f:
        make = layout.lay_out(f, {**axes, "trial": np.arange(trials)})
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
        layout.describe(f)
        layout.write_attrs(f, layout.provenance("sweep", attrs, axes))
        layout.write_attrs(f, attrs)
        f.attrs["maps"] = json.dumps(list(maps))
        f.attrs["layout_version"] = LAYOUT_VERSION
        f.attrs["complete"] = False


def damage(f: h5py.File) -> str | None:
    """What a sweep file lacks or holds wrongly (None: intact)."""
    for name, types in _SWEEP_ATTRS.items():
        if name == "fingerprint" and name not in f.attrs:
            continue  # the resume check names a missing fingerprint itself
        problem = layout.attr_problem(f, name, types)
        if problem:
            return problem
    problem = layout.param_problems(f)
    if problem:
        return problem
    axes = layout.axis_names(f)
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
