"""Adversarial measurement noise: a bounded signal chosen by a search instead of drawn.

Per channel (x, y, θ) the noise is piecewise constant over the run, ``S`` segments of equal
length: sample k of a run of n steps belongs to segment ⌊k·S/n⌋. A search supplies the
values as a table [channels, S, B] (one column per trial); the loop clips them to
[−noise_bound, noise_bound], so a case never exceeds the bound whatever the search proposes.
With S = n every step has its own value, which is what the worst case of a linear channel
needs (bang-bang noise); coarser segments are a smaller search space.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

CHANNELS = 3  # x, y, θ: the channels of the measurement z


def segment(k, n_segments: int, n_steps: int):
    """⌊k·S/n⌋, exact: integer arithmetic when k·S fits in int32, float64 otherwise."""
    k = jnp.minimum(jnp.asarray(k, jnp.int32), n_steps - 1)
    if n_segments * n_steps < 2**31:
        return (k * n_segments) // n_steps
    prod = k.astype(jnp.float64) * n_segments  # exact below 2^53 (engine runs in x64)
    return jnp.floor(prod / n_steps).astype(jnp.int32)


def sample(table, k, n_steps: int, bound):
    """The noise of sample k, one [B] array per channel, clipped to [−bound, bound]."""
    row = lax.dynamic_index_in_dim(table, segment(k, table.shape[1], n_steps), axis=1,
                                   keepdims=False)  # [channels, B]: one row read
    return tuple(jnp.clip(row[c], -bound, bound) for c in range(CHANNELS))
