"""The integrators (issue 15): Heun's order on closed forms, its exact stability boundary on
the observer's delay equation, and `integrator` as a sweep axis.

Every simulation here runs one block of B = 16 trials whose dt differs per trial (dt is a
traced parameter: one compilation per integrator, whatever the dts), recorded every step.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from jaxsim.analysis import theory
from jaxsim.engine import record
from jaxsim.model import params, paths
from jaxsim.model.keys import trial_key

B = 16
DTS = np.array([2e-3, 1e-3, 5e-4])


def run_block(integrator: str, fixed: dict, per_trial: dict):
    """B trials (``per_trial``: [B] arrays), recorded every step. Returns the resolved fixed
    parameters and the samples (leaves [n, B])."""
    r = params.resolve({**fixed, "integrator": integrator})
    arr = {**r, **{k: np.asarray(v, float) for k, v in per_trial.items()}}
    static = params.static_for(arr)
    p = params.Params(*(np.broadcast_to(np.asarray(arr[k], float), (B,))
                        for k in params.TRACED_KEYS))
    keys = trial_key(0, jnp.arange(B, dtype=jnp.uint32))
    _, rec = record.record(static, 1, p, keys)
    return r, rec


def _lanes(dts):
    """B lanes: dts repeated (the last lanes repeat the first dt)."""
    return np.resize(np.repeat(dts, 1), B)


# ----------------------------------------------------------------- the closed-form tracking case
def tracking_errors(integrator: str, duration: float = 1.0):
    """max |e − e_exact| of x and y per dt, where e'' + k2 e' + k1 e = 0 (poles −10, −15):
    τ̂ = τ, no noise, ê = 0 (the observer is exact, so the loop is the linearised one)."""
    dt = _lanes(DTS)
    r, rec = run_block(integrator, dict(tau_known=1, noise_std=0.0, dtype="float64",
                                        duration=duration), {"dt": dt})
    f = paths.reference("bezier", record.params_of(r), jnp.asarray(0.0))
    theta0 = float(paths.heading(f)) + np.deg2rad(r["e0_theta_deg"])
    v0 = float(paths.speed(f))
    k = np.asarray(rec.k)
    out = np.empty((len(DTS), 2))
    for i in range(len(DTS)):
        n = int(round(duration / DTS[i]))
        t = k[:n] * DTS[i]
        p_i = record.params_of({**r, "dt": DTS[i]})
        ref = paths.reference("bezier", p_i, jnp.asarray(t))
        for c, (pos, pos_r, de0) in enumerate(
                ((rec.q.x, ref.x, float(f.dx) - v0 * np.cos(theta0)),
                 (rec.q.y, ref.y, float(f.dy) - v0 * np.sin(theta0)))):
            e = np.asarray(pos_r) - np.asarray(pos)[:n, i]
            a = (15 * e[0] + de0) / 5
            exact = a * np.exp(-10 * t) + (e[0] - a) * np.exp(-15 * t)
            out[i, c] = np.max(np.abs(e - exact))
        # the observer is exact: x̂ = x to rounding (Heun's stages round alike but not
        # identically; 1e-12 m is 1e4 ulps of the 2 m path)
        np.testing.assert_allclose(np.asarray(rec.qh.x)[:n, i], np.asarray(rec.q.x)[:n, i],
                                   rtol=0, atol=1e-12)
    return out


@pytest.mark.slow
def test_heun_is_second_order_on_the_closed_form_tracking_case():
    """Fitted order of Heun 2 ± 0.1 (measured 2.00 and 2.06 for x and y), and its error at
    dt = 1 ms 100× below Euler's (measured 2.0e-6 against 3.4e-4 m: test_loop.py)."""
    errs = tracking_errors("heun")
    for c in range(2):
        fit = stats.linregress(np.log(DTS), np.log(errs[:, c]))
        assert 1.9 < fit.slope < 2.1, fit
    assert errs[1].max() < 5e-6


# ----------------------------------------------------------------- the linear observer channel
def _steps_solution(e0, L, tau, t):
    """e' = −L e(t − τ) with the constant history e0 on [−τ, 0], by the method of steps:
    e(t) = e0 Σ_{j=0}^{m} (−L)^j (t − (j − 1)τ)^j / j!, m = ⌊t/τ⌋ + 1 (exact)."""
    t = np.asarray(t, float)
    m = int(np.floor(t.max() / tau)) + 1
    total = np.zeros_like(t)
    for j in range(m + 1):
        x = np.maximum(t - (j - 1) * tau, 0.0)
        total += (-L) ** j * x ** j / math.factorial(j)
    return e0 * total


@pytest.mark.slow
@pytest.mark.parametrize("integrator, lo, hi", [("euler", 0.9, 1.1), ("heun", 1.9, 2.1)])
def test_observer_channel_order(integrator, lo, hi):
    """θ̃' = −L3 θ̃(t − τ) (τ̂ = τ, no noise, ê_θ = 2°, L3 τ = 1, τ = 0.1 s), against the
    method-of-steps solution over 1 s: the fitted order is 1 for Euler and 2 for Heun (± 0.1),
    for dt ∈ {2, 1, 0.5} ms (τ/dt whole) and for τ/dt = 25.5, 50.5, 100.5 (the same
    fraction at each dt, so that the interpolation's error constant is the same): linear
    interpolation of the delay line is second order and does not lower Heun's order.
    (With a fraction that changes with dt the fit is pre-asymptotic: 1.73 for τ = 0.1003 s.)"""
    dt = np.resize(np.r_[DTS, 0.1 / np.array([25.5, 50.5, 100.5])], B)
    tau = np.full(B, 0.1)
    fixed = dict(tau_known=1, noise_std=0.0, dtype="float64", duration=1.0, eh0_theta_deg=2.0)
    _, rec = run_block(integrator, fixed, {"dt": dt, "tau": tau, "L3": 1.0 / tau})
    e = np.asarray(rec.q.theta) - np.asarray(rec.qh.theta)
    k = np.asarray(rec.k)
    for lanes in (np.arange(3), np.arange(3, 6)):
        err = []
        for i in lanes:
            n = int(round(1.0 / dt[i]))
            exact = _steps_solution(np.deg2rad(-2.0), 1.0 / tau[i], tau[i], k[:n] * dt[i])
            err.append(np.max(np.abs(e[:n, i] - exact)))
        fit = stats.linregress(np.log(dt[lanes]), np.log(err))
        assert lo < fit.slope < hi, (tau[lanes[0]], err, fit)


# ----------------------------------------------------------------- Heun's stability boundary
def test_heun_boundary_closed_forms():
    """Whole N: 2N tan(π/(4N)) = π/2 + π³/(96N²) + O(N⁻⁴), above π/2 (Euler's is below)."""
    N = np.array([1, 2, 10, 100, 150])
    b = theory.heun_boundary_LT(N)
    np.testing.assert_allclose(b, 2 * N * np.tan(np.pi / (4 * N)), rtol=1e-15)
    assert float(b[0]) == pytest.approx(2.0, rel=1e-15)  # N = 1: z² + (a/2 − 1)z + a/2
    assert np.all(b > np.pi / 2) and np.all(theory.euler_boundary_LT(N) < np.pi / 2)
    # the N⁻² approach to π/2, to its next term (π⁵/(2560 N⁴) relative to the step count)
    big = N[2:]
    np.testing.assert_allclose(b[2:] - np.pi / 2, np.pi ** 3 / (96 * big ** 2), rtol=0.01)
    assert float(theory.heun_boundary_L(0.0, 1e-3)) == pytest.approx(2000.0, rel=1e-15)
    assert float(theory.heun_boundary_L(0.1, 1e-3)) * 0.1 == pytest.approx(
        float(theory.heun_boundary_LT(100)), rel=1e-15)


@settings(max_examples=12, deadline=None)
@given(st.one_of(st.integers(0, 150).map(float), st.floats(0.0, 150.0)))
def test_heun_boundary_is_where_the_dominant_root_leaves_the_unit_circle(N):
    """Just below the returned critical a every root of Heun's characteristic polynomial is
    inside the unit circle, just above one is outside (±1e-6 relative, far above the
    boundary's own accuracy: bisection to 1e-16 rad, Newton-polished roots); and on a grid of
    a below the boundary all are inside (no earlier crossing)."""
    dt = 1e-3
    tau = N * dt
    Lc = float(theory.heun_boundary_L(tau, dt))

    def radius(L):
        return np.abs(theory.discrete_roots(L, tau, dt, "heun")).max()

    assert radius(Lc * (1 - 1e-6)) < 1 < radius(Lc * (1 + 1e-6))
    assert all(radius(Lc * u) < 1 for u in np.linspace(0.05, 0.95, 7))


def test_heun_fractional_boundary_joins_the_whole_step_values():
    for n in (1, 2, 10, 100):
        b = float(theory.heun_boundary_LT(n))
        assert float(theory.heun_boundary_LT(n + 1e-7)) == pytest.approx(b, abs=1e-5)
        assert float(theory.heun_boundary_LT(n - 1e-7)) == pytest.approx(b, abs=1e-5)


def _heun_recursion(e0, a, N, n_steps):
    """e_{k+1} = e_k − (a/2)[e(t_k − τ) + e(t_{k+1} − τ)], linear interpolation, constant
    history e0, the predicted sample where the second read reaches t_{k+1} (N < 1)."""
    n = np.floor(N).astype(int)
    f = N - n
    e = np.empty((n_steps,) + np.shape(e0))
    e[0] = e0
    cols = np.arange(np.size(e0))

    def at(i):  # sample i, the constant history before 0
        return e[np.maximum(i, 0), cols]

    for k in range(n_steps - 1):
        d1 = (1 - f) * at(k - n) + f * at(k - n - 1)
        pred = e[k] - a * d1
        a2 = np.where(n == 0, pred, at(k + 1 - n))
        d2 = (1 - f) * a2 + f * at(k - n)
        e[k + 1] = e[k] - 0.5 * a * (d1 + d2)
    return e


@pytest.mark.slow
def test_heading_channel_follows_heuns_recursion_and_its_boundary():
    """τ̂ = τ, no noise, ê_θ = 1°, dt = 1 ms, 6 s: the simulated θ̃ *is* Heun's recursion (to
    rounding: n·eps·(|θ| + |θ̂| + 1) per run), and it decays below the exact boundary b(N)
    and grows above it, at ±0.25 in L·τ (|discrete_rate| ≥ 0.7/s there for N ≤ 150, a factor
    e^3.5 over 5 s; asserted: a factor e between the start and the last second). Trials:
    N ∈ {10, 10.5, 40, 150} whole and fractional; and, for N ∈ {10, 10.5, 12, 15}, halfway
    between Euler's boundary and π/2, where Euler grows and Heun decays (at 1.0–1.8/s)."""
    dt = 1e-3
    N = np.r_[np.tile([10.0, 10.5, 40.0, 150.0], 3), [10.0, 10.5, 12.0, 15.0]]
    b = theory.heun_boundary_LT(N)
    be = theory.euler_boundary_LT(N)
    LT = np.concatenate([b[:4] - 0.25, b[4:8] + 0.25, b[8:12] - 0.5,
                         0.5 * (be[12:] + np.pi / 2)])  # last 4: Euler unstable, Heun not
    tau = N * dt
    L = LT / tau
    assert np.all(theory.discrete_rate(L[12:], tau[12:], dt) > 0)  # Euler grows there
    fixed = dict(tau_known=1, noise_std=0.0, dtype="float64", duration=6.0, eh0_theta_deg=1.0,
                 tau_max=0.16, dt=dt)
    _, rec = run_block("heun", fixed, {"tau": tau, "L3": L})
    theta, theta_h = np.asarray(rec.q.theta), np.asarray(rec.qh.theta)
    with np.errstate(invalid="ignore"):  # a grown trial's state runs on to inf
        e = theta - theta_h
    alive = np.asarray(rec.alive).astype(bool)
    ref = _heun_recursion(e[0], L * dt, N, e.shape[0])
    peak = lambda x: np.where(alive, np.abs(x), 0).max(axis=0)  # noqa: E731
    tol = e.shape[0] * np.finfo(float).eps * (peak(theta) + peak(theta_h) + 1 + peak(ref))
    assert np.all(np.where(alive, np.abs(e - ref), 0).max(axis=0) <= tol)
    rate = theory.discrete_rate(L, tau, dt, "heun")
    assert np.all((rate < 0) == (LT < b))
    late = np.where(np.isfinite(e), np.abs(e), np.inf)[-1000:].max(axis=0)
    e0 = np.abs(e[0])
    grows = LT > b
    assert np.all(late[grows] >= math.e * e0[grows]), late / e0
    assert np.all(late[~grows] <= e0[~grows] / math.e), late / e0


# ----------------------------------------------------------------- `integrator` as a sweep axis
@pytest.mark.slow
def test_integrator_is_a_sweep_axis_compiled_once_per_value(tmp_path):
    """A study with an `integrator` axis: one compilation per value, and the stable verdict
    of each cell is the theory's for its scheme: at N = 10 (τ = 10 ms, dt = 1 ms) the L3
    values lie below Euler's boundary (1.4946), between the two (Heun's is 1.5740), and
    above Heun's, with ê_θ = 10° (the only excitation: an unstable channel grows beyond the
    0.1 rad band within the run, a stable one decays into it)."""
    from jaxsim.engine import blocks, study
    from jaxsim.engine.plan import plan
    from jaxsim.engine.sweep import execute
    import h5py

    LT = np.array([1.3, 1.535, 1.9])
    doc = {"name": "integrators", "trials_per_cell": 16,
           "params": {"tau_known": 1, "tau": 0.01, "tau_max": 0.02, "tau_hat0": 0.01,
                      "duration": 8.0,
                      "noise_std": 0.0, "eh0_theta_deg": 10.0, "e0_x": 0.0,
                      "e0_theta_deg": 0.0},
           "grid": {"integrator": ["euler", "heun"], "L3": (LT / 0.01).tolist()}}
    pl = plan(study.from_dict(doc), block=16)
    before = blocks.TRACES["count"]
    out = tmp_path / "s.h5"
    assert execute(pl, out, False, 16, 1, False)
    assert blocks.TRACES["count"] - before == 2
    with h5py.File(out) as f:
        stable = f["stable_fraction"][()]
    expect = np.array([LT < float(theory.euler_boundary_LT(10)),
                       LT < float(theory.heun_boundary_LT(10))], float)
    np.testing.assert_array_equal(stable, expect)


def test_integrator_is_validated():
    from jaxsim.errors import JaxsimError

    with pytest.raises(JaxsimError, match="integrator='rk4' is not allowed; integrator must "
                                          "be one of 'euler', 'heun'"):
        params.resolve({"integrator": "rk4"})
    assert params.resolve({})["integrator"] == "euler"
    assert "integrator" in params.STATIC_KEYS


@pytest.mark.slow
@pytest.mark.parametrize("frame_rate", [0.0, 50.0])
def test_heun_block_results_do_not_depend_on_the_read_path(frame_rate):
    """Heun's second stage reuses the first stage's taps while τ̂'s whole part moves by 0 or
    +1 step in every trial of the block, and gathers every tap otherwise (loop.History).
    A trial whose τ̂ jumps by many steps per step (G = 50, τ̂(0) = 0, noise) sends its block
    down the gathering path at some steps: its neighbours' outcomes are the same, bit for
    bit, as in a block without it. With the defaults: implicit sign step and central w'
    (whose fourth w sample the reuse takes from the first stage); with frame_rate = 50 Hz
    also the held frames compared at their capture time (the second stage reads one step
    further back)."""
    G = np.full(B, 0.02)
    jumpy = G.copy()
    jumpy[-1] = 50.0
    hat0 = np.full(B, 0.04)
    hat0[-1] = 0.0
    # released at hold_until (release_band = inf), so that the jumpy trial jumps at the start
    r = params.resolve(dict(integrator="heun", duration=2.0, dtype="float64",
                            frame_rate=frame_rate, release_band=float("inf")))
    assert (r["sign_step"], r["dw_scheme"], r["frame_age"]) == ("implicit", "central",
                                                                "compensated")
    outs, moves = [], []
    for g in (G, jumpy):
        arr = {**r, "G": g, "tau_hat0": hat0}
        static = params.static_for(arr)
        p = params.Params(*(np.broadcast_to(np.asarray(arr[k], float), (B,))
                            for k in params.TRACED_KEYS))
        keys = trial_key(0, jnp.arange(B, dtype=jnp.uint32))
        out, rec = record.record(static, 1, p, keys)
        outs.append(out)
        moves.append(np.abs(np.diff(np.asarray(rec.tau_hat), axis=0)) / r["dt"])  # steps
    a, b = ({k: np.asarray(v) for k, v in o._asdict().items()} for o in outs)
    # the jumpy trial moves τ̂ by more than 3 dt in one step, several times (the reuse path
    # needs at most 1 dt between the stages); no trial of the other block does (measured,
    # without / with frames: 8 / 9 such steps, up to 19 / 47 dt; the other block's largest
    # move 1.1 / 1.5 dt)
    assert moves[0].max() < 3
    assert (moves[1][:, -1] > 3).sum() >= 3
    for k in a:
        np.testing.assert_array_equal(a[k][:-1], b[k][:-1], err_msg=k)
