"""A controller of one's own: the paper's flatness controller with its commanded
accelerations saturated smoothly, u ↦ a·tanh(u / a), a = ``accel_max`` (a parameter this
module declares: it appears in ``jaxsim params``, is checked, and can be swept)."""

import jax.numpy as jnp

import jaxsim


@jaxsim.register("controller", "saturated_flatness", params={
    "accel_max": jaxsim.Spec(5.0, "m/s²", "saturated_flatness: the commanded accelerations "
                             "u1, u2 of (19) pass through a·tanh(u/a), a = accel_max",
                             lo=0.0, lo_open=True, hi=1e6)})
def saturated_flatness(ref, qh, v, cos_th, sin_th, p):
    """(v', w) of (19) with u1, u2 saturated at ±accel_max."""
    a = p.extra["accel_max"]
    u1 = ref.ddx + p.k1 * (ref.x - qh.x) + p.k2 * (ref.dx - v * cos_th)
    u2 = ref.ddy + p.k1 * (ref.y - qh.y) + p.k2 * (ref.dy - v * sin_th)
    u1, u2 = a * jnp.tanh(u1 / a), a * jnp.tanh(u2 / a)
    dv = u1 * cos_th + u2 * sin_th
    v_guarded = jnp.where(jnp.abs(v) < p.v_min, jnp.where(v < 0, -p.v_min, p.v_min), v)
    return dv, (u2 * cos_th - u1 * sin_th) / v_guarded
