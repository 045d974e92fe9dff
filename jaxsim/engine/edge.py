"""Tracing a stability edge by k-section: the probe values of each round, the bracket update
from the probes' outcomes, and the per-trial criteria. Pure NumPy; no I/O, no JAX.

For each base cell (a point of the study's other axes) the parameter ``along`` is bracketed
in [lo, hi]. Round 0 tries ``probes`` values spread evenly over [lo, hi], ends included, and
finds the first pair of neighbours where the criterion changes: that pair is the bracket (no
change anywhere: the cell has no edge in [lo, hi]). Every later round tries ``probes``
values evenly inside the bracket, so the bracket shrinks by probes + 1 per round, and the new
bracket is again the first pair of neighbours, the old ends included, where the criterion
changes. A cell is finished when its bracket is narrower than ``rtol`` relative to the edge.
With ``log`` the spreading is even in log(along) and the edge is the geometric midpoint.

``monotone`` turns false for a cell as soon as one round sees the criterion change more than
once along its values (ends included): the edge is then the first change from ``lo``.

Everything here is a function of the stored outcomes of earlier rounds, so a resumed trace
replays them (:func:`replay`) and continues exactly where an uninterrupted one would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, NamedTuple

import numpy as np

# criterion → (per-trial outcome it reads, what a trial must show to count)
CRITERIA = {
    "stable": "stable fraction ≥ level",
    "settled": "fraction of trials with a finite t_tau ≥ level",
    "not_diverged": "fraction of trials not diverged ≥ level",
    "decaying": "fraction of trials with mode_rate < 0 ≥ level (level 0.5: the median "
                "mode_rate is negative)",
}
EDGE_KEYS = ("along", "lo", "hi", "log", "rtol", "criterion", "level", "probes")
DEFAULT_RTOL = 1e-3
DEFAULT_PROBES = 8
DEFAULT_LEVEL = 0.5
MAX_PROBES = 4096
FLOOR = 1e-9  # an edge at exactly 0 (linear spacing) stops at this fraction of [lo, hi]


@dataclass(frozen=True)
class EdgeSpec:
    """The ``[edge]`` table of a study file, checked (:mod:`jaxsim.engine.study`)."""

    along: str
    lo: float
    hi: float
    log: bool = False
    rtol: float = DEFAULT_RTOL
    criterion: str = "stable"
    level: float = DEFAULT_LEVEL
    probes: int = DEFAULT_PROBES

    def as_attrs(self) -> dict:
        return {f"edge_{k}": getattr(self, k) for k in EDGE_KEYS}


def successes(criterion: str, outcome: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per trial (last axis), whether it counts for the criterion (bool)."""
    if criterion == "stable":
        return np.asarray(outcome["stable"], bool)
    if criterion == "settled":
        return np.isfinite(np.asarray(outcome["t_tau"]))
    if criterion == "not_diverged":
        return ~np.asarray(outcome["diverged"], bool)
    if criterion == "decaying":
        with np.errstate(invalid="ignore"):
            return np.asarray(outcome["mode_rate"]) < 0  # NaN (too short a run) does not
    raise ValueError(f"unknown criterion {criterion!r}")


def passes(n_success: np.ndarray, n_trials: np.ndarray | int, level: float) -> np.ndarray:
    """The criterion of a probe: its fraction of counting trials is at least ``level``."""
    return np.asarray(n_success, float) >= level * np.asarray(n_trials, float) - 1e-9


# --- the geometry of the search -----------------------------------------------------------

def _u(x, spec: EdgeSpec):
    return np.log(x) if spec.log else np.asarray(x, float)


def _x(u, spec: EdgeSpec):
    return np.exp(u) if spec.log else np.asarray(u, float)


def _target(spec: EdgeSpec) -> float:
    """The largest bracket width, in the search variable, that every cell accepts as final."""
    if spec.log:
        return math.log1p(spec.rtol)
    m0 = 0.0 if spec.lo <= 0 <= spec.hi else min(abs(spec.lo), abs(spec.hi))
    return max(spec.rtol * m0, FLOOR * (spec.hi - spec.lo))


def max_rounds(spec: EdgeSpec) -> int:
    """An upper bound on the rounds any cell needs (round 0 included): the file's size."""
    u_lo, u_hi = _u(spec.lo, spec), _u(spec.hi, spec)
    width = (u_hi - u_lo) / (spec.probes - 1)
    target = _target(spec)
    if width <= target:
        return 1
    return 1 + math.ceil(math.log(width / target) / math.log(spec.probes + 1) - 1e-12)


def rounds_left(b: Brackets, round_: int, spec: EdgeSpec) -> np.ndarray:
    """Per base cell, the rounds still to run from round ``round_`` on (0 for finished ones):
    exact for a found cell (every round narrows its bracket by probes + 1 in the search
    variable), the bound :func:`max_rounds` before round 0. What the progress bar counts."""
    if round_ == 0:
        return np.where(b.open, max_rounds(spec), 0)
    width = _u(np.where(b.open, b.hi, 1.0), spec) - _u(np.where(b.open, b.lo, 1.0), spec)
    if spec.log:
        target = np.full(b.lo.shape, math.log1p(spec.rtol))
    else:
        target = np.maximum(spec.rtol * np.maximum(np.abs(b.lo), np.abs(b.hi)),
                            FLOOR * (spec.hi - spec.lo))
    with np.errstate(divide="ignore", invalid="ignore"):
        n = np.ceil(np.log(width / target) / math.log(spec.probes + 1) - 1e-9)
    return np.where(b.open, np.clip(np.nan_to_num(n, nan=1.0), 1, max_rounds(spec)), 0) \
        .astype(np.int64)


def final(lo: np.ndarray, hi: np.ndarray, spec: EdgeSpec) -> np.ndarray:
    """Whether a bracket [lo, hi] is narrow enough: hi/lo − 1 ≤ rtol (log), or
    hi − lo ≤ rtol·max(|lo|, |hi|) (linear; at least FLOOR of the whole range)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    slack = 1 + 1e-9
    if spec.log:
        return np.log(hi) - np.log(lo) <= math.log1p(spec.rtol) * slack
    scale = np.maximum(spec.rtol * np.maximum(np.abs(lo), np.abs(hi)),
                       FLOOR * (spec.hi - spec.lo))
    return hi - lo <= scale * slack


def first_probes(spec: EdgeSpec) -> np.ndarray:
    """Round 0: ``probes`` values over [lo, hi], both ends included."""
    u = np.linspace(_u(spec.lo, spec), _u(spec.hi, spec), spec.probes)
    x = _x(u, spec)
    x[0], x[-1] = spec.lo, spec.hi  # exactly the ends, whatever exp(log(·)) rounds to
    return x


def inner_probes(lo: np.ndarray, hi: np.ndarray, spec: EdgeSpec) -> np.ndarray:
    """Later rounds: ``probes`` values evenly inside each bracket, [cells, probes]."""
    u_lo, u_hi = _u(np.asarray(lo, float), spec), _u(np.asarray(hi, float), spec)
    frac = np.arange(1, spec.probes + 1) / (spec.probes + 1)
    return _x(u_lo[..., None] + (u_hi - u_lo)[..., None] * frac, spec)


def midpoint(lo, hi, spec: EdgeSpec) -> np.ndarray:
    """The edge reported for a bracket: its midpoint in the search variable."""
    return _x(0.5 * (_u(lo, spec) + _u(hi, spec)), spec)


# --- the state of a trace and its update --------------------------------------------------

class Brackets(NamedTuple):
    """Per base cell (arrays of the base shape)."""

    lo: np.ndarray  # the bracket's lower end (NaN before round 0 and where not found)
    hi: np.ndarray
    pass_lo: np.ndarray  # the criterion at the lower end (bool)
    pass_hi: np.ndarray
    found: np.ndarray  # the criterion changes inside [lo, hi] (known after round 0)
    monotone: np.ndarray  # no round saw it change more than once
    open: np.ndarray  # still searching: the next round probes this cell

    def edge(self, spec: EdgeSpec) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return np.where(self.found, midpoint(self.lo, self.hi, spec), np.nan)


def start(shape: tuple[int, ...]) -> Brackets:
    nan = np.full(shape, np.nan)
    false = np.zeros(shape, bool)
    return Brackets(nan, nan.copy(), false, false.copy(), false.copy(), ~false, ~false)


def probe_values(b: Brackets, round_: int, spec: EdgeSpec) -> np.ndarray:
    """The values of ``along`` tried in a round, [*shape, probes] (NaN for finished cells)."""
    shape = b.lo.shape
    if round_ == 0:
        v = np.broadcast_to(first_probes(spec), shape + (spec.probes,)).copy()
    else:
        v = inner_probes(b.lo, b.hi, spec)
    v[~b.open] = np.nan
    return v


def update(b: Brackets, round_: int, values: np.ndarray, passed: np.ndarray,
           spec: EdgeSpec) -> Brackets:
    """The brackets after a round whose probes at ``values`` gave ``passed`` (both
    [*shape, probes]; cells that were not open are left as they were)."""
    if round_ == 0:
        xs, ps = values, passed.astype(bool)
    else:
        xs = np.concatenate([b.lo[..., None], values, b.hi[..., None]], axis=-1)
        ps = np.concatenate([b.pass_lo[..., None], passed.astype(bool), b.pass_hi[..., None]],
                            axis=-1)
    flips = ps[..., 1:] != ps[..., :-1]
    n_flips = flips.sum(axis=-1)
    first = np.argmax(flips, axis=-1)  # the first change from lo (0 if none)
    take = lambda a, i: np.take_along_axis(a, i[..., None], axis=-1)[..., 0]  # noqa: E731
    new_lo, new_hi = take(xs, first), take(xs, first + 1)
    new_plo, new_phi = take(ps, first), take(ps, first + 1)
    has = n_flips > 0
    o = b.open
    found = np.where(o, has if round_ == 0 else b.found, b.found)
    lo = np.where(o & has, new_lo, np.where(o & ~has, np.nan, b.lo))
    hi = np.where(o & has, new_hi, np.where(o & ~has, np.nan, b.hi))
    plo = np.where(o & has, new_plo, b.pass_lo)
    phi = np.where(o & has, new_phi, b.pass_hi)
    monotone = b.monotone & ~(o & (n_flips > 1))
    with np.errstate(invalid="ignore"):
        still = o & has & ~final(lo, hi, spec)
    return Brackets(lo, hi, plo, phi, found, monotone, still)


def replay(shape: tuple[int, ...], spec: EdgeSpec, values: np.ndarray, passed: np.ndarray,
           rounds_done: int) -> Brackets:
    """The brackets after the first ``rounds_done`` rounds of stored probes ([*shape,
    rounds, probes] each): how a resumed trace continues exactly where it stopped."""
    b = start(shape)
    for r in range(rounds_done):
        b = update(b, r, values[..., r, :], passed[..., r, :], spec)
    return b


def trial_index(cell: np.ndarray, round_: np.ndarray, probe: np.ndarray, trial: np.ndarray,
                rounds: int, probes: int, trials: int) -> np.ndarray:
    """The global trial index of (base cell, round, probe, trial): the noise of a probe's
    trials depends on these (and the seed) alone."""
    cell, round_, probe, trial = (np.asarray(a, np.int64) for a in (cell, round_, probe, trial))
    return ((cell * rounds + round_) * probes + probe) * trials + trial
