"""Copies of the built-in components of every kind a parameter picks besides the controller
(``flatness_copy``): an estimator form, a trajectory, a noise model and an integrator, each
registered from outside the package. Each calls the built-in (the form is the built-in
object, under its registry entry's own description), so a sweep that names the copies gives
the built-ins' maps, bit for bit (tests/test_components.py)."""

import jaxsim

_increments = jaxsim.components("estimator").entry("increments")
# a form is an object; its entry says what the rest of jaxsim reads of it without calling it
jaxsim.register("estimator", "increments_copy", **_increments.meta)(_increments.load())

_bezier = jaxsim.components("trajectory")["bezier"]
_noise = jaxsim.components("noise")["clipped_normal"]
_heun = jaxsim.components("integrator").entry("heun")


@jaxsim.register("trajectory", "bezier_copy")
def bezier_copy(p, t):
    """The built-in closed B-spline loop, called through the registry."""
    return _bezier(p, t)


@jaxsim.register("noise", "clipped_normal_copy")
def clipped_normal_copy(key, i, channel, std, bound, dtype):
    """The built-in clipped normal noise, called through the registry."""
    return _noise(key, i, channel, std, bound, dtype)


@jaxsim.register("integrator", "heun_copy", **_heun.meta)
def heun_copy(stage):
    """The built-in Heun scheme, called through the registry."""
    return _heun.load()(stage)
