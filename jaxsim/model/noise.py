"""Measurement noise n(t) of (7): clipped normal, from a counter-based hash.

Each sample is a pure function of (trial key, step, channel), where the trial key is a hash of
(study seed, global trial index). So a trial's noise is the same whatever block, chunk or
device it runs in, and no generator state is carried through the scan. The hash is
Chris Wellons' ``lowbias32`` applied twice; the uniform is turned into a normal by the inverse
CDF (``erf_inv``). ``tests/test_noise.py`` checks mean, variance, clipping, and independence
across trials, steps and channels.

jax.random's threefry per step would cost about half of the whole closed-loop step
(measured); this generator costs a few integer operations per sample.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

CHANNELS = 3  # x, y, θ
_GOLDEN = np.uint32(0x9E3779B9)
JITTER_SALT = np.uint32(0x6A09E667)  # an independent stream for the per-frame delay jitter


def lowbias32(x):
    """A 32-bit integer finaliser with low bias (Wellons, "hash-prospector")."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def trial_key(seed, trial_index):
    """The key of one trial, from the study seed and its global index alone (uint32)."""
    s = lowbias32(jnp.asarray(seed, jnp.uint32) ^ _GOLDEN)
    return lowbias32(s ^ lowbias32(jnp.asarray(trial_index, jnp.uint32)))


def uniform(key, step, channel, dtype):
    """U(0, 1), open interval, for (key, step, channel); key may be [B], step scalar.

    23 bits, so that the largest value 1 − 2⁻²⁴ is exact in float32 (with 24 bits it would
    round up to 1.0, and erf_inv(1) = inf); the same draws in float32 and float64.
    """
    counter = jnp.asarray(step, jnp.uint32) * jnp.uint32(CHANNELS) + jnp.uint32(channel)
    c1 = lowbias32(counter)  # shared by the block
    c2 = lowbias32(counter ^ _GOLDEN)
    h = lowbias32(lowbias32(key ^ c1) ^ c2)
    return ((h >> 9).astype(dtype) + dtype(0.5)) * dtype(2.0**-23)


def clipped_normal(key, step, channel, std, bound, dtype):
    """n ~ N(0, std²) clipped to [−bound, bound]."""
    u = uniform(key, step, channel, dtype)
    z = dtype(np.sqrt(2.0)) * lax.erf_inv(dtype(2.0) * u - dtype(1.0))
    return jnp.clip(std * z, -bound, bound)
