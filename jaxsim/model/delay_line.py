"""Ring-buffer delay lines with a static capacity and fractional, traced read delays.

A line is a [slots, ...] array (slots a power of two, trials on the trailing axis) with one
write head shared by the whole block: the step counter k. Writing sample k is then one
contiguous row (``dynamic_update_slice``), and reading at a delay of d steps is a row read when
d is shared by the block and a per-trial gather when it is not. Before t = 0 the line holds
the constant history it was filled with: the robot at rest at its initial pose.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax


def filled(slots: int, value) -> jnp.ndarray:
    """A line whose whole history is ``value`` (the constant history before t = 0)."""
    value = jnp.asarray(value)
    return jnp.broadcast_to(value, (slots,) + value.shape)


def write(line: jnp.ndarray, k, value) -> jnp.ndarray:
    """Store sample ``k`` (overwrites sample k − slots)."""
    slots = line.shape[0]
    row = jnp.broadcast_to(jnp.asarray(value, line.dtype), line.shape[1:])[None]
    zero = jnp.zeros((), jnp.int32)
    start = (jnp.asarray(k, jnp.int32) & (slots - 1),) + (zero,) * (line.ndim - 1)
    return lax.dynamic_update_slice(line, row, start)


def read_at(line: jnp.ndarray, i) -> jnp.ndarray:
    """Sample number ``i`` (integer, may be negative: the history). Row read if ``i`` is scalar,
    else a per-trial gather."""
    slots = line.shape[0]
    j = jnp.asarray(i, jnp.int32) & (slots - 1)  # two's complement: a true modulo for 2^n
    if j.ndim == 0:
        return lax.dynamic_index_in_dim(line, j, axis=0, keepdims=False)
    if line.ndim == 3 and (j.ndim == 1 or j.shape[0] == 1):
        # [slots, C, B] with one row a trial: one gather of a C-channel slice per trial (one
        # index pair a trial, not one a channel: 14 % off a τ-swept step; the same values)
        n_ch, n = line.shape[1:]
        rows = jnp.broadcast_to(j.reshape(-1), (n,))
        idx = jnp.stack([rows, lax.iota(jnp.int32, n)], axis=1)
        dims = lax.GatherDimensionNumbers(offset_dims=(1,), collapsed_slice_dims=(0, 2),
                                          start_index_map=(0, 2))
        return lax.gather(line, idx, dims, (1, n_ch, 1),
                          mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS).T
    j = jnp.broadcast_to(j, line.shape[1:])
    return jnp.take_along_axis(line, j[None], axis=0, mode="promise_in_bounds")[0]


def split_delay(delay_steps):
    """A delay of d steps as (whole steps, fraction) for linear interpolation."""
    whole = jnp.floor(delay_steps)
    return whole.astype(jnp.int32), delay_steps - whole


def read(line: jnp.ndarray, k, whole, frac) -> jnp.ndarray:
    """Linear interpolation of the line at time k − (whole + frac) steps.

    With ``whole`` ≥ 0 and the current sample already written, both taps are in the line as
    long as whole + 1 < slots (the capacity rule of :func:`jaxsim.model.params.delay_slots`).
    """
    a = read_at(line, k - whole)
    b = read_at(line, k - whole - 1)
    return a + frac * (b - a)


def tap(line: jnp.ndarray, k, whole, current) -> jnp.ndarray:
    """Sample k − whole of a line that holds samples up to k − 1, ``current`` being sample k."""
    return jnp.where(whole == 0, current, read_at(line, k - whole))


def read_before_write(line: jnp.ndarray, k, whole, frac, current) -> jnp.ndarray:
    """:func:`read` of a line that holds samples up to k − 1, ``current`` being sample k."""
    a = tap(line, k, whole, current)
    b = read_at(line, k - whole - 1)
    return a + frac * (b - a)
