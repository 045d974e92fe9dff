"""The benchmark (:mod:`throughput`, ``jaxsim bench``) and its hand-written NumPy and Numba
baselines (:mod:`baselines`). Nothing in the runtime package imports from here."""
