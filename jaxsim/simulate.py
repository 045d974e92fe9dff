"""One recorded trial: the time series behind ``jaxsim simulate`` and ``jaxsim reproduce``.

The trial runs in a block of :data:`~jaxsim.loop.LANES` lanes (lane 0 is the trial; the other
lanes are trials 1 … 15 of the same seed, discarded), so that it is trial 0 of a sweep with
the same parameters and seed: exactly in its discrete outcomes, to rounding in its floats.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import loop, metrics, noise, paths
from .params import TRACED_KEYS, Params, Static, static_for

# time series written by `jaxsim simulate`, in this order (SI units, angles unwrapped)
SERIES = ("t", "x", "y", "theta", "x_ref", "y_ref", "theta_ref", "x_hat", "y_hat", "theta_hat",
          "v", "w", "v_ref", "w_ref", "tau_hat", "z_x", "z_y", "z_theta")


def params_of(resolved: Mapping[str, Any]) -> Params:
    return Params(*(resolved[k] for k in TRACED_KEYS))


@partial(jax.jit, static_argnums=(0, 1))
def _recorded(static: Static, every: int, p: Params, keys):
    p = loop.cast(p, static.dtype)
    s0 = loop.init(static, p, keys)
    n_samples = -(-static.n_steps // every)

    def inner(s, _):
        return loop.step(static, p, keys, s)[0], None

    def outer(s, _):
        s1, obs = loop.step(static, p, keys, s)
        snap = (s.k, s.q, s.qh, s.v, s.est.tau_hat, obs)
        s1, _ = lax.scan(inner, s1, None, length=every - 1)
        return s1, jax.tree.map(lambda a: a[..., 0] if jnp.ndim(a) else a, snap)

    s, rec = lax.scan(outer, s0, None, length=n_samples)
    return metrics.finalize(s.acc, p), rec


def simulate(resolved: Mapping[str, Any], every: int = 10) -> tuple[dict, dict]:
    """Run one trial. Returns (outcome: name → float/bool, series: name → 1-D numpy array)."""
    static = static_for(resolved)
    every = max(1, min(int(every), static.n_steps))
    keys = noise.trial_key(resolved["seed"], jnp.arange(loop.LANES, dtype=jnp.uint32))
    outcome, (k, q, qh, v, tau_hat, obs) = _recorded(static, every, params_of(resolved), keys)
    outcome = {f: np.asarray(getattr(outcome, f))[0].item() for f in outcome._fields}
    dt = np.asarray(resolved["dt"], static.dtype)
    ref = obs.ref
    n = int(np.asarray(metrics.horizon(loop.cast(params_of(resolved), static.dtype))[0]))
    keep = np.asarray(k) < n
    series = {
        "t": np.asarray(k) * dt,
        "x": q.x, "y": q.y, "theta": q.theta,
        "x_ref": ref.x, "y_ref": ref.y, "theta_ref": np.unwrap(np.asarray(paths.heading(ref))),
        "x_hat": qh.x, "y_hat": qh.y, "theta_hat": qh.theta,
        "v": v, "w": obs.w, "v_ref": paths.speed(ref), "w_ref": paths.yaw_rate(ref),
        "tau_hat": tau_hat, "z_x": obs.z.x, "z_y": obs.z.y, "z_theta": obs.z.theta,
    }
    series = {name: np.broadcast_to(np.asarray(series[name]), keep.shape)[keep] for name in SERIES}
    return outcome, series
