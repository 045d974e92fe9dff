"""Study files (TOML): a name, a seed, trials per cell, fixed ``[params]`` and a ``[grid]``.

    name = "tau_L"
    seed = 0
    trials_per_cell = 16
    [params]                 # parameter names, over the defaults
    duration = 10.0
    [grid]                   # the axes, in this order
    tau = { start = 0.02, stop = 0.3, num = 29 }     # optionally log = true
    L   = [2, 5, 8, 10, 12, 15, 20]

Optionally ``confidence`` (of every interval, default 0.95), ``bonferroni`` (intervals that
hold jointly over a map's cells) and an ``[adaptive]`` table (trials per cell until a rule is
met, see :class:`Adaptive`).

Loading checks everything that can be checked without running: unknown keys (with the closest
known one), types, empty or non-finite axes, a parameter both fixed and swept, the ranges of
every axis value and the relations between parameters.

An optional ``[edge]`` table makes the study traceable by ``jaxsim edge`` (``jaxsim sweep``
ignores it): the edge of the criterion along one parameter, for each cell of the other axes::

    [edge]
    along = "L"          # any numeric parameter; if it is also a [grid] axis, that axis is
    lo = 1.0             # left out of the edge's base cells (so one file gives map and edge)
    hi = 30.0
    log = true           # k-section in log(along); needs lo > 0
    rtol = 1e-3          # relative width of the final bracket, in (0, 1)
    criterion = "decaying"   # stable | settled | not_diverged | decaying
    level = 0.5          # in (0, 1)
    probes = 8           # values tried per cell per round, at least 2
"""

from __future__ import annotations

import codecs
import decimal
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..model import params as P, registry
from ..model.excitation import excited
from ..model.confidence import (cell_confidence, trials_for_half_width,
                                trials_for_half_width_estimate)
from ..model.maps import DEFAULT_CONFIDENCE
from ..errors import JaxsimError
from . import checks, edge as E

TOP_KEYS = ("name", "description", "seed", "trials_per_cell", "params", "grid", "edge",
            "confidence", "bonferroni", "adaptive", "components")
RANGE_KEYS = ("start", "stop", "num", "log")
ADAPTIVE_KEYS = ("half_width", "decide", "indifference", "alpha", "beta", "round",
                 "max_trials_per_cell")
MAX_AXIS = 100_000
MAX_TRIALS_PER_CELL = 10**7


@dataclass(frozen=True)
class Adaptive:
    """Trials per cell in rounds until a rule is met (the ``[adaptive]`` table).

    ``rule`` "half_width": a cell closes when its stable-fraction interval lies within
    ``half_width`` of the estimate on each side; "decide": Wald's SPRT of
    P(stable) ≥ decide + indifference against ≤ decide − indifference, errors ``alpha`` and
    ``beta``. Every open cell gets ``round`` more trials per round, at most
    ``max_trials_per_cell`` in all."""

    rule: str
    round: int
    max_trials_per_cell: int
    half_width: float | None = None
    decide: float | None = None
    indifference: float | None = None
    alpha: float | None = None
    beta: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if v is not None}


@dataclass(frozen=True)
class Study:
    name: str
    seed: int
    trials_per_cell: int
    params: dict[str, Any]  # fixed values as given (aliases not yet expanded)
    grid: dict[str, np.ndarray]  # axis name → values, in file order
    description: str = ""
    text: str = ""
    source: str = "<study>"
    resolved: dict[str, Any] = field(default_factory=dict)  # defaults + params, checked
    overrides: dict[str, Any] = field(default_factory=dict)  # what --set replaced or added
    confidence: float = DEFAULT_CONFIDENCE  # of every interval in the file
    bonferroni: bool = False  # intervals hold jointly over each map's cells
    adaptive: Adaptive | None = None  # trials_per_cell is then its max_trials_per_cell
    edge: E.EdgeSpec | None = None  # the [edge] table, if any (jaxsim edge)
    components: tuple[str, ...] = ()  # modules imported before the parameters are resolved

    @property
    def base_grid(self) -> dict[str, np.ndarray]:
        """The axes of an edge's base cells: the grid without ``along``."""
        along = self.edge.along if self.edge else None
        return {a: v for a, v in self.grid.items() if a != along}

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.grid.values())

    @property
    def n_cells(self) -> int:
        return math.prod(self.shape)

    @property
    def n_trials(self) -> int:
        return self.n_cells * self.trials_per_cell


def _close(key: str, options) -> str:
    c = difflib.get_close_matches(key, list(options), n=1)
    return f"; did you mean {c[0]!r}?" if c else ""


def read(path: str | Path) -> tuple[dict[str, Any], str]:
    """A study file's TOML document and its text, or a one-line JaxsimError saying why not
    (every kind of study file is read here: sweeps, edges, searches)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
        if head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):  # UTF-32 LE too
            raise JaxsimError(f"{path}: cannot read the study file (it starts with a UTF-16 "
                              f"or UTF-32 byte-order mark); save it as UTF-8")
        # a UTF-8 byte-order mark (as Windows editors save) is read past, as TOML allows
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise JaxsimError(f"{path}: no such study file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise JaxsimError(f"{path}: cannot read the study file ({e})") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as e:
        raise JaxsimError(f"{path}: not valid TOML ({e})") from None


# what study tables and keys set: a document with none of them is refused (an empty or cut
# short file is the likely cause, not a wish for one trial of the defaults)
CONTENT_KEYS = ("params", "grid", "edge", "adaptive")
OVERRIDES = "overrides"  # where values passed as ``overrides`` from Python come from


def load(path: str | Path, overrides: Mapping[str, Any] | None = None,
         origin: str = OVERRIDES) -> Study:
    """Read and check a study file; ``overrides`` replace ``[params]``. ``origin`` is what
    messages call where the overrides came from (the command line passes ``"--set"``)."""
    doc, text = read(path)
    return from_dict(doc, text=text, source=str(path), overrides=overrides, origin=origin)


def from_dict(doc: Mapping[str, Any], text: str = "", source: str = "<study>",
              overrides: Mapping[str, Any] | None = None, origin: str = OVERRIDES,
              tables: tuple[str, ...] = ()) -> Study:
    """Check a study document. A message names where each value came from: the study file
    and its table, or ``origin`` for ``overrides``. ``tables``: tables the caller has
    taken out of ``doc`` (falsify's ``[search]``), so that the study is not empty."""
    if not tables and not overrides and not any(k in doc for k in CONTENT_KEYS):
        raise JaxsimError(f"{source}: the study sets nothing: no [grid], [edge] or [params] "
                          f"table (an empty or cut-short file?); give at least one (an empty "
                          f"[params] table runs one cell of the defaults)")
    for key in doc:
        if key == "search":  # falsify takes its table out before it gets here
            raise JaxsimError(f"{source}: a [search] table makes a falsify study; run it with "
                              f"jaxsim falsify {source} (sweep, edge and converge take no "
                              f"[search])")
        if key not in TOP_KEYS:
            raise JaxsimError(f"{source}: unknown key {key!r}{_close(key, TOP_KEYS)} "
                              f"Allowed: {', '.join(TOP_KEYS)}")
    # the modules that register components, imported before any parameter is checked (a
    # study file that names modules runs their code: docs/api.md, "Components")
    components = _components(doc.get("components", []), source)
    registry.import_modules(components, f"{source}: components")
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise JaxsimError(f"{source}: name={name!r} must be a non-empty string without slashes")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise JaxsimError(f"{source}: description must be a string, not {description!r}")
    seed = checks.integer(doc.get("seed", 0), "seed", source, 0, 2**32 - 1)
    tpc = checks.integer(doc.get("trials_per_cell", 1), "trials_per_cell", source, 1,
                         MAX_TRIALS_PER_CELL)
    confidence = checks.inside(doc.get("confidence", DEFAULT_CONFIDENCE), "confidence",
                               source, 0.0, 1.0)
    bonferroni = doc.get("bonferroni", False)
    if not isinstance(bonferroni, bool):
        raise JaxsimError(f"{source}: bonferroni={bonferroni!r} must be true or false")
    fixed = doc.get("params", {})
    grid_doc = doc.get("grid", {})
    for key, table in (("params", fixed), ("grid", grid_doc)):
        if not isinstance(table, dict):
            raise JaxsimError(f"{source}: [{key}] must be a table, not {table!r}")
    fixed = dict(fixed)
    overrides = dict(overrides or {})
    in_file = f"{source}: [params]"
    for k, v in fixed.items():  # each value checked where it was given
        if k not in overrides:
            P.check_value(k, v, in_file)
    for k, v in overrides.items():
        P.check_value(k, v, origin)
        for member in P.with_members(k):
            axis = next((a for a in grid_doc if member in P.with_members(a)), None)
            if axis is not None:
                raise JaxsimError(f"{origin}: {k}={v!r} sets {member}, which {source} sweeps "
                                  f"([grid] {axis}); drop it from {origin} or from the grid")
    fixed.update(overrides)
    # what the relations between parameters and aliases are checked against
    both = f"{in_file} with {origin}" if overrides else in_file
    if "seed" in fixed:
        seed = P.check_value("seed", fixed.pop("seed"),
                             origin if "seed" in overrides else in_file)
    grid: dict[str, np.ndarray] = {}
    for axis, spec in grid_doc.items():
        if axis == "seed":
            raise JaxsimError(f"{source}: seed cannot be an axis; trials_per_cell already "
                              "draws independent noise realisations")
        P.spec_of(axis, f"{source}: [grid]")  # unknown axis → error with suggestion
        grid[axis] = _axis(axis, spec, source)
    fixed_names = set(fixed) | set(P.expand_aliases(fixed, both))
    for axis in grid:
        members = P.members(axis)
        for other in P.with_members(axis):
            if other in fixed_names:
                raise JaxsimError(f"{source}: {other!r} is both in [params] and [grid]; "
                                  f"give it in one place")
        for other_axis in grid:
            if other_axis != axis and other_axis in members:
                raise JaxsimError(f"{source}: axes {axis!r} and {other_axis!r} overlap "
                                  f"({axis} sets {', '.join(members)})")
    n_cells = math.prod(len(v) for v in grid.values())  # Python ints: no overflow
    adaptive = None
    if "adaptive" in doc:
        explicit = doc["trials_per_cell"] if "trials_per_cell" in doc else None
        adaptive = _adaptive(doc["adaptive"], explicit, source,
                             cell_confidence(confidence, n_cells, bonferroni))
        tpc = adaptive.max_trials_per_cell
    if n_cells * tpc > 2**32:
        raise JaxsimError(f"{source}: {n_cells} cells × {tpc} trials is more than 2^32 trials")
    resolved = P.resolve(fixed, where=both)
    probe = P.spanning(resolved, {a: v for a, v in grid.items()  # the relations over the
                                  if not P.SPECS[P.members(a)[0]].is_choice})  # whole grid
    P.check_relations(probe, f"{source}: [grid]" + (f" with {origin}" if overrides else ""))
    edge = None
    if "edge" in doc and adaptive is not None:
        raise JaxsimError(f"{source}: [edge] and [adaptive] together: an edge search places "
                          f"its own probes; give one of them")
    if "edge" in doc:
        edge = _edge(doc["edge"], source, fixed, grid, tpc, overrides, origin)
        P.check_relations(P.spanning(probe, {edge.along: (edge.lo, edge.hi)}),
                          f"{source}: [edge]")
    return Study(name=name, seed=seed, trials_per_cell=tpc, params=fixed, grid=grid,
                 description=description, text=text, source=source, resolved=resolved,
                 overrides=dict(overrides or {}), edge=edge, components=components,
                 confidence=confidence, bonferroni=bonferroni, adaptive=adaptive)


def _components(value: Any, source: str) -> tuple[str, ...]:
    """The ``components`` key: a list of dotted module names (never paths)."""
    where = f"{source}: components"
    if not isinstance(value, list):
        raise JaxsimError(f"{where}={value!r} must be a list of module names, e.g. "
                          f"components = [\"mypkg.controllers\"]")
    names = tuple(registry.check_module_name(v, where) for v in value)
    if len(set(names)) != len(names):
        raise JaxsimError(f"{where}: {list(names)!r} names a module twice; name each once")
    return names


def _edge(table: Any, source: str, fixed: Mapping[str, Any], grid: Mapping[str, np.ndarray],
          tpc: int, overrides: Mapping[str, Any] = {}, origin: str = OVERRIDES) -> E.EdgeSpec:
    """The checked ``[edge]`` table."""
    where = f"{source}: [edge]"
    if not isinstance(table, dict):
        raise JaxsimError(f"{where} must be a table, not {table!r}")
    for k in table:
        if k not in E.EDGE_KEYS:
            raise JaxsimError(f"{where}: unknown key {k!r}{_close(k, E.EDGE_KEYS)} "
                              f"Allowed: {', '.join(E.EDGE_KEYS)}")
    for k in ("along", "lo", "hi"):
        if k not in table:
            raise JaxsimError(f"{where}: {k} is missing; an edge needs along, lo and hi")
    along = table["along"]
    numeric = [k for k in P.known_keys() if k in P.ALIASES or
               (k in P.SPECS and not P.SPECS[k].is_choice and k not in P.NON_TRACED)]
    if not isinstance(along, str) or along not in numeric:
        raise JaxsimError(f"{where}: along={along!r} is not a numeric parameter"
                          f"{_close(str(along), numeric)} Allowed: any parameter name except "
                          f"{', '.join(P.NON_TRACED)}")
    members = P.members(along)
    for a in fixed:
        for name in P.with_members(along):
            if name in P.with_members(a):
                there = origin if a in overrides else "[params]"
                raise JaxsimError(f"{where}: along={along!r} is also set under {there} "
                                  f"({a}); the edge varies it, so give it in one place")
    for axis in grid:
        if axis != along and (axis in members or along in P.members(axis)):
            raise JaxsimError(f"{where}: along={along!r} overlaps the [grid] axis {axis!r}")
    lo, hi = (checks.number(table[k], k, where) for k in ("lo", "hi"))
    for k, v in (("lo", lo), ("hi", hi)):
        P.check_value(members[0], v, f"{where} {k}")
    if not lo < hi:
        raise JaxsimError(f"{where}: lo={lo:g} must be below hi={hi:g}")
    log = table.get("log", False)
    if not isinstance(log, bool):
        raise JaxsimError(f"{where}: log={log!r} must be true or false")
    if log and lo <= 0:
        raise JaxsimError(f"{where}: lo={lo:g} with log = true; a log search needs lo > 0")
    rtol = checks.number(table.get("rtol", E.DEFAULT_RTOL), "rtol", where)
    if not 0 < rtol < 1:
        raise JaxsimError(f"{where}: rtol={rtol:g} must be in (0, 1)")
    criterion = table.get("criterion", "stable")
    if criterion not in E.CRITERIA:
        raise JaxsimError(f"{where}: criterion={criterion!r} is unknown"
                          f"{_close(str(criterion), E.CRITERIA)} Allowed: "
                          f"{', '.join(E.CRITERIA)}")
    level = checks.number(table.get("level", E.DEFAULT_LEVEL), "level", where)
    if not 0 < level < 1:
        raise JaxsimError(f"{where}: level={level:g} must be in (0, 1)")
    probes = table.get("probes", E.DEFAULT_PROBES)
    if isinstance(probes, bool) or not isinstance(probes, int) or not 2 <= probes <= E.MAX_PROBES:
        raise JaxsimError(f"{where}: probes={probes!r} must be an integer in "
                          f"[2, {E.MAX_PROBES}]")
    spec = E.EdgeSpec(along=along, lo=lo, hi=hi, log=log, rtol=rtol, criterion=criterion,
                      level=level, probes=probes)
    n_base = math.prod(len(v) for a, v in grid.items() if a != along)
    total = n_base * E.max_rounds(spec) * probes * tpc
    if total > 2**32:
        raise JaxsimError(f"{where}: {n_base} base cells × {E.max_rounds(spec)} rounds × "
                          f"{probes} probes × {tpc} trials is more than 2^32 trials")
    return spec


def _adaptive(table: Any, trials_per_cell: int | None, source: str,
              confidence: float) -> Adaptive:
    """The ``[adaptive]`` table, checked; ``trials_per_cell`` is the study's explicit value,
    if any (it must then be the maximum); ``confidence`` the per-cell one."""
    where = f"{source}: [adaptive]"
    if not isinstance(table, dict):
        raise JaxsimError(f"{source}: [adaptive] must be a table, not {table!r}")
    for k in table:
        if k not in ADAPTIVE_KEYS:
            raise JaxsimError(f"{where}: unknown key {k!r}{_close(k, ADAPTIVE_KEYS)} "
                              f"Allowed: {', '.join(ADAPTIVE_KEYS)}")
    if ("half_width" in table) == ("decide" in table):
        raise JaxsimError(f"{where}: give exactly one rule: half_width = H, or decide = P "
                          f"with indifference (and optionally alpha, beta)")
    rnd = checks.integer(table.get("round", 16), "[adaptive] round", source, 1, 10**7)
    if "half_width" in table:
        for k in ("indifference", "alpha", "beta"):
            if k in table:
                raise JaxsimError(f"{where}: {k} belongs to the decide rule, not to "
                                  f"half_width")
        h = checks.inside(table["half_width"], "[adaptive] half_width", source, 0.0, 0.5)
        rule = dict(rule="half_width", half_width=h)
        if trials_for_half_width_estimate(confidence, h) > MAX_TRIALS_PER_CELL:
            raise JaxsimError(f"{where}: half_width={h:g} would need about "
                              f"{trials_for_half_width_estimate(confidence, h):.3g} trials "
                              f"per cell, more than {MAX_TRIALS_PER_CELL:.0e}")
    else:
        d = checks.inside(table["decide"], "[adaptive] decide", source, 0.0, 1.0)
        if "indifference" not in table:
            raise JaxsimError(f"{where}: decide needs an indifference (the half-width of the "
                              f"band around decide = {d:g} where either answer is acceptable)")
        ind = checks.inside(table["indifference"], "[adaptive] indifference", source, 0.0, 1.0)
        if not (0 < d - ind and d + ind < 1):
            raise JaxsimError(f"{where}: decide ± indifference = [{d - ind:g}, {d + ind:g}] "
                              f"must lie inside (0, 1)")
        a = checks.inside(table.get("alpha", 0.05), "[adaptive] alpha", source, 0.0, 0.5)
        b = checks.inside(table.get("beta", 0.05), "[adaptive] beta", source, 0.0, 0.5)
        rule = dict(rule="decide", decide=d, indifference=ind, alpha=a, beta=b)
    if "max_trials_per_cell" in table:
        top = checks.integer(table["max_trials_per_cell"], "[adaptive] max_trials_per_cell",
                             source, 1, MAX_TRIALS_PER_CELL)
        if trials_per_cell is not None and trials_per_cell != top:
            raise JaxsimError(f"{source}: trials_per_cell={trials_per_cell} contradicts "
                              f"[adaptive] max_trials_per_cell={top}; an adaptive study "
                              f"gives only the maximum (drop trials_per_cell)")
    elif trials_per_cell is not None:
        top = trials_per_cell  # the explicit trials_per_cell is the maximum
    elif rule["rule"] == "half_width":  # whole rounds that guarantee it whatever the outcome
        top = trials_for_half_width(confidence, rule["half_width"], rnd)
    else:
        raise JaxsimError(f"{where}: decide needs max_trials_per_cell (the SPRT has no "
                          f"bound of its own on the trials it may need)")
    if top < rnd:
        raise JaxsimError(f"{where}: max_trials_per_cell={top} must be at least round={rnd}")
    return Adaptive(round=rnd, max_trials_per_cell=top, **rule)


def _axis(axis: str, spec: Any, source: str) -> np.ndarray:
    where = f"{source}: [grid] {axis}"
    choice = P.spec_of(axis, where).is_choice
    if isinstance(spec, dict):
        for k in spec:
            if k not in RANGE_KEYS:
                raise JaxsimError(f"{where}: unknown key {k!r}{_close(k, RANGE_KEYS)} "
                                  f"Allowed: start, stop, num, log")
        missing = [k for k in ("start", "stop", "num") if k not in spec]
        if missing:
            raise JaxsimError(f"{where}: a range needs start, stop and num (missing "
                              f"{', '.join(missing)})")
        if choice:
            raise JaxsimError(f"{where}: {axis} takes a list of choices, not a range")
        num = checks.integer(spec["num"], f"{axis}.num", source, 1, MAX_AXIS)
        start, stop = (checks.number(spec[k], f"[grid] {axis}.{k}", source)
                       for k in ("start", "stop"))
        log = spec.get("log", False)
        if not isinstance(log, bool):
            raise JaxsimError(f"{where}: log={log!r} must be true or false")
        if log and (start <= 0 or stop <= 0):
            raise JaxsimError(f"{where}: a log range needs start > 0 and stop > 0")
        values = range_values(start, stop, num, log)
    elif isinstance(spec, list):
        if not spec:
            raise JaxsimError(f"{where}: the axis is empty; give at least one value")
        if len(spec) > MAX_AXIS:
            raise JaxsimError(f"{where}: {len(spec)} values is more than {MAX_AXIS}")
        if choice:
            values = np.array([P.check_value(axis, v, where) for v in spec], dtype=object)
        else:
            values = np.array([checks.number(v, f"[grid] {axis}", source) for v in spec],
                              dtype=float)
    else:
        raise JaxsimError(f"{where}: must be a list of values or a table "
                          f"{{start, stop, num}}, not {spec!r}")
    if len(set(values.tolist())) != len(values):
        raise JaxsimError(f"{where}: the axis repeats a value; each value must appear once")
    if not choice:
        for v in values:
            P.check_value(axis, float(v), where)
    return values


def range_values(start: float, stop: float, num: int, log: bool = False) -> np.ndarray:
    """The values a ``{start, stop, num}`` range names, as floats nearest to the exact
    decimals: start + k·(stop − start)/(num − 1), or start·(stop/start)^(k/(num − 1)) for a log
    range, computed in 40-digit decimal arithmetic from start and stop as written (their
    shortest decimals) and rounded once. So ``{start = 0.02, stop = 0.3, num = 29}`` holds 0.1
    itself, not linspace's 0.09999999999999999, and ``.sel(tau=0.1)`` finds it; the trials run
    with these same values."""
    ctx = decimal.Context(prec=40)
    a, b = decimal.Decimal(repr(float(start))), decimal.Decimal(repr(float(stop)))
    if num == 1:
        return np.array([float(a)])
    n = decimal.Decimal(num - 1)
    if log:
        ratio = ctx.divide(b, a)
        exact = [a if k == 0 else b if k == num - 1 else
                 ctx.multiply(a, ctx.power(ratio, ctx.divide(decimal.Decimal(k), n)))
                 for k in range(num)]
    else:
        step = ctx.divide(ctx.subtract(b, a), n)
        exact = [ctx.add(a, ctx.multiply(step, decimal.Decimal(k))) for k in range(num)]
    return np.array([float(v) for v in exact])


def unexcited_cells(s: Study) -> np.ndarray:
    """Cells (a boolean array of the grid's shape) where the observer error stays exactly
    zero, so that a stability map there says nothing (:func:`jaxsim.model.excitation.excited`).
    The summary and ``jaxsim info`` warn when any cell is."""
    values: dict[str, Any] = dict(s.resolved)
    mesh = np.meshgrid(*s.grid.values(), indexing="ij") if s.grid else []
    for axis, cell_values in zip(s.grid, mesh):
        for member in P.members(axis):
            values[member] = cell_values
    return np.broadcast_to(~excited(values), s.shape)
