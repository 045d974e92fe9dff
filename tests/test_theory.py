"""The analytic anchors of :mod:`jaxsim.analysis.theory`, and the simulator against them.

Two groups:

* closed forms and properties of the theory module itself (Lambert W against scipy, the
  rightmost root, the Levin & May boundary and its fractional-delay counterpart);
* the closed loop against the theory: per-channel decay / growth on either side of the exact
  boundary of the simulated (forward-Euler) scheme, the whole loop's `stable` verdict, fitted
  rates against W0(−Lτ)/τ and against the discrete rate, Lemma 1 of the delay estimator, and
  the chattering of τ̂ with noise.

Every simulation property runs a fixed-shape block of B = 16 trials with per-trial parameter
arrays, so each static configuration compiles once (two in this file: BASE_A at dt = 1 ms,
BASE_L1 at dt = 0.2 ms for Lemma 1; each call asserts that a configuration run before
compiled nothing new). Set JAXSIM_THEORY_EXAMPLES to draw more
hypothesis examples than the default (a few, to keep the file well under two minutes).
"""

from __future__ import annotations

import math
import os

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy import special

from jaxsim.model import params, paths
from jaxsim.model.keys import trial_key
from jaxsim.analysis import theory
from jaxsim.engine import record

B = 16  # one block: a multiple of loop.LANES
EXAMPLES = int(os.environ.get("JAXSIM_THEORY_EXAMPLES", "4"))
EPS = np.finfo(float).eps
PROPERTY = settings(max_examples=EXAMPLES, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# --- static configuration A: the paper's dt and tau_max, 6 s, float64 ------------------------
DT = 1e-3
TAU_MAX = 0.15
DURATION = 6.0
BASE_A = dict(dtype="float64", dt=DT, tau_max=TAU_MAX, duration=DURATION, noise_std=0.0)
B_TAU_MAX = float(theory.euler_boundary_LT(TAU_MAX / DT))  # 1.5656 (N = 150)

# The margin in L·τ on either side of the exact boundary b(τ) of the simulated scheme. At the
# slowest place (τ = τ_max = 0.15 s; rates scale as 1/τ) the dominant root of the Euler scheme
# at b ± 0.25 gives a rate of −0.82 / +0.70 per second (asserted in
# test_the_margin_is_visible_within_the_horizon): over the 5 s between the start and the last
# second of the run that is a factor e^3.5 ≈ 33 in amplitude. The per-channel and whole-loop
# properties ask only a factor e (decay) or e (growth), which leaves e^2.5 ≈ 12 for the
# transient of the constant initial history and for the phase of the oscillation inside the
# last-second window (its period, ≤ 4τ ≤ 0.6 s near the boundary, is shorter than the window).
MARGIN = 0.25
SLOWEST_RATE = 0.7  # 1/s, |discrete_rate| at b(τ_max) ± MARGIN, rounded down


_SEEN: set = set()  # static configurations this module's calls have run (in this process)


def _recorder_cache() -> int:
    return record.compiled_count()


def run_block(fixed: dict, per_trial: dict, every: int = 1, seed: int = 0):
    """B trials: ``fixed`` scalars over the defaults, ``per_trial`` [B] arrays.

    Returns (outcome: name → [B] array, series: name → [n, B] array). Series: ``t``, the
    estimation errors ``ex, ey, eth`` (q − q̂), ``tau_hat``, ``alive``, ``theta``, ``theta_hat``.
    """
    r = params.resolve(fixed)
    arr = dict(r)
    for k, v in per_trial.items():
        v = np.asarray(v, float)
        assert v.shape == (B,), (k, v.shape)
        arr[k] = v
    static = params.static_for(arr)
    # every leaf [B], swept or not: the same argument shapes in every call, hence one compile
    # per (static, every) whatever a property sweeps
    p = params.Params(*(np.broadcast_to(np.asarray(arr[k], float), (B,))
                        for k in params.TRACED_KEYS))
    keys = trial_key(seed, jnp.arange(B, dtype=jnp.uint32))
    before = _recorder_cache()
    out, rec = record.record(static, every, p, keys)
    # a configuration run before (whatever ``every`` and the draws) compiles nothing new: the
    # call's own count, so the modules a pytest-xdist worker runs in between do not enter it
    assert static not in _SEEN or _recorder_cache() == before, f"compiled again: {static}"
    _SEEN.add(static)
    q, qh, tau_hat, alive = rec.q, rec.qh, rec.tau_hat, rec.alive
    out = {k: np.asarray(v) for k, v in out._asdict().items()}
    q, qh = [np.asarray(c) for c in q], [np.asarray(c) for c in qh]
    n = q[0].shape[0]
    series = dict(t=np.arange(n) * every * float(r["dt"]), ex=q[0] - qh[0], ey=q[1] - qh[1],
                  eth=q[2] - qh[2], theta=q[2], theta_hat=qh[2],
                  tau_hat=np.asarray(tau_hat), alive=np.asarray(alive))
    return static, out, series


def unit_vectors(n=B):
    """n numbers in [0, 1] (hypothesis shrinks them towards 0)."""
    return st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n).map(np.array)


# The first-order prediction is the tests' own: the package needs only the exact rate.
def euler_rate_first_order(L, tau, dt) -> np.ndarray:
    """First-order (in dt) prediction of :func:`discrete_rate`: Re[s* − s*² dt / (2(1 + τ s*))].

    With z = e^{σ dt}, the Euler scheme (z − 1)/dt = −L z^{−N} reads
    σ + σ² dt/2 + O(dt²) = −L e^{−στ}; expanding about the root s* of F(s) = s + L e^{−sτ}
    (F'(s*) = 1 + τ s*) gives σ = s* − s*² dt / (2(1 + τ s*)) + O(dt²). Linear interpolation
    of a fractional delay changes only the O(dt²) term. Invalid near Lτ = 1/e, where s* is a
    double root (1 + τ s* = 0).
    """
    s = theory.rightmost_root(L, tau)
    tau = np.asarray(tau, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.real(s - s * s * np.asarray(dt, float) / (2.0 * (1.0 + tau * s)))


# ============================================================================ Lambert W
REAL_ABOVE = st.one_of(st.floats(-math.exp(-1), 10.0), st.floats(10.0, 1e12),
                       st.floats(-math.exp(-1), -math.exp(-1) + 1e-6))
REAL_BELOW = st.one_of(st.floats(-20.0, -math.exp(-1)), st.floats(-1e6, -20.0))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.one_of(REAL_ABOVE, REAL_BELOW), min_size=64, max_size=64))
@example([0.0] * 63 + [-0.36787944061874694])  # the draw that broke a fixed bound
def test_lambert_w0_matches_scipy(xs):
    """Against scipy.special.lambertw to 1e-12·(1 + |W|) (measured: 9e-16), plus what the
    square-root singularity at the branch point x = −1/e allows: there dW/dx ≈ 1/√(2|e·x + 1|)
    in units of 1/e, so rounding x (eps·|x| ≈ eps/e) alone moves W by eps/√(2|e·x + 1|), in
    our value and in scipy's; 8 eps/√|e·x + 1| covers both with room (a fixed bound failed on
    a draw 1e-12 from the branch point). scipy returns nan at x = −1/e itself, which is
    left out. Backward error everywhere: |w e^w − x| ≤ 8 eps·(1 + |x|)(1 + |w|) — evaluating
    w e^w in floating point costs eps·|w| relative through exp, so no better bound holds for
    large x."""
    x = np.array(xs)
    w = theory.lambert_w0(x)
    assert w.dtype == np.complex128 and w.shape == x.shape
    ref = special.lambertw(x, 0)
    known = np.isfinite(ref)
    with np.errstate(divide="ignore"):
        singular = 8 * EPS / np.sqrt(np.abs(math.e * x + 1))
    allowed = 1e-12 * (1 + np.abs(ref)) + singular
    np.testing.assert_array_less(np.abs(w - ref)[known], allowed[known])
    resid = np.abs(w * np.exp(w) - x)
    np.testing.assert_array_less(resid, 8 * EPS * (1 + np.abs(x)) * (1 + np.abs(w)))
    # branch: real for x ≥ −1/e (exactly: a real iteration), upper half-plane below it
    assert np.all(w.imag[x >= -math.exp(-1)] == 0)
    assert np.all(w.imag[x < -math.exp(-1)] > 0)

def test_lambert_w0_closed_forms_and_complex_arguments():
    # exact values: W(0) = 0, W(e) = 1, W(−1/e) = −1, W(−ln2/2) = −ln 2, W(−π/2) = iπ/2,
    # W(1) = Ω (the omega constant); 4 eps covers one rounding of the argument and of the result
    cases = {0.0: 0, math.e: 1, -math.exp(-1): -1, -math.log(2) / 2: -math.log(2),
             -math.pi / 2: 1j * math.pi / 2, 1.0: 0.5671432904097838}
    for x, w in cases.items():
        assert abs(theory.lambert_w0(x) - w) <= 4 * EPS, x
    # complex arguments (not needed by the theory, but the iteration is complex): a grid
    re, im = np.meshgrid(np.linspace(-20, 20, 81), np.linspace(-20, 20, 81))
    z = (re + 1j * im).ravel()
    z = z[np.abs(z + math.exp(-1)) > 1e-3]  # stay clear of the branch point (see above)
    ref = special.lambertw(z, 0)
    np.testing.assert_array_less(np.abs(theory.lambert_w0(z) - ref), 1e-12 * (1 + np.abs(ref)))


# ============================================================================ continuous time
@settings(max_examples=40, deadline=None)
@given(st.floats(0.01, 100.0), st.floats(1e-3, 1.0))
def test_rightmost_root_solves_the_characteristic_equation_and_is_rightmost(L, tau):
    s = complex(theory.rightmost_root(L, tau))
    # s = −L e^{−sτ}: relative residual of a few eps (|s| up to 1e5 here), 1e-12 is ample
    assert abs(s + L * np.exp(-s * tau)) <= 1e-12 * (abs(s) + L)
    # every other branch W_k, k ≠ 0, gives a root further left (Shinozaki & Mori 2006) —
    # except W_{−1}, which for Lτ > 1/e is the complex conjugate of W0 (the same pair)
    for k in (-3, -2, -1, 1, 2, 3):
        wk = complex(special.lambertw(-L * tau, k)) / tau
        if k == -1 and L * tau > math.exp(-1):
            assert abs(wk - s.conjugate()) <= 1e-12 * abs(s)
        else:
            assert wk.real < s.real
    assert float(theory.decay_rate(L, tau)) == s.real
    # the sign of the decay rate is the continuous boundary π/2
    if abs(L * tau - theory.continuous_boundary()) > 1e-9:
        assert (s.real < 0) == (L * tau < math.pi / 2)


def test_rightmost_root_closed_forms():
    assert theory.continuous_boundary() == math.pi / 2
    # at Lτ = π/2 the roots are ±iπ/(2τ): W0(−π/2) = iπ/2 exactly
    assert abs(theory.rightmost_root(math.pi / 2 / 0.1, 0.1) - 5j * math.pi) < 1e-12
    # at Lτ = 1/e the double root s = −1/τ (W0(−1/e) = −1)
    assert theory.decay_rate(1 / (math.e * 0.2), 0.2) == pytest.approx(-5.0, rel=1e-12)
    # no delay: e' = −L e
    assert complex(theory.rightmost_root(7.0, 0.0)) == -7.0
    # broadcasting
    assert theory.decay_rate(np.array([1.0, 2.0]), np.array([[0.1], [0.2]])).shape == (2, 2)


# ============================================================================ discrete time
def test_levin_may_boundary_closed_forms():
    # stated in the issue to 4 digits
    assert float(theory.euler_boundary_LT(10)) == pytest.approx(1.4946, abs=5e-5)
    assert float(theory.euler_boundary_LT(100)) == pytest.approx(1.5630, abs=5e-5)
    N = np.arange(1, 2001)
    b = theory.euler_boundary_LT(N)
    np.testing.assert_allclose(b, 2 * N * np.sin(np.pi / (4 * N + 2)), rtol=0, atol=1e-15)
    assert np.all(np.diff(b) > 0) and np.all(b < math.pi / 2)
    # π/2 − π/(4N) + O(N⁻²): the documented "π/2 − L·dt/2" since N ≈ (π/2)/(L·dt)
    # the N⁻² coefficient is π/8 − π³/192 ≈ 0.231 for large N (at most 0.235, near N = 10)
    assert np.all(np.abs(b - (np.pi / 2 - np.pi / (4 * N))) <= 0.25 / N**2)
    # documented: "1.566 at L = 10, dt = 1 ms" (τ ≈ 0.1566 s, N ≈ 157)
    assert float(theory.euler_boundary_LT(157)) == pytest.approx(1.566, abs=5e-4)
    # no delay: e_{k+1} = (1 − L dt) e_k, stable iff L dt < 2
    assert float(theory.euler_boundary_L(0.0, 1e-3)) == pytest.approx(2000.0, rel=1e-15)
    assert float(theory.euler_boundary_L(0.1, 1e-3)) * 0.1 == pytest.approx(
        float(theory.euler_boundary_LT(100)), rel=1e-15)


@settings(max_examples=15, deadline=None)
@given(st.one_of(st.floats(0.0, 4.0), st.floats(4.0, 160.0), st.integers(1, 160).map(float)),
       st.sampled_from([1e-4, 1e-3, 5e-3]))
def test_euler_boundary_is_where_the_dominant_root_leaves_the_unit_circle(N, dt):
    """For whole and fractional N (linear interpolation, as the simulator reads its delay
    lines): every L on a grid below the returned boundary has all roots inside the unit circle,
    and just above it (1 + 1e-6) the dominant root is outside. 1e-6 relative is far above the
    boundary's own accuracy (bisection to 1e-16 rad; Newton-polished roots)."""
    tau = N * dt
    Lc = float(theory.euler_boundary_L(tau, dt))
    if N > 1e-3:
        assert float(theory.euler_boundary_LT(N)) == pytest.approx(Lc * tau, rel=1e-14)
    below = theory.discrete_rate(Lc * np.linspace(0.02, 1 - 1e-6, 6), tau, dt)
    assert np.all(below < 0)
    assert float(theory.discrete_rate(Lc * (1 + 1e-6), tau, dt)) > 0


def test_fractional_boundary_joins_the_whole_step_values():
    # N → n from either side gives the Levin & May value: continuity of the interpolated scheme
    for n in (1, 10, 100):
        b = float(theory.euler_boundary_LT(n))
        assert float(theory.euler_boundary_LT(n + 1e-7)) == pytest.approx(b, abs=1e-5)
        assert float(theory.euler_boundary_LT(n - 1e-7)) == pytest.approx(b, abs=1e-5)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 2.5).filter(lambda x: abs(x - math.exp(-1)) > 0.05),
       st.integers(10, 150))
def test_discrete_rate_tends_to_the_lambert_rate_at_first_order_in_dt(LT, N):
    """The Euler scheme's rate is s* − s*² dt / (2(1 + τ s*)) + O(dt²). The O(dt²) remainder
    is measured at up to 5.1 % of the first-order term over this domain (300 draws; it is
    O(|s*| dt) relative, |s*| dt ≤ 0.1 here); 15 % is asserted; an absolute 1e-9 covers
    points where the first-order term itself vanishes."""
    tau = 0.1
    dt = tau / N
    L = LT / tau
    c = float(theory.decay_rate(L, tau))
    d = float(theory.discrete_rate(L, tau, dt))
    fo = float(euler_rate_first_order(L, tau, dt))
    assert abs(d - fo) <= 0.15 * abs(fo - c) + 1e-9


def test_the_margin_is_visible_within_the_horizon():
    """The justification of MARGIN: the slowest rates at b ± MARGIN over τ ∈ [0.01, τ_max]."""
    taus = np.linspace(0.01, TAU_MAX, 12)
    b = theory.euler_boundary_LT(taus / DT)
    below = theory.discrete_rate((b - MARGIN) / taus, taus, DT)
    above = theory.discrete_rate((b + MARGIN) / taus, taus, DT)
    assert np.all(below <= -SLOWEST_RATE) and np.all(above >= SLOWEST_RATE)
    assert SLOWEST_RATE * (DURATION - 1.0) >= 3.5  # the factor e^3.5 quoted at MARGIN


# ============================================================================ the closed loop
def _exact_recursion(e0, L, tau, n_steps):
    """e_{k+1} = e_k − a((1 − f) e_{k−n} + f e_{k−n−1}), constant history e_{<0} = e0 (the
    robot at rest before t = 0), with n, f split exactly as jaxsim.model.delay_line.split_delay
    does (float64)."""
    a = np.asarray(L) * DT
    N = np.asarray(tau) / DT
    n = np.floor(N).astype(int)
    f = N - n
    e = np.empty((n_steps,) + np.shape(e0))
    e[0] = e0
    cols = np.arange(np.size(e0))
    for k in range(n_steps - 1):
        i0 = np.maximum(k - n, 0)
        i1 = np.maximum(k - n - 1, 0)
        e[k + 1] = e[k] - a * ((1 - f) * e[i0, cols] + f * e[i1, cols])
    return e


CHANNELS = (("ex", "eh0_x", "L1"), ("ey", "eh0_y", "L2"), ("eth", "eh0_theta_deg", "L3"))


def _channel_trials(tau, LT, channel, size):
    """Per-trial parameters exciting one channel each: L of that channel is LT/τ, the other
    two channels have L = 1/s and no initial error (their error stays exactly zero)."""
    per = {"tau": tau}
    for c, (_, eh, Lk) in enumerate(CHANNELS):
        on = channel == c
        per[Lk] = np.where(on, LT / tau, 1.0)
        per[eh] = np.where(on, size, 0.0)
    return per


@pytest.mark.slow
@PROPERTY
@given(unit_vectors(), unit_vectors(), unit_vectors(), unit_vectors(), unit_vectors())
def test_each_observer_channel_decays_below_and_grows_above_the_discrete_boundary(
        u_tau, u_L, u_ch, u_size, u_sign):
    """τ̂ = τ (tau_known = 1), no noise, one channel (x, y or θ) excited per trial by an
    initial estimation error of 2–5 cm or 1–3°, τ ∈ [0.01, τ_max] per trial. Trials 0–7 have
    L·τ ∈ [0.3, b(τ) − MARGIN], trials 8–15 L·τ ∈ [b(τ) + MARGIN, b(τ) + 1], b the exact
    boundary of the simulated scheme at the trial's τ (fractional N included). Decay: the
    error's peak over the last second is below |e(0)|/e; growth: above e·|e(0)| (the state of
    a diverged trial runs on; a non-finite error counts as infinite). See MARGIN for why a
    factor e is safe; measured: at most 5e-5·|e(0)| below, at least 94·|e(0)| above (32
    trials). Each channel is also checked against the exact recursion to rounding: with the
    other two errors exactly zero, x̃ and ỹ obey the same recursion as θ̃ (v(cos θ − cos θ̂)
    = 0)."""
    tau = 0.01 + u_tau * (TAU_MAX - 0.01)
    b = theory.euler_boundary_LT(tau / DT)
    below = np.arange(B) < B // 2
    LT = np.where(below, 0.3 + u_L * (b - MARGIN - 0.3), b + MARGIN + u_L * (1.0 - MARGIN))
    channel = np.minimum((u_ch * 3).astype(int), 2)
    sign = np.where(u_sign < 0.5, -1.0, 1.0)
    size = sign * np.where(channel == 2, 1.0 + 2.0 * u_size, 0.02 + 0.03 * u_size)  # deg, m
    _, out, s = run_block({**BASE_A, "tau_known": 1}, _channel_trials(tau, LT, channel, size))
    e = np.stack([s[name] for name, _, _ in CHANNELS])[channel, :, np.arange(B)].T  # [n, B]
    e0 = np.abs(e[0])
    np.testing.assert_allclose(e0, np.where(channel == 2, np.deg2rad(np.abs(size)),
                                            np.abs(size)), rtol=1e-12)
    late = _size(e[s["t"] >= DURATION - 1.0]).max(axis=0)
    assert np.all(late[below] <= e0[below] / math.e), (tau[below], LT[below], late / e0)
    assert np.all(late[~below] >= e0[~below] * math.e), (tau[~below], LT[~below], late / e0)
    # and the channel obeys the Euler recursion exactly (to rounding) while the trial lives
    _assert_exact_recursion(e, s, LT / tau, tau)


def _size(e):
    """|e|, with a non-finite value (a diverged trial's state runs on) counted as infinite."""
    return np.where(np.isfinite(e), np.abs(e), np.inf)


def _assert_exact_recursion(e, s, L, tau):
    """Tolerance: one rounding of |θ| + |θ̂| (or of the position, ≤ 10 m) and of the error
    itself per step, summed over the run — the worst case without amplification. Measured:
    the deviation is a median 2500× and at worst 19× below it (32 trials)."""
    ref = _exact_recursion(e[0], L, tau, e.shape[0])
    alive = s["alive"].astype(bool)

    def peak(x):
        return np.where(alive, np.abs(x), 0).max(axis=0)

    scale = peak(s["theta"]) + peak(s["theta_hat"]) + 10.0 + peak(ref)  # rad, m
    tol = e.shape[0] * EPS * scale
    dev = np.where(alive, np.abs(e - ref), 0).max(axis=0)
    assert np.all(dev <= tol), (dev, tol)


def _fitted_rate(e, t, alive, L, tau):
    """Growth rate (1/s) of the simulated error e over the window where its dominant mode
    dominates. Start t0: where the next-slowest root's mode has fallen by 1e-6 relative to it
    (|z2/z1|^k ≤ 1e-6). End: the trial's last live sample − 10 ms, or where the size of the
    delay system's state, max |e| over the last N + 1 samples, falls below 1e-6·|e0| (the
    rounding floor is ~1e-13·|e0|) or rises above 1e100·|e0| (so that e² cannot overflow) —
    the state's size, not |e| itself, which passes through 0 (exactly, at k = N, when Lτ = 1).
    A real dominant root (Lτ < 1/e): slope of log|e|. A complex pair r e^{±iω}: half the
    slope of log of the lag-m Casoratian e_k² − e_{k−m} e_{k+m} = A² r^{2k} sin²(mω), exact for
    one damped sinusoid at every sample (no peak picking); m ≈ a quarter period makes
    sin²(mω) ≈ 1, so rounding in e is not amplified (by 1/sin²(ω) ~ 1e4 for m = 1)."""
    z = theory.discrete_roots(L, tau, DT)
    r1 = abs(z[0])
    r2 = abs(z[np.abs(z) < r1 * (1 - 1e-9)][0])
    t0 = math.log(1e-6) / math.log(r2 / r1) * DT
    a = np.abs(e)
    width = int(math.floor(tau / DT)) + 2
    state = np.lib.stride_tricks.sliding_window_view(np.pad(a, (width - 1, 0), mode="edge"),
                                                     width).max(axis=1)
    t1 = t[alive][-1] - 0.01
    stop = np.flatnonzero(((state < 1e-6 * a[0]) | (state > 1e100 * a[0])) & (t >= t0))
    if stop.size:
        t1 = min(t1, t[stop[0]])
    m = (t >= t0) & (t <= t1)
    assert m.sum() >= 100, (L * tau, t0, t1)  # at least 0.1 s of samples
    if z[0].imag == 0:
        assert np.all(np.sign(e[m]) == np.sign(e[m][0]))  # no oscillation
        return np.polyfit(t[m], np.log(a[m]), 1)[0]
    lag = max(1, round(math.pi / 2 / abs(np.angle(z[0]))))
    cas = e[lag:-lag] ** 2 - e[:-2 * lag] * e[2 * lag:]
    mm = m[lag:-lag] & m[:-2 * lag] & m[2 * lag:]
    assert mm.sum() >= 50 and np.all(cas[mm] > 0)
    return np.polyfit(t[lag:-lag][mm], np.log(cas[mm]), 1)[0] / 2


@pytest.mark.slow
@PROPERTY
@given(st.integers(10, 150), unit_vectors())
# Lτ = 1 exactly in trials 4–15: the constant-history response is exactly 0 at k = N
@example(100, np.full(B, 0.5 / float(theory.euler_boundary_LT(100))))
def test_fitted_rates_match_the_discrete_rate_and_lambert_w(N, u):
    """Heading channel (ê_x = ê_y = 0), τ = N·dt, τ̂ = τ, no noise, float64: the simulation
    *is* θ̃_{k+1} = θ̃_k − L3·dt·θ̃_{k−N}, so the fitted rate equals discrete_rate to 1e-6 1/s
    (measured ≤ 1.3e-7 over 128 trials: the subdominant modes are ≤ 1e-6 of the fit window's
    signal and rounding ≤ 1e-7 of it; 1e-6 1/s over a window ≥ 0.1 s is ≤ 1e-7 in log).
    Against the continuous rate Re W0(−Lτ)/τ the fit is off by the Euler shift
    −Re[s*² dt / (2(1 + τ s*))]: asserted to 15 % of that shift (measured ≤ 6.4 %, largest at
    N = 10; the O(dt²) remainder, see
    test_discrete_rate_tends_to_the_lambert_rate_at_first_order_in_dt).
    Lτ ∈ [0.05, 0.25] (real dominant root) and [0.5, b + 0.5]; (0.25, 0.5) around the double
    root at 1/e is left out: there the two slowest modes have nearly the same modulus, no
    window isolates one of them, and the first-order shift is singular (1 + τ s* → 0)."""
    tau = N * DT
    b = float(theory.euler_boundary_LT(N))
    LT = np.where(np.arange(B) < 4, 0.05 + 0.2 * u, 0.5 + u * (b + 0.5 - 0.5))
    L = LT / tau
    _, out, s = run_block({**BASE_A, "tau_known": 1, "tau": tau, "eh0_theta_deg": 1.0},
                          {"L3": L})
    e = s["eth"]
    _assert_exact_recursion(e, s, L, np.full(B, tau))
    fit = np.array([_fitted_rate(e[:, i], s["t"], s["alive"][:, i].astype(bool), L[i], tau)
                    for i in range(B)])
    disc = theory.discrete_rate(L, tau, DT)
    cont = theory.decay_rate(L, tau)
    first = euler_rate_first_order(L, tau, DT)
    np.testing.assert_array_less(np.abs(fit - disc), 1e-6)
    np.testing.assert_array_less(np.abs(fit - first), 0.15 * np.abs(first - cont) + 1e-6)
    # and the verdicts agree with the boundary: decay below b, growth above
    assert np.all((fit < 0) == (LT < b))


@pytest.mark.slow
def test_between_the_euler_boundary_and_pi_over_2_the_simulation_grows():
    """Where the continuous delay equation decays (Lτ < π/2) but the simulated scheme is past
    its own boundary b(N) < Lτ, the simulated error grows at the discrete rate: the π/2 of
    Lemma 2 is not the boundary of the simulation (docs/model.md). τ = N·dt, N = 10 and 20 (b =
    1.4946, 1.5321); also fractional N = 10.5 (b = 1.5019, linear interpolation)."""
    taus = np.repeat([0.010, 0.020, 0.0105, 0.010], 4)
    b = theory.euler_boundary_LT(taus / DT)
    frac = np.tile([0.2, 0.4, 0.6, 0.8], 4)
    LT = b + frac * (math.pi / 2 - b)
    LT[12:] = b[12:] - frac[12:] * 0.05  # control: just below b, decays
    L = LT / taus
    _, out, s = run_block({**BASE_A, "tau_known": 1, "eh0_theta_deg": 1.0}, {"L3": L, "tau": taus})
    assert np.all(theory.decay_rate(L, taus) < 0)  # Lemma 2 / Lambert W: would decay
    disc = theory.discrete_rate(L, taus, DT)
    assert np.all(disc[:12] > 0) and np.all(disc[12:] < 0)
    e = s["eth"]
    for i in range(B):
        fit = _fitted_rate(e[:, i], s["t"], s["alive"][:, i].astype(bool), L[i], taus[i])
        assert abs(fit - disc[i]) < 1e-6, (i, fit, disc[i])  # as in the property above
    late = _size(e[s["t"] >= DURATION - 1.0]).max(axis=0)
    assert np.all(late[:12] > np.abs(e[0, :12])) and np.all(late[12:] < np.abs(e[0, 12:]))


@pytest.mark.slow
@PROPERTY
@given(unit_vectors(), unit_vectors(3 * B), unit_vectors(3 * B), unit_vectors(3 * B))
def test_whole_loop_is_stable_below_the_boundary(u_tau, u_L, u_size, u_sign):
    """Lemma 2 for the simulated scheme: every L_i·τ_max ≤ b(τ_max) − MARGIN, τ ≤ τ_max,
    τ̂ = τ (tau_known = 1), no noise, paper's initial tracking errors (0.2 m, 45°) and random
    initial estimation errors up to 0.3 m / 10° in every channel: `stable` (t_conv finite, no
    divergence). The slowest channel decays at −0.82/s (L·τ = b − MARGIN at τ = τ_max, see
    MARGIN): 0.3 m becomes 2 mm in 6 s, inside the 5 cm band. L_i ≥ 0.2·(b − MARGIN)/τ_max ≈
    1.75/s keeps the low-gain end at least as fast (|Re W0(−x)| ≥ x: rate ≤ −L there)."""
    tau = 0.01 + u_tau * (TAU_MAX - 0.01)
    L = (0.2 + 0.8 * u_L.reshape(3, B)) * (B_TAU_MAX - MARGIN) / TAU_MAX
    sign = np.where(u_sign.reshape(3, B) < 0.5, -1.0, 1.0)
    size = sign * u_size.reshape(3, B) * np.array([[0.3], [0.3], [10.0]])
    per = dict(tau=tau, L1=L[0], L2=L[1], L3=L[2], eh0_x=size[0], eh0_y=size[1],
               eh0_theta_deg=size[2])
    _, out, _ = run_block({**BASE_A, "tau_known": 1}, per)
    assert out["stable"].all(), (tau[~out["stable"]], L[:, ~out["stable"]] * TAU_MAX)


@pytest.mark.slow
@PROPERTY
@given(unit_vectors(), unit_vectors(3 * B), unit_vectors(), unit_vectors(), unit_vectors(3 * B),
       unit_vectors(3 * B))
def test_whole_loop_is_not_stable_with_one_channel_above_the_boundary(
        u_tau, u_L, u_ch, u_up, u_size, u_sign):
    """As above, but one channel per trial has L_i·τ ∈ [b(τ) + MARGIN, b(τ) + 1] (b at the
    trial's own τ). Its error grows by at least e^3.5 from an initial error of at least
    2 cm / 1° (so to ≥ 0.7 m / 0.6 rad, beyond the 5 cm / 0.1 rad bands): the trial is not
    `stable`, whether it diverges (x, y channels: the robot follows x̂ away) or keeps a
    heading error that is out of band at the last sample (θ channel). Measured (144 such
    trials): no sample of the last second was inside both bands, so the end-of-run definition
    of t_conv (in band at the last sample counts as converged) cannot rescue one by chance."""
    tau = 0.01 + u_tau * (TAU_MAX - 0.01)
    b = theory.euler_boundary_LT(tau / DT)
    L = (0.2 + 0.8 * u_L.reshape(3, B)) * (B_TAU_MAX - MARGIN) / TAU_MAX
    channel = np.minimum((u_ch * 3).astype(int), 2)
    L[channel, np.arange(B)] = (b + MARGIN + u_up * (1.0 - MARGIN)) / tau
    sign = np.where(u_sign.reshape(3, B) < 0.5, -1.0, 1.0)
    size = sign * (0.02 + 0.28 * u_size.reshape(3, B))
    size[2] = sign[2] * (1.0 + 9.0 * u_size.reshape(3, B)[2])
    per = dict(tau=tau, L1=L[0], L2=L[1], L3=L[2], eh0_x=size[0], eh0_y=size[1],
               eh0_theta_deg=size[2])
    _, out, _ = run_block({**BASE_A, "tau_known": 1}, per)
    assert not out["stable"].any(), (tau[out["stable"]], channel[out["stable"]])


# ============================================================================ Lemma 1
def test_lemma1_bound_and_path_rho_on_the_default_path():
    """ρ1, ρ2 of the default bezier path over one period (20 s), at Remark 4's default hold
    threshold dw_hold = 1e-3 rad/s² and at 0.5 rad/s². Values measured at dt = 1 ms; w_r' jumps
    at the spline knots, so ρ1 sits just above the threshold and the bound is ~2ρ2/threshold²."""
    assert theory.lemma1_bound(0.5, 2.0) == 16.0
    r = theory.path_rho("bezier", {}, 20.0, 1e-3, 1e-3)
    assert r.rho2 == pytest.approx(1.5865, abs=1e-3)
    # the smallest sample above the threshold: 1.118e-3 at dt = 1 ms (1.002e-3 at 0.1 ms)
    assert 1e-3 < r.rho1 < 1.2e-3 and r.active_fraction == pytest.approx(0.9997, abs=2e-4)
    assert 2.2e6 < float(theory.lemma1_bound(r.rho1, r.rho2)) < 3.2e6  # 2ρ2/(1.0–1.2 ms)²
    r = theory.path_rho("bezier", {}, 20.0, 1e-3, 0.5)
    assert 0.5 < r.rho1 < 0.501 and r.active_fraction == pytest.approx(0.331, abs=2e-3)
    assert float(theory.lemma1_bound(r.rho1, r.rho2)) == pytest.approx(12.69, abs=0.01)
    # docs/model.md: "|w_r'| > 0.01 rad/s² 99.7 % of the time"
    assert theory.path_rho("bezier", {}, 20.0, 1e-3, 0.01).active_fraction > 0.996
    # a circle has w_r' = 0: the delay is unidentifiable (Remark 4/5), ρ1 undefined
    c = theory.path_rho("circle", {}, 20.0, 1e-3, 1e-3)
    assert math.isnan(c.rho1) and c.active_fraction == 0.0


# Lemma 1 in the simulated scheme: a static configuration of its own. The Euler-discretised
# estimator adds two conditions to G > 2ρ2/ρ1²:
#  (i) one step of τ̂, G·|w'|·dt, must fit in band_tau (it chatters by about one step);
# (ii) the loop gain g = G·dt·k2·L3·max|w_r| must stay below 1. A step δ of τ̂ moves the
#      observer's θ̂(t − τ̂) by w·δ, hence θ̂ by dt·L3·w·δ, hence w by k2 times that (∂w/∂θ̂ =
#      −k2 in (19)); that jump reaches the estimator τ̂ later as a spike of w' = k2·L3·w·δ and
#      a new step G·dt·k2·L3·w·δ = g·δ. For g ≥ 1 these echoes grow (measured: at dt = 0.2 ms
#      the excursions of τ̂ jump from ≤ 4 ms to 25–40 ms between g = 0.73 and g = 0.97, and
#      G = 10 with L3 = 20 behaves as G = 20 with L3 = 10 or G = 10 with k2 = 50).
# With the paper's gains and dt = 1 ms, (ii) caps G at 1/(1e-3·25·10·1.22) ≈ 3.3 s²/rad, far
# below Lemma 1's bound on this path (12.7 even with Remark 4's hold at 0.5 rad/s²): Lemma 1
# cannot be met at dt = 1 ms. At dt = 0.2 ms with the hold at 0.45 rad/s², over the first 6 s
# of the path (ρ1 = 0.45, ρ2 = 0.812, max|w_r| = 0.967), the bound is 8.02 and
# G ∈ [1.05, 1.25]·bound gives g ≤ 0.49 and one step ≤ 1.6 ms. τ_max = 0.05 s keeps the delay
# lines at 256 slots (per-step cost grows with the slots).
DT_L1 = 2e-4
TAU_MAX_L1 = 0.05
HOLD_L1 = 0.45
BASE_L1 = dict(dtype="float64", dt=DT_L1, tau_max=TAU_MAX_L1, duration=DURATION, noise_std=0.0,
               tau_known=0, w_source="oracle", dw_hold=HOLD_L1, e0_x=0.0, e0_y=0.0,
               e0_theta_deg=0.0, L=10.0, k2=25.0)
EVERY_L1 = 5  # record τ̂ every 1 ms
LITERAL = dict(sign_step="explicit", dw_scheme="backward")  # (10) as the paper writes it


def _lemma1_setting():
    rho = theory.path_rho("bezier", {}, DURATION, DT_L1, HOLD_L1)
    r = params.resolve({})
    p = params.Params(*(np.float64(r[k]) for k in params.TRACED_KEYS))
    w_max = float(np.abs(paths.yaw_rate(paths.reference(
        "bezier", p, np.arange(0.0, DURATION, DT_L1)))).max())
    return rho, float(theory.lemma1_bound(rho.rho1, rho.rho2)), w_max


def _loop_gain(G, w_max):
    return G * DT_L1 * BASE_L1["k2"] * BASE_L1["L"] * w_max


@pytest.mark.slow
@settings(max_examples=max(2, EXAMPLES - 1), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(unit_vectors(), unit_vectors(), unit_vectors())
def test_lemma1_above_the_bound_the_delay_estimate_converges(u_tau, u_hat, u_G):
    """G ∈ [1.05, 1.25]·2ρ2/ρ1² with ρ1, ρ2 measured on the reference over the run and ρ1 set
    by Remark 4's hold (dw_hold = HOLD_L1), τ ∈ [0.01, τ_max], τ̂(0) ∈ [0, τ_max] (both ends
    included), oracle w_m, no noise, the robot starting on the reference (e0 = 0, so that the
    closed-loop w' stays near w_r' — the lemma's hypothesis ρ1 ≤ |w'| ≤ ρ2 is about the
    closed loop's w; the paper's 45° start puts |w'| ≫ ρ2 in the first second). Asserted:
    t_tau finite and |τ̂(T) − τ| ≤ band_tau (5 ms). Measured over 96 trials: t_tau ≤ 4.1 s (the
    path's |w_r'| first exceeds 0.45 rad/s² near t = 3 s: τ̂ is held before), |τ̂(T) − τ| ≤
    1.04 ms, and |τ̂ − τ| ≤ 2 ms over the last 1.5 s."""
    rho, bound, w_max = _lemma1_setting()
    G = (1.05 + 0.2 * u_G) * bound
    # the discrete-time conditions of the comment above, asserted rather than assumed
    assert _loop_gain(G.max(), w_max) <= 0.5
    assert G.max() * rho.rho2 * DT_L1 <= 0.005 / 2
    tau = 0.01 + u_tau * (TAU_MAX_L1 - 0.01)
    tau_hat0 = u_hat * TAU_MAX_L1
    tau_hat0[:2] = (0.0, TAU_MAX_L1)
    _, out, s = run_block(BASE_L1, dict(tau=tau, tau_hat0=tau_hat0, G=G), every=EVERY_L1)
    assert np.all(np.isfinite(out["t_tau"])), (tau, tau_hat0, out["t_tau"])
    np.testing.assert_array_less(np.abs(out["final_tau_hat"] - tau), 0.005)


def _late_deviation(s, tau, since=4.5):
    return np.abs(s["tau_hat"][s["t"] >= since] - tau).max(axis=0)


@pytest.mark.slow
def test_lemma1_below_the_bound_and_beyond_the_discrete_limit():
    """Documents the two sides of the window of (ii):
    * below Lemma 1's bound (G = 0.1× and 0.02× the bound) τ̂ still converges — the lemma is
      sufficient, not necessary: with w' of one sign between t − τ and t − τ̂ the sign of σ
      already points τ̂ towards τ, at speed G|w'| — and chatters less (one step G|w'|dt ≤
      0.13 ms): asserted |τ̂ − τ| ≤ 0.5 ms over the last 1.5 s (measured ≤ 0.1 ms);
    * above the discrete limit (g = 1.3), τ̂ no longer settles: its excursions over the last
      1.5 s exceed band_tau in most trials (asserted: median > 5 ms; measured median ≈ 19 ms,
      minimum 5.8 ms), although the Lemma 1 condition G > 2ρ2/ρ1² holds even more."""
    rho, bound, w_max = _lemma1_setting()
    rng = np.random.default_rng(20120501)
    tau = rng.uniform(0.01, TAU_MAX_L1, B)
    tau_hat0 = rng.uniform(0.0, TAU_MAX_L1, B)
    G = np.repeat([0.1 * bound, 0.02 * bound], B // 2)
    _, out, s = run_block(BASE_L1, dict(tau=tau, tau_hat0=tau_hat0, G=G), every=EVERY_L1)
    assert np.all(np.isfinite(out["t_tau"]))
    np.testing.assert_array_less(_late_deviation(s, tau), 0.5e-3)
    G_unstable = 1.3 / _loop_gain(1.0, w_max)
    assert G_unstable > bound
    # the limit is the explicit step's (the paper's law stepped literally; the implicit step
    # of sign_step = "implicit" does not overshoot σ = 0 and has no such limit)
    _, out, s = run_block({**BASE_L1, **LITERAL}, dict(tau=tau, tau_hat0=tau_hat0,
                                                       G=np.full(B, G_unstable)),
                          every=EVERY_L1)
    assert np.median(_late_deviation(s, tau)) > 0.005


@pytest.mark.slow
def test_tau_hat_chatters_with_noise_by_about_one_estimator_step():
    """The paper's law stepped literally (explicit sign step, backward w'; the default implicit
    step does not chatter: tests/test_estimator.py). The paper's scenario (τ = 0.1 s, τ̂(0) = 0.04 s, noise σ² = 1e-3 clipped at 0.02, initial
    errors 0.2 m / 45°, oracle w_m), G = 5e-3 (trials 0–7) and 1e-2 (8–15). With noise, w is
    noise-dominated (|w'| ≈ 30 rad/s² on average) and σ's sign is noisy: τ̂ makes steps of
    G|w'|dt around τ. After convergence (t ≥ 4 s) its standard deviation is measured at
    0.18–0.19 ms (G = 5e-3) and 0.28–0.29 ms (1e-2), i.e. 1.4 and 1.05 times the mean step
    (0.13, 0.27 ms), with a bias of −0.16 to −0.23 ms (τ̂ sits about one step below τ).
    Asserted: std between 0.5 and 3 mean steps (a bounded random walk of the step size, per
    trial: a sliding mode that held τ̂ or wandered off would fall outside), the two measured
    ranges within ±30 % (the trials are exactly reproducible in float64; the slack is for a
    different noise stream or XLA version), |bias| < 1 ms, and every trial inside band_tau."""
    G = np.repeat([5e-3, 1e-2], B // 2)
    fixed = dict(dtype="float64", dt=DT, tau_max=TAU_MAX, duration=DURATION, tau=0.1,
                 tau_hat0=0.04, noise_std=params.PAPER_NOISE_STD, noise_bound=0.02,
                 w_source="oracle", tau_known=0, **LITERAL)
    _, out, s = run_block(fixed, dict(G=G))
    assert np.all(np.isfinite(out["t_tau"])) and out["stable"].all()
    late = s["tau_hat"][s["t"] >= 4.0]
    std = late.std(axis=0)
    step = np.array([np.abs(np.diff(late[:, i]))[np.diff(late[:, i]) != 0].mean()
                     for i in range(B)])
    ratio = std / step
    assert np.all((0.5 < ratio) & (ratio < 3.0)), ratio
    lo = std[:8]
    hi = std[8:]
    assert np.all((0.7 * 0.18e-3 < lo) & (lo < 1.3 * 0.19e-3)), lo
    assert np.all((0.7 * 0.28e-3 < hi) & (hi < 1.3 * 0.29e-3)), hi
    assert np.all(np.abs(late.mean(axis=0) - 0.1) < 1e-3)
    assert np.all(np.abs(late - 0.1) < 0.005)

