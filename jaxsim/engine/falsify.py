"""Falsification: the worst case of a per-trial metric within bounds, found by a search.

A falsify study is a study file with a ``[search]`` table::

    [search]
    maximize = "peak_heading_estimation_error"   # a per-trial metric
    threshold = 0.05          # the requirement metric ≤ threshold (optional)
    optimizer = "auto"        # auto (default) | cmaes | gradient | random
    budget = 1500             # trials, all restarts together
    population = 16           # trials per generation (one block)
    restarts = 1              # independent searches; the budget is shared evenly
    noise = "adversarial"     # or "random" (the study's noise, trial 0 of its seed)
    noise_segments = 40       # per channel, piecewise-constant values in ±noise_bound
    [search.bounds]
    tau = [0.0, 0.15]         # any numeric parameter: [lo, hi]

The search space is the unit cube: each bounded parameter is lo + x·(hi − lo) and each
adversarial noise value is noise_bound·(2x − 1). Every generation is one block of the closed
loop (:func:`jaxsim.model.loop.run`, compiled once per study), so a population costs about
one trial's wall time per lane. With random noise every candidate sees the same noise
realisation (common random numbers), so the search compares cases, not noise draws.

Optimisers (each an ask/tell object over the unit cube):
- ``auto`` (the default): Latin-hypercube exploration with half its numbers on the bounds,
  IPOP/BIPOP CMA-ES restarts from the best cases, then sign-gradient refinement where the
  metric has a gradient (:class:`Auto`);
- ``cmaes``: pycma's CMA-ES with its bound handling on [0, 1] (separable, with projection
  onto the box, above DIAGONAL_ABOVE numbers); one generation = one block;
- ``gradient``: projected gradient ascent, ``population`` starts in parallel, with
  ``jax.grad`` through the whole closed loop (:func:`jaxsim.model.loop.run_checkpointed`);
  each iteration costs one trial per start (the forward value is taken from the same block
  program as the other optimisers, so that every stored objective replays exactly);
- ``random``: uniform samples of the box, the baseline.

Everything is deterministic for a seed, and the search is resumable per generation: a
resumed search replays the stored generations through the optimiser (asking must give the
stored candidates again, telling them their stored values) and continues from there.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import JaxsimError
from ..model import bounded_noise, loop
from ..model import params as P
from ..model.keys import trial_key
from ..model.outcomes import FLAGS, OUTCOME_FIELDS
from . import checks, devices, falsify_file
from . import study as study_mod

SEARCH_KEYS = ("maximize", "threshold", "optimizer", "budget", "population", "restarts",
               "noise", "noise_segments", "noise_channels", "sigma0", "step", "checkpoint",
               "bounds")
OPTIMIZERS = ("auto", "cmaes", "gradient", "random")
NOISE_MODES = ("random", "adversarial")
CHANNEL_NAMES = ("x", "y", "theta")
# metrics that can be maximised (floats; the booleans stable/diverged are not objectives)
METRICS = tuple(m for m in OUTCOME_FIELDS if m not in FLAGS)
# metrics whose gradient is zero almost everywhere (settling times are step counts)
STEP_METRICS = ("t_conv", "t_tau", "t_div")
# parameters that cannot be searched: they shape the compiled program or are not numbers
NOT_SEARCHABLE = {"dt": "it sets the step count of the compiled program",
                  "duration": "it sets the step count of the compiled program",
                  "tau_known": "it is a switch (0 or 1), not a number to search",
                  "seed": "it selects the noise stream; it is not a number to search"}


@dataclass(frozen=True)
class Search:
    maximize: str
    optimizer: str
    budget: int
    population: int
    restarts: int
    noise: str
    noise_segments: int
    noise_channels: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    threshold: float | None = None
    sigma0: float = 0.3
    step: float = 0.2
    checkpoint: int = 0  # steps per checkpointed chunk of the gradient (0: about √n)

    @property
    def generations(self) -> int:
        """Generations (iterations) per restart: the per-restart budget in whole blocks."""
        return (self.budget // self.restarts) // self.population

    @property
    def adversarial(self) -> bool:
        return self.noise == "adversarial"


@dataclass(frozen=True)
class Problem:
    """A falsify study, checked: the fixed parameters, the search, and the box."""

    study: study_mod.Study
    search: Search
    resolved: dict[str, Any]  # fixed parameters (the bounded ones at defaults, unused)
    static: P.Static
    text: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(self.search.bounds)

    @property
    def channels(self) -> tuple[int, ...]:
        return tuple(CHANNEL_NAMES.index(c) for c in self.search.noise_channels)

    @property
    def dim(self) -> int:
        s = self.search
        return len(s.bounds) + (len(s.noise_channels) * s.noise_segments if s.adversarial else 0)

    def dim_names(self) -> list[str]:
        names = list(self.param_names)
        if self.search.adversarial:
            names += [f"noise_{c}_{j}" for c in self.search.noise_channels
                      for j in range(self.search.noise_segments)]
        return names

    def fingerprint(self) -> str:
        doc = {"text": self.text, "overrides": {k: str(v) for k, v in
                                                 sorted(self.overrides.items())},
               "search": {k: (list(v) if isinstance(v, tuple) else v)
                          for k, v in sorted(self.search.__dict__.items())}}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


# --- loading and checking -------------------------------------------------------------

def load(path: str | Path, overrides: Mapping[str, Any] | None = None,
         origin: str = study_mod.OVERRIDES) -> Problem:
    """Read and check a falsify study; ``overrides`` replace ``[params]`` (``origin``: where
    they came from, ``"--set"`` from the command line)."""
    doc, text = study_mod.read(path)
    return from_dict(doc, text=text, source=str(path), overrides=overrides, origin=origin)


def from_dict(doc: Mapping[str, Any], text: str = "", source: str = "<study>",
              overrides: Mapping[str, Any] | None = None,
              origin: str = study_mod.OVERRIDES) -> Problem:
    doc = dict(doc)
    if "search" not in doc:
        raise JaxsimError(f"{source}: no [search] table; a falsify study needs one "
                          f"(maximize, optimizer, budget, population, [search.bounds], …)")
    table = doc.pop("search")
    if not isinstance(table, dict):
        raise JaxsimError(f"{source}: [search] must be a table, not {table!r}")
    where = f"{source}: [search]"
    bounds_doc = table.get("bounds", {})
    if not isinstance(bounds_doc, dict):
        raise JaxsimError(f"{where}: bounds must be a table [search.bounds], not {bounds_doc!r}")
    grid = doc.get("grid", {}) or {}
    if isinstance(grid, dict):
        for key in bounds_doc:
            members = set(P.with_members(key))
            for axis in grid:
                if members & set(P.with_members(axis)):
                    raise JaxsimError(f"{source}: {key!r} is both in [search.bounds] and "
                                      f"[grid] ({axis!r}); a parameter is searched or swept, "
                                      f"not both")
        if grid:
            raise JaxsimError(f"{source}: [grid] ({', '.join(grid)}) is not used by falsify; "
                              f"search a parameter with [search.bounds] instead")
    st = study_mod.from_dict(doc, text=text, source=source, overrides=overrides,
                             origin=origin, tables=("search",))
    search = _search(table, where)
    fixed = set(P.expand_aliases(st.params, f"{source}: [params]"))
    bounds = {}
    for key, value in bounds_doc.items():
        for member in P.members(key):
            bounds[member] = _bound(key, member, value, f"{where} bounds", fixed)
    search = Search(**{**search.__dict__, "bounds": bounds})
    if not bounds and not search.adversarial:
        raise JaxsimError(f"{where}: nothing to search; give [search.bounds] or "
                          f"noise = \"adversarial\"")
    resolved = dict(st.resolved)
    probe = P.spanning(resolved, bounds)  # each bound's (lo, hi)
    P.check_relations(probe, f"{where} bounds")
    static = P.static_for(probe, st.components)
    if search.adversarial:
        if not math.isfinite(resolved["noise_bound"]) or resolved["noise_bound"] <= 0:
            raise JaxsimError(f"{where}: noise = \"adversarial\" needs a finite noise_bound "
                              f"> 0, not noise_bound={resolved['noise_bound']:g}")
        if search.noise_segments > static.n_steps:
            raise JaxsimError(f"{where}: noise_segments={search.noise_segments} is more than "
                              f"the {static.n_steps} steps of the run; noise_segments must be "
                              f"an integer in [1, {static.n_steps}]")
    return Problem(st, search, resolved, static, text, dict(overrides or {}))


def _search(t: Mapping[str, Any], where: str) -> Search:
    for key in t:
        if key not in SEARCH_KEYS:
            c = difflib.get_close_matches(key, SEARCH_KEYS, n=1)
            close = f"; did you mean {c[0]!r}?" if c else ""
            raise JaxsimError(f"{where}: unknown key {key!r}{close} Allowed: "
                              f"{', '.join(SEARCH_KEYS)}")
    if "maximize" not in t:
        raise JaxsimError(f"{where}: maximize is missing; give one of {', '.join(METRICS)}")
    metric = t["maximize"]
    if metric not in METRICS:
        raise JaxsimError(f"{where}: maximize={metric!r} is not a per-trial metric; one of "
                          f"{', '.join(METRICS)}")
    optimizer = checks.choice(t.get("optimizer", "auto"), "optimizer", where, OPTIMIZERS)
    mode = checks.choice(t.get("noise", "random"), "noise", where, NOISE_MODES)
    population = checks.integer(t.get("population", 16), "population", where, 1, 1_000_000)
    restarts = checks.integer(t.get("restarts", 1), "restarts", where, 1, 10_000)
    budget = checks.integer(t.get("budget", 1500), "budget", where, 1, 10**9)
    if budget < population:
        raise JaxsimError(f"{where}: budget={budget} is less than population={population}; "
                          f"the budget must pay for at least one generation")
    if budget // restarts < population:
        raise JaxsimError(f"{where}: budget={budget} over restarts={restarts} is "
                          f"{budget // restarts} trials per restart, less than "
                          f"population={population}; raise the budget or lower restarts")
    if optimizer in ("cmaes", "auto") and population < 2:
        raise JaxsimError(f"{where}: population={population}; {optimizer} needs at least 2")
    if optimizer == "gradient" and metric in STEP_METRICS:
        raise JaxsimError(f"{where}: maximize={metric!r} is a settling time (a step count, "
                          f"gradient zero almost everywhere); optimizer \"gradient\" needs "
                          f"one of {', '.join(m for m in METRICS if m not in STEP_METRICS)}")
    segments = checks.integer(t.get("noise_segments", 20), "noise_segments", where, 1, 10**9)
    channels = t.get("noise_channels", list(CHANNEL_NAMES))
    if (not isinstance(channels, list) or not channels
            or any(c not in CHANNEL_NAMES for c in channels) or len(set(channels)) != len(channels)):
        raise JaxsimError(f"{where}: noise_channels={channels!r} must be a list of distinct "
                          f"names from {', '.join(CHANNEL_NAMES)}")
    channels = tuple(c for c in CHANNEL_NAMES if c in channels)
    threshold = t.get("threshold")
    if threshold is not None:
        threshold = checks.within(threshold, "threshold", where, -math.inf, math.inf)
    sigma0 = checks.within(t.get("sigma0", 0.3), "sigma0", where, 0.0, 1.0, lo_open=True)
    step = checks.within(t.get("step", 0.2), "step", where, 0.0, 1.0, lo_open=True)
    chunk = checks.integer(t.get("checkpoint", 0), "checkpoint", where, 0, 10**9)
    return Search(metric, optimizer, budget, population, restarts, mode, segments, channels,
                  {}, threshold, sigma0, step, chunk)


def _bound(key, member, value, where, fixed) -> tuple[float, float]:
    spec = P.spec_of(key, where)  # unknown → error with a suggestion
    if member in NOT_SEARCHABLE:
        raise JaxsimError(f"{where}: {key} cannot be searched: {NOT_SEARCHABLE[member]}")
    if spec.is_choice or member not in (*P.TRACED_KEYS, *P.EXTRA_KEYS):
        raise JaxsimError(f"{where}: {key} is not a numeric parameter; bounds take numbers")
    if key in fixed or member in fixed:
        raise JaxsimError(f"{where}: {key!r} is both in [params] (or --set) and "
                          f"[search.bounds]; give it in one place")
    if (not isinstance(value, list) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
        raise JaxsimError(f"{where}: {key}={value!r} must be [lo, hi], two numbers")
    lo, hi = (P.check_value(member, float(v), f"{where} {key}") for v in value)
    if not lo < hi:
        raise JaxsimError(f"{where}: {key}=[{lo:g}, {hi:g}] needs lo < hi")
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise JaxsimError(f"{where}: {key}=[{lo:g}, {hi:g}] must be finite")
    return float(lo), float(hi)


# --- the unit cube ↔ cases -----------------------------------------------------------

def decode(pb: Problem, X: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Candidates X [n, dim] in the unit cube → (bounded parameter values [n] each, noise
    table [channels, segments, n] or None)."""
    X = np.asarray(X, np.float64)
    values = {}
    for i, (key, (lo, hi)) in enumerate(pb.search.bounds.items()):
        values[key] = lo + X[:, i] * (hi - lo)
    if not pb.search.adversarial:
        return values, None
    s = pb.search
    b = float(pb.resolved["noise_bound"])
    table = np.zeros((bounded_noise.CHANNELS, s.noise_segments, len(X)))
    flat = X[:, len(s.bounds):].reshape(len(X), len(s.noise_channels), s.noise_segments)
    for j, c in enumerate(pb.channels):
        table[c] = (b * (2 * flat[:, j] - 1)).T
    return values, table


def _block(pb: Problem, values: Mapping[str, np.ndarray], table, n: int):
    """Batched Params, noise keys and table of n candidates, padded to whole lanes."""
    size = loop.padded(n)
    pad = lambda a: np.concatenate([a, np.repeat(a[..., -1:], size - n, axis=-1)], axis=-1)  # noqa: E731
    v = dict(pb.resolved)
    for key, arr in values.items():
        v[key] = pad(np.asarray(arr, float))
    P.derive(v, P.named(pb.study.params) | set(values))
    dtype = np.dtype(pb.static.dtype)
    params = P.params_of(v, lambda x: np.asarray(x, dtype))
    with devices.x64():
        key0 = np.asarray(trial_key(pb.study.seed, np.zeros(size, np.uint32)))
    tab = None if table is None else pad(np.asarray(table, dtype))
    return params, key0, tab


@lru_cache(maxsize=None)
def _forward(static: P.Static):
    import jax

    return jax.jit(lambda p, keys, table: loop.run(static, p, keys, table))


@lru_cache(maxsize=None)
def _gradient(static: P.Static, metric: str, chunk: int, names: tuple[str, ...]):
    import jax
    import jax.numpy as jnp

    def objective(free, p, keys, table):
        p = P.with_values(p, {k: free[k] for k in names})
        out = loop.run_checkpointed(static, p, keys, free.get("table", table), chunk or None)
        return jnp.sum(getattr(out, metric))

    return jax.jit(jax.grad(objective))


def evaluate(pb: Problem, X: np.ndarray) -> np.ndarray:
    """The objective of each candidate (the search's own program: one block)."""
    values, table = decode(pb, X)
    params, keys, tab = _block(pb, values, table, len(X))
    with devices.x64():
        out = _forward(pb.static)(params, keys, tab)
        return np.asarray(getattr(out, pb.search.maximize), np.float64)[:len(X)]


def outcome_of(pb: Problem, x: np.ndarray) -> dict[str, Any]:
    """Every metric of one candidate, from the search's own program."""
    values, table = decode(pb, np.asarray(x)[None])
    params, keys, tab = _block(pb, values, table, 1)
    with devices.x64():
        out = _forward(pb.static)(params, keys, tab)
        return {f: np.asarray(getattr(out, f))[0].item() for f in out._fields}


def gradient(pb: Problem, X: np.ndarray) -> np.ndarray:
    """d objective / d x for each candidate [n, dim] (unit-cube coordinates); entries that
    are not finite (a diverged trial) are 0."""
    import jax.numpy as jnp

    s = pb.search
    values, table = decode(pb, X)
    params, keys, tab = _block(pb, values, table, len(X))
    names = pb.param_names
    free = {k: P.value_of(params, k) for k in names}
    if tab is not None:
        free["table"] = tab
    with devices.x64():
        fn = _gradient(pb.static, s.maximize, s.checkpoint, names)
        g = fn({k: jnp.asarray(v) for k, v in free.items()}, params, keys, tab)
        g = {k: np.asarray(v, np.float64)[..., :len(X)] for k, v in g.items()}
    cols = [g[k] * (hi - lo) for k, (lo, hi) in s.bounds.items()]
    if s.adversarial:
        b = float(pb.resolved["noise_bound"])
        for c in pb.channels:
            cols += list(g["table"][c] * 2 * b)
    G = np.stack(cols, axis=1) if cols else np.zeros((len(X), 0))
    return np.where(np.isfinite(G), G, 0.0)


# --- optimisers: ask/tell over the unit cube ---------------------------------------------

def _seed(seed: int, restart: int) -> int:
    """An optimiser seed in [1, 2^31) from (study seed, restart): never 0 (pycma: 0 = time)."""
    h = hashlib.sha256(f"{seed}:{restart}".encode()).digest()
    return 1 + int.from_bytes(h[:4], "little") % (2**31 - 2)


def _rank_value(f: np.ndarray) -> np.ndarray:
    """Objective for ranking: +inf (e.g. a never-settling t_conv) is the largest finite
    number, NaN the smallest."""
    big = np.finfo(np.float64).max
    return np.nan_to_num(np.asarray(f, np.float64), nan=-big, posinf=big, neginf=-big)


class RandomSearch:
    needs_gradient = False

    def __init__(self, dim: int, population: int, seed: int, **_):
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.shape = (population, dim)

    def ask(self) -> np.ndarray:
        return self.rng.random(self.shape)

    def tell(self, X, f, g=None) -> None:
        pass


# Above this many searched numbers CMA-ES learns a diagonal covariance (separable CMA-ES,
# pycma's CMA_diagonal): a full one needs O(dim²) samples to learn and O(dim³) to factor, and
# most of a long noise signal's numbers matter one by one, not in pairs. Its bounds are then
# kept by projection (a candidate past a bound is evaluated on it: the search is unbounded
# and every candidate is clipped to the box) rather than pycma's default transform, which
# folds a step past a bound back inside: a bounded signal's worst case puts most of its
# numbers on a bound, and in 900 dimensions the folding held separable CMA-ES at 86-87 % of
# the benchmark's known answer, projection at 93-97 % (seeds 0 and 1). pycma's BoundPenalty
# reached 92-99 % too, at 1.2 s of Python per generation of 64 (projection: 0.12 s).
DIAGONAL_ABOVE = 100


def _cma_options(dim: int) -> dict:
    """The options that depend on the dimension (separable CMA-ES and its bound handling)."""
    if dim <= DIAGONAL_ABOVE:
        return {"bounds": [0, 1]}
    return {"bounds": [None, None], "CMA_diagonal": True}


class CMAES:
    """pycma's CMA-ES on [0, 1]^dim, minimising −objective: its BoundTransform, or above
    DIAGONAL_ABOVE searched numbers separable (diagonal covariance) with projection onto the
    box (:func:`_cma_options`)."""

    needs_gradient = False

    def __init__(self, dim: int, population: int, seed: int, sigma0: float = 0.3, **_):
        try:
            import cma
        except ImportError:
            raise JaxsimError("optimizer \"cmaes\" needs the package cma (pycma): "
                              "pip install 'jaxsim[search]'") from None
        rng = np.random.Generator(np.random.PCG64(seed))
        x0 = rng.random(dim)
        opts = {"popsize": population, "seed": seed, "verbose": -9,
                "tolfun": 0, "tolx": 0, "tolfunhist": 0, "tolflatfitness": 10**9,
                "tolstagnation": 10**9, "maxiter": 10**9, "maxfevals": 10**12}
        opts.update(_cma_options(dim))
        if dim == 1:  # pycma needs at least two dimensions
            raise JaxsimError("optimizer \"cmaes\" needs at least two searched numbers; use "
                              "\"random\" or \"gradient\" for one")
        self.es = cma.CMAEvolutionStrategy(x0, sigma0, opts)

    def ask(self) -> np.ndarray:
        self._asked = self.es.ask()
        return np.clip(np.array(self._asked, np.float64), 0.0, 1.0)

    def tell(self, X, f, g=None) -> None:
        self.es.tell(self._asked, list(-_rank_value(f)))


class GradientAscent:
    """Projected gradient ascent in the unit cube, ``population`` starts in parallel: each
    start moves by ``step``·sign(g), the steepest ascent for a box (the ∞-norm), with the
    step shrinking as step/√(1 + iteration), and is projected back onto [0, 1]. A
    coordinate with a zero gradient stays where it is."""

    needs_gradient = True

    def __init__(self, dim: int, population: int, seed: int, step: float = 0.2, **_):
        rng = np.random.Generator(np.random.PCG64(seed))
        self.x = rng.random((population, dim))
        self.step, self.it = step, 0

    def ask(self) -> np.ndarray:
        return self.x.copy()

    def tell(self, X, f, g=None) -> None:
        direction = np.sign(g)
        eta = self.step / math.sqrt(1 + self.it)
        self.x = np.clip(np.asarray(X) + eta * direction, 0.0, 1.0)
        self.it += 1


class Auto:
    """Explore, then refine: the default optimiser. Its blocks (one generation each, of
    ``population`` candidates) go, in order, to

    1. **exploration**: half the blocks (at least one), each a Latin hypercube of the unit
       cube (scipy's ``qmc.LatinHypercube``) with each of its numbers put on the nearer bound
       with probability SNAP = 1/2: space-filling in the interior and on every face, edge
       and vertex of the box. Worst cases of bounded inputs lie on the bounds (bang-bang
       noise; the smallest or largest delay), and a failing region with no slope around it
       is found only by landing in it: on the benchmark's tracking questions, whose failures
       need τ near 0 and the initial errors near a corner, a snapped case fails 4-15 times
       as often as a uniform one (measured: 1 024 cases each). An interior region that
       depends on k of the numbers is hit at 2^-k of the uniform rate;
    2. **CMA-ES restarts with growing populations** (IPOP): restart i has λ = population·2^i
       candidates, asked as λ/population consecutive blocks and told when all are back;
       each starts from the best case seen that is at least SPREAD from every earlier
       restart's start and best in the bounded parameters (σ = sigma0/3: a local search of a
       distinct basin), or from a fresh uniform point (σ = 2·sigma0) where none is left, and
       ends when pycma stops it, when its best has not improved for 10 generations, or after
       a third of the CMA blocks. Above DIAGONAL_ABOVE searched numbers
       the covariance is diagonal (separable CMA-ES), as for ``cmaes``;
    3. **gradient refinement** where the metric has a gradient (not a settling time): the last
       quarter of the blocks (at least one, from 4 blocks on), projected sign-gradient ascent
       (:class:`GradientAscent`) from the population/2 best distinct cases seen and as many
       fresh uniform points (a peak over time has a local optimum per time step: the best
       cases, alike, tend to share one, fresh starts reach the others).

    Deterministic for a seed, like the others, so a resumed search replays it exactly."""

    EXPLORE = 0.5
    SNAP = 0.5  # the share of an exploration point's numbers put on a bound
    REFINE = 0.25
    PATIENCE = 10
    SPREAD = 0.25
    LOCAL = 1 / 3  # a restart from a case seen searches around it: σ = sigma0·LOCAL
    RESTARTS = 3  # a restart's budget: at most 1/RESTARTS of the CMA phase (its blocks)

    def __init__(self, dim: int, population: int, seed: int, sigma0: float = 0.3,
                 step: float = 0.2, generations: int = 1, gradient: bool = True,
                 n_params: int = 0, **_):
        self.dim, self.population, self.seed = dim, population, seed
        self.n_params = n_params
        self.visited: list[np.ndarray] = []
        self.sigma0, self.step = sigma0, step
        G = max(1, generations)
        self.n_explore = max(1, math.ceil(self.EXPLORE * G))
        self.n_refine = (max(1, math.floor(self.REFINE * G)) if gradient and G >= 4 else 0)
        if dim < 2:  # pycma needs two dimensions: explore instead
            self.n_explore = G - self.n_refine
        self.n_cma = G - self.n_explore - self.n_refine
        self.cap = max(4, math.ceil(self.n_cma / self.RESTARTS))
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.block = 0  # blocks asked so far
        self.phase = None  # the phase of the block asked last
        self.archive_x: list[np.ndarray] = []
        self.archive_f: list[np.ndarray] = []
        self.best_x, self.best_f = None, -np.inf
        self.restart = -1
        self.es = None
        self.pending: list[np.ndarray] = []  # the current CMA generation's blocks to hand out
        self.asked = None  # the current CMA generation (pycma's points)
        self.told: list[np.ndarray] = []
        self.es_best, self.es_stale = -np.inf, 0
        self.grad = None

    @property
    def needs_gradient(self) -> bool:
        return self.phase == "refine"

    def _lhs(self) -> np.ndarray:
        from scipy.stats import qmc

        X = qmc.LatinHypercube(d=self.dim, seed=self.rng).random(self.population)
        snap = self.rng.random(X.shape) < self.SNAP  # to the nearer bound
        return np.where(snap, np.round(X), X)

    def _start_point(self) -> tuple[np.ndarray, float]:
        """Where restart i starts: the best case seen that is at least SPREAD (∞-norm over
        the bounded parameters, or over everything without any) from every earlier
        restart's start and best, so that the restarts visit distinct basins; a fresh
        uniform point with twice the step where none is left."""
        cols = slice(0, self.n_params) if self.n_params else slice(None)
        X = np.concatenate(self.archive_x)
        f = np.concatenate(self.archive_f)
        for j in np.argsort(-f, kind="stable"):
            if all(np.max(np.abs(X[j, cols] - v[cols])) >= self.SPREAD for v in self.visited):
                return X[j], self.sigma0 * self.LOCAL
        return self.rng.random(self.dim), min(2 * self.sigma0, 0.5)

    def _new_restart(self) -> None:
        import cma

        if self.es is not None:
            self.visited.append(self.es_best_x)
        self.restart += 1
        i = self.restart
        blocks_left = self.n_explore + self.n_cma - self.block
        k = max(1, min(2 ** i, blocks_left))
        lam = self.population * k
        if lam < 2:
            k = 2
            lam = self.population * k
        x0, sigma = self._start_point()
        self.visited.append(x0)
        opts = {"popsize": lam, "seed": _seed(self.seed, 1000 + i),
                "verbose": -9, "maxiter": 10**9, "maxfevals": 10**12,
                **_cma_options(self.dim)}
        self.es = cma.CMAEvolutionStrategy(np.clip(x0, 1e-9, 1 - 1e-9), sigma, opts)
        self.es_best, self.es_best_x, self.es_stale, self.es_blocks = -np.inf, x0, 0, 0

    def _next_cma_block(self) -> np.ndarray:
        if not self.pending:
            if (self.es is None or self.es.stop() or self.es_stale >= self.PATIENCE
                    or self.es_blocks >= self.cap):
                self._new_restart()
            self.asked = self.es.ask()
            X = np.clip(np.array(self.asked, np.float64), 0.0, 1.0)
            self.pending = [X[j:j + self.population] for j in range(0, len(X), self.population)]
            self.told = []
        self.es_blocks += 1
        return self.pending.pop(0)

    def ask(self) -> np.ndarray:
        b = self.block
        if b < self.n_explore:
            self.phase, X = "explore", self._lhs()
        elif b < self.n_explore + self.n_cma:
            self.phase, X = "cma", self._next_cma_block()
        else:
            self.phase = "refine"
            if self.grad is None:  # half from the best distinct cases, half from fresh
                self.grad = GradientAscent(self.dim, self.population, self.seed, self.step)
                best = self._best_distinct(max(1, self.population // 2))
                self.grad.x = np.concatenate(
                    [best, self.rng.random((self.population - len(best), self.dim))])
            X = self.grad.ask()
        self.block += 1
        return X

    def _best_distinct(self, n: int) -> np.ndarray:
        """The (at most) n best distinct cases seen."""
        X = np.concatenate(self.archive_x)
        order = np.argsort(-np.concatenate(self.archive_f), kind="stable")
        _, first = np.unique(X[order], axis=0, return_index=True)
        return X[order[np.sort(first)][:n]]

    def tell(self, X, f, g=None) -> None:
        X = np.asarray(X, np.float64)
        rank = _rank_value(f)
        self.archive_x.append(X)
        self.archive_f.append(rank)
        j = int(np.argmax(rank))
        if self.best_x is None or rank[j] > self.best_f:
            self.best_x, self.best_f = X[j].copy(), float(rank[j])
        if self.phase == "cma":
            self.told.append(rank)
            if not self.pending:  # the whole CMA generation is back
                values = np.concatenate(self.told)
                self.es.tell(self.asked, list(-values))
                top = float(values.max())
                if top > self.es_best + 1e-12 * max(1.0, abs(self.es_best)):
                    self.es_best, self.es_stale = top, 0
                    self.es_best_x = np.clip(np.asarray(self.asked[int(values.argmax())],
                                                        np.float64), 0.0, 1.0)
                else:
                    self.es_stale += 1
        elif self.phase == "refine":
            self.grad.tell(X, f, g)


def optimiser(pb: Problem, restart: int):
    s = pb.search
    cls = {"cmaes": CMAES, "gradient": GradientAscent, "random": RandomSearch,
           "auto": Auto}[s.optimizer]
    return cls(pb.dim, s.population, _seed(pb.study.seed, restart), sigma0=s.sigma0,
               step=s.step, generations=s.generations,
               gradient=s.maximize not in STEP_METRICS, n_params=len(s.bounds))


# --- the search loop ------------------------------------------------------------------

def run(pb: Problem, f, interrupt=None, on_generation=None) -> bool:
    """Run (or continue) the search into the open falsify file ``f`` (:mod:`store` layout);
    returns True when every restart is complete. Each generation is written and flushed
    before the next one starts; ``generations_done`` is updated last, so a killed search
    resumes from the last whole generation."""
    s = pb.search
    G = s.generations
    for r in range(s.restarts):
        done = int(f["generations_done"][r])
        if done >= G:
            continue
        opt = optimiser(pb, r)
        for g in range(done):  # replay: the optimiser's state from the stored generations
            X = opt.ask()
            stored = f["x"][r, g]
            if not np.array_equal(X, stored):
                raise JaxsimError(f"{f.filename}: cannot resume restart {r}: the optimiser "
                                  f"does not propose generation {g} again (another version "
                                  f"of the optimiser library?); rerun with --overwrite")
            opt.tell(X, f["objective"][r, g], f["gradient"][r, g] if opt.needs_gradient
                     else None)
        for g in range(done, G):
            X = opt.ask()
            obj = evaluate(pb, X)
            grad = gradient(pb, X) if opt.needs_gradient else None
            falsify_file.write_generation(f, r, g, X, obj, grad, s.threshold,
                                          lambda x: _best_values(pb, x))
            opt.tell(X, obj, grad)
            if on_generation is not None:
                on_generation(r, g)
            if interrupt is not None and interrupt.requested:
                return False
    falsify_file.finish_falsify(f)
    return True


def _best_values(pb: Problem, x) -> tuple[list[float], np.ndarray | None]:
    values, table = decode(pb, np.asarray(x)[None])
    return [float(values[k][0]) for k in pb.param_names], None if table is None else table[..., 0]


def problem_of(f) -> Problem:
    """The problem a falsify file was made from (its study text and --set overrides)."""
    text = str(f.attrs["study_text"])
    overrides = json.loads(str(f.attrs["study_overrides"]))
    return from_dict(tomllib.loads(text), text=text, source=str(f.attrs["study_source"]),
                     overrides=overrides)


def case(f, k: int | None) -> tuple[Problem, int, np.ndarray, float]:
    """(problem, restart, x in the unit cube, stored objective) of case ``k`` of an open
    falsify file: k is a restart; None is the overall best."""
    pb = problem_of(f)
    R = pb.search.restarts
    if k is None:
        k = int(f.attrs["overall_restart"])
    if not 0 <= k < R:
        raise JaxsimError(f"{f.filename}: case {k} does not exist; the file has cases 0 to "
                          f"{R - 1} (one per restart)")
    if int(f["generations_done"][k]) == 0:
        raise JaxsimError(f"{f.filename}: case {k} has no finished generation yet")
    return pb, k, np.asarray(f["best_x"][k], np.float64), float(f["best_objective"][k])


def resolved_case(pb: Problem, x: np.ndarray) -> tuple[dict[str, Any], np.ndarray | None]:
    """The full parameter set of candidate x and its noise table [channels, segments]."""
    values, table = decode(pb, np.asarray(x)[None])
    r = dict(pb.resolved)
    r.update({k: float(v[0]) for k, v in values.items()})
    P.derive(r, P.named(pb.study.params) | set(values))
    return r, None if table is None else table[..., 0]
