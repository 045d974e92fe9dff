"""The hand-written NumPy and Numba baselines (jaxsim.bench.baselines) against the JAX engine.

Bit-equality is not asked (other libm, other operation fusion). Tolerances:
- noise off: ``stable`` and ``diverged`` identical for every trial; t_conv and t_div within one
  step dt (a band crossing may move by one sample through last-bit differences); +inf equal.
  On runs that converge, final τ̂ within 1e-4 s (τ̂ chatters around τ with steps of
  G·|w'|·dt ≈ 1e-5 s; rounding shifts the chattering phase; 1e-4 is 2 % of band_tau); rms_error
  within 2 % and peak_v / peak_w within 0.1 % (the circle, w' ≈ 0, is the least
  well-conditioned: there the estimator's sign decisions amplify last-bit differences).
  The unstable observer case (L = 25, Lτ = 2.5 > π/2) is chaotic: only stable / diverged and
  whether t_conv, t_div are finite are compared (with the implicit sign step both engines
  diverge, 10 steps apart, at 2.6 s).
- noise on (paper noise, same stream): the sliding-mode estimator is chaotic with noise, so trials may differ, so ensemble statistics:
  stable fraction equal; median t_conv within 5·dt (the spread q90 − q50 is ≈ 20 ms); median
  final τ̂ within 0.5 ms (a tenth of band_tau; its spread across trials is ≈ 0.25 ms).
"""

from __future__ import annotations

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jaxsim.bench import baselines
from jaxsim.model import loop, noise, params
from jaxsim.model.keys import trial_key

# The baselines are the benchmark's: their agreement with the engine runs with the benchmarks
# (the bench tier), each Numba kernel compiling for tens of seconds.
pytestmark = pytest.mark.bench

N = 16  # trials (one LANES block); noise off makes them identical but exercises the batching
DURATION = 3.0
DT = 1e-3

CASES = {  # name → parameter overrides (all: duration 3 s, dt 1 ms)
    "bezier_f32": dict(),
    "eight_eh0_f32": dict(trajectory="eight", eh0_theta_deg=5.0),
    "circle_filter_f32": dict(trajectory="circle", tau_hat0=0.12, dw_filter=0.01),
    "bezier_known_tau_f32": dict(tau_known=1.0, e0_y=-0.1),
    "diverge_k1_f32": dict(k1=1e6),  # forward Euler unstable: |1 + dt·λ| > 1
    "unstable_L25_f32": dict(L=25.0),  # Lτ > π/2: observer unstable, never converges
    "circle_f64": dict(trajectory="circle", dtype="float64"),
    "bezier_f64": dict(dtype="float64", e0_theta_deg=-30.0),
}
CHAOTIC = {"unstable_L25_f32"}


# the baselines release τ̂ at hold_until alone (release_band = inf), not by the transient rule
NO_RELEASE = {"release_band": float("inf")}


def resolved(name: str, **extra) -> dict:
    return params.resolve(dict(duration=DURATION, dt=DT, noise_std=0.0, **NO_RELEASE,
                               **CASES[name], **extra))


_jit_run = jax.jit(loop.run, static_argnums=0)
_cache: dict = {}


def jax_run(r: dict, n: int, seed: int = 0) -> dict:
    key = (tuple(sorted((k, str(v)) for k, v in r.items())), n, seed)
    if key not in _cache:
        static = params.static_for(r)
        P = params.Params(*(r[k] for k in params.TRACED_KEYS))
        keys = trial_key(seed, jnp.arange(loop.padded(n), dtype=jnp.uint32))
        out = _jit_run(static, P, keys)
        _cache[key] = {k: np.asarray(getattr(out, k))[:n] for k in out._fields}
    return _cache[key]


def no_unit_uniform(seed: int, n: int, n_steps: int) -> bool:
    """True if no float32 uniform of these trials/steps is exactly 1.0 (see the known issue)."""
    keys = baselines.trial_keys(seed, np.arange(n, dtype=np.uint32))
    for c in range(noise.CHANNELS):
        for s0 in range(0, n_steps, 4096):
            steps = np.arange(s0, min(s0 + 4096, n_steps), dtype=np.uint32)
            cnt = steps * np.uint32(3) + np.uint32(c)
            c1 = baselines._lowbias32(cnt)
            c2 = baselines._lowbias32(cnt ^ np.uint32(0x9E3779B9))
            h = baselines._lowbias32(baselines._lowbias32(keys[:, None] ^ c1) ^ c2)
            if np.any((h >> np.uint32(8)) == np.uint32(2**24 - 1)):  # (2^24 − 0.5) → 2^24 in f32
                return False
    return True


# On the circle w_r' = 0: the delay is unidentifiable (Remark 4) and the estimator's hold
# decision |w'| < dw_hold is taken on rounding residue, so last-bit differences between libm
# and jaxsim's polynomial sin/cos move the settling by a few steps (measured: 2 in float64;
# float32 and the other paths agree within 1 step).
STEPS_TOL = {"circle_f64": 3}


def check_noise_off(name: str, got: dict, ref: dict, dt: float, growth: bool = True) -> None:
    np.testing.assert_array_equal(got["diverged"], ref["diverged"], err_msg=name)
    np.testing.assert_array_equal(got["stable"], ref["stable"], err_msg=name)
    for field in ("t_conv", "t_div"):
        a, b = got[field].astype(float), ref[field].astype(float)
        assert np.array_equal(np.isinf(a), np.isinf(b)), (name, field, a, b)
        fin = np.isfinite(b)
        if name in CHAOTIC:  # when an exponential growth crosses 10 m is chaotic: 1e-2 s apart
            continue
        steps = np.abs(np.rint(a[fin] / dt) - np.rint(b[fin] / dt))  # k·dt is rounded in f32
        assert np.all(steps <= STEPS_TOL.get(name, 1)), (name, field, a, b)
    if name in CHAOTIC:
        return
    np.testing.assert_allclose(got["final_tau_hat"], ref["final_tau_hat"], rtol=0, atol=1e-4,
                               err_msg=name)
    ok = ref["stable"]
    np.testing.assert_allclose(got["rms_error"][ok], ref["rms_error"][ok], rtol=0.02, err_msg=name)
    for field in ("peak_v", "peak_w", "peak_error"):
        np.testing.assert_allclose(got[field][ok], ref[field][ok], rtol=1e-3, err_msg=name)
    # growth_rate: the same windows and weights (rounding differs: f32 sums of logs)
    if growth:
        np.testing.assert_allclose(got["growth_rate"][ok], ref["growth_rate"][ok], rtol=0.02,
                                   atol=1e-3, err_msg=name)
    else:  # only its sign: a decaying observer error decays in both
        assert np.array_equal(got["growth_rate"][ok] < 0, ref["growth_rate"][ok] < 0), name


def test_cases_cover_stable_and_diverged():
    outs = {name: jax_run(resolved(name), N) for name in ("bezier_f32", "diverge_k1_f32",
                                                          "unstable_L25_f32")}
    assert outs["bezier_f32"]["stable"].all()
    assert outs["diverge_k1_f32"]["diverged"].all()
    assert not outs["unstable_L25_f32"]["stable"].any()


@pytest.mark.parametrize("name", list(CASES))
def test_numpy_matches_jax_noise_off(name):
    r = resolved(name)
    assert no_unit_uniform(0, N, int(DURATION / DT))
    got = baselines.numpy_run(r, N, seed=0)
    assert set(got) == set(baselines.FIELDS)
    assert got["t_conv"].dtype == np.dtype(r["dtype"])
    check_noise_off(name, got, jax_run(r, N), DT)


def test_numba_matches_jax_noise_off():
    pytest.importorskip("numba")
    for dtype in ("float32", "float64"):
        assert baselines.numba_compile(dtype) >= 0.0
        assert baselines.numba_compile(dtype) == 0.0  # compiled once, reused
    for name in CASES:
        r = resolved(name)
        got = baselines.numba_run(r, N, seed=0)
        assert got["t_conv"].dtype == np.dtype(r["dtype"])
        check_noise_off(name, got, jax_run(r, N), DT)


@pytest.mark.parametrize("engine", ["numpy", "numba"])
def test_noise_on_ensemble(engine):
    if engine == "numba":
        pytest.importorskip("numba")
    run = baselines.numpy_run if engine == "numpy" else baselines.numba_run
    n = 64
    r = params.resolve(dict(duration=DURATION, dt=DT, **NO_RELEASE))  # paper noise, float32
    ref, got = jax_run(r, n, seed=3), run(r, n, seed=3)
    assert got["stable"].mean() == ref["stable"].mean()
    assert ref["stable"].mean() > 0.9  # a meaningful ensemble
    assert abs(np.median(got["t_conv"]) - np.median(ref["t_conv"])) <= 5 * DT
    assert abs(np.median(got["final_tau_hat"]) - np.median(ref["final_tau_hat"])) <= 5e-4
    # the noise changes the outcome: not the noise-off number for every trial
    assert np.std(ref["final_tau_hat"]) > 0 and np.std(got["final_tau_hat"]) > 0


def test_noise_port_bit_identical():
    idx = np.array([0, 1, 2, 449, 1000, 2**20, 2**32 - 1], dtype=np.uint32)
    for seed in (0, 1, 12345, 2**32 - 1):
        kj = np.asarray(trial_key(seed, jnp.asarray(idx)))
        kn = baselines.trial_keys(seed, idx)
        np.testing.assert_array_equal(kn, kj)
        for step in (0, 1, 4475, 10**6, 2**31 + 5):
            for c in range(noise.CHANNELS):
                for dt, rtol in ((np.float32, 1e-6), (np.float64, 1e-13)):
                    uj = np.asarray(noise.uniform(jnp.asarray(kj), step, c, dt))
                    un = baselines.uniform(kn, step, c, dt)
                    assert un.dtype == dt
                    np.testing.assert_array_equal(un.view(np.uint8), uj.view(np.uint8))
                    # the normal: XLA's erf_inv polynomials, other log1p/FMA: a few ulps
                    nj = np.asarray(noise.clipped_normal(jnp.asarray(kj), step, c, dt(0.03),
                                                         dt(np.inf), dt))
                    nn = baselines.clipped_normal(kn, step, c, 0.03, np.inf, dt)
                    fin = np.isfinite(nj)
                    np.testing.assert_array_equal(fin, np.isfinite(nn))
                    np.testing.assert_allclose(nn[fin], nj[fin], rtol=rtol, atol=0)


def test_noise_port_statistics():
    keys = baselines.trial_keys(0, np.arange(4096, dtype=np.uint32))
    z = np.concatenate([baselines.clipped_normal(keys, s, c, 1.0, np.inf, np.float64)
                        for s in range(8) for c in range(3)])
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02
    n = np.concatenate([baselines.clipped_normal(keys, s, 0, params.PAPER_NOISE_STD, 0.02,
                                                 np.float32) for s in range(8)])
    assert abs(np.mean(np.abs(n) == np.float32(0.02)) - 0.528) < 0.02  # 52.8 % measured by a prototype


def test_float32_uniform_never_reaches_one():
    """Regression: with 24 bits, (2^24 − 1) + 0.5 rounded to 2^24 in float32, u = 1.0 and
    erf_inv(1) = inf: 0·inf = nan with noise off (a spurious divergence at seed 0, trial 449,
    step 4475, channel θ). With 23 bits the largest u is 1 − 2^-24, exact in float32."""
    assert np.float32((2**23 - 1) + 0.5) * np.float32(2.0**-23) < 1.0
    key = trial_key(0, jnp.uint32(449))  # seed 0, trial 449, step 4475, channel θ
    u = float(noise.uniform(key, 4475, 2, np.float32))
    n = float(noise.clipped_normal(key, 4475, 2, np.float32(0), np.float32(0.02), np.float32))
    assert u < 1.0 and n == 0.0


def test_per_trial_delays_match_jax_noise_off():
    """--axis tau: every trial its own τ (a per-trial gather of the measurement line in the
    engine, per-trial taps in the baselines); same tolerances as with a shared τ. τ ≤ 0.11 s:
    there τ̂ has settled within the 3 s (nearer tau_max it is still moving, and the final-τ̂
    tolerance, made for settled estimates, does not apply). growth_rate by its sign only:
    noise-free, the observer error of these runs decays to rounding level, where the rate
    measures rounding residue (measured −2 … −22 /s, up to 15 /s apart between engines)."""
    taus = np.linspace(0.05, 0.11, N)
    r = resolved("bezier_f32")
    ref = jax_run(dict(r, tau=taus.astype(np.float32)), N)
    assert len(set(np.round(ref["final_tau_hat"], 3))) > 4  # the trials did differ
    check_noise_off("numpy per-trial tau", baselines.numpy_run(r, N, per_trial={"tau": taus}),
                    ref, DT, growth=False)
    if baselines.HAVE_NUMBA:
        for structure in baselines.STRUCTURES:
            got = baselines.numba_run(r, N, 0, structure, "hash", per_trial={"tau": taus})
            check_noise_off(f"numba {structure} per-trial tau", got, ref, DT, growth=False)


def test_numba_loop_structures_agree_bit_for_bit_with_noise():
    """Time outer with a prange over trials computes, trial by trial, the same operations as
    trials outer: the same bits, paper noise on, per-trial G."""
    pytest.importorskip("numba")
    r = params.resolve(dict(duration=1.0, dt=DT, trajectory="eight", **NO_RELEASE))
    G = params.DEFAULT_G * np.geomspace(0.5, 2.0, 32)
    a = baselines.numba_run(r, 32, 5, "trials", "hash", per_trial={"G": G})
    b = baselines.numba_run(r, 32, 5, "steps", "hash", per_trial={"G": G})
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    baselines.numba_run(r, 16, 5, "steps", "hash")  # shared G, another trial count
    for structure in ("trials", "steps"):  # the timed call never recompiles (bench)
        assert len(baselines._kernel("float32", structure, "hash").signatures) == 1


def test_numba_with_numpys_generator_has_the_engines_statistics():
    """np.random is another stream of the same clipped normal: ensemble statistics only, with
    the tolerances of test_noise_on_ensemble widened to sampling spread (64 trials: stable
    fraction ± 0.1, median t_conv ± 20 ms, median final τ̂ ± 1 ms)."""
    pytest.importorskip("numba")
    n = 64
    r = params.resolve(dict(duration=DURATION, dt=DT, **NO_RELEASE))
    ref, got = jax_run(r, n, seed=3), baselines.numba_run(r, n, 3, "trials", "numpy")
    assert abs(got["stable"].mean() - ref["stable"].mean()) <= 0.1
    assert abs(np.median(got["t_conv"]) - np.median(ref["t_conv"])) <= 20 * DT
    assert abs(np.median(got["final_tau_hat"]) - np.median(ref["final_tau_hat"])) <= 1e-3
    assert np.std(got["final_tau_hat"]) > 0


def test_tuned_kernel_matches_jax_noise_off():
    """The tuned Numba kernel (tables per step, polynomial sin/cos, FMAs): every case, both
    dtypes, with the tolerances of the plain kernels; a generator or option it lacks is
    refused."""
    pytest.importorskip("numba")
    for name in CASES:
        r = resolved(name)
        got = baselines.numba_run(r, N, 0, "tuned", "hash")
        assert set(got) == set(baselines.FIELDS)
        assert got["t_conv"].dtype == np.dtype(r["dtype"])
        check_noise_off(name, got, jax_run(r, N), DT)
    with pytest.raises(ValueError):
        baselines.numba_run(resolved("bezier_f32"), N, 0, "tuned", "numpy")
    with pytest.raises(ValueError):
        baselines.numba_run(resolved("bezier_f32"), N, 0, "trials", "hash", options=("libm",))


def test_tuned_kernel_follows_the_engine_trial_by_trial_with_noise():
    """With the paper's noise (the same counter-hash stream) and the engine's polynomial
    sin/cos, the tuned kernel follows the engine trial by trial, not only in distribution
    (measured at seed 3, 64 trials: the same t_conv and final τ̂ for every trial). Asked here:
    the same stable set, and t_conv within 5 steps and final τ̂ within 1e-4 s for 90 % of the
    trials (the estimator is chaotic with noise: a last-bit difference may move one)."""
    pytest.importorskip("numba")
    n = 64
    r = params.resolve(dict(duration=DURATION, dt=DT, **NO_RELEASE))
    ref, got = jax_run(r, n, seed=3), baselines.numba_run(r, n, 3, "tuned", "hash")
    np.testing.assert_array_equal(got["stable"], ref["stable"])
    assert np.mean(np.abs(got["t_conv"] - ref["t_conv"]) <= 5 * DT) >= 0.9
    assert np.mean(np.abs(got["final_tau_hat"] - ref["final_tau_hat"]) <= 1e-4) >= 0.9
