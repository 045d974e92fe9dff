"""The model: the paper's closed loop as pure JAX functions of arrays and pytrees.

One module per concept:

- the parameters: :mod:`params` (the namespace: names, units, defaults, ranges, the traced
  :class:`~.params.Params` and the compile-time :class:`~.params.Static`), :mod:`lanes`
  (a block's width);
- the component tables: :mod:`registry` (controllers, estimator forms, trajectories, noise,
  integrators, metrics: name → component, from which the parameters' choices come);
- the loop's parts: :mod:`paths` (reference paths, (3)–(4)), :mod:`plant` (unicycle, (2)),
  :mod:`delay_line` (ring buffers with a fractional read), :mod:`noise` (measurement noise,
  (7)) and :mod:`bounded_noise` (a search's adversarial noise), :mod:`keys` (the noise's
  counter-based hash), :mod:`delay_estimator` ((8), (10): the sliding-mode law and its
  release rule) and :mod:`estimator_forms` (its forms, ``w_source``), :mod:`observer`
  ((16)), :mod:`controller` ((18), (19)), :mod:`trig` (sin and cos);
- the loop: :mod:`loop` (the right-hand side and the closed-loop step) and
  :mod:`integrators` (Euler and Heun over it);
- what a run gives: :mod:`metrics` (the per-trial outcome, accumulated in the scan) with
  :mod:`outcomes` (its fields as plain data), :mod:`maps` (per-cell statistics),
  :mod:`confidence` (their intervals), :mod:`excitation` (cells that cannot excite the
  observer).

Nothing here does I/O or imports from the rest of jaxsim but :mod:`jaxsim.errors` and
:mod:`jaxsim.version`.
"""
