"""Reference paths: the flat output (x_r, y_r) and its first two derivatives.

Everything the virtual robot (4) needs follows from the flat output by (3): v_r, θ_r, w_r.
All paths start at the origin at t = 0. Functions broadcast: ``t`` and the path parameters may
be scalars (one evaluation per step for a whole block) or [B] arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import registry

# the built-in values of the `trajectory` parameter (the registry may hold more)
TRAJECTORIES = registry.components("trajectory").names()

# The default path: a closed, periodic uniform cubic B-spline (a C² chain of cubic Bézier
# segments) through ten control points on a wobbly loop. Period 20 s, speed 0.48–0.88 m/s,
# |w_r| ≤ 1.22 rad/s, and |w_r'| > 0.01 rad/s² 99.7 % of the time (condition (9)), so the delay
# is identifiable almost everywhere. Being periodic, it can run for any duration.
BEZIER_SEGMENTS = 10
BEZIER_SEGMENT_TIME = 2.0  # s
BEZIER_PERIOD = BEZIER_SEGMENTS * BEZIER_SEGMENT_TIME
_phi = 2 * np.pi * np.arange(BEZIER_SEGMENTS) / BEZIER_SEGMENTS
_radius = np.array([2.2, 1.4, 2.0, 2.6, 1.5, 1.9, 2.4, 1.3, 2.1, 1.8])
_ctrl = np.stack([1.3 * _radius * np.cos(_phi), _radius * np.sin(_phi)], axis=1)
# shift so that the path starts at the origin: P(0) = (P0 + 4 P1 + P2) / 6
BEZIER_CONTROL_POINTS = _ctrl - (_ctrl[0] + 4 * _ctrl[1] + _ctrl[2]) / 6


class Flat(NamedTuple):
    """Flat output and derivatives: x_r, x_r', x_r'', y_r, y_r', y_r''."""

    x: jnp.ndarray
    dx: jnp.ndarray
    ddx: jnp.ndarray
    y: jnp.ndarray
    dy: jnp.ndarray
    ddy: jnp.ndarray


def reference(trajectory: str, p, t) -> Flat:
    """The flat output of the reference path ``trajectory`` (a name of the trajectory
    registry) at time ``t`` (p: :class:`~jaxsim.model.params.Params`)."""
    return registry.components("trajectory")[trajectory](p, t)


def eight(p, t) -> Flat:
    """The registered trajectory ``eight``."""
    return _eight(p.eight_A, p.eight_omega, t)


def circle(p, t) -> Flat:
    """The registered trajectory ``circle``."""
    return _circle(p.circle_R, p.circle_omega, t)


def bezier(p, t) -> Flat:
    """The registered trajectory ``bezier`` (the default)."""
    return _bspline(t)


def _eight(A, w, t) -> Flat:
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    s2, c2 = jnp.sin(2 * w * t), jnp.cos(2 * w * t)
    return Flat(A * s, A * w * c, -A * w**2 * s,
                A / 2 * s2, A * w * c2, -2 * A * w**2 * s2)


def _circle(R, w, t) -> Flat:
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    return Flat(R * s, R * w * c, -R * w**2 * s,
                R * (1 - c), R * w * s, R * w**2 * c)


def _bspline(t) -> Flat:
    dtype = jnp.result_type(t)
    P = jnp.asarray(BEZIER_CONTROL_POINTS, dtype=dtype)
    s = t / BEZIER_SEGMENT_TIME
    fl = jnp.floor(s)
    u = s - fl
    i = fl.astype(jnp.int32) % BEZIER_SEGMENTS
    pts = [P[(i + j) % BEZIER_SEGMENTS] for j in range(4)]  # each [..., 2]
    um = 1 - u
    b = ((um**3) / 6, (3 * u**3 - 6 * u**2 + 4) / 6, (-3 * u**3 + 3 * u**2 + 3 * u + 1) / 6,
         u**3 / 6)
    db = (-(um**2) / 2, (3 * u**2 - 4 * u) / 2, (-3 * u**2 + 2 * u + 1) / 2, u**2 / 2)
    ddb = (um, 3 * u - 2, 1 - 3 * u, u)
    T = BEZIER_SEGMENT_TIME

    def comb(w, axis, scale):
        return sum(wj * pj[..., axis] for wj, pj in zip(w, pts)) * scale

    return Flat(comb(b, 0, 1.0), comb(db, 0, 1 / T), comb(ddb, 0, 1 / T**2),
                comb(b, 1, 1.0), comb(db, 1, 1 / T), comb(ddb, 1, 1 / T**2))


def speed(f: Flat):
    """v_r = sqrt(x_r'² + y_r'²)   (3)"""
    return jnp.sqrt(f.dx**2 + f.dy**2)


def heading(f: Flat):
    """θ_r = atan2(y_r', x_r'), wrapped; unwrap samples with numpy.unwrap   (3)"""
    return jnp.arctan2(f.dy, f.dx)


def yaw_rate(f: Flat):
    """w_r = (y_r'' x_r' − x_r'' y_r') / v_r²   (3)"""
    return (f.ddy * f.dx - f.ddx * f.dy) / (f.dx**2 + f.dy**2)
