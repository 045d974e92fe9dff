"""A study's plan: its axes, the compiled configurations it needs, and its work in blocks.

Every trial is identified by its global index g = cell · trials_per_cell + j, cells in C
order over the grid (in an adaptive study trials_per_cell is its max_trials_per_cell, so
trial j of a cell has the same index, and noise, whatever round runs it). A block is a list of global indices; its batched :class:`Params` hold a
scalar leaf for every fixed parameter and a [B] leaf for every axis.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from ..errors import JaxsimError
from ..model import params as P
from ..model.confidence import cell_confidence
from ..model.lanes import padded
from ..model.maps import DEFAULT_CONFIDENCE
from .study import Study

DEFAULT_BLOCK = 2048  # trials per device per block: the fastest on this machine (docs)
# A GPU needs tens of thousands of trials in flight to fill its cores and to amortise the
# kernel launches of each step, not cache-sized blocks: the default block per platform.
DEFAULT_BLOCKS = {"cpu": DEFAULT_BLOCK, "gpu": 65536}
DEFAULT_MAX_TRIALS = 100_000_000
MAX_LINE_BYTES = 2 << 30  # delay-line memory of one block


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

    @property
    def given(self) -> set[str]:
        """Parameters the study sets, in [params] or as an axis (aliases expanded)."""
        return P.named({*self.study.params, *self.axes})

    @property
    def cell_confidence(self) -> float:
        """The confidence of each cell's intervals (Bonferroni-corrected if asked)."""
        s = self.study
        return cell_confidence(s.confidence, s.n_cells, s.bonferroni)

    def fingerprint(self) -> str:
        """Identifies the study's numbers; a file resumes only under the same fingerprint."""
        s = self.study
        doc = {"name": self.study.name, "seed": self.study.seed,
               "trials_per_cell": self.study.trials_per_cell,
               # the parameters added later (integrator, controller, noise, a component's
               # own) are left out at their defaults: a study keeps the fingerprint it had
               # before the choice existed
               "base": {k: v for k, v in sorted(self.base.items()) if k not in self.axes
                        and not P.quiet_default(k, v)},
               "axes": {k: [str(x) if isinstance(x, str) else float(x) for x in v]
                        for k, v in self.axes.items()}}
        # the interval settings enter only where they differ from the defaults, so that a
        # study's fingerprint is the one it had before intervals existed
        if s.confidence != DEFAULT_CONFIDENCE:
            doc["confidence"] = s.confidence
        if s.bonferroni:
            doc["bonferroni"] = True
        if s.adaptive is not None:
            doc["adaptive"] = s.adaptive.as_dict()
        if s.components:
            doc["components"] = list(s.components)
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def plan(study: Study, max_trials: int = DEFAULT_MAX_TRIALS, block: int = DEFAULT_BLOCK,
         extra: dict[str, np.ndarray] | None = None) -> Plan:
    """``extra``: values of a parameter that blocks set per trial beyond the axes (an edge's
    ``along`` over [lo, hi]); their extremes enter the static configuration."""
    if study.n_trials > max_trials:
        raise JaxsimError(f"{study.source}: {study.n_cells} cells × {study.trials_per_cell} "
                          f"trials = {study.n_trials} trials is more than --max-trials "
                          f"{max_trials}; shrink the grid or raise --max-trials")
    axes, static_axes, statics = configurations(study, extra)
    slots = next(iter(statics.values())).slots
    itemsize = max(np.dtype(st.dtype).itemsize for st in statics.values())
    line_bytes = slots * block * 7 * itemsize
    if line_bytes > MAX_LINE_BYTES:
        raise JaxsimError(f"{study.source}: the longest delay needs delay lines of {slots} "
                          f"slots, {line_bytes / 2**30:.1f} GiB per block of {block} trials "
                          f"(limit {MAX_LINE_BYTES / 2**30:.0f} GiB); raise dt, lower the "
                          f"delays, or use a smaller --block")
    return Plan(study, axes, static_axes, dict(study.resolved), statics)


def configurations(study: Study, extra: dict[str, np.ndarray] | None = None):
    """(axes, static axes, static combination → Static): the compiled programs a study
    needs, each sized for the extremes of every axis (and of ``extra``)."""
    axes = dict(study.grid)
    static_axes = tuple(a for a in axes if a in P.STATIC_KEYS)
    probe = P.spanning(study.resolved, {**{a: v for a, v in axes.items()
                                           if a not in static_axes}, **(extra or {})})
    statics = {}
    for combo in itertools.product(*(axes[a] for a in static_axes)):
        statics[combo] = P.static_for({**probe, **dict(zip(static_axes, combo))},
                                      study.components)
    return axes, static_axes, statics


def block_params(pl: Plan, cells: np.ndarray,
                 extra: dict[str, np.ndarray] | None = None) -> P.Params:
    """The batched parameters of trials in ``cells`` (flat cell indices, one per trial);
    ``extra`` gives further parameters per trial (an edge's probe values)."""
    values: dict[str, Any] = dict(pl.base)
    index = np.unravel_index(cells, pl.shape) if pl.axes else ()
    for i, (axis, axis_values) in enumerate(pl.axes.items()):
        if axis in pl.static_axes:  # not traced, but a derived default may follow it
            values[axis] = np.asarray(axis_values)[index[i]]
            continue
        v = np.asarray(axis_values, dtype=float)[index[i]]
        for m in P.members(axis):
            values[m] = v
    given = pl.given
    for a, v in (extra or {}).items():
        for m in P.members(a):
            values[m] = np.asarray(v, float)
            given = given | {a, m}
    P.derive(values, given)
    dtype = np.dtype(pl.base["dtype"])
    return P.params_of(values, lambda x: np.asarray(x, dtype))


def study_attrs(pl: Plan) -> dict[str, Any]:
    """Root attributes of a sweep file: every fixed parameter, the study and its fingerprint."""
    s = pl.study
    varying = P.named(pl.axes)
    varying |= {k for k, src in P.DERIVED.items() if k not in pl.given and src in varying}
    attrs = {k: v for k, v in pl.base.items() if k not in varying}
    attrs.update(study_name=s.name, study_description=s.description, study_text=s.text,
                 study_overrides=" ".join(f"{k}={v}" for k, v in s.overrides.items()),
                 seed=s.seed, trials_per_cell=s.trials_per_cell, axes=",".join(pl.axes),
                 fingerprint=pl.fingerprint(), confidence=s.confidence,
                 bonferroni=s.bonferroni, cell_confidence=pl.cell_confidence)
    if s.adaptive:  # `adaptive` names the rule; trials_per_cell is then the maximum
        attrs.update({"adaptive": s.adaptive.rule,
                      **{f"adaptive_{k}": v for k, v in s.adaptive.as_dict().items()
                         if k != "rule"}})
    return attrs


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


def round_trials(cells: np.ndarray, n_run: np.ndarray, target: np.ndarray,
                 tpc: int) -> np.ndarray:
    """Global indices of the trials n_run[c] … target[c] − 1 of each cell c, cells in order:
    one round of an adaptive study."""
    counts = target[cells] - n_run[cells]
    first = np.repeat(cells * tpc + n_run[cells], counts)
    offset = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return (first + offset).astype(np.int64)


def chunks(trials: np.ndarray, size: int) -> Iterator[np.ndarray]:
    """Trial indices in chunks of ``size``."""
    for start in range(0, len(trials), size):
        yield trials[start:start + size]


def block_size(n_trials: int, n_devices: int, block: int | None = None,
               platform: str = "cpu") -> int:
    """Trials per device per block: ``block`` (default DEFAULT_BLOCKS[platform], but no
    more than a small study needs, so that padding does not dominate), rounded up to whole
    lanes. Results do not depend on it."""
    return padded(block or min(DEFAULT_BLOCKS[platform], -(-n_trials // n_devices)))
