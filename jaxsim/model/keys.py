"""The counter hash behind every random draw, and a trial's key: plain integer arithmetic
modulo 2³² on uint32 arrays of NumPy or of JAX alike (the same bits), importable without JAX
(a sweep's parent makes its blocks' keys before, and apart from, any JAX work).

The hash is Chris Wellons' ``lowbias32``; a trial's key hashes (study seed, global trial
index), so it does not depend on the block, chunk or device the trial runs in
(:mod:`jaxsim.model.noise` draws the noise from it).
"""

from __future__ import annotations

import numpy as np

GOLDEN = np.uint32(0x9E3779B9)


def lowbias32(x):
    """A 32-bit integer finaliser with low bias (Wellons, "hash-prospector"); uint32 arrays
    of JAX or of NumPy (the same bits: arithmetic modulo 2³²)."""
    x = x ^ (x >> 16)
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> 16)


def trial_key(seed, trial_index) -> np.ndarray:
    """The key of one trial, from the study seed and its global index alone (uint32). In
    NumPy: a block's keys are made before, and apart from, any JAX computation (a sweep's
    parent then compiles nothing before its workers have their first blocks)."""
    with np.errstate(over="ignore"):
        s = lowbias32(np.asarray(seed, np.uint64).astype(np.uint32) ^ GOLDEN)
        return lowbias32(s ^ lowbias32(np.asarray(trial_index).astype(np.uint32)))
