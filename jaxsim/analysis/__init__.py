"""Analysis: what the simulations are checked against and how results are shown.

:mod:`theory` (Lambert W, the exact discrete stability boundaries, Lemma 1), :mod:`summary`
(text), :mod:`plots` (maps of sweep files), :mod:`paper` (the paper's figures).
"""
