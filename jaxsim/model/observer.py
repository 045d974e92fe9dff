"""The non-linear predictor observer (16), rebuilding the current pose from late measurements.

    x̂' = v cos θ̂ + L1 (z_x(t) − x̂(t − τ̂))
    ŷ' = v sin θ̂ + L2 (z_y(t) − ŷ(t − τ̂))
    θ̂' = w       + L3 (z_θ(t) − θ̂(t − τ̂))

x̂(t − τ̂) is read from the observer's own delay line. With τ̂ = τ and no noise the heading
error obeys θ̃' = −L3 θ̃(t − τ): stable iff L3 τ < π/2 (Lemma 2, :mod:`jaxsim.analysis.theory`).
"""

from __future__ import annotations

from .plant import Pose


def predictor_observer(v, w, cos_th, sin_th, z: Pose, qh_delayed: Pose, L1, L2, L3) -> Pose:
    """dq̂/dt of (16); cos_th, sin_th are cos θ̂, sin θ̂ (shared with the controller)."""
    return Pose(
        v * cos_th + L1 * (z.x - qh_delayed.x),
        v * sin_th + L2 * (z.y - qh_delayed.y),
        w + L3 * (z.theta - qh_delayed.theta),
    )
