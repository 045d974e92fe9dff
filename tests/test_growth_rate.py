"""growth_rate against the exact rate of the simulated observer channel.

With τ̂ = τ (tau_known = 1), no noise and an initial estimation error in x and y only
(θ̂(0) = θ(0), so θ̂ ≡ θ and the heading terms of (16) cancel exactly), the observer errors
obey e_{k+1} = e_k − L·dt·e_{k−N} with N = τ/dt, from a constant history: the rate of their
dominant mode is :func:`jaxsim.analysis.theory.discrete_rate`.
"""

import jax
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxsim.analysis import theory
from jaxsim.model import loop
from jaxsim.model import params as P

B = 16  # one block of lanes per example: one compilation for every draw
DTS = (1e-3, 2e-3, 5e-3)
LONGEST = 60.0  # s
BASE = dict(tau_known=1, noise_std=0.0, dtype="float64", eh0_x=1e-3, eh0_y=1e-3,
            eh0_theta_deg=0.0, diverge_pos=1e9, tau_max=0.35, duration=LONGEST, dt=min(DTS))
STATIC = P.static_for(P.resolve(BASE))
RUN = jax.jit(lambda p, keys: loop.run(STATIC, p, keys))


def growth(dt, tau, L, duration):
    values = dict(P.resolve(BASE))
    values.update(dt=dt, tau=tau, L1=L, L2=L, L3=L, duration=duration)
    p = P.Params(*(np.asarray(values[k], float) for k in P.TRACED_KEYS))
    out = RUN(p, np.arange(len(dt), dtype=np.uint32))
    return np.asarray(out.growth_rate), np.asarray(out.diverged)


case = st.tuples(st.integers(10, 150), st.sampled_from(DTS), st.floats(0.8, 2.8))


@pytest.mark.slow
@settings(max_examples=4, deadline=None)
@given(st.lists(case, min_size=B, max_size=B))
def test_growth_rate_is_the_discrete_characteristic_rate(cases):
    """To 1 % wherever |rate| > 0.05 /s (measured worst case 0.2 % over 256 random draws).

    Domain: N = τ/dt ≥ 10 steps (τ ≤ 0.3 s), Lτ in [0.8, 2.8] (away from Lτ = 1/e, where
    the dominant root is double), runs of 20/|rate| s (at most 60 s): long enough for
    subdominant modes to fade before the second quarter, short enough that e^{|rate|·T}
    stays far inside float64's range.
    """
    N = np.array([c[0] for c in cases])
    dt = np.array([c[1] for c in cases])
    N = np.minimum(N, np.floor(0.3 / dt + 1e-9).astype(int))
    tau = N * dt
    L = np.array([c[2] for c in cases]) / tau
    rate = theory.discrete_rate(L, tau, dt)
    duration = np.minimum(20 / np.maximum(np.abs(rate), 1e-12), LONGEST)
    g, diverged = growth(dt, tau, L, duration)
    assert not diverged.any()
    big = np.abs(rate) > 0.05
    np.testing.assert_allclose(g[big], rate[big], rtol=0.01)
    assert np.all(np.sign(g[big]) == np.sign(rate[big]))


@pytest.mark.slow
def test_growth_rate_edge_cases():
    # an identically zero estimation error (no noise, τ̂ = τ, ê = 0) has rate 0; a diverged
    # trial has +inf; fewer than 4 steps: NaN
    g0, _ = growth(np.full(B, 1e-3), np.full(B, 0.1), np.full(B, 10.0), np.full(B, 1.0))
    values = dict(P.resolve({**BASE, "eh0_x": 0.0, "eh0_y": 0.0}))
    values.update(duration=np.r_[np.full(B - 2, 1.0), 2e-3, 3e-3], L1=np.r_[np.full(B - 1, 10.0), 40.0])
    values["diverge_pos"] = np.r_[np.full(B - 1, 1e9), 1e-3]
    p = P.Params(*(np.asarray(values[k], float) for k in P.TRACED_KEYS))
    out = RUN(p, np.arange(B, dtype=np.uint32))
    g = np.asarray(out.growth_rate)
    assert np.all(g[: B - 2] == 0.0)  # exactly: every sample adds ln(tiny) − ln(tiny)
    assert np.isnan(g[B - 2]) and np.isinf(g[B - 1]) and bool(out.diverged[B - 1])
    assert np.all(np.isfinite(g0)) and np.all(g0 < 0)  # L τ = 1 < π/2 decays
