"""Recorded runs: a block's state every N steps, behind ``jaxsim simulate`` and ``reproduce``.

:func:`record` is the one recorder (the tests of the theory use it too). It runs the sweep's
own compiled block programs (:class:`jaxsim.engine.blocks.Program`): ``advance`` in chunks,
with the carried state read in between. So a recorded run is not another program that rounds
differently: its states at common sample times are equal, bit for bit, for every ``every``,
and equal to those of a sweep's block with the same parameters, seed and block shape.
:func:`simulate` runs one trial in a block of :data:`~jaxsim.model.loop.LANES` lanes (lane 0
is the trial; the other lanes are trials 1 … 15 of the same seed, discarded): it is trial 0 of
a sweep block of 16 trials with the same parameters and seed, on one device, and its outcome
is that trial's outcome exactly.
"""

from __future__ import annotations

import decimal
from functools import partial
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..model import loop, metrics, paths
from ..model.keys import trial_key
from ..model.params import Params, Static, leaves, params_of as params_of_values, static_for
from . import blocks, devices

# time series written by `jaxsim simulate`, in this order (SI units, angles unwrapped)
SERIES = ("t", "x", "y", "theta", "x_ref", "y_ref", "theta_ref", "x_hat", "y_hat", "theta_hat",
          "v", "w", "v_ref", "w_ref", "tau_hat", "z_x", "z_y", "z_theta")


class Sample(NamedTuple):
    """What the recorder keeps of step k (state before the step, and what the step saw)."""

    k: Any
    q: Any  # Pose
    qh: Any  # Pose
    v: Any
    tau_hat: Any
    alive: Any
    obs: loop.Observation


def params_of(resolved: Mapping[str, Any]) -> Params:
    return params_of_values(resolved)


def record(static: Static, every: int, p: Params, keys) -> tuple[metrics.Outcome, Sample]:
    """Run a block for ``static.n_steps`` steps, keeping every ``every``-th step's
    :class:`Sample` (leaves [n_samples, B]; the reference path [n_samples]).

    Step k's pose, estimate, v and τ̂ are read from the state before the step; what it saw
    (z_k, w_k) from the state after it, which carries them. One compiled program per static
    configuration and parameter layout, whatever ``every`` is."""
    every = max(1, int(every))
    # the parameters as a sweep block passes them (arrays in the dtype), so that the
    # program is the sweep's; on the device once, not at every chunk
    p = jax.tree.map(lambda leaf: np.asarray(leaf, static.dtype), p)
    prog = blocks.compiled(static, 1, blocks.layout(p))
    n = static.n_steps
    kept = []
    with devices.x64():
        p, keys = jax.device_put((p, np.asarray(keys, np.uint32)))
        one, chunk = jax.device_put((np.int32(1), np.int32(every - 1)))
        s = prog.start(p, keys)
        for k in range(0, n, every):
            before = (s.k, s.q, s.qh, s.v, s.est.tau_hat, s.alive)
            s = prog.advance(p, keys, s, one)
            kept.append((before, s.z_held, s.w_prev))
            rest = min(every, n - k) - 1
            if rest > 0:
                s = prog.advance(p, keys, s, chunk if rest == every - 1 else np.int32(rest))
        out = prog.outcome(p, s)
        kept = jax.device_get(kept)  # one transfer, not one per sample and leaf
        (k, q, qh, v, tau_hat, alive), z, w = jax.tree.map(lambda *xs: np.stack(xs), *kept)
        ref = _reference(static, jax.device_get(p), k)
    return out, Sample(k, q, qh, v, tau_hat, alive, loop.Observation(ref, z, w))


@partial(jax.jit, static_argnums=0)
def _path_at(static: Static, p: Params, k):
    """Leaves [n] for a block that shares its parameters, else [n, B] (lanes vmapped)."""
    pc = loop.cast(p, static.dtype)

    def at(q):
        return paths.reference(static.trajectory, q, k.astype(static.dtype) * q.dt)

    if all(jnp.ndim(leaf) == 0 for leaf in leaves(pc)):
        return at(pc)
    axes = jax.tree.map(lambda leaf: 0 if jnp.ndim(leaf) else None, pc)
    return jax.tree.map(lambda a: a.T, jax.vmap(at, in_axes=(axes,))(pc))


def _reference(static: Static, p: Params, k: np.ndarray):
    """The reference path at steps k, as the step computes it (t = k·dt in the dtype); k is
    padded to a power of two so that few lengths are ever compiled."""
    size = 1 << max(int(len(k)) - 1, 0).bit_length()
    ks = np.concatenate([k, np.full(size - len(k), k[-1])]).astype(np.int32)
    return jax.tree.map(lambda a: np.asarray(a)[:len(k)], _path_at(static, p, ks))


def compiled_count() -> int:
    """How many block programs are compiled (the recorder's and the sweep's are the same)."""
    return blocks.compiled.cache_info().currsize


@partial(jax.jit, static_argnums=(0, 1))
def _record_table(static: Static, every: int, p: Params, keys, table=None):
    """:func:`record` with adversarial noise (a falsify case): the table [channels, segments,
    B] replaces the random noise. The series only: a case's metrics come from the search's own
    program (:func:`jaxsim.engine.falsify.outcome_of`)."""
    p = loop.cast(p, static.dtype)
    table = None if table is None else jnp.asarray(table, static.dtype)
    s0 = loop.init(static, p, keys, table)
    n_samples = -(-static.n_steps // every)

    def inner(s, _):
        return loop.step(static, p, keys, s, table)[0], None

    def outer(s, _):
        s1, obs = loop.step(static, p, keys, s, table)
        snap = Sample(s.k, s.q, s.qh, s.v, s.est.tau_hat, s.alive, obs)
        if every > 1:
            s1, _ = lax.scan(inner, s1, None, length=every - 1)
        return s1, snap

    s, rec = lax.scan(outer, s0, None, length=n_samples)
    return metrics.finalize(s.acc, p), rec



def multiples(step: float, k: np.ndarray) -> np.ndarray:
    """k·step as the floats nearest to the exact decimals (0.01 for k = 10 and step = 0.001,
    not 0.010000000474974513 as k·float32(step), nor 0.30000000000000004 as 3·0.1): step is
    read as its shortest decimal m·10^−d, and k·m / 10^d is one correctly rounded division."""
    m, d = _decimal_fraction(float(step))
    k = np.asarray(k, np.int64)
    if d <= 22 and abs(m) * (int(k.max(initial=0)) + 1) < 2**53:  # both operands exact
        return (k * m).astype(np.float64) / 10.0**d
    return np.array([float(decimal.Decimal(int(i)) * decimal.Decimal(repr(float(step))))
                     for i in k.ravel()]).reshape(k.shape)


def _decimal_fraction(x: float) -> tuple[int, int]:
    """(m, d) with x's shortest decimal = m·10^−d (d ≥ 0)."""
    sign, digits, exp = decimal.Decimal(repr(x)).as_tuple()
    m = int("".join(map(str, digits)) or "0") * (-1 if sign else 1)
    return (m * 10**exp, 0) if exp >= 0 else (m, -exp)


def simulate(resolved: Mapping[str, Any], every: int = 10, table=None,
             static: Static | None = None) -> tuple[dict, dict]:
    """Run one trial. Returns (outcome: name → float/bool, series: name → 1-D numpy array).
    ``table``: adversarial noise [channels, segments] (a falsify case), the same in every
    lane; ``static``: the compiled configuration to use (default: the one ``resolved`` needs)."""
    static = static or static_for(resolved)
    every = max(1, min(int(every), static.n_steps))
    keys = np.asarray(trial_key(resolved["seed"], np.arange(loop.LANES, dtype=np.uint32)))
    if table is not None:
        table = np.broadcast_to(np.asarray(table)[..., None], np.shape(table) + (loop.LANES,))
    if table is None:
        outcome, rec = record(static, every, params_of(resolved), keys)
    else:
        with devices.x64():
            outcome, rec = _record_table(static, every, params_of(resolved), keys, table)
    rec = jax.tree.map(lambda a: np.asarray(a)[..., 0] if np.ndim(a) > 1 else np.asarray(a),
                       rec)
    outcome = {f: np.asarray(getattr(outcome, f))[0].item() for f in outcome._fields}
    ref, obs = rec.obs.ref, rec.obs
    with devices.x64():  # the horizon in the run's own dtype (float64 needs x64)
        n = int(np.asarray(metrics.horizon(loop.cast(params_of(resolved), static.dtype))[0]))
    keep = np.asarray(rec.k) < n
    series = {
        "t": multiples(resolved["dt"], np.asarray(rec.k)),
        "x": rec.q.x, "y": rec.q.y, "theta": rec.q.theta,
        "x_ref": ref.x, "y_ref": ref.y, "theta_ref": np.unwrap(np.asarray(paths.heading(ref))),
        "x_hat": rec.qh.x, "y_hat": rec.qh.y, "theta_hat": rec.qh.theta,
        "v": rec.v, "w": obs.w, "v_ref": paths.speed(ref), "w_ref": paths.yaw_rate(ref),
        "tau_hat": rec.tau_hat, "z_x": obs.z.x, "z_y": obs.z.y, "z_theta": obs.z.theta,
    }
    series = {name: np.broadcast_to(np.asarray(series[name]), keep.shape)[keep] for name in SERIES}
    return outcome, series
