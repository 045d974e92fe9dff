"""The sliding-mode delay estimator (8), (10), its forms (``w_source``) and its release rule.

    σ(t)  = w_m(t − τ) − w(t − τ̂(t))
    τ̂'(t) = −G · w'(t − τ̂(t)) · sign(σ(t))

Check of the sign: with σ = w(t − τ) − w(t − τ̂), σ' ≈ w'(t − τ̂)·τ̂' + (terms bounded by ρ2),
so σσ' ≤ (2ρ2 − Gρ1²)|σ| < 0 for G > 2ρ2/ρ1² (Lemma 1).

Forms (the ``estimator`` registry, :mod:`.estimator_forms`): ``oracle`` reads the true
w(t − τ); ``differentiator`` takes w_m from Remark 3's super-twisting differentiator of the
noisy z_θ; the window forms compare heading changes and differentiate nothing:
``increments`` (:func:`increments_sigma`) and ``washout`` (:func:`washout_rates`). Every form
drives the same law, τ̂' = −G·slope·sign(σ) with slope = ∂σ/∂τ̂ (w'(t − τ̂) for the oracle).
docs/model.md has the equations.

τ̂ is held until :func:`released` (after hold_until, once the start transient is over) and
while |slope| < dw_hold (Remark 4), and is kept in [0, τ_max].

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

from . import registry as _registry

# Levant's recommended constants of the first-order robust exact differentiator.
LAMBDA0 = 1.1
LAMBDA1 = 1.5


class EstimatorState(NamedTuple):
    tau_hat: jnp.ndarray  # τ̂
    dw_f: jnp.ndarray  # ∂σ/∂τ̂ (w'(t − τ̂) for the oracle), low-passed when dw_filter > 0
    released: jnp.ndarray  # bool: τ̂ may move (the release rule has fired; it stays so)
    x: tuple  # the form's own integrated states (its registry entry's `states`), [B] each


def form_init(w_source: str, z_theta0, full) -> tuple:
    """The form's integrated states at t = 0 (``full`` broadcasts to the block)."""
    return _registry.components("estimator")[w_source].init_states(z_theta0, full)


def increments_sigma(z_now, z_old, theta_hat, theta_hat_old):
    """σ_W of the increments form: the measured heading change over the window W against
    the commanded one read at τ̂,

        σ_W(t) = [z_θ(t) − z_θ(t − W)] − [Θ(t − τ̂) − Θ(t − W − τ̂)],   Θ = ∫₀ᵗ w.

    z_θ(t) − θ(0) = Θ(t − τ) + n(t), so σ_W = 0 up to the noise n(t) − n(t − W) at τ̂ = τ, and
    σ_W ≈ s·(τ̂ − τ) near it with s = ∂σ_W/∂τ̂ = w(t − τ̂) − w(t − W − τ̂)."""
    return (z_now - z_old) - (theta_hat - theta_hat_old)


def washout_rates(z_theta, z_low, theta_washed, w, a):
    """(z_low', theta_washed') of the washout form: the same first-order high-pass
    s/(s + a) on both sides of σ. z_θ − z_low is z_θ washed out (its unknown offset θ(0)
    decays at rate a); theta_washed is Θ = ∫ w washed out, i.e. y' = w − a·y."""
    return a * (z_theta - z_low), w - a * theta_washed


def sliding_mode_rate(sigma, slope, G):
    """τ̂' = −G·slope·sign(σ): (10) with σ = w_m(t − τ) − w(t − τ̂) and slope = ∂σ/∂τ̂ =
    w'(t − τ̂); the window forms use their own σ and slope in the same law."""
    return -G * slope * jnp.sign(sigma)


def implicit_sliding_mode_rate(sigma, slope, G, dt):
    """τ̂' of :func:`sliding_mode_rate`, discretised implicitly (Acary & Brogliato):
    −G·slope·sat(σ / (dt·G·slope²)).

    sat is the projection onto [−1, 1]; where the slope is 0 the rate is 0, as the explicit
    law's."""
    reach = dt * G * slope * slope  # |σ| that one full step can cancel
    safe = jnp.where(reach > 0, reach, 1)
    return jnp.where(reach > 0, -G * slope * jnp.clip(sigma / safe, -1, 1), 0)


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


def transient_error(ref, qh, v, cos_h, sin_h, k1):
    """The controller's own tracking error ε = √(‖e‖² + ‖e'‖²/k1), e = (x_r − x̂, y_r − ŷ),
    e' = (x_r' − v cos θ̂, y_r' − v sin θ̂): the state of its error dynamics
    e'' + k2 e' + k1 e = 0 in metres. It is large while the start transient lasts and needs
    nothing the robot does not have."""
    ex, ey = ref.x - qh.x, ref.y - qh.y
    edx, edy = ref.dx - v * cos_h, ref.dy - v * sin_h
    return jnp.sqrt(ex * ex + ey * ey + (edx * edx + edy * edy) / k1)


def released(est_released, t, pos_error_hat, p):
    """The release rule: τ̂ starts moving at the first t ≥ hold_until (default τ_max, the
    known bound on when the first delayed sample arrives) at which the controller's own
    position error ‖(x_r − x̂, y_r − ŷ)‖ is within release_band, i.e. once the start
    transient is over (its w swings drive any σ far from what τ explains); then it stays
    released. release_band = inf releases at hold_until alone."""
    return est_released | ((t >= p.hold_until) & (pos_error_hat <= p.release_band))


def update_tau_hat(tau_hat, rate, slope, released_now, p):
    """τ̂ + dt·τ̂', held until released, per Remark 4 (|slope| < dw_hold) and when τ is
    known, projected onto [0, tau_max]."""
    held = ~released_now | (jnp.abs(slope) < p.dw_hold) | (p.tau_known != 0)
    moved = jnp.clip(tau_hat + p.dt * rate, 0, p.tau_max)
    return jnp.where(held, tau_hat, moved)


def update_tau_hat_heun(tau_hat, rate1, slope1, rate2, slope2, released_now, p):
    """τ̂ + dt·(τ̂'_1 + τ̂'_2)/2, the trapezoidal counterpart of :func:`update_tau_hat`: each
    stage's rate counts as 0 where that stage is held; τ̂ is kept where both are."""
    off = ~released_now | (p.tau_known != 0)
    held1 = off | (jnp.abs(slope1) < p.dw_hold)
    held2 = off | (jnp.abs(slope2) < p.dw_hold)
    rate = jnp.where(held1, 0, rate1) + jnp.where(held2, 0, rate2)
    moved = jnp.clip(tau_hat + (0.5 * p.dt) * rate, 0, p.tau_max)
    return jnp.where(held1 & held2, tau_hat, moved)
