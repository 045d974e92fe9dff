"""Measurement noise n(t) of (7): clipped normal, from a counter-based hash.

What the noise is. The paper gives a variance σ² = 0.001 and a bound 0.02, not a bandwidth.
jaxsim defines n(t) as a piecewise-constant process: one independent sample per noise period
1/noise_rate, held in between (:func:`sample_index`). Its spectrum, and with it everything the
noise does to the loop, then no longer depends on the integration step dt. The default rate,
1 kHz, is what the noise was when it was drawn anew every step at the default dt = 1 ms;
``noise_rate = 0`` keeps that older model (a new sample every step, whatever dt is: its power
per unit bandwidth scales with dt, so results move when dt does).

The paper's values clip a normal of σ = 0.0316 at 0.02 = 0.632σ: 52.7 % of the samples sit on
the bound, and the effective variance is 2.7e-4 (standard deviation 0.0164), 27 % of σ²
(:func:`clipped_normal_variance`). "The paper's noise" in jaxsim's docs means exactly this.

Each sample is a pure function of (trial key, step, channel), where the trial key is a hash of
(study seed, global trial index). So a trial's noise is the same whatever block, chunk or
device it runs in, and no generator state is carried through the scan. The hash is
Chris Wellons' ``lowbias32`` applied twice (:mod:`.keys`); the uniform is turned into a
normal by the inverse CDF (``erf_inv``). ``tests/test_noise.py`` checks mean, variance,
clipping, and independence across trials, steps and channels.

jax.random's threefry per step would cost about half of the whole closed-loop step
(measured); this generator costs a few integer operations per sample.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

from .keys import GOLDEN, lowbias32

CHANNELS = 3  # x, y, θ
JITTER_SALT = np.uint32(0x6A09E667)  # an independent stream for the per-frame delay jitter


def uniform(key, step, channel, dtype):
    """U(0, 1), open interval, for (key, step, channel); key may be [B], step scalar.

    23 bits, so that the largest value 1 − 2⁻²⁴ is exact in float32 (with 24 bits it would
    round up to 1.0, and erf_inv(1) = inf); the same draws in float32 and float64.
    """
    counter = jnp.asarray(step, jnp.uint32) * jnp.uint32(CHANNELS) + jnp.uint32(channel)
    c1 = lowbias32(counter)  # shared by the block
    c2 = lowbias32(counter ^ GOLDEN)
    h = lowbias32(lowbias32(key ^ c1) ^ c2)
    return ((h >> 9).astype(dtype) + dtype(0.5)) * dtype(2.0**-23)


def sample_index(k, dt, rate):
    """The noise sample seen at step k: ``k`` itself (rate = 0), else the noise period that
    holds the middle of the step, floor((k + ½)·dt·rate). Taking the middle keeps the index
    exact when a period is a whole number of steps (dt·rate = 1 gives k at every k, in float32
    as in float64), where k·dt·rate could round down onto the previous period."""
    held = jnp.floor((k + 0.5) * (dt * rate)).astype(jnp.uint32)
    return jnp.where(rate > 0, held, jnp.asarray(k, jnp.uint32))


def clipped_normal_variance(std, bound):
    """Variance of N(0, std²) clipped to [−bound, bound] (numpy/scipy, not for jit)."""
    from scipy import stats

    if std == 0:
        return 0.0
    c = bound / std
    inside = (2 * stats.norm.cdf(c) - 1) - 2 * c * stats.norm.pdf(c)
    return float(std**2 * inside + bound**2 * 2 * stats.norm.sf(c))


def clipped_normal(key, step, channel, std, bound, dtype):
    """n ~ N(0, std²) clipped to [−bound, bound]."""
    u = uniform(key, step, channel, dtype)
    z = dtype(np.sqrt(2.0)) * lax.erf_inv(dtype(2.0) * u - dtype(1.0))
    return jnp.clip(std * z, -bound, bound)
