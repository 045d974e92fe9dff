"""A component built on a registered one: ``flatness_copy`` calls the built-in ``flatness``
controller as it is, so a sweep with ``controller = "flatness_copy"`` gives the same maps,
bit for bit, as ``controller = "flatness"`` (tests/test_components.py)."""

import jaxsim

base = jaxsim.components("controller")["flatness"]


@jaxsim.register("controller", "flatness_copy")
def flatness_copy(ref, qh, v, cos_th, sin_th, p):
    """The built-in flatness controller, called through the registry."""
    return base(ref, qh, v, cos_th, sin_th, p)
