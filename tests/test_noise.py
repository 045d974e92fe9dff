import jax.numpy as jnp
import numpy as np
from scipy import stats

from jaxsim.model import noise, params
from jaxsim.model.keys import trial_key

SIGMA, BOUND = params.PAPER_NOISE_STD, 0.02


def samples(n_trials=4096, n_steps=64, seed=0, channel=0):
    keys = trial_key(seed, jnp.arange(n_trials, dtype=jnp.uint32))
    return np.stack([np.asarray(noise.clipped_normal(keys, k, channel, SIGMA, BOUND,
                                                     jnp.float64)) for k in range(n_steps)])


def test_uniform_is_uniform():
    keys = trial_key(3, jnp.arange(200_000, dtype=jnp.uint32))
    u = np.asarray(noise.uniform(keys, 7, 1, jnp.float64))
    assert 0 < u.min() and u.max() < 1
    # KS test at the 1e-3 level: a correct generator fails it 1 time in 1000
    assert stats.kstest(u, "uniform").pvalue > 1e-3


def test_clipped_normal_statistics_match_the_paper_noise():
    x = samples()
    # exact values of N(0, 0.001) clipped at ±0.02: P(|n| = 0.02) and std of the clipped law
    a = BOUND / SIGMA
    p_clip = 2 * stats.norm.sf(a)
    var = SIGMA**2 * (1 - 2 * a * stats.norm.pdf(a) - p_clip) + BOUND**2 * p_clip
    n = x.size  # 262 144 samples: standard errors ~1e-3 (fraction) and ~3e-5 (std)
    assert abs(np.mean(np.abs(x) == BOUND) - p_clip) < 5 / np.sqrt(n)
    assert abs(np.std(x) - np.sqrt(var)) < 1e-4
    assert abs(np.mean(x)) < 5 * np.sqrt(var / n)
    assert abs(np.sqrt(var) - 0.01646) < 1e-4 and abs(p_clip - 0.528) < 1e-3  # a prototype's measurement


def test_independent_across_trials_steps_and_channels():
    x = samples()
    lim = 5 / np.sqrt(x.shape[1])  # 5 standard errors of a correlation over 4096 pairs
    for lag in (1, 2, 17):
        assert abs(np.corrcoef(x[:-lag].ravel(), x[lag:].ravel())[0, 1]) < 5 / np.sqrt(x.size)
    assert abs(np.corrcoef(x[:, :-1].ravel(), x[:, 1:].ravel())[0, 1]) < 5 / np.sqrt(x.size)
    y = samples(channel=1)
    assert abs(np.corrcoef(x[0], y[0])[0, 1]) < lim


def test_keys_depend_on_seed_and_global_index_only():
    a = trial_key(5, jnp.arange(100, 116, dtype=jnp.uint32))
    b = trial_key(5, jnp.asarray([100 + i for i in range(16)], jnp.uint32))
    np.testing.assert_array_equal(a, b)
    assert len(set(np.asarray(trial_key(5, jnp.arange(10_000, dtype=jnp.uint32))))) == 10_000
    assert not np.array_equal(trial_key(5, jnp.arange(8, dtype=jnp.uint32)),
                              trial_key(6, jnp.arange(8, dtype=jnp.uint32)))
