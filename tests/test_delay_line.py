import jax.numpy as jnp
import numpy as np
import pytest

from jaxsim.model import delay_line


def history(slots, n, f, B=4):
    line = delay_line.filled(slots, jnp.full((B,), f(0.0)))
    for k in range(n):
        line = delay_line.write(line, k, jnp.full((B,), f(float(k))))
    return line


@pytest.mark.parametrize("delay", [0.0, 1.0, 3.0, 2.25, 7.5, 12.999])
def test_fractional_reads_are_exact_for_a_linear_signal(delay):
    f = lambda t: 2.0 * t + 1.0  # noqa: E731  linear interpolation is exact on lines
    k = 20
    line = history(16, k + 1, f)
    whole, frac = delay_line.split_delay(jnp.full((4,), delay))
    got = np.asarray(delay_line.read(line, k, whole, frac))
    np.testing.assert_allclose(got, f(k - delay), rtol=1e-6)  # float32 rounding of ~40


def test_shared_delay_row_read_equals_per_trial_gather():
    line = history(16, 30, lambda t: np.sin(t))
    w1, f1 = delay_line.split_delay(jnp.asarray(3.4))
    w2, f2 = delay_line.split_delay(jnp.full((4,), 3.4))
    np.testing.assert_array_equal(delay_line.read(line, 29, w1, f1),
                                  delay_line.read(line, 29, w2, f2))


def test_reads_before_time_zero_see_the_constant_history():
    line = history(32, 3, lambda t: 5.0 + t)  # samples 0, 1, 2 written; 5 before
    whole, frac = delay_line.split_delay(jnp.full((4,), 10.5))
    np.testing.assert_array_equal(np.asarray(delay_line.read(line, 2, whole, frac)), 5.0)


def test_ring_wraps_after_slots_samples():
    line = history(8, 100, lambda t: t)
    assert np.asarray(delay_line.read_at(line, 99 - 7))[0] == 92.0
    assert np.asarray(delay_line.read_at(line, 99))[0] == 99.0


@pytest.mark.parametrize("shape", ["[B]", "[1, B]", "[C, B]"])
def test_a_multichannel_read_is_each_channels_own_read(shape):
    """A [slots, C, B] line read at one row per trial (the slice gather) or at a row per
    channel and trial (the element gather) returns, bit for bit, what reading each channel's
    [slots, B] line alone returns, wrapped negative rows included."""
    rng = np.random.default_rng(1)
    slots, C, B = 16, 3, 40
    line = jnp.asarray(rng.normal(size=(slots, C, B)).astype(np.float32))
    rows = rng.integers(-40, 40, size=(C if shape == "[C, B]" else 1, B))
    i = rows[0] if shape == "[B]" else rows
    got = np.asarray(delay_line.read_at(line, jnp.asarray(i)))
    assert got.shape == (C, B)
    for c in range(C):
        want = delay_line.read_at(line[:, c, :], jnp.asarray(rows[c if shape == "[C, B]" else 0]))
        np.testing.assert_array_equal(got[c], np.asarray(want))
