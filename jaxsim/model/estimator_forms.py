"""The delay estimator's forms (the ``w_source`` parameter), one object each: the entries of
the ``estimator`` registry (:mod:`.registry`).

A form says what it adds to the closed loop: its own integrated states (their values at
t = 0), its own delay lines (the window forms), what it writes into them each step, and, at
each evaluation of the right-hand side, σ and its slope ∂σ/∂τ̂ (or w_m(t − τ), from which
:func:`jaxsim.model.loop.rhs` makes σ of (8)) and the rates of its states. The law that
drives τ̂ from σ is the same for every form (:mod:`.delay_estimator`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from . import delay_estimator as de
from . import delay_line, registry


class FormInputs(NamedTuple):
    """What a form sees at one evaluation of the right-hand side."""

    static: Any  # Static
    p: Any  # Params
    h: Any  # loop.History: the delay lines as this evaluation sees them
    est: de.EstimatorState
    z: Any  # Pose: the measurement z(t)
    w: Any  # the controller's w(t)
    tau_split: Any  # the measurement's delay (whole steps, fraction)
    w_m_hold: Any  # (new_frame, held w_m) where w_m is seen at frames only, else None
    age: Any  # steps since the held frame was captured (None: compared live)
    hat_whole: Any  # τ̂'s whole part in steps (plus the frame's age)
    hat_frac: Any  # its fraction
    dw: Any  # w'(t − τ̂) from the w line (the rate forms' slope)


class FormOutputs(NamedTuple):
    w_m: Any  # w_m(t − τ) of (8), or None (σ given instead)
    sigma: Any  # σ, or None (from w_m; or, both None, not evaluated at this stage)
    dw: Any  # ∂σ/∂τ̂
    dx: tuple  # rates of the form's integrated states


class Form:
    """A form with no states and no lines of its own (override what a form adds)."""

    holds_w_m = False  # w_m(t − τ) is carried over held frames (State.w_m_held)
    reads_w_at_tau = False  # reads w(t − τ) (History.w_at_tau, State.w_tau)

    def init_states(self, z_theta0, full) -> tuple:
        """The integrated states at t = 0 (``full`` broadcasts to the block)."""
        return ()

    def init_lines(self, slots: int, wide: int, full, z_theta0) -> tuple:
        """(z_win, theta_int, washed) of :class:`jaxsim.model.loop.Lines` at t = 0."""
        return None, None, None

    def write_lines(self, lines, k, z, est, frame_age, dtype):
        """The lines after this step's writes, before the right-hand side reads them."""
        return lines

    def evaluate(self, c: FormInputs) -> FormOutputs:
        raise NotImplementedError


class Oracle(Form):
    """σ = w(t − τ) − w(t − τ̂) with the true delayed w (the paper's proof)."""

    holds_w_m = True
    reads_w_at_tau = True

    def evaluate(self, c: FormInputs) -> FormOutputs:
        tau_whole, tau_frac = c.tau_split
        a, b = c.h.w_at_tau(tau_whole, c.w)
        w_m = a + tau_frac * (b - a)  # the true w(t − τ)
        if c.w_m_hold is not None:  # seen at frames only
            w_m = jnp.where(c.w_m_hold[0], w_m, c.w_m_hold[1])
        return FormOutputs(w_m, None, c.dw, ())


class Differentiator(Form):
    """Remark 3: w_m from a super-twisting differentiator of the noisy delayed heading."""

    def init_states(self, z_theta0, full) -> tuple:
        return full(z_theta0), full(0)

    def evaluate(self, c: FormInputs) -> FormOutputs:
        d0, d1 = c.est.x
        dx = de.super_twisting_rates(d0, d1, c.z.theta, c.p.diff_lipschitz)
        # a one-stage scheme (forward Euler) uses the estimate that already includes z_θ(t_k):
        # d1 + dt·d1'
        scheme = registry.components("integrator").entry(c.static.integrator)
        w_m = d1 + c.p.dt * dx[1] if scheme.meta.get("stages", 1) == 1 else d1
        return FormOutputs(w_m, None, c.dw, dx)


class Increments(Form):
    """σ_W: the measured heading change over a window against the commanded one at τ̂."""

    def init_states(self, z_theta0, full) -> tuple:
        return (full(0),)

    def init_lines(self, slots, wide, full, z_theta0):
        # before t = 0 the measured heading is the first one, and Θ = 0
        return (delay_line.filled(wide, jnp.stack([full(z_theta0), full(0)])),
                delay_line.filled(wide, full(0)), None)

    def write_lines(self, lines, k, z, est, frame_age, dtype):
        return lines._replace(
            z_win=delay_line.write(lines.z_win, k, jnp.stack([z.theta,
                                                              frame_age.astype(dtype)])),
            theta_int=delay_line.write(lines.theta_int, k, est.x[0]))

    def evaluate(self, c: FormInputs) -> FormOutputs:
        dx = (c.w,)  # Θ' = w
        if c.h.ahead:  # σ once a step, at t_k
            return FormOutputs(None, None, c.dw, dx)
        sigma, dw = _increments(c.p, c.z, c.age, c.hat_whole, c.hat_frac, c.h)
        return FormOutputs(None, sigma, dw, dx)


def _increments(p, z, age, hat_whole, hat_frac, h):
    """σ_W and ∂σ_W/∂τ̂ of the increments form at t_k (:func:`.delay_estimator.increments_sigma`).

    The lines hold samples up to k. ``hat_whole`` includes the held frame's age (``age``,
    None: 0); the window's older end is read at that frame's own age, stored beside it. The
    slope is the exact derivative of the interpolated reads: (Θ_a − Θ_b)/dt at each end."""
    dt, k = p.dt, h.k
    n_w = jnp.rint(p.increment_window / dt).astype(jnp.int32)
    z_old = delay_line.read_at(h.lines.z_win, k - n_w)  # [2, B]: z_θ(t − W), its age
    whole_old = hat_whole + n_w + z_old[1].astype(jnp.int32)
    if age is not None:
        whole_old = whole_old - age
    ends = []
    for whole in (hat_whole, whole_old):
        a, b = (delay_line.read_at(h.lines.theta_int, k - whole - j) for j in (0, 1))
        ends.append((a + hat_frac * (b - a), (a - b) / dt))
    (th_now, dth_now), (th_old, dth_old) = ends
    return de.increments_sigma(z.theta, z_old[0], th_now, th_old), dth_now - dth_old


class Washout(Form):
    """z_θ and Θ = ∫w through the same high-pass; σ compares the two."""

    def init_states(self, z_theta0, full) -> tuple:
        return full(z_theta0), full(0)

    def init_lines(self, slots, wide, full, z_theta0):
        return None, None, delay_line.filled(slots, full(0))

    def write_lines(self, lines, k, z, est, frame_age, dtype):
        return lines._replace(washed=delay_line.write(lines.washed, k, est.x[1]))

    def evaluate(self, c: FormInputs) -> FormOutputs:
        h, est, p = c.h, c.est, c.p
        dx = de.washout_rates(c.z.theta, *est.x, c.w, 1 / p.washout_time)
        if h.ahead:
            return FormOutputs(None, None, c.dw, dx)
        ya, yb = (delay_line.read_at(h.lines.washed, h.k - c.hat_whole - j) for j in (0, 1))
        sigma = (c.z.theta - est.x[0]) - (ya + c.hat_frac * (yb - ya))
        dw = (ya - yb) / p.dt  # ∂σ/∂τ̂
        return FormOutputs(None, sigma, dw, dx)


ORACLE, DIFFERENTIATOR, INCREMENTS, WASHOUT = Oracle(), Differentiator(), Increments(), Washout()
