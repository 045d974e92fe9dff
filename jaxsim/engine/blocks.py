"""Running one block: its inputs (padded trials, batched parameters, noise keys) and the
jitted, device-sharded closed loop, compiled once per static configuration.

Both the local engine and a Dask worker run blocks through here, so a block's numbers do
not depend on where it runs: every compiled block is a multiple of
:data:`~jaxsim.model.lanes.LANES` trials and a trial's noise key depends on (seed, global
trial index) alone.
"""

from __future__ import annotations

from functools import lru_cache, partial
from typing import Any, NamedTuple

import numpy as np

from ..model import params as P, registry
from ..model.keys import trial_key
from ..model.lanes import LANES
from . import devices
from .plan import Plan, block_params

TRACES = {"count": 0}  # incremented each time the block function is traced (tests read it)


class BlockInputs(NamedTuple):
    """What a block needs, as plain NumPy arrays (picklable for a Dask task)."""

    static: P.Static
    params: P.Params  # leaves: scalars (shared) or [size] arrays
    keys: np.ndarray  # [size] uint32 noise keys
    n: int  # the block's real trials; the rest repeat the last one (padding)


def inputs(pl: Plan, combo: tuple, trials: np.ndarray, size: int, cells: np.ndarray | None = None,
           extra: dict[str, np.ndarray] | None = None) -> BlockInputs:
    """The inputs of a block of global trial indices ``trials``, padded to ``size``.

    A sweep's trial index tells its cell; an edge's probes give ``cells`` (the flat base cell
    of each trial) and ``extra`` (the probe value of ``along`` of each trial) explicitly."""
    def pad(a):
        return np.concatenate([a, np.full(size - len(a), a[-1])])

    full = pad(trials)
    cell_of = full // pl.study.trials_per_cell if cells is None else pad(np.asarray(cells))
    p = block_params(pl, cell_of, None if extra is None else
                     {k: pad(np.asarray(v, float)) for k, v in extra.items()})
    keys = trial_key(pl.study.seed, np.asarray(full, np.uint32))  # NumPy: no JAX work
    return BlockInputs(pl.statics[combo], p, keys, len(trials))


class Program(NamedTuple):
    """A block's closed loop as three jitted, device-sharded programs: the initial state, a
    traced number of steps, and the outcome of a state. A sweep's block runs
    ``outcome(p, advance(p, keys, start(p, keys), n_steps))``; a recorded run calls the same
    ``advance`` in chunks and reads the carried state in between, so it is the same program
    and its states are the sweep's, bit for bit, whatever the chunk length."""

    start: Any  # (p, keys) -> State
    advance: Any  # (p, keys, State, n) -> State
    outcome: Any  # (p, State) -> Outcome
    n_steps: int

    def __call__(self, p, keys):
        s = self.advance(p, keys, self.start(p, keys), np.int32(self.n_steps))
        return self.outcome(p, s)

    def compile(self, p, keys) -> "Program":
        """The same programs compiled ahead of time for these argument shapes (timing)."""
        import jax

        s = jax.eval_shape(self.start, p, keys)
        return Program(self.start.lower(p, keys).compile(),
                       self.advance.lower(p, keys, s, np.int32(0)).compile(),
                       self.outcome.lower(p, s).compile(), self.n_steps)


def _trailing(a) -> Any:
    """The partition of a state leaf: trials on its last axis (none for the step counter)."""
    from jax.sharding import PartitionSpec as PS

    return PS(*([None] * (a.ndim - 1)), "trials") if a.ndim else PS()


def layout(p: P.Params) -> tuple:
    """Which leaves of a block's Params the block shares (scalars), with the names of the
    components' own parameters (``extra``): what :func:`compiled` is keyed by."""
    return (tuple(np.ndim(leaf) == 0 for leaf in P.leaves(p)), tuple(sorted(p.extra)))


@lru_cache(maxsize=None)
def compiled(static: P.Static, n_devices: int, shared: tuple) -> Program:
    """The block programs for one static configuration, sharded over devices; ``shared``:
    :func:`layout`. The modules of the study's ``components`` are imported first (in the
    parent, in every worker process and on every Dask worker alike), so that what they
    register is there when the block is traced."""
    import jax
    from jax.sharding import Mesh, PartitionSpec as PS

    from ..model import loop

    registry.import_modules(static.components)
    scalars, extra = shared
    mesh = Mesh(np.array(devices.local(n_devices)), ("trials",))
    spec = P.from_leaves([PS() if s else PS("trials") for s in scalars], extra)
    with devices.x64():  # the structure of a state (leaf ranks do not depend on the sizes)
        dummy = P.from_leaves([np.zeros((), static.dtype) for _ in scalars], extra)
        shape = jax.eval_shape(partial(loop.start, static), dummy,
                               np.zeros(LANES, np.uint32))
    state = jax.tree.map(_trailing, shape)

    def advance(p, keys, s, n):
        TRACES["count"] += 1
        return loop.advance(static, p, keys, s, n)

    def shard(f, in_specs, out_specs):
        return jax.jit(jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                                     check_vma=False), compiler_options=devices.compiler_options())

    return Program(
        start=shard(partial(loop.start, static), (spec, PS("trials")), state),
        advance=shard(advance, (spec, PS("trials"), state, PS()), state),
        outcome=shard(partial(loop.outcome, static), (spec, state), PS("trials")),
        n_steps=static.n_steps,
    )


def function(b: BlockInputs, n_devices: int) -> Program:
    """The compiled programs that run ``b`` on ``n_devices`` local devices."""
    return compiled(b.static, n_devices, layout(b.params))


def dispatch(b: BlockInputs, n_devices: int):
    """Start a block; returns its not-yet-materialised outcome (JAX's async dispatch)."""
    with devices.x64():
        return function(b, n_devices)(b.params, b.keys)


def run(b: BlockInputs, n_devices: int):
    """Run a block to the end; the outcome of its real trials as NumPy arrays."""
    out = dispatch(b, n_devices)
    return type(out)(*(np.asarray(x)[:b.n] for x in out))
