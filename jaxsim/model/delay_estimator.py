"""The sliding-mode delay estimator (8), (10), and the differentiator of Remark 3.

    σ(t)  = w_m(t − τ) − w(t − τ̂(t))
    τ̂'(t) = −G · w'(t − τ̂(t)) · sign(σ(t))

Check of the sign: with σ = w(t − τ) − w(t − τ̂), σ' ≈ w'(t − τ̂)·τ̂' + (terms bounded by ρ2),
so σσ' ≤ (2ρ2 − Gρ1²)|σ| < 0 for G > 2ρ2/ρ1² (Lemma 1).

τ̂ is held while t < hold_until (σ compares against the pre-start history and carries no
information) and while |w'(t − τ̂)| < dw_hold (Remark 4), and is kept in [0, τ_max].

Discretising sign(σ). The paper's law, stepped literally (``sign_step = "explicit"``), moves τ̂
by dt·G·|w'| every step whatever σ is. With measurement noise |w'| is noise-dominated (tens of
rad/s², against about 0.5 rad/s² of the path's own w'), so each step is 0.3–0.5 ms at
G = 0.01, dt = 1 ms: a large fraction of the step on which w is stored. τ̂ then chatters across
the interpolation cells of the w history, and whether the chatter stays near τ depends on where
τ sits between two samples (docs/estimator.md: with τ on the grid it does, a fraction of a
step off it τ̂ is lost). The implicit step of Acary & Brogliato (Syst. Control Lett. 59, 2010;
"Implicit Euler numerical scheme and chattering-free implementation of sliding mode
systems") takes the sign at the *end* of the step, τ̂⁺ = τ̂ − dt·G·w'·Sgn(σ⁺), with the
set-valued Sgn and σ⁺ = σ + w'·(τ̂⁺ − τ̂) to first order (∂σ/∂τ̂ = w'(t − τ̂)). Its unique
solution is the projection :func:`implicit_sliding_mode_rate`: the same step as the explicit
law while |σ| > dt·G·w'², and otherwise the step that lands on σ⁺ = 0. It never steps over
the sliding surface, so it does not chatter, and it is the explicit law wherever that one is
not overshooting.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

# Levant's recommended constants of the first-order robust exact differentiator.
LAMBDA0 = 1.1
LAMBDA1 = 1.5


class EstimatorState(NamedTuple):
    tau_hat: jnp.ndarray  # τ̂
    dw_f: jnp.ndarray  # w'(t − τ̂), low-passed when dw_filter > 0
    d0: jnp.ndarray  # differentiator: estimate of z_θ
    d1: jnp.ndarray  # differentiator: estimate of z_θ' = w(t − τ)


def sliding_mode_rate(w_m_delayed, w_at_tau_hat, dw_at_tau_hat, G):
    """τ̂' of (10)."""
    sigma = w_m_delayed - w_at_tau_hat
    return -G * dw_at_tau_hat * jnp.sign(sigma)


def implicit_sliding_mode_rate(w_m_delayed, w_at_tau_hat, dw_at_tau_hat, G, dt):
    """τ̂' of (10), discretised implicitly (Acary & Brogliato): −G·w'·sat(σ / (dt·G·w'²)).

    sat is the projection onto [−1, 1]; where w' = 0 the rate is 0, as the explicit law's."""
    sigma = w_m_delayed - w_at_tau_hat
    reach = dt * G * dw_at_tau_hat * dw_at_tau_hat  # |σ| that one full step can cancel
    safe = jnp.where(reach > 0, reach, 1)
    return jnp.where(reach > 0, -G * dw_at_tau_hat * jnp.clip(sigma / safe, -1, 1), 0)


def super_twisting(d0, d1, f, lipschitz, dt):
    """One Euler step of Levant's first-order robust exact differentiator of the signal f:

        d0' = −λ1 L^½ |d0 − f|^½ sign(d0 − f) + d1,     d1' = −λ0 L sign(d0 − f)

    d1 converges in finite time to f' when |f''| ≤ L (without noise). Returns (d0, d1).
    """
    dd0, dd1 = super_twisting_rates(d0, d1, f, lipschitz)
    return d0 + dt * dd0, d1 + dt * dd1


def super_twisting_rates(d0, d1, f, lipschitz):
    """(d0', d1') of the differentiator (the right-hand side :func:`super_twisting` steps)."""
    e = d0 - f
    s = jnp.sign(e)
    return -LAMBDA1 * jnp.sqrt(lipschitz * jnp.abs(e)) * s + d1, -LAMBDA0 * lipschitz * s


def update_tau_hat(tau_hat, rate, dw, t, p):
    """τ̂ + dt·τ̂', held per Remark 4 and before hold_until, projected onto [0, tau_max]."""
    held = (t < p.hold_until) | (jnp.abs(dw) < p.dw_hold) | (p.tau_known != 0)
    moved = jnp.clip(tau_hat + p.dt * rate, 0, p.tau_max)
    return jnp.where(held, tau_hat, moved)


def update_tau_hat_heun(tau_hat, rate1, dw1, t1, rate2, dw2, t2, p):
    """τ̂ + dt·(τ̂'_1 + τ̂'_2)/2, the trapezoidal counterpart of :func:`update_tau_hat`: each
    stage's rate counts as 0 where that stage is held; τ̂ is kept where both are."""
    held1 = (t1 < p.hold_until) | (jnp.abs(dw1) < p.dw_hold) | (p.tau_known != 0)
    held2 = (t2 < p.hold_until) | (jnp.abs(dw2) < p.dw_hold) | (p.tau_known != 0)
    rate = jnp.where(held1, 0, rate1) + jnp.where(held2, 0, rate2)
    moved = jnp.clip(tau_hat + (0.5 * p.dt) * rate, 0, p.tau_max)
    return jnp.where(held1 & held2, tau_hat, moved)
