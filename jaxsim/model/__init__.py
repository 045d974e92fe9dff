"""The model: the paper's closed loop as pure JAX functions of arrays and pytrees.

One module per concept: :mod:`params` (the parameter namespace), :mod:`paths` (reference
paths, (3)–(4)), :mod:`plant` (unicycle, (2)), :mod:`delay_line` (ring buffers with a
fractional read), :mod:`noise` (measurement noise, (7)), :mod:`delay_estimator` ((8), (10)),
:mod:`observer` ((16)), :mod:`controller` ((18), (19)), :mod:`trig` (sin and cos),
:mod:`loop` (the closed-loop step), :mod:`metrics` (per-trial outcome) and :mod:`maps`
(per-cell statistics). Nothing here does I/O or imports from the rest of jaxsim but
:mod:`jaxsim.errors`.
"""
