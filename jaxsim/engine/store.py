"""HDF5 files of every kind: opening one and checking that it is jaxsim's and intact (each
kind's own damage check: :mod:`.sweep_file`, :mod:`.edge_file`, :mod:`.falsify_file`, and
the run files of ``simulate``/``reproduce``, written here), and the hyperslab writes of a
block's cells and trials.

Every file carries its provenance as root attributes (:mod:`.layout`): every resolved
parameter under its parameter name, the jaxsim and jax versions, and ``jaxsim_kind`` ("run",
"sweep", "edge" or "falsify"), by which jaxsim recognises its own files. No creation time:
the same run gives the same bytes.
"""
from __future__ import annotations

import math
import os
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from ..errors import JaxsimError
from . import edge_file, falsify_file, layout, outputs, sweep_file


def write_run(path: Path, series: Mapping[str, np.ndarray], resolved: Mapping[str, Any],
              outcome: Mapping[str, Any], every: int) -> None:
    """The file of one recorded trial: 1-D root datasets over time, parameters as attributes."""
    with layout.atomic_create(path) as f:
        for name, values in series.items():
            f.create_dataset(name, data=np.asarray(values))
        f["t"].make_scale("t")  # the dimension of every series (xarray opens it as such)
        for name in series:
            if name != "t":
                f[name].dims[0].attach_scale(f["t"])
        layout.describe(f)
        layout.write_attrs(f, layout.provenance("run", resolved))
        layout.write_attrs(f, resolved)
        f.attrs["every"] = every
        layout.write_attrs(f, {f"metric_{k}": v for k, v in outcome.items()})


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
_RUN_ATTRS = {"every": (int, np.integer), "trajectory": (str,)}
_RUN_SERIES = ("t", "x", "y", "theta", "tau_hat")


def _damage(f: h5py.File, kind: str) -> str | None:
    """What is missing, misshapen or of the wrong type in a file that says jaxsim wrote it, or
    what a cell marked done lacks (None: intact): each kind's own check (its module)."""
    if kind == "run":
        return _run_damage(f)
    return {"edge": edge_file.damage, "falsify": falsify_file.damage}.get(
        kind, sweep_file.damage)(f)


def _run_damage(f: h5py.File) -> str | None:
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
        problem = layout.attr_problem(f, name, types)
        if problem:
            return problem
    for k in f.attrs:
        if k.startswith("metric_") and not isinstance(
                f.attrs[k], (bool, int, float, np.bool_, np.integer, np.floating)):
            return f"attribute {k!r} is not a number"
    return layout.param_problems(f)


def axis_values(f: h5py.File) -> dict[str, np.ndarray]:
    """Each axis's values: floats, or an object array of str for a choice-valued axis."""
    out = {}
    for a in layout.axis_names(f):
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


