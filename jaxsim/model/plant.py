"""The plant: unicycle kinematics (2), x' = v cos θ, y' = v sin θ, θ' = w."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .trig import sincos


class Pose(NamedTuple):
    """q = (x, y, θ); θ is unwrapped."""

    x: jnp.ndarray
    y: jnp.ndarray
    theta: jnp.ndarray


def unicycle(q: Pose, v, w) -> Pose:
    """dq/dt of the unicycle (2)."""
    sin, cos = sincos(q.theta)
    return Pose(v * cos, v * sin, w)


def euler(q: Pose, dq: Pose, dt) -> Pose:
    """One forward-Euler step q + dt·dq (the integrator of the whole loop)."""
    return Pose(q.x + dt * dq.x, q.y + dt * dq.y, q.theta + dt * dq.theta)
