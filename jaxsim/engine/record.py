"""Recorded runs: a block's state every N steps, behind ``jaxsim simulate`` and ``reproduce``.

:func:`record` is the one recorder (the tests of the theory use it too). :func:`simulate`
runs one trial in a block of :data:`~jaxsim.model.loop.LANES` lanes (lane 0 is the trial;
the other lanes are trials 1 … 15 of the same seed, discarded), so that it is trial 0 of a
sweep with the same parameters and seed: exactly in its discrete outcomes, to rounding in its
floats.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..model import loop, metrics, noise, paths
from ..model.params import TRACED_KEYS, Params, Static, static_for
from . import devices

# time series written by `jaxsim simulate`, in this order (SI units, angles unwrapped)
SERIES = ("t", "x", "y", "theta", "x_ref", "y_ref", "theta_ref", "x_hat", "y_hat", "theta_hat",
          "v", "w", "v_ref", "w_ref", "tau_hat", "z_x", "z_y", "z_theta")


class Sample(NamedTuple):
    """What the recorder keeps of step k (state before the step, and what the step saw)."""

    k: jnp.ndarray
    q: Any  # Pose
    qh: Any  # Pose
    v: jnp.ndarray
    tau_hat: jnp.ndarray
    alive: jnp.ndarray
    obs: loop.Observation


def params_of(resolved: Mapping[str, Any]) -> Params:
    return Params(*(resolved[k] for k in TRACED_KEYS))


@partial(jax.jit, static_argnums=(0, 1))
def _record(static: Static, every: int, p: Params, keys):
    p = loop.cast(p, static.dtype)
    s0 = loop.init(static, p, keys)
    n_samples = -(-static.n_steps // every)

    def inner(s, _):
        return loop.step(static, p, keys, s)[0], None

    def outer(s, _):
        s1, obs = loop.step(static, p, keys, s)
        snap = Sample(s.k, s.q, s.qh, s.v, s.est.tau_hat, s.alive, obs)
        if every > 1:
            s1, _ = lax.scan(inner, s1, None, length=every - 1)
        return s1, snap

    s, rec = lax.scan(outer, s0, None, length=n_samples)
    return metrics.finalize(s.acc, p), rec


def record(static: Static, every: int, p: Params, keys) -> tuple[metrics.Outcome, Sample]:
    """Run a block for ``static.n_steps`` steps, keeping every ``every``-th step's
    :class:`Sample` (leaves [n_samples, B]); compiled once per (static, every)."""
    with devices.x64():
        return _record(static, every, p, keys)


def simulate(resolved: Mapping[str, Any], every: int = 10) -> tuple[dict, dict]:
    """Run one trial. Returns (outcome: name → float/bool, series: name → 1-D numpy array)."""
    static = static_for(resolved)
    every = max(1, min(int(every), static.n_steps))
    keys = np.asarray(noise.trial_key(resolved["seed"], np.arange(loop.LANES, dtype=np.uint32)))
    outcome, rec = record(static, every, params_of(resolved), keys)
    rec = jax.tree.map(lambda a: np.asarray(a)[..., 0] if np.ndim(a) > 1 else np.asarray(a),
                       rec)
    outcome = {f: np.asarray(getattr(outcome, f))[0].item() for f in outcome._fields}
    dt = np.asarray(resolved["dt"], static.dtype)
    ref, obs = rec.obs.ref, rec.obs
    n = int(np.asarray(metrics.horizon(loop.cast(params_of(resolved), static.dtype))[0]))
    keep = np.asarray(rec.k) < n
    series = {
        "t": np.asarray(rec.k) * dt,
        "x": rec.q.x, "y": rec.q.y, "theta": rec.q.theta,
        "x_ref": ref.x, "y_ref": ref.y, "theta_ref": np.unwrap(np.asarray(paths.heading(ref))),
        "x_hat": rec.qh.x, "y_hat": rec.qh.y, "theta_hat": rec.qh.theta,
        "v": rec.v, "w": obs.w, "v_ref": paths.speed(ref), "w_ref": paths.yaw_rate(ref),
        "tau_hat": rec.tau_hat, "z_x": obs.z.x, "z_y": obs.z.y, "z_theta": obs.z.theta,
    }
    series = {name: np.broadcast_to(np.asarray(series[name]), keep.shape)[keep] for name in SERIES}
    return outcome, series
