"""Flatness-based dynamic feedback linearisation (18), (19).

v is a compensator state. With the estimated flat-output velocities x̂' = v cos θ̂,
ŷ' = v sin θ̂:

    u1 = x_r'' + k1 (x_r − x̂) + k2 (x_r' − x̂')
    u2 = y_r'' + k1 (y_r − ŷ) + k2 (y_r' − ŷ')
    v' = u1 cos θ̂ + u2 sin θ̂
    w  = (u2 cos θ̂ − u1 sin θ̂) / v

so that each tracking error obeys e'' + k2 e' + k1 e = 0. v = 0 is a structural singularity:
only the division is guarded (|v| ≥ v_min, sign kept); the plant receives the unguarded v.
"""

from __future__ import annotations

import jax.numpy as jnp

from .paths import Flat


def flatness_controller(ref: Flat, x_hat, y_hat, v, cos_th, sin_th, k1, k2, v_min):
    """Returns (v', w) of (19) from the estimated pose (cos_th, sin_th: of θ̂)."""
    u1 = ref.ddx + k1 * (ref.x - x_hat) + k2 * (ref.dx - v * cos_th)
    u2 = ref.ddy + k1 * (ref.y - y_hat) + k2 * (ref.dy - v * sin_th)
    dv = u1 * cos_th + u2 * sin_th
    v_guarded = jnp.where(jnp.abs(v) < v_min, jnp.where(v < 0, -v_min, v_min), v)
    w = (u2 * cos_th - u1 * sin_th) / v_guarded
    return dv, w


def component(ref: Flat, qh, v, cos_th, sin_th, p):
    """The registered controller ``flatness`` (:mod:`.registry`): (v', w) of (19) with the
    gains k1, k2 and the guard v_min of ``p``."""
    return flatness_controller(ref, qh.x, qh.y, v, cos_th, sin_th, p.k1, p.k2, p.v_min)
