"""The time-stepping schemes of the whole loop (the ``integrator`` parameter): the entries
of the ``integrator`` registry (:mod:`.registry`), each a function of a :class:`Stage`.

``euler`` advances the state by dt times the rates of the one evaluation of
:func:`jaxsim.model.loop.rhs` at t_k. ``heun`` (explicit trapezoidal rule, second order)
evaluates :func:`~jaxsim.model.loop.rhs` again at t_{k+1} on the Euler prediction, reading
the delay lines at t_{k+1} (:class:`jaxsim.model.loop.History`), and advances with the mean
of the two rates. Measurement noise and held frames are constant over a step (a zero-order
hold of their samples), so both stages see the same n(t_k); both use the same estimator law
(``sign_step``, ``dw_scheme``), and compare a held frame with the histories at its capture
time (``frame_age``) as the first stage does.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from . import delay_estimator as de
from .plant import Pose, euler as euler_step


class Stage(NamedTuple):
    """The step so far: its inputs and the first evaluation of the right-hand side."""

    static: Any
    p: Any  # Params (cast)
    s: Any  # loop.State before the step
    r1: Any  # loop.Rates at t_k
    seen: Any  # loop.Seen at t_k
    released: Any  # the release rule after this step
    # (q, q̂, v, EstimatorState) at t_{k+1} -> (Rates, Seen): the right-hand side at t_{k+1}
    # on a predicted state, reading the delay lines there (:func:`jaxsim.model.loop.ahead`)
    ahead: Any


class Advanced(NamedTuple):
    """The state a scheme gives at t_{k+1}."""

    q: Pose
    qh: Pose
    v: Any
    x: tuple  # the estimator form's states
    tau_hat: Any


def euler(c: Stage) -> Advanced:
    """Forward Euler: state + dt·rates at t_k."""
    p, s, r1, dt = c.p, c.s, c.r1, c.p.dt
    est = s.est
    x = tuple(a + dt * b for a, b in zip(est.x, r1.x))
    tau_hat = de.update_tau_hat(est.tau_hat, r1.tau_hat, c.seen.dw_f, c.released, p)
    qh = euler_step(s.qh, r1.qh, dt)
    q = euler_step(s.q, r1.q, dt)
    v = s.v + dt * r1.v
    if c.static.saturated:  # the compensator state is what is applied
        v = jnp.clip(v, -p.v_max, p.v_max)
    return Advanced(q, qh, v, x, tau_hat)


def heun(c: Stage) -> Advanced:
    """Heun's explicit trapezoidal rule: the Euler prediction, the right-hand side again at
    t_{k+1} on it, and the mean of the two rates."""
    static, p, s, r1, seen, dt = c.static, c.p, c.s, c.r1, c.seen, c.p.dt
    est = s.est
    q, qh, v, x, tau_hat = euler(c)
    # second stage at t_{k+1} on the Euler prediction
    r2, seen2 = c.ahead(q, qh, v, de.EstimatorState(tau_hat, seen.dw_f, c.released, x))
    half = 0.5 * dt
    qh = Pose(*(a + half * (b + d) for a, b, d in zip(s.qh, r1.qh, r2.qh)))
    q = Pose(*(a + half * (b + d) for a, b, d in zip(s.q, r1.q, r2.q)))
    v = s.v + half * (r1.v + r2.v)
    if static.saturated:
        v = jnp.clip(v, -p.v_max, p.v_max)
    x = tuple(a + half * (b + d) for a, b, d in zip(est.x, r1.x, r2.x))
    if r2.tau_hat is None:  # a window form: σ once a step (see `rhs`)
        r2, seen2 = r2._replace(tau_hat=r1.tau_hat), seen2._replace(dw_f=seen.dw_f)
    tau_hat = de.update_tau_hat_heun(est.tau_hat, r1.tau_hat, seen.dw_f,
                                     r2.tau_hat, seen2.dw_f, c.released, p)
    return Advanced(q, qh, v, x, tau_hat)
