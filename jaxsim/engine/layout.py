"""What every kind of jaxsim file shares: its provenance (the resolved parameters, the
versions, the components it was made of, ``jaxsim_kind``), the units and meaning of its
datasets, the atomic creation of a file, the dimension-scale layout its datasets are
allocated in (:func:`lay_out`), and the attribute checks its damage check is made of.
Each kind builds on it: :mod:`.sweep_file`, :mod:`.edge_file`, :mod:`.falsify_file`;
:mod:`.store` opens and checks any of them, and writes run files."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import h5py
import numpy as np

from ..errors import JaxsimError
from ..model import params as P, registry
from ..model.maps import (MAP_META, map_meta)
from ..model.outcomes import OUTCOME_META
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


def attr_problem(f: h5py.File, name: str, types: tuple) -> str | None:
    return attr_problem_of(f.attrs, name, types)


def attr_problem_of(attrs, name: str, types: tuple) -> str | None:
    if name not in attrs:
        return f"no attribute {name!r}"
    v = attrs[name]
    if not isinstance(v, types) or (types[0] is int and isinstance(v, (bool, np.bool_))):
        return (f"attribute {name!r} is {type(v).__name__} {v!r:.40}, expected "
                f"{types[0].__name__} (was the file saved by another tool?)")
    return None


def param_problems(f: h5py.File) -> str | None:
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


def axis_names(f: h5py.File) -> list[str]:
    """The grid's axes of a sweep file, in order (the one reader of the ``axes`` attribute)."""
    axes = f.attrs["axes"]
    if isinstance(axes, bytes):
        axes = axes.decode(errors="replace")
    return [a for a in str(axes).split(",") if a]


def early(fill) -> h5py.h5p.PropDCID:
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
        d = f.create_dataset(name, shape=shape, dtype=dtype, fillvalue=fill, dcpl=early(fill))
        for i, dn in enumerate(dims):
            d.dims[i].attach_scale(scales[dn])
        return d
    return make

