"""Hand-written reference implementations of the closed loop of :mod:`jaxsim.model.loop`, for
benchmarks and cross-checks: what a careful NumPy user and a typical Numba user would write.

Both compute exactly the model of :func:`jaxsim.model.loop.run` for ``w_source = "oracle"``,
no camera frames, jitter or actuator limits, and scalar parameters (one value of every
parameter for the whole ensemble; trials differ only by their noise stream): the same step
order, forward Euler, ring-buffer delay lines read by linear interpolation with the constant
pre-start histories, the same delay estimator (hold_until, dw_hold, projection onto
[0, tau_max], dw_filter, both ``sign_step`` and both ``dw_scheme`` discretisations, the held
noise of ``noise_rate``), the flatness controller with its v_min guard, and the metrics of
:mod:`jaxsim.model.metrics` (divergence freezes a trial). The noise is the counter hash of
:mod:`jaxsim.model.noise` (bit-identical uniforms; the inverse-CDF normal uses XLA's
erf_inv polynomials, so normals agree to a few ulps). Results are not bit-identical to the
JAX engine (other libm, other operation fusion), but with noise off they agree on ``stable``
for every trial and on ``t_conv`` within one step (``tests/test_baselines.py``).

- :func:`numpy_run`: a Python loop over time, NumPy-vectorised over trials, [slots, trials]
  buffers with one shared write head.
- :func:`numba_run`: a Numba kernel, ``prange`` over trials with the time loop inside each
  trial (per-trial ring buffers), libm sin/cos, or the time loop outside; or the tuned kernel
  (:func:`_tuned`: the same structure with the engine's algorithmic choices, the polynomial
  sin/cos of :mod:`jaxsim.model.trig` among them). Compiled once per dtype and reused;
  :func:`numba_compile` compiles ahead of timing and returns the compile time.

``noise_std = 0`` switches the noise off (no samples are drawn).
"""

from __future__ import annotations

import importlib.util
import math
import time
from typing import Any, Mapping

import numpy as np

from ..model.outcomes import OUTCOME_FIELDS
from ..model.params import delay_slots, n_steps, resolve
from ..model.paths import (BEZIER_CONTROL_POINTS, BEZIER_SEGMENT_TIME, BEZIER_SEGMENTS,
                           TRAJECTORIES)

# The outcome fields the baselines compute: all of the engine's but the per-channel mode_rate
# and the worst-case search's estimation-error diagnostics, which the throughput comparison
# does not need.
FIELDS = tuple(k for k in OUTCOME_FIELDS if k not in (
    "mode_rate", "peak_estimation_error", "peak_heading_estimation_error", "tau_error"))

__all__ = ["HAVE_NUMBA", "OUTCOME_FIELDS", "FIELDS", "numpy_run", "numba_run", "numba_compile",
           "trial_keys", "uniform", "clipped_normal", "erf_inv"]

HAVE_NUMBA = importlib.util.find_spec("numba") is not None

_GOLDEN = 0x9E3779B9
_M32 = 0xFFFFFFFF
CHANNELS = 3

# XLA's erf_inv (xla/client/lib/math.cc, ErfInv32 / ErfInv64: M. Giles, "Approximating the
# erfinv function", GPU Computing Gems Jade, 2011), which lax.erf_inv lowers to.
_ERFINV32_LT5 = (2.81022636e-08, 3.43273939e-07, -3.5233877e-06, -4.39150654e-06,
                 0.00021858087, -0.00125372503, -0.00417768164, 0.246640727, 1.50140941)
_ERFINV32_GE5 = (-0.000200214257, 0.000100950558, 0.00134934322, -0.00367342844,
                 0.00573950773, -0.0076224613, 0.00943887047, 1.00167406, 2.83297682)
_ERFINV64_LT6_25 = (
    -3.6444120640178196996e-21, -1.685059138182016589e-19, 1.2858480715256400167e-18,
    1.115787767802518096e-17, -1.333171662854620906e-16, 2.0972767875968561637e-17,
    6.6376381343583238325e-15, -4.0545662729752068639e-14, -8.1519341976054721522e-14,
    2.6335093153082322977e-12, -1.2975133253453532498e-11, -5.4154120542946279317e-11,
    1.051212273321532285e-09, -4.1126339803469836976e-09, -2.9070369957882005086e-08,
    4.2347877827932403518e-07, -1.3654692000834678645e-06, -1.3882523362786468719e-05,
    0.0001867342080340571352, -0.00074070253416626697512, -0.0060336708714301490533,
    0.24015818242558961693, 1.6536545626831027356)
_ERFINV64_LT16 = (
    2.2137376921775787049e-09, 9.0756561938885390979e-08, -2.7517406297064545428e-07,
    1.8239629214389227755e-08, 1.5027403968909827627e-06, -4.013867526981545969e-06,
    2.9234449089955446044e-06, 1.2475304481671778723e-05, -4.7318229009055733981e-05,
    6.8284851459573175448e-05, 2.4031110387097893999e-05, -0.0003550375203628474796,
    0.00095328937973738049703, -0.0016882755560235047313, 0.0024914420961078508066,
    -0.0037512085075692412107, 0.005370914553590063617, 1.0052589676941592334,
    3.0838856104922207635)
_ERFINV64_GE16 = (
    -2.7109920616438573243e-11, -2.5556418169965252055e-10, 1.5076572693500548083e-09,
    -3.7894654401267369937e-09, 7.6157012080783393804e-09, -1.4960026627149240478e-08,
    2.9147953450901080826e-08, -6.7711997758452339498e-08, 2.2900482228026654717e-07,
    -9.9298272942317002539e-07, 4.5260625972231537039e-06, -1.9681778105531670567e-05,
    7.5995277030017761139e-05, -0.00021503011930044477347, -0.00013871931833623122026,
    1.0103004648645343977, 4.8499064014085844221)


# --------------------------------------------------------------------------------------------
# noise: the counter hash of jaxsim.noise, in NumPy


def _lowbias32_int(x: int) -> int:
    """lowbias32 on a Python int (for the per-step counters shared by all trials)."""
    x &= _M32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & _M32
    x ^= x >> 15
    x = (x * 0x846CA68B) & _M32
    return x ^ (x >> 16)


def _lowbias32(x: np.ndarray) -> np.ndarray:
    """lowbias32 on a uint32 array (wrapping multiplications)."""
    x = np.asarray(x, np.uint32)
    x = x ^ (x >> np.uint32(16))
    x = np.multiply(x, np.uint32(0x7FEB352D), dtype=np.uint32)
    x = x ^ (x >> np.uint32(15))
    x = np.multiply(x, np.uint32(0x846CA68B), dtype=np.uint32)
    return x ^ (x >> np.uint32(16))


def trial_keys(seed: int, trials) -> np.ndarray:
    """jaxsim.model.keys.trial_key(seed, trials) in NumPy (uint32)."""
    s = np.uint32(_lowbias32_int((int(seed) & _M32) ^ _GOLDEN))
    return _lowbias32(s ^ _lowbias32(np.asarray(trials, np.uint32)))


def _counters(step: int, channel: int) -> tuple[np.uint32, np.uint32]:
    counter = (int(step) * CHANNELS + int(channel)) & _M32
    return np.uint32(_lowbias32_int(counter)), np.uint32(_lowbias32_int(counter ^ _GOLDEN))


def uniform(keys, step: int, channel: int, dtype) -> np.ndarray:
    """jaxsim.model.noise.uniform, bit-identical: 23 bits, ((h >> 9) + 0.5) · 2⁻²³, so that the
    largest value 1 − 2⁻²⁴ is exact in float32 and never rounds to 1.0."""
    f = np.dtype(dtype).type
    c1, c2 = _counters(step, channel)
    h = _lowbias32(_lowbias32(np.asarray(keys, np.uint32) ^ c1) ^ c2)
    return ((h >> np.uint32(9)).astype(f) + f(0.5)) * f(2.0**-23)


def erf_inv(x: np.ndarray) -> np.ndarray:
    """XLA's erf_inv (float32 or float64 by the dtype of x), vectorised."""
    x = np.asarray(x)
    f = x.dtype.type
    with np.errstate(all="ignore"):
        w = -np.log1p((-x) * x)
        if x.dtype == np.float32:
            lt = w < f(5.0)
            a = np.asarray(_ERFINV32_LT5, f)
            b = np.asarray(_ERFINV32_GE5, f)
            ww = np.where(lt, w - f(2.5), np.sqrt(w) - f(3.0))
            p = np.where(lt, a[0], b[0])
            for i in range(1, 9):
                p = np.where(lt, a[i], b[i]) + p * ww
        else:
            a = np.asarray(_ERFINV64_LT6_25, f)
            b = np.asarray(_ERFINV64_LT16, f)
            c = np.asarray(_ERFINV64_GE16, f)
            lt6, lt16 = w < f(6.25), w < f(16.0)
            ww = np.where(lt6, w - f(3.125), np.sqrt(w) - np.where(lt16, f(3.25), f(5.0)))

            def coef(i):
                k = a[i]
                if i < 19:
                    k = np.where(lt6, k, b[i])
                if i < 17:
                    k = np.where(lt16, k, c[i])
                return k

            p = coef(0)
            for i in range(1, 17):
                p = coef(i) + p * ww
            for i in range(17, 19):
                p = np.where(lt16, coef(i) + p * ww, p)
            for i in range(19, 23):
                p = np.where(lt6, coef(i) + p * ww, p)
        r = p * x
        return np.where(np.abs(x) == f(1.0), x * np.finfo(f).max, r)


def clipped_normal(keys, step: int, channel: int, std, bound, dtype) -> np.ndarray:
    """jaxsim.model.noise.clipped_normal in NumPy."""
    f = np.dtype(dtype).type
    u = uniform(keys, step, channel, f)
    with np.errstate(all="ignore"):
        z = f(np.sqrt(2.0)) * erf_inv(f(2.0) * u - f(1.0))
        return np.clip(f(std) * z, -f(bound), f(bound))


# --------------------------------------------------------------------------------------------
# configuration shared by both baselines

_FP = ("dt", "tau", "tau_max", "tau_hat0", "tau_known", "G", "hold_until", "dw_hold",
       "dw_filter", "L1", "L2", "L3", "k1", "k2", "v_min", "noise_std", "noise_bound",
       "e0_x", "e0_y", "e0_theta_deg", "eh0_x", "eh0_y", "eh0_theta_deg",
       "eight_A", "eight_omega", "circle_R", "circle_omega",
       "band_pos", "band_theta", "band_tau", "diverge_pos", "noise_rate",
       # derived, in the dtype:
       "tau_frac", "alpha")
_I = {k: i for i, k in enumerate(_FP)}
_IP = ("n_scan", "n_k", "rms_from", "slots", "tau_whole", "traj", "noise_on", "implicit",
       "central")
_J = {k: i for i, k in enumerate(_IP)}
# indices as module constants (Numba freezes globals; it cannot type a dict)
_F_G = _I["G"]
_F_L1 = _I["L1"]
_F_L2 = _I["L2"]
_F_L3 = _I["L3"]
_F_ALPHA = _I["alpha"]
_F_BAND_POS = _I["band_pos"]
_F_BAND_TAU = _I["band_tau"]
_F_BAND_THETA = _I["band_theta"]
_F_CIRCLE_R = _I["circle_R"]
_F_CIRCLE_OMEGA = _I["circle_omega"]
_F_DIVERGE_POS = _I["diverge_pos"]
_F_DT = _I["dt"]
_F_DW_HOLD = _I["dw_hold"]
_F_E0_THETA_DEG = _I["e0_theta_deg"]
_F_E0_X = _I["e0_x"]
_F_E0_Y = _I["e0_y"]
_F_EH0_THETA_DEG = _I["eh0_theta_deg"]
_F_EH0_X = _I["eh0_x"]
_F_EH0_Y = _I["eh0_y"]
_F_EIGHT_A = _I["eight_A"]
_F_EIGHT_OMEGA = _I["eight_omega"]
_F_HOLD_UNTIL = _I["hold_until"]
_F_K1 = _I["k1"]
_F_K2 = _I["k2"]
_F_NOISE_BOUND = _I["noise_bound"]
_F_NOISE_STD = _I["noise_std"]
_F_NOISE_RATE = _I["noise_rate"]
_F_TAU = _I["tau"]
_F_TAU_FRAC = _I["tau_frac"]
_F_TAU_HAT0 = _I["tau_hat0"]
_F_TAU_KNOWN = _I["tau_known"]
_F_TAU_MAX = _I["tau_max"]
_F_V_MIN = _I["v_min"]
_P_N_K = _J["n_k"]
_P_N_SCAN = _J["n_scan"]
_P_NOISE_ON = _J["noise_on"]
_P_IMPLICIT = _J["implicit"]
_P_CENTRAL = _J["central"]
_P_RMS_FROM = _J["rms_from"]
_P_SLOTS = _J["slots"]
_P_TAU_WHOLE = _J["tau_whole"]
_P_TRAJ = _J["traj"]


def _prepare(resolved: Mapping[str, Any]) -> dict:
    """Scalars of a run in its dtype, as jaxsim.model.loop.cast / metrics.horizon see them."""
    for k, v in resolved.items():
        if np.ndim(v) != 0:
            raise ValueError(f"baselines take scalar parameters only; {k} has shape "
                             f"{np.shape(v)}")
    if resolved["w_source"] != "oracle":
        raise NotImplementedError("baselines implement w_source='oracle' only")
    for k, off in (("frame_rate", 0.0), ("tau_jitter", 0.0), ("v_max", math.inf),
                   ("w_max", math.inf), ("release_band", math.inf)):
        if resolved.get(k, off) != off:
            raise NotImplementedError(f"baselines do not implement {k} (only {k}={off})")
    traj = resolved["trajectory"]
    if traj not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {traj!r}")
    dtype = np.dtype(resolved["dtype"])
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, not {dtype}")
    f = dtype.type
    p = {k: f(resolved[k]) for k in _FP[:-2]}
    p["duration"], p["rms_window"] = f(resolved["duration"]), f(resolved["rms_window"])
    # static part, as params.static_for (in float64)
    dt64 = float(resolved["dt"])
    n_scan = int(n_steps(resolved["duration"], dt64, dtype.name))
    slots = delay_slots(max(float(resolved["tau"]), float(resolved["tau_max"])), dt64)
    # metrics.horizon, in the dtype
    n_k = max(int(np.rint(p["duration"] / p["dt"])), 1)
    window = max(int(np.rint(p["rms_window"] / p["dt"])), 1)
    rms_from = max(n_k - window, 0)
    # the measurement delay τ/dt as whole steps + fraction (delay_line.split_delay)
    d = p["tau"] / p["dt"]
    fl = np.floor(d)
    p["tau_frac"] = f(d - fl)
    p["alpha"] = f(p["dt"] / (p["dw_filter"] + p["dt"])) if p["dw_filter"] > 0 else f(1.0)
    ints = dict(n_scan=n_scan, n_k=n_k, rms_from=rms_from, slots=slots, tau_whole=int(fl),
                traj=TRAJECTORIES.index(traj), noise_on=int(p["noise_std"] != 0),
                implicit=int(resolved["sign_step"] == "implicit"),
                central=int(resolved["dw_scheme"] == "central"))
    return dict(f=f, dtype=dtype, p=p, ints=ints, trajectory=traj,
                ctrl=np.asarray(BEZIER_CONTROL_POINTS, dtype))


def _finalize_np(f, last_out, last_tau_out, div_step, peak_error, sum_sq, peak_v, peak_w,
                 tau_hat, dt, n_k, rms_from, log_growth, growth_weight) -> dict[str, np.ndarray]:
    """metrics.finalize."""
    inf = f(np.inf)
    diverged = div_step >= 0

    def settle(last):
        t = np.where(last < 0, f(0), (last + 1).astype(f) * dt)
        return np.where(diverged | (last >= n_k - 1), inf, t).astype(f)

    t_conv = settle(last_out)
    rms = np.sqrt(sum_sq / f(n_k - rms_from))
    m, second, last = _growth_windows(n_k)
    with np.errstate(all="ignore"):
        growth = (log_growth / (f(2) * growth_weight * (f(last - second) * dt))).astype(f) \
            if m > 0 else np.full_like(log_growth, np.nan)
    return dict(
        stable=~diverged & np.isfinite(t_conv),
        diverged=diverged,
        t_conv=t_conv,
        t_tau=settle(last_tau_out),
        t_div=np.where(diverged, div_step.astype(f) * dt, inf).astype(f),
        rms_error=np.where(diverged, inf, rms).astype(f),
        peak_error=peak_error.astype(f),
        final_tau_hat=tau_hat.astype(f),
        peak_v=peak_v.astype(f),
        peak_w=peak_w.astype(f),
        growth_rate=np.where(diverged, inf, growth).astype(f),
    )


def _growth_windows(n_k: int) -> tuple[int, int, int]:
    """metrics.growth_windows: (m, start of the second quarter, start of the last quarter)."""
    m = n_k // 4
    return m, m, n_k - m


def _growth_weight(j: int, m: int, f):
    """metrics.update's window weight (u(1 − u))², u = (j + ½)/m, in dtype f."""
    u = (f(j) + f(0.5)) / f(m)
    return (u * (f(1) - u)) ** 2


# --------------------------------------------------------------------------------------------
# (a) NumPy: Python time loop, vectorised over trials


def _reference_np(cfg, t):
    """paths.reference at the scalar time t (dtype scalars), same operation order."""
    f, p = cfg["f"], cfg["p"]
    trajectory = cfg["trajectory"]
    if trajectory == "eight":
        A, w = p["eight_A"], p["eight_omega"]
        wt, w2t = w * t, (f(2) * w) * t
        s, c, s2, c2 = np.sin(wt), np.cos(wt), np.sin(w2t), np.cos(w2t)
        ww = w * w
        return (A * s, (A * w) * c, ((-A) * ww) * s,
                (A / f(2)) * s2, (A * w) * c2, ((f(-2) * A) * ww) * s2)
    if trajectory == "circle":
        R, w = p["circle_R"], p["circle_omega"]
        s, c = np.sin(w * t), np.cos(w * t)
        ww = w * w
        return (R * s, (R * w) * c, ((-R) * ww) * s,
                R * (f(1) - c), (R * w) * s, (R * ww) * c)
    P = cfg["ctrl"]
    s = t / f(BEZIER_SEGMENT_TIME)
    fl = np.floor(s)
    u = s - fl
    i = int(fl) % BEZIER_SEGMENTS
    pts = [P[(i + j) % BEZIER_SEGMENTS] for j in range(4)]
    um = f(1) - u
    u2 = u * u
    u3 = u * u2
    b = ((um * (um * um)) / f(6), ((f(3) * u3 - f(6) * u2) + f(4)) / f(6),
         (((f(-3) * u3 + f(3) * u2) + f(3) * u) + f(1)) / f(6), u3 / f(6))
    db = ((-(um * um)) / f(2), (f(3) * u2 - f(4) * u) / f(2),
          ((f(-3) * u2 + f(2) * u) + f(1)) / f(2), u2 / f(2))
    ddb = (um, f(3) * u - f(2), f(1) - f(3) * u, u)
    T = BEZIER_SEGMENT_TIME

    def comb(wts, axis, scale):
        acc = wts[0] * pts[0][axis]
        for wj, pj in zip(wts[1:], pts[1:]):
            acc = acc + wj * pj[axis]
        return acc * f(scale)

    return (comb(b, 0, 1.0), comb(db, 0, 1 / T), comb(ddb, 0, 1 / T**2),
            comb(b, 1, 1.0), comb(db, 1, 1 / T), comb(ddb, 1, 1 / T**2))


def _hypot_np(a, b, f):
    """jnp.hypot's formula: max · sqrt(1 + (min/max)²)."""
    a, b = np.abs(a), np.abs(b)
    hi, lo = np.maximum(a, b), np.minimum(a, b)
    safe = np.where(hi == 0, f(1), hi)
    r = np.where(hi == 0, hi, hi * np.sqrt(f(1) + np.square(lo / safe)))
    return np.where(np.isposinf(a) | np.isposinf(b), f(np.inf), r)


def _wrap_np(a, f):
    """metrics.wrap_angle: π − remainder(π − a, 2π) (numpy's remainder = jnp.remainder)."""
    return f(np.pi) - np.remainder(f(np.pi) - a, f(2 * np.pi))


def numpy_run(resolved: Mapping[str, Any], n_trials: int, seed: int = 0,
              per_trial: Mapping[str, Any] | None = None) -> dict[str, np.ndarray]:
    """The closed loop of jaxsim.model.loop.run for ``n_trials`` trials, NumPy-vectorised over
    trials; returns arrays keyed by :data:`FIELDS`.
    ``per_trial``: optional [n] arrays ``tau`` and/or ``G``, one value per trial (a per-trial
    τ reads the measurement line by per-trial gathers)."""
    cfg = _prepare(resolved)
    f, p, I = cfg["f"], cfg["p"], cfg["ints"]
    n = int(n_trials)
    slots, mask = I["slots"], I["slots"] - 1
    tw, tf = I["tau_whole"], p["tau_frac"]
    ar = np.arange(n)
    tau_t, G_t = _per_trial(cfg, n, per_trial)
    by_trial = bool(per_trial and "tau" in per_trial)
    if by_trial:  # delay_line.split_delay per trial, and room for the longest delay
        d = tau_t / p["dt"]
        fl = np.floor(d)
        tw, tf = fl.astype(np.int64), (d - fl).astype(f)
        slots = delay_slots(max(float(np.max(tau_t)), float(p["tau_max"])), float(p["dt"]))
        mask = slots - 1
    col = ar if by_trial else slice(None)  # the measurement taps: gathers or rows
    dt = p["dt"]
    noise_on = bool(I["noise_on"])
    keys = trial_keys(seed, np.arange(n, dtype=np.uint32))
    std, bound = p["noise_std"], p["noise_bound"]
    deg = f(np.pi / 180)

    per_period = float(p["dt"] * p["noise_rate"])  # noise.sample_index, in float64

    def noise(k):
        if not noise_on:
            return (f(0),) * 3
        i = int(np.floor((k + 0.5) * per_period)) if per_period > 0 else k
        return tuple(clipped_normal(keys, i, c, std, bound, f) for c in range(CHANNELS))

    # init (loop.init)
    rx, rdx, rddx, ry, rdy, rddy = _reference_np(cfg, f(0))
    th_r = np.arctan2(rdy, rdx)
    full = lambda a: np.full(n, a, f)  # noqa: E731
    qx, qy, qt = full(rx + p["e0_x"]), full(ry + p["e0_y"]), full(th_r + p["e0_theta_deg"] * deg)
    n0 = noise(0)
    qhx = (qx + n0[0]) + p["eh0_x"]
    qhy = (qy + n0[1]) + p["eh0_y"]
    qht = (qt + n0[2]) + p["eh0_theta_deg"] * deg
    qhx, qhy, qht = (np.broadcast_to(a, (n,)).astype(f) for a in (qhx, qhy, qht))
    lines = np.empty((7, slots, n), f)  # q.x, q.y, q.θ, q̂.x, q̂.y, q̂.θ, w
    for c, a in enumerate((qx, qy, qt, qhx, qhy, qht)):
        lines[c] = a
    lines[6] = 0  # w = 0 before t = 0
    tau_hat = tau_t.copy() if p["tau_known"] != 0 else full(p["tau_hat0"])
    dw_f = full(0)
    v = full(np.sqrt(rdx * rdx + rdy * rdy))
    alive = np.ones(n, bool)
    last_out = np.full(n, -1, np.int64)
    last_tau_out = np.full(n, -1, np.int64)
    div_step = np.full(n, -1, np.int64)
    peak_error, sum_sq, peak_v, peak_w = full(0), full(0), full(0), full(0)
    log_growth, growth_weight = full(0), full(0)
    g_m, g_second, g_last = _growth_windows(I["n_k"])
    tiny = np.finfo(f).tiny
    G, L1, L2, L3, k1, k2 = G_t, p["L1"], p["L2"], p["L3"], p["k1"], p["k2"]
    v_min, alpha, tau, tau_max = p["v_min"], p["alpha"], tau_t, p["tau_max"]
    zero = f(0)

    with np.errstate(all="ignore"):
        for k in range(I["n_scan"]):
            t = f(k) * dt
            rx, rdx, rddx, ry, rdy, rddy = _reference_np(cfg, t)
            j = k & mask
            # 1. measurement
            lines[0, j], lines[1, j], lines[2, j] = qx, qy, qt
            ia, ib = (k - tw) & mask, (k - tw - 1) & mask
            nx, ny, nt = noise(k)
            a, b = lines[0:3, ia, col], lines[0:3, ib, col]
            zq = a + tf * (b - a)
            zx, zy, zt = zq[0] + nx, zq[1] + ny, zq[2] + nt
            # 2. controller
            lines[3, j], lines[4, j], lines[5, j] = qhx, qhy, qht
            ch, sh = np.cos(qht), np.sin(qht)
            u1 = (rddx + k1 * (rx - qhx)) + k2 * (rdx - v * ch)
            u2 = (rddy + k1 * (ry - qhy)) + k2 * (rdy - v * sh)
            dv = u1 * ch + u2 * sh
            vg = np.where(np.abs(v) < v_min, np.where(v < 0, -v_min, v_min), v)
            w = (u2 * ch - u1 * sh) / vg
            # 3. delay estimator
            lines[6, j] = w
            hat = tau_hat / dt
            hfl = np.floor(hat)
            hw = hfl.astype(np.int64)
            hf = hat - hfl
            ja, jb, jc = (k - hw) & mask, (k - hw - 1) & mask, (k - hw - 2) & mask
            w_a, w_b, w_c = lines[6, ja, ar], lines[6, jb, ar], lines[6, jc, ar]
            w_hat = w_a + hf * (w_b - w_a)
            w_before = w_b + hf * (w_c - w_b)
            dw = (w_hat - w_before) / dt
            if I["central"]:
                w_up = lines[6, (k - np.maximum(hw - 1, 0)) & mask, ar]
                central = ((w_up + hf * (w_a - w_up)) - w_before) / (f(2) * dt)
                dw = np.where(hw > 0, central, dw)
            dw_f_new = dw_f + alpha * (dw - dw_f)
            wa, wb = lines[6, ia, col], lines[6, ib, col]
            w_m = wa + tf * (wb - wa)
            if I["implicit"]:
                reach = ((dt * G) * dw_f_new) * dw_f_new
                safe = np.where(reach > 0, reach, f(1))
                sat = np.minimum(np.maximum((w_m - w_hat) / safe, f(-1)), f(1))
                rate = np.where(reach > 0, ((-G) * dw_f_new) * sat, zero)
            else:
                rate = ((-G) * dw_f_new) * np.sign(w_m - w_hat)
            held = (t < p["hold_until"]) | (np.abs(dw_f_new) < p["dw_hold"]) | (p["tau_known"] != 0)
            tau_hat_new = np.where(held, tau_hat,
                                   np.minimum(np.maximum(tau_hat + dt * rate, zero), tau_max))
            # 4. observer, plant, compensator
            a, b = lines[3:6, ja, ar], lines[3:6, jb, ar]
            qd = a + hf * (b - a)
            qhx_n = qhx + dt * (v * ch + L1 * (zx - qd[0]))
            qhy_n = qhy + dt * (v * sh + L2 * (zy - qd[1]))
            qht_n = qht + dt * (w + L3 * (zt - qd[2]))
            qx_n = qx + dt * (v * np.cos(qt))
            qy_n = qy + dt * (v * np.sin(qt))
            qt_n = qt + dt * w
            v_n = v + dt * dv
            # metrics on sample k
            pos = _hypot_np(qx - rx, qy - ry, f)
            head = _wrap_np(qt - np.arctan2(rdy, rdx), f)
            live = alive & (k < I["n_k"])
            out = (pos > p["band_pos"]) | (np.abs(head) > p["band_theta"])
            tau_out = np.abs(tau_hat - tau) > p["band_tau"]
            last_out = np.where(live & out, k, last_out)
            last_tau_out = np.where(live & tau_out, k, last_tau_out)
            peak_error = np.where(live, np.maximum(peak_error, pos), peak_error)
            if k >= I["rms_from"]:
                sum_sq = np.where(live, sum_sq + pos * pos, sum_sq)
            peak_v = np.where(live, np.maximum(peak_v, np.abs(v)), peak_v)
            peak_w = np.where(live, np.maximum(peak_w, np.abs(w)), peak_w)
            g_sign = 1 if k >= g_last else -1 if g_second <= k < g_second + g_m else 0
            if g_sign:
                wt = _growth_weight(k - (g_last if g_sign > 0 else g_second), g_m, f)
                e2 = ((qhx - qx) ** 2 + (qhy - qy) ** 2) + (qht - qt) ** 2
                ln = np.log(np.maximum(e2, tiny)) - np.log(tiny)
                log_growth = np.where(live, log_growth + f(g_sign) * wt * ln, log_growth)
                if g_sign > 0:
                    growth_weight = np.where(live, growth_weight + wt, growth_weight)
            finite = np.isfinite(qx_n + qy_n + qt_n + qhx_n + qhy_n + qht_n + v_n + tau_hat_new
                                 + zero)  # + d1 (= 0 for the oracle)
            too_far = pos > p["diverge_pos"]
            dies = live & (too_far | ~finite)
            div_step = np.where(dies, np.where(too_far, k, k + 1), div_step)
            keep = live & ~dies
            qx, qy, qt = (np.where(keep, a, b) for a, b in ((qx_n, qx), (qy_n, qy), (qt_n, qt)))
            qhx, qhy, qht = (np.where(keep, a, b)
                             for a, b in ((qhx_n, qhx), (qhy_n, qhy), (qht_n, qht)))
            v = np.where(keep, v_n, v)
            tau_hat = np.where(keep, tau_hat_new, tau_hat)
            dw_f = np.where(keep, dw_f_new, dw_f)
            alive = alive & ~dies

        return _finalize_np(f, last_out, last_tau_out, div_step, peak_error, sum_sq, peak_v,
                            peak_w, tau_hat, dt, I["n_k"], I["rms_from"], log_growth,
                            growth_weight)


# --------------------------------------------------------------------------------------------
# (b) Numba: prange over trials with the time loop inside each trial, or the time loop
# outside with a prange over trials in each step

_NUMBA_KERNELS: dict[tuple, Any] = {}  # (dtype, structure, rng) → compiled dispatcher (reused)
_NUMBA_COMPILE_S: dict[tuple, float] = {}


def _numba():
    try:
        import numba
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("numba_run needs Numba, which is not installed: pip install numba "
                          "(or the 'bench' extra of jaxsim)") from e
    return numba


def _build_kernel(dtype: np.dtype, structure: str = "trials", rng: str = "hash",
                  options: tuple = ()):
    """The Numba kernel for one dtype, loop structure and noise generator: every constant
    is a closure value of that dtype, so the arithmetic stays in float32 (resp. float64)
    throughout."""
    numba = _numba()
    f = np.dtype(dtype).type
    ZERO, ONE, TWO, THREE, FOUR, SIX = f(0), f(1), f(2), f(3), f(4), f(6)
    HALF, QUARTER, M_TWO, M_THREE = f(0.5), f(0.25), f(-2), f(-3)
    PI, TWO_PI, DEG = f(np.pi), f(2 * np.pi), f(np.pi / 180)
    SQRT2, U_SCALE, INF, FMAX = f(np.sqrt(2.0)), f(2.0**-23), f(np.inf), np.finfo(f).max
    TINY = f(np.finfo(f).tiny)
    SEG_T = f(BEZIER_SEGMENT_TIME)
    NSEG = BEZIER_SEGMENTS
    IS32 = np.dtype(dtype) == np.float32
    E32A, E32B = np.asarray(_ERFINV32_LT5, f), np.asarray(_ERFINV32_GE5, f)
    E64A, E64B = np.asarray(_ERFINV64_LT6_25, f), np.asarray(_ERFINV64_LT16, f)
    E64C = np.asarray(_ERFINV64_GE16, f)
    E5, E2_5, E6_25, E3_125, E16, E3_25, E5_0 = (f(5.0), f(2.5), f(6.25), f(3.125), f(16.0),
                                                  f(3.25), f(5.0))
    U32 = np.uint64(0xFFFFFFFF)
    GOLD = np.uint64(_GOLDEN)
    H1, H2 = np.uint64(0x7FEB352D), np.uint64(0x846CA68B)
    S9, S15, S16, CH = np.uint64(9), np.uint64(15), np.uint64(16), np.uint64(CHANNELS)
    STRUCTURE, RNG, OPTIONS = structure, rng, frozenset(options)
    njit = numba.njit

    @njit
    def lowbias32(x):
        x = x ^ (x >> S16)
        x = (x * H1) & U32
        x = x ^ (x >> S15)
        x = (x * H2) & U32
        return x ^ (x >> S16)

    @njit
    def erf_inv(x):
        w = -math.log1p((-x) * x)
        if IS32:
            if w < E5:
                w = w - E2_5
                p = E32A[0]
                for i in range(1, 9):
                    p = E32A[i] + p * w
            else:
                w = math.sqrt(w) - THREE
                p = E32B[0]
                for i in range(1, 9):
                    p = E32B[i] + p * w
        else:
            if w < E6_25:
                w = w - E3_125
                p = E64A[0]
                for i in range(1, 23):
                    p = E64A[i] + p * w
            elif w < E16:
                w = math.sqrt(w) - E3_25
                p = E64B[0]
                for i in range(1, 19):
                    p = E64B[i] + p * w
            else:
                w = math.sqrt(w) - E5_0
                p = E64C[0]
                for i in range(1, 17):
                    p = E64C[i] + p * w
        if abs(x) == ONE:
            return x * FMAX
        return p * x

    @njit
    def normal(key, step, channel, std, bound):
        counter = (np.uint64(step) * CH + np.uint64(channel)) & U32
        c1 = lowbias32(counter)
        c2 = lowbias32(counter ^ GOLD)
        h = lowbias32(lowbias32(key ^ c1) ^ c2)
        u = (f(h >> S9) + HALF) * U_SCALE
        z = SQRT2 * erf_inv(TWO * u - ONE)
        return min(max(std * z, -bound), bound)

    @njit
    def sign(x):
        if x > ZERO:
            return ONE
        if x < ZERO:
            return -ONE
        return x  # 0 or nan, as jnp.sign

    @njit
    def hypot(a, b):
        a, b = abs(a), abs(b)
        hi, lo = max(a, b), min(a, b)
        if a == INF or b == INF:
            return INF
        if hi == ZERO:
            return hi
        r = lo / hi
        return hi * math.sqrt(ONE + r * r)

    @njit
    def wrap(a):  # π − remainder(π − a, 2π), to (−π, π]
        x = PI - a
        r = np.fmod(x, TWO_PI)
        if r != ZERO and r < ZERO:
            r = r + TWO_PI
        return PI - r

    @njit
    def reference(traj, t, fp, P):
        if traj == 1:  # eight
            A, w = fp[_F_EIGHT_A], fp[_F_EIGHT_OMEGA]
            wt, w2t = w * t, (TWO * w) * t
            s, c, s2, c2 = math.sin(wt), math.cos(wt), math.sin(w2t), math.cos(w2t)
            ww = w * w
            return (A * s, (A * w) * c, ((-A) * ww) * s,
                    (A / TWO) * s2, (A * w) * c2, ((M_TWO * A) * ww) * s2)
        if traj == 2:  # circle
            R, w = fp[_F_CIRCLE_R], fp[_F_CIRCLE_OMEGA]
            s, c = math.sin(w * t), math.cos(w * t)
            ww = w * w
            return (R * s, (R * w) * c, ((-R) * ww) * s,
                    R * (ONE - c), (R * w) * s, (R * ww) * c)
        s = t / SEG_T
        fl = np.floor(s)
        u = s - fl
        i = int(fl) % NSEG
        i0, i1, i2, i3 = i, (i + 1) % NSEG, (i + 2) % NSEG, (i + 3) % NSEG
        um = ONE - u
        u2 = u * u
        u3 = u * u2
        b0, b1 = (um * (um * um)) / SIX, ((THREE * u3 - SIX * u2) + FOUR) / SIX
        b2, b3 = (((M_THREE * u3 + THREE * u2) + THREE * u) + ONE) / SIX, u3 / SIX
        d0, d1 = (-(um * um)) / TWO, (THREE * u2 - FOUR * u) / TWO
        d2, d3 = ((M_THREE * u2 + TWO * u) + ONE) / TWO, u2 / TWO
        e0, e1, e2, e3 = um, THREE * u - TWO, ONE - THREE * u, u
        xs = (P[i0, 0], P[i1, 0], P[i2, 0], P[i3, 0])
        ys = (P[i0, 1], P[i1, 1], P[i2, 1], P[i3, 1])
        return ((((b0 * xs[0] + b1 * xs[1]) + b2 * xs[2]) + b3 * xs[3]),
                (((d0 * xs[0] + d1 * xs[1]) + d2 * xs[2]) + d3 * xs[3]) * HALF,
                (((e0 * xs[0] + e1 * xs[1]) + e2 * xs[2]) + e3 * xs[3]) * QUARTER,
                (((b0 * ys[0] + b1 * ys[1]) + b2 * ys[2]) + b3 * ys[3]),
                (((d0 * ys[0] + d1 * ys[1]) + d2 * ys[2]) + d3 * ys[3]) * HALF,
                (((e0 * ys[0] + e1 * ys[1]) + e2 * ys[2]) + e3 * ys[3]) * QUARTER)

    NP_RNG = RNG == "numpy"
    if NP_RNG:
        @njit
        def noise3(key, k, std, bound):  # NumPy's generator (Numba's per-thread np.random)
            return (min(max(std * f(np.random.standard_normal()), -bound), bound),
                    min(max(std * f(np.random.standard_normal()), -bound), bound),
                    min(max(std * f(np.random.standard_normal()), -bound), bound))
    else:
        @njit
        def noise3(key, k, std, bound):  # the counter hash of jaxsim.model.noise
            return (normal(key, k, 0, std, bound), normal(key, k, 1, std, bound),
                    normal(key, k, 2, std, bound))

    @njit
    def start(buf, key, r0, fp, tau, noise_on):
        """A trial's state before step 0, its delay lines filled with the constant history."""
        rx, rdx, rddx, ry, rdy, rddy = r0
        qx = rx + fp[_F_E0_X]
        qy = ry + fp[_F_E0_Y]
        qt = math.atan2(rdy, rdx) + fp[_F_E0_THETA_DEG] * DEG
        n0x, n0y, n0t = ZERO, ZERO, ZERO
        if noise_on:
            n0x, n0y, n0t = noise3(key, 0, fp[_F_NOISE_STD], fp[_F_NOISE_BOUND])
        qhx = (qx + n0x) + fp[_F_EH0_X]
        qhy = (qy + n0y) + fp[_F_EH0_Y]
        qht = (qt + n0t) + fp[_F_EH0_THETA_DEG] * DEG
        for s in range(buf.shape[1]):
            buf[0, s], buf[1, s], buf[2, s] = qx, qy, qt
            buf[3, s], buf[4, s], buf[5, s] = qhx, qhy, qht
            buf[6, s] = ZERO
        tau_hat = tau if fp[_F_TAU_KNOWN] != ZERO else fp[_F_TAU_HAT0]
        v = math.sqrt(rdx * rdx + rdy * rdy)
        return (qx, qy, qt, qhx, qhy, qht, v, tau_hat, ZERO,  # ..., dw_f
                -1, -1, ZERO, ZERO, ZERO, ZERO,  # last_out, last_tau, peak_e, sum², peak v, w
                ZERO, ZERO, n0x, n0y, n0t)  # growth sums; the held sample (np.random)

    @njit
    def sample_index(k, per_period):  # noise.sample_index: the held sample of step k
        if per_period > 0:
            return int(math.floor((k + 0.5) * per_period))
        return k

    @njit
    def advance(buf, key, k, t, r, th_r, mask, tau, tw, tf, G, fp, ip, noise_on, s):
        """Step k of one trial whose ring buffers are ``buf`` [7, slots]; returns the new
        state and the divergence step (−1 while alive)."""
        rx, rdx, rddx, ry, rdy, rddy = r
        (qx, qy, qt, qhx, qhy, qht, v, tau_hat, dw_f, last_out, last_tau, peak_e, sum_sq,
         peak_v, peak_w, log_g, g_w, hx, hy, ht) = s
        n_k, rms_from = ip[_P_N_K], ip[_P_RMS_FROM]
        implicit, central = ip[_P_IMPLICIT] != 0, ip[_P_CENTRAL] != 0
        dt, alpha = fp[_F_DT], fp[_F_ALPHA]
        L1, L2, L3 = fp[_F_L1], fp[_F_L2], fp[_F_L3]
        k1, k2, v_min = fp[_F_K1], fp[_F_K2], fp[_F_V_MIN]
        tau_known = fp[_F_TAU_KNOWN] != ZERO
        j = k & mask
        # 1. measurement
        buf[0, j], buf[1, j], buf[2, j] = qx, qy, qt
        ia, ib = (k - tw) & mask, (k - tw - 1) & mask
        zx = buf[0, ia] + tf * (buf[0, ib] - buf[0, ia])
        zy = buf[1, ia] + tf * (buf[1, ib] - buf[1, ia])
        zt = buf[2, ia] + tf * (buf[2, ib] - buf[2, ia])
        if noise_on:
            per_period = np.float64(fp[_F_DT] * fp[_F_NOISE_RATE])
            ni = sample_index(k, per_period)
            if NP_RNG:  # a fresh draw when the held sample changes
                if ni != (0 if k == 0 else sample_index(k - 1, per_period)):
                    hx, hy, ht = noise3(key, ni, fp[_F_NOISE_STD], fp[_F_NOISE_BOUND])
                nx, ny, nt = hx, hy, ht
            else:
                nx, ny, nt = noise3(key, ni, fp[_F_NOISE_STD], fp[_F_NOISE_BOUND])
            zx, zy, zt = zx + nx, zy + ny, zt + nt
        # 2. controller
        buf[3, j], buf[4, j], buf[5, j] = qhx, qhy, qht
        ch, sh = math.cos(qht), math.sin(qht)
        u1 = (rddx + k1 * (rx - qhx)) + k2 * (rdx - v * ch)
        u2 = (rddy + k1 * (ry - qhy)) + k2 * (rdy - v * sh)
        dv = u1 * ch + u2 * sh
        vg = v
        if abs(v) < v_min:
            vg = -v_min if v < ZERO else v_min
        w = (u2 * ch - u1 * sh) / vg
        # 3. delay estimator
        buf[6, j] = w
        hat = tau_hat / dt
        hfl = np.floor(hat)
        hw = int(hfl)
        hf = hat - hfl
        ja, jb, jc = (k - hw) & mask, (k - hw - 1) & mask, (k - hw - 2) & mask
        w_a, w_b, w_c = buf[6, ja], buf[6, jb], buf[6, jc]
        w_hat = w_a + hf * (w_b - w_a)
        w_before = w_b + hf * (w_c - w_b)
        if central and hw > 0:
            w_up = buf[6, (k - hw + 1) & mask]
            dw = ((w_up + hf * (w_a - w_up)) - w_before) / (TWO * dt)
        else:
            dw = (w_hat - w_before) / dt
        dw_f_new = dw_f + alpha * (dw - dw_f)
        w_m = buf[6, ia] + tf * (buf[6, ib] - buf[6, ia])
        if implicit:
            reach = ((dt * G) * dw_f_new) * dw_f_new
            rate = ZERO
            if reach > ZERO:
                sat = min(max((w_m - w_hat) / reach, -ONE), ONE)
                rate = ((-G) * dw_f_new) * sat
        else:
            rate = ((-G) * dw_f_new) * sign(w_m - w_hat)
        tau_hat_new = tau_hat
        if not (t < fp[_F_HOLD_UNTIL] or abs(dw_f_new) < fp[_F_DW_HOLD] or tau_known):
            tau_hat_new = min(max(tau_hat + dt * rate, ZERO), fp[_F_TAU_MAX])
        # 4. observer, plant, compensator
        qdx = buf[3, ja] + hf * (buf[3, jb] - buf[3, ja])
        qdy = buf[4, ja] + hf * (buf[4, jb] - buf[4, ja])
        qdt = buf[5, ja] + hf * (buf[5, jb] - buf[5, ja])
        qhx_n = qhx + dt * (v * ch + L1 * (zx - qdx))
        qhy_n = qhy + dt * (v * sh + L2 * (zy - qdy))
        qht_n = qht + dt * (w + L3 * (zt - qdt))
        qx_n = qx + dt * (v * math.cos(qt))
        qy_n = qy + dt * (v * math.sin(qt))
        qt_n = qt + dt * w
        v_n = v + dt * dv
        # metrics on sample k
        pos = hypot(qx - rx, qy - ry)
        head = wrap(qt - th_r)
        if pos > fp[_F_BAND_POS] or abs(head) > fp[_F_BAND_THETA]:
            last_out = k
        if abs(tau_hat - tau) > fp[_F_BAND_TAU]:
            last_tau = k
        if not pos <= peak_e:  # jnp.maximum (nan propagates)
            peak_e = pos
        if k >= rms_from:
            sum_sq = sum_sq + pos * pos
        if not abs(v) <= peak_v:
            peak_v = abs(v)
        if not abs(w) <= peak_w:
            peak_w = abs(w)
        g_m = n_k // 4
        g_second, g_last = g_m, n_k - g_m
        if k >= g_last or (k >= g_second and k < g_second + g_m):
            u = (f(k - (g_last if k >= g_last else g_second)) + HALF) / f(g_m)
            wt = (u * (ONE - u)) ** 2
            e2 = ((qhx - qx) ** 2 + (qhy - qy) ** 2) + (qht - qt) ** 2
            ln = (math.log(max(e2, TINY)) - math.log(TINY)) * wt
            if k >= g_last:
                log_g, g_w = log_g + ln, g_w + wt
            else:
                log_g = log_g - ln
        total = ((((((((qx_n + qy_n) + qt_n) + qhx_n) + qhy_n) + qht_n) + v_n)
                  + tau_hat_new) + ZERO)
        too_far = pos > fp[_F_DIVERGE_POS]
        div = -1
        if too_far or not math.isfinite(total):
            div = k if too_far else k + 1  # frozen: nothing of this trial changes any more
            return (qx, qy, qt, qhx, qhy, qht, v, tau_hat, dw_f, last_out, last_tau, peak_e,
                    sum_sq, peak_v, peak_w, log_g, g_w, hx, hy, ht), div
        return (qx_n, qy_n, qt_n, qhx_n, qhy_n, qht_n, v_n, tau_hat_new, dw_f_new, last_out,
                last_tau, peak_e, sum_sq, peak_v, peak_w, log_g, g_w, hx, hy, ht), div

    @njit
    def store(i, s, div, o_last_out, o_last_tau, o_div, o_peak_e, o_sum_sq, o_peak_v,
              o_peak_w, o_tau_hat, o_log_g, o_g_w):
        o_last_out[i], o_last_tau[i], o_div[i] = s[9], s[10], div
        o_peak_e[i], o_sum_sq[i], o_peak_v[i], o_peak_w[i] = s[11], s[12], s[13], s[14]
        o_tau_hat[i] = s[7]
        o_log_g[i], o_g_w[i] = s[15], s[16]

    @njit
    def put(row, i, s, o_last_out, o_last_tau):  # a state tuple into its float row + ints
        row[0], row[1], row[2], row[3], row[4], row[5] = s[0], s[1], s[2], s[3], s[4], s[5]
        row[6], row[7], row[8] = s[6], s[7], s[8]
        o_last_out[i], o_last_tau[i] = s[9], s[10]
        row[9], row[10], row[11], row[12] = s[11], s[12], s[13], s[14]
        row[13], row[14], row[15], row[16], row[17] = s[15], s[16], s[17], s[18], s[19]

    @njit
    def get(row, i, o_last_out, o_last_tau):
        return (row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8],
                o_last_out[i], o_last_tau[i], row[9], row[10], row[11], row[12], row[13],
                row[14], row[15], row[16], row[17])

    @njit
    def split(tau, dt):  # the delay τ/dt as whole steps + fraction (delay_line.split_delay)
        d = tau / dt
        fl = np.floor(d)
        return int(fl), d - fl

    @njit(parallel=True, fastmath=False, cache=False)
    def trials_outer(fp, ip, P, keys, tau_t, G_t, tmpl, o_last_out, o_last_tau, o_div,
                     o_peak_e, o_sum_sq, o_peak_v, o_peak_w, o_tau_hat, o_log_g, o_g_w):
        n = keys.shape[0]
        n_end = min(ip[_P_N_SCAN], ip[_P_N_K])
        mask = ip[_P_SLOTS] - 1
        traj, noise_on = ip[_P_TRAJ], ip[_P_NOISE_ON] != 0
        dt = fp[_F_DT]
        for i in numba.prange(n):
            key = np.uint64(keys[i])
            tau, G = tau_t[i], G_t[i]
            tw, tf = split(tau, dt)
            buf = np.empty_like(tmpl)  # 7 ring buffers: q.x, q.y, q.θ, q̂.x, q̂.y, q̂.θ, w
            s = start(buf, key, reference(traj, ZERO, fp, P), fp, tau, noise_on)
            div = -1
            for k in range(n_end):
                t = f(k) * dt
                r = reference(traj, t, fp, P)  # per trial and step: what most people write
                s, div = advance(buf, key, k, t, r, math.atan2(r[4], r[1]), mask, tau, tw,
                                 tf, G, fp, ip, noise_on, s)
                if div >= 0:
                    break
            store(i, s, div, o_last_out, o_last_tau, o_div, o_peak_e, o_sum_sq, o_peak_v,
                  o_peak_w, o_tau_hat, o_log_g, o_g_w)

    @njit(parallel=True, fastmath=False, cache=False)
    def steps_outer(fp, ip, P, keys, tau_t, G_t, tmpl, o_last_out, o_last_tau, o_div,
                    o_peak_e, o_sum_sq, o_peak_v, o_peak_w, o_tau_hat, o_log_g, o_g_w):
        n = keys.shape[0]
        n_end = min(ip[_P_N_SCAN], ip[_P_N_K])
        mask = ip[_P_SLOTS] - 1
        traj, noise_on = ip[_P_TRAJ], ip[_P_NOISE_ON] != 0
        dt = fp[_F_DT]
        lines = np.empty((n,) + tmpl.shape, tmpl.dtype)  # each trial's 7 ring buffers
        st = np.empty((n, 18), tmpl.dtype)  # the carried floats, one row per trial
        r0 = reference(traj, ZERO, fp, P)
        for i in numba.prange(n):
            s = start(lines[i], np.uint64(keys[i]), r0, fp, tau_t[i], noise_on)
            put(st[i], i, s, o_last_out, o_last_tau)
            o_div[i] = -1
        for k in range(n_end):
            t = f(k) * dt
            r = reference(traj, t, fp, P)  # once per step, shared by every trial
            th_r = math.atan2(r[4], r[1])
            for i in numba.prange(n):
                if o_div[i] >= 0:
                    continue  # frozen
                tau = tau_t[i]
                tw, tf = split(tau, dt)
                s, div = advance(lines[i], np.uint64(keys[i]), k, t, r, th_r, mask, tau, tw,
                                 tf, G_t[i], fp, ip, noise_on,
                                 get(st[i], i, o_last_out, o_last_tau))
                put(st[i], i, s, o_last_out, o_last_tau)
                o_div[i] = div
        for i in numba.prange(n):
            store(i, get(st[i], i, o_last_out, o_last_tau), o_div[i], o_last_out, o_last_tau,
                  o_div, o_peak_e, o_sum_sq, o_peak_v, o_peak_w, o_tau_hat, o_log_g, o_g_w)

    if STRUCTURE == "tuned":
        return _tuned(numba, f, OPTIONS, reference)
    return trials_outer if STRUCTURE == "trials" else steps_outer


TUNED_OPTIONS = ("libm", "ref-per-step", "python-errors", "channel-rows", "no-fma", "branches",
                 "noise-in-step", "fmod")


def _tuned(numba, f, options, reference):
    """The "tuned" Numba kernel: what a careful user writes with the engine's own algorithmic
    choices. ``prange`` over trials with each trial's whole time loop inside, the state in
    local scalars (no tuple packed and unpacked per step), float32 throughout (every constant
    a closure value of the dtype: a Python float or a NumPy float64 scalar in an expression
    promotes float32 to float64), ``error_model="numpy"`` (no zero-division checks), one ring
    buffer per trial with the 7 channels of a sample side by side ([slots, 8]: one cache line
    per tap), the engine's polynomial sin/cos (:mod:`jaxsim.model.trig`, one shared range
    reduction), the counter hash's per-step counters and the reference path computed once per
    step for all trials (tables made before the ``prange``), as the engine computes them once
    per step for a block. Two choices keep the step free of what stalls scalar code: no
    data-dependent branch (clip, sign and the sin/cos quadrant are selects: the paper's noise,
    σ = 0.032 clipped at 0.02, makes every clip a coin flip that the branch predictor loses
    half the time) and no call (every call clobbers all vector registers, so the step's state
    is spilled around it): each trial's normals are drawn 64 steps at a time into a buffer of
    its own, where their ``logf`` calls cost nothing of the step's state, and the angle wrap
    of the heading metric is a floor instead of ``fmodf``.

    ``options`` (for the ablation of ``benchmarks/ablation.py --numba``) put back one choice
    of the plain kernels at a time: ``libm`` (math.sin/cos), ``ref-per-step`` (the reference,
    its heading and the noise counters computed per trial and step), ``python-errors``
    (Numba's default error model: a zero test before every division), ``channel-rows`` (a
    row per channel: [8, slots]), ``no-fma`` (no contraction of multiply-adds), ``branches``
    (clip, sign and the quadrant as if/else), ``noise-in-step`` (the three normals computed in
    the step) and ``fmod`` (the wrap by ``fmodf``)."""
    from ..model import trig

    IS32 = np.dtype(f) == np.float32
    ZERO, ONE, TWO, HALF = f(0), f(1), f(2), f(0.5)
    TINY = f(np.finfo(f).tiny)
    LOG_TINY = f(np.log(TINY))
    U_SCALE, SQRT2 = f(2.0**-23), f(np.sqrt(2.0))
    TWO_OVER_PI = f(2 / np.pi)
    pio2, sin_c, cos_c = trig.coefficients(np.float32 if IS32 else np.float64)
    P1, P2, P3 = (f(c) for c in pio2)
    SC = np.asarray(sin_c, f)
    CC = np.asarray(cos_c, f)
    NC = len(SC)
    U32 = np.uint64(0xFFFFFFFF)
    GOLD = np.uint64(_GOLDEN)
    S9, CH = np.uint64(9), np.uint64(CHANNELS)
    LIBM = "libm" in options
    PER_STEP = "ref-per-step" in options
    ROWS = "channel-rows" in options
    BRANCHES, NOISE_IN_STEP, FMOD = ("branches" in options, "noise-in-step" in options,
                                     "fmod" in options)
    NB = 64  # steps of noise drawn at a time (a power of two)
    njit = numba.njit
    CHUNK = 32  # trials per chunk of the prange
    error_model = "python" if "python-errors" in options else "numpy"
    # multiply-adds contracted to FMAs, as XLA's CPU backend does (no other fast-math flag:
    # the divergence test needs inf and nan)
    fastmath = False if "no-fma" in options else {"contract"}

    PI, TWO_PI, INV_TWO_PI = f(np.pi), f(2 * np.pi), f(1 / (2 * np.pi))

    # every helper inlined into the kernel (Numba IR): a call to another @njit function, or to
    # the builtins min, max and int, is a real call with Numba's calling convention (and its
    # status checks) in the step, not something LLVM inlines
    @njit(error_model=error_model, fastmath=fastmath, inline="always")
    def clip(x, lo, hi):  # jnp.clip (nan stays nan)
        if BRANCHES:
            return lo if x < lo else (hi if x > hi else x)
        return np.minimum(np.maximum(x, lo), hi)  # maxss/minss, no branch

    @njit(error_model=error_model, fastmath=fastmath, inline="always")
    def sign_(x):  # jnp.sign (0 and nan stay)
        if BRANCHES:
            return ONE if x > ZERO else (-ONE if x < ZERO else x)
        return np.sign(x)

    @njit(error_model=error_model, fastmath=fastmath, inline="always")
    def wrap_(a):  # metrics.wrap_angle: π − remainder(π − a, 2π)
        if FMOD:
            r = np.fmod(PI - a, TWO_PI)
            if r < ZERO:
                r = r + TWO_PI
            return PI - r
        x = PI - a  # the same remainder to within an ulp or two of 2π, without a call
        return PI - (x - TWO_PI * np.floor(x * INV_TWO_PI))

    @njit(error_model=error_model, fastmath=fastmath, inline="always")
    def sincos(x):  # trig.sincos: Cody–Waite reduction to [−π/4, π/4], Cephes' polynomials
        if LIBM:
            return math.sin(x), math.cos(x)
        kq = np.rint(x * TWO_OVER_PI)
        r = ((x - kq * P1) - kq * P2) - kq * P3
        z = r * r
        hs, hc = SC[0], CC[0]
        for i in range(1, NC):
            hs = hs * z + SC[i]
            hc = hc * z + CC[i]
        s = r + (r * z) * hs
        c = (ONE - HALF * z) + (z * z) * hc
        q = np.int64(kq) & 3
        if not BRANCHES:  # the quadrant by selects
            odd = (q & 1) != 0
            s1, c1 = (c if odd else s), (s if odd else c)
            return (-s1 if (q & 2) != 0 else s1), (-c1 if ((q + 1) & 2) != 0 else c1)
        if q == 0:
            return s, c
        if q == 1:
            return c, -s
        if q == 2:
            return -s, -c
        return -c, s

    @njit(error_model=error_model, fastmath=fastmath)
    def counters(step, channel):
        counter = (np.uint64(step) * CH + np.uint64(channel)) & U32
        return hash32(counter), hash32(counter ^ GOLD)

    H1, H2 = np.uint64(0x7FEB352D), np.uint64(0x846CA68B)
    S15, S16 = np.uint64(15), np.uint64(16)
    E = _ERFINV32_LT5 if IS32 else _ERFINV64_LT6_25  # the central branch, w < 5 (6.25)
    W_CUT, W_MID = (f(5.0), f(2.5)) if IS32 else (f(6.25), f(3.125))
    EA = np.asarray(E, f)
    NE = len(E)
    # the tails, inline (a call in the step is what the kernel avoids)
    TAILS = ((_ERFINV32_GE5, f(3.0), f(np.inf)),) if IS32 else (
        (_ERFINV64_LT16, f(3.25), f(16.0)), (_ERFINV64_GE16, f(5.0), f(np.inf)))
    T1 = np.asarray(TAILS[0][0], f)
    T2 = np.asarray(TAILS[-1][0], f)
    T1_MID, T1_CUT, T2_MID = TAILS[0][1], TAILS[0][2], TAILS[-1][1]
    N1, N2 = len(T1), len(T2)
    FMAX = np.finfo(f).max

    @njit(error_model=error_model, fastmath=fastmath, inline="always")
    def hash32(x):  # lowbias32, inlined
        x = x ^ (x >> S16)
        x = (x * H1) & U32
        x = x ^ (x >> S15)
        x = (x * H2) & U32
        return x ^ (x >> S16)

    @njit(error_model=error_model, fastmath=fastmath, inline="always")
    def normal(key, c1, c2, std, bound):  # noise.clipped_normal from the step's counters
        h = hash32(hash32(key ^ c1) ^ c2)
        u = (f(np.int64(h >> S9)) + HALF) * U_SCALE  # h >> 9 < 2^23: a signed conversion
        x = TWO * u - ONE
        if LIBM:  # libm's log1p (glibc's log1pf: 3–4 times a logf)
            w = -math.log1p((-x) * x)
        else:  # log1p(y) = y · log(1 + y) / ((1 + y) − 1) (Goldberg), one log and a division
            y = (-x) * x
            s = ONE + y
            w = -y if s == ONE else -(math.log(s) * (y / (s - ONE)))
        if w < W_CUT:  # erf_inv's central branch: all but |x| > 0.9966 (float32)
            w = w - W_MID
            p = EA[0]
            for i in range(1, NE):
                p = EA[i] + p * w
        elif IS32 or w < T1_CUT:  # XLA's erf_inv: sqrt(w) in its tails
            w = math.sqrt(w) - T1_MID
            p = T1[0]
            for i in range(1, N1):
                p = T1[i] + p * w
        else:
            w = math.sqrt(w) - T2_MID
            p = T2[0]
            for i in range(1, N2):
                p = T2[i] + p * w
        z = x * FMAX if abs(x) == ONE else p * x
        return clip(std * (SQRT2 * z), -bound, bound)

    @njit(error_model=error_model, fastmath=fastmath)
    def sample_index(k, per_period):  # noise.sample_index
        if per_period > 0:
            return int(math.floor((k + 0.5) * per_period))
        return k

    @njit(parallel=True, error_model=error_model, fastmath=fastmath)
    def tuned(fp, ip, P, keys, tau_t, G_t, tmpl, o_last_out, o_last_tau, o_div, o_peak_e,
              o_sum_sq, o_peak_v, o_peak_w, o_tau_hat, o_log_g, o_g_w):
        n = keys.shape[0]
        n_end = min(ip[_P_N_SCAN], ip[_P_N_K])
        slots = tmpl.shape[1]
        mask = slots - 1
        traj, noise_on = ip[_P_TRAJ], ip[_P_NOISE_ON] != 0
        n_k, rms_from = ip[_P_N_K], ip[_P_RMS_FROM]
        implicit, central = ip[_P_IMPLICIT] != 0, ip[_P_CENTRAL] != 0
        dt, alpha = fp[_F_DT], fp[_F_ALPHA]
        L1, L2, L3 = fp[_F_L1], fp[_F_L2], fp[_F_L3]
        k1, k2, v_min = fp[_F_K1], fp[_F_K2], fp[_F_V_MIN]
        tau_known = fp[_F_TAU_KNOWN] != ZERO
        hold_until, dw_hold, tau_max = fp[_F_HOLD_UNTIL], fp[_F_DW_HOLD], fp[_F_TAU_MAX]
        band_pos, band_theta, band_tau = fp[_F_BAND_POS], fp[_F_BAND_THETA], fp[_F_BAND_TAU]
        diverge_pos = fp[_F_DIVERGE_POS]
        std, bound = fp[_F_NOISE_STD], fp[_F_NOISE_BOUND]
        per_period = np.float64(fp[_F_DT] * fp[_F_NOISE_RATE])
        g_m = n_k // 4
        g_second, g_last = g_m, n_k - g_m
        # once per step, shared by every trial: the reference, its heading, the counters
        ref = np.empty((max(n_end, 1), 8), f)
        ctr = np.empty((max(n_end, 1) + 1, 6), np.uint64)
        for k in range(n_end + 1):
            ni = sample_index(k, per_period)
            for c in range(3):
                ctr[k, 2 * c], ctr[k, 2 * c + 1] = counters(ni, c)
        for k in range(n_end):
            r = reference(traj, f(k) * dt, fp, P)
            for c in range(6):
                ref[k, c] = r[c]
            ref[k, 6] = math.atan2(r[4], r[1])
        r0 = reference(traj, ZERO, fp, P)
        # trials handed out in chunks of CHUNK as threads come free (Numba's default gives
        # each thread one equal share up front: on a shared machine one busy core then
        # holds the whole kernel back)
        with numba.parallel_chunksize(CHUNK):
            for i in numba.prange(n):
                key = np.uint64(keys[i])
                tau, G = tau_t[i], G_t[i]
                d = tau / dt
                dfl = np.floor(d)
                tw, tf = np.int64(dfl), d - dfl
                # start (loop.init): the robot at rest, q̂(0) = z(0) + ê
                qx = r0[0] + fp[_F_E0_X]
                qy = r0[3] + fp[_F_E0_Y]
                qt = math.atan2(r0[4], r0[1]) + fp[_F_E0_THETA_DEG] * f(np.pi / 180)
                n0x, n0y, n0t = ZERO, ZERO, ZERO
                if noise_on:
                    n0x = normal(key, ctr[0, 0], ctr[0, 1], std, bound)
                    n0y = normal(key, ctr[0, 2], ctr[0, 3], std, bound)
                    n0t = normal(key, ctr[0, 4], ctr[0, 5], std, bound)
                qhx = (qx + n0x) + fp[_F_EH0_X]
                qhy = (qy + n0y) + fp[_F_EH0_Y]
                qht = (qt + n0t) + fp[_F_EH0_THETA_DEG] * f(np.pi / 180)
                if ROWS:
                    buf = np.empty((8, slots), f)
                    for s in range(slots):
                        buf[0, s], buf[1, s], buf[2, s] = qx, qy, qt
                        buf[3, s], buf[4, s], buf[5, s] = qhx, qhy, qht
                        buf[6, s] = ZERO
                else:
                    buf = np.empty((slots, 8), f)
                    for s in range(slots):
                        buf[s, 0], buf[s, 1], buf[s, 2] = qx, qy, qt
                        buf[s, 3], buf[s, 4], buf[s, 5] = qhx, qhy, qht
                        buf[s, 6] = ZERO
                tau_hat = tau if tau_known else fp[_F_TAU_HAT0]
                nz = np.empty((NB, 3), f)  # this trial's normals, NB steps at a time
                v = math.sqrt(r0[1] * r0[1] + r0[4] * r0[4])
                dw_f = ZERO
                last_out, last_tau, div = -1, -1, -1
                peak_e, sum_sq, peak_v, peak_w, log_g, g_w = ZERO, ZERO, ZERO, ZERO, ZERO, ZERO
                for k in range(n_end):
                    t = f(k) * dt
                    if PER_STEP:
                        r = reference(traj, t, fp, P)
                        rx, rdx, rddx, ry, rdy, rddy = r
                        th_r = math.atan2(rdy, rdx)
                        ni = sample_index(k, per_period)
                        cx1, cx2 = counters(ni, 0)
                        cy1, cy2 = counters(ni, 1)
                        ct1, ct2 = counters(ni, 2)
                    else:
                        rx, rdx, rddx = ref[k, 0], ref[k, 1], ref[k, 2]
                        ry, rdy, rddy, th_r = ref[k, 3], ref[k, 4], ref[k, 5], ref[k, 6]
                        cx1, cx2, cy1, cy2 = ctr[k, 0], ctr[k, 1], ctr[k, 2], ctr[k, 3]
                        ct1, ct2 = ctr[k, 4], ctr[k, 5]
                    j = k & mask
                    ia, ib = (k - tw) & mask, (k - tw - 1) & mask
                    # 1. measurement z_k = q(t_k − τ) + n_k
                    if ROWS:
                        buf[0, j], buf[1, j], buf[2, j] = qx, qy, qt
                        zx = buf[0, ia] + tf * (buf[0, ib] - buf[0, ia])
                        zy = buf[1, ia] + tf * (buf[1, ib] - buf[1, ia])
                        zt = buf[2, ia] + tf * (buf[2, ib] - buf[2, ia])
                    else:
                        buf[j, 0], buf[j, 1], buf[j, 2] = qx, qy, qt
                        zx = buf[ia, 0] + tf * (buf[ib, 0] - buf[ia, 0])
                        zy = buf[ia, 1] + tf * (buf[ib, 1] - buf[ia, 1])
                        zt = buf[ia, 2] + tf * (buf[ib, 2] - buf[ia, 2])
                    if noise_on and NOISE_IN_STEP:
                        zx = zx + normal(key, cx1, cx2, std, bound)
                        zy = zy + normal(key, cy1, cy2, std, bound)
                        zt = zt + normal(key, ct1, ct2, std, bound)
                    elif noise_on:  # the normals of steps k … k + NB − 1 once every NB steps
                        kb = k & (NB - 1)
                        if kb == 0:
                            for kk in range(k, min(k + NB, n_end)):
                                nz[kk - k, 0] = normal(key, ctr[kk, 0], ctr[kk, 1], std, bound)
                                nz[kk - k, 1] = normal(key, ctr[kk, 2], ctr[kk, 3], std, bound)
                                nz[kk - k, 2] = normal(key, ctr[kk, 4], ctr[kk, 5], std, bound)
                        zx, zy, zt = zx + nz[kb, 0], zy + nz[kb, 1], zt + nz[kb, 2]
                    # 2. controller on q̂_k
                    sh, ch = sincos(qht)
                    u1 = (rddx + k1 * (rx - qhx)) + k2 * (rdx - v * ch)
                    u2 = (rddy + k1 * (ry - qhy)) + k2 * (rdy - v * sh)
                    dv = u1 * ch + u2 * sh
                    vg = v
                    if abs(v) < v_min:
                        vg = -v_min if v < ZERO else v_min
                    w = (u2 * ch - u1 * sh) / vg
                    # 3. delay estimator: w(t − τ̂), w'(t − τ̂), the oracle's w(t − τ)
                    hat = tau_hat / dt
                    hfl = np.floor(hat)
                    hw = np.int64(hfl)
                    hf = hat - hfl
                    ja, jb, jc = (k - hw) & mask, (k - hw - 1) & mask, (k - hw - 2) & mask
                    if ROWS:
                        buf[3, j], buf[4, j], buf[5, j] = qhx, qhy, qht
                        buf[6, j] = w
                        w_a, w_b, w_c = buf[6, ja], buf[6, jb], buf[6, jc]
                        w_ma, w_mb = buf[6, ia], buf[6, ib]
                        w_up = buf[6, (k - hw + 1) & mask]
                        qax, qay, qat = buf[3, ja], buf[4, ja], buf[5, ja]
                        qbx, qby, qbt = buf[3, jb], buf[4, jb], buf[5, jb]
                    else:
                        buf[j, 3], buf[j, 4], buf[j, 5] = qhx, qhy, qht
                        buf[j, 6] = w
                        w_a, w_b, w_c = buf[ja, 6], buf[jb, 6], buf[jc, 6]
                        w_ma, w_mb = buf[ia, 6], buf[ib, 6]
                        w_up = buf[(k - hw + 1) & mask, 6]
                        qax, qay, qat = buf[ja, 3], buf[ja, 4], buf[ja, 5]
                        qbx, qby, qbt = buf[jb, 3], buf[jb, 4], buf[jb, 5]
                    w_hat = w_a + hf * (w_b - w_a)
                    w_before = w_b + hf * (w_c - w_b)
                    if central and hw > 0:
                        dw = ((w_up + hf * (w_a - w_up)) - w_before) / (TWO * dt)
                    else:
                        dw = (w_hat - w_before) / dt
                    dw_f_new = dw_f + alpha * (dw - dw_f)
                    w_m = w_ma + tf * (w_mb - w_ma)
                    if implicit:
                        reach = ((dt * G) * dw_f_new) * dw_f_new
                        rate = ZERO
                        if reach > ZERO:
                            rate = ((-G) * dw_f_new) * clip((w_m - w_hat) / reach, -ONE, ONE)
                    else:
                        rate = ((-G) * dw_f_new) * sign_(w_m - w_hat)
                    tau_hat_new = tau_hat
                    if not (t < hold_until or abs(dw_f_new) < dw_hold or tau_known):
                        tau_hat_new = clip(tau_hat + dt * rate, ZERO, tau_max)
                    # 4. observer (16) with q̂(t − τ̂), plant (2), compensator
                    qhx_n = qhx + dt * (v * ch + L1 * (zx - (qax + hf * (qbx - qax))))
                    qhy_n = qhy + dt * (v * sh + L2 * (zy - (qay + hf * (qby - qay))))
                    qht_n = qht + dt * (w + L3 * (zt - (qat + hf * (qbt - qat))))
                    sq, cq = sincos(qt)
                    qx_n = qx + dt * (v * cq)
                    qy_n = qy + dt * (v * sq)
                    qt_n = qt + dt * w
                    v_n = v + dt * dv
                    # 5. metrics on sample k (the carried state)
                    ex, ey = qx - rx, qy - ry
                    pos = math.sqrt(ex * ex + ey * ey)  # jnp.hypot's formula costs a division
                    head = wrap_(qt - th_r)
                    if pos > band_pos or abs(head) > band_theta:
                        last_out = k
                    if abs(tau_hat - tau) > band_tau:
                        last_tau = k
                    if not pos <= peak_e:  # jnp.maximum (nan propagates)
                        peak_e = pos
                    if k >= rms_from:
                        sum_sq = sum_sq + pos * pos
                    if not abs(v) <= peak_v:
                        peak_v = abs(v)
                    if not abs(w) <= peak_w:
                        peak_w = abs(w)
                    if k >= g_last or (k >= g_second and k < g_second + g_m):
                        u = (f(k - (g_last if k >= g_last else g_second)) + HALF) / f(g_m)
                        uu = u * (ONE - u)
                        wt = uu * uu
                        ex, ey, et = qhx - qx, qhy - qy, qht - qt
                        e2 = (ex * ex + ey * ey) + et * et
                        ln = (math.log(max(e2, TINY)) - LOG_TINY) * wt
                        if k >= g_last:
                            log_g, g_w = log_g + ln, g_w + wt
                        else:
                            log_g = log_g - ln
                    total = (((((((qx_n + qy_n) + qt_n) + qhx_n) + qhy_n) + qht_n) + v_n)
                             + tau_hat_new)
                    if pos > diverge_pos or not math.isfinite(total):
                        div = k if pos > diverge_pos else k + 1  # frozen from here on
                        break
                    qx, qy, qt, qhx, qhy, qht = qx_n, qy_n, qt_n, qhx_n, qhy_n, qht_n
                    v, tau_hat, dw_f = v_n, tau_hat_new, dw_f_new
                o_last_out[i], o_last_tau[i], o_div[i] = last_out, last_tau, div
                o_peak_e[i], o_sum_sq[i], o_peak_v[i], o_peak_w[i] = peak_e, sum_sq, peak_v, peak_w
                o_tau_hat[i], o_log_g[i], o_g_w[i] = tau_hat, log_g, g_w

    return tuned


STRUCTURES = ("trials", "steps", "tuned")  # time inside / time outer / the tuned kernel
RNGS = ("hash", "numpy")  # jaxsim's counter hash / NumPy's generator
KERNELS = tuple((s, g) for s in STRUCTURES for g in RNGS if (s, g) != ("tuned", "numpy"))


def _kernel(dtype, structure: str = "trials", rng: str = "hash", options: tuple = ()) -> Any:
    if (structure, rng) not in KERNELS:
        raise ValueError(f"(structure, rng) must be one of {KERNELS}")
    if options and (structure != "tuned" or not set(options) <= set(TUNED_OPTIONS)):
        raise ValueError(f"options are the tuned kernel's, a subset of {TUNED_OPTIONS}")
    key = (np.dtype(dtype).name, structure, rng, tuple(sorted(options)))
    if key not in _NUMBA_KERNELS:
        _NUMBA_KERNELS[key] = _build_kernel(np.dtype(dtype), structure, rng, key[3])
    return _NUMBA_KERNELS[key]


def _per_trial(cfg, n: int, per_trial: Mapping[str, Any] | None):
    """τ and G of every trial ([n] arrays in the dtype): the scalars, or ``per_trial``."""
    out = {}
    for name in ("tau", "G"):
        v = np.asarray((per_trial or {}).get(name, cfg["p"][name]), cfg["dtype"])
        if v.ndim and v.shape != (n,):
            raise ValueError(f"per_trial[{name!r}] must have shape ({n},), not {v.shape}")
        # a writable copy: a read-only array is another Numba signature (a recompilation)
        out[name] = np.array(np.broadcast_to(v, (n,)), copy=True)
    return out["tau"], out["G"]


def _numba_call(kernel, cfg, n: int, seed: int, per_trial=None, rng: str = "hash"):
    p, I = cfg["p"], cfg["ints"]
    fp = np.array([p[k] for k in _FP], cfg["dtype"])
    ip = np.array([I[k] for k in _IP], np.int64)
    keys = trial_keys(seed, np.arange(n, dtype=np.uint32))
    tau_t, G_t = _per_trial(cfg, n, per_trial)
    slots = I["slots"]
    if per_trial and "tau" in per_trial:  # room for the longest per-trial delay
        slots = delay_slots(max(float(np.max(tau_t)), float(p["tau_max"])), float(p["dt"]))
        ip[_J["slots"]] = slots
    if rng == "numpy":
        _numba_seed(seed)
    tmpl = np.empty((7, slots), cfg["dtype"])
    ints = [np.empty(n, np.int64) for _ in range(3)]
    flts = [np.empty(n, cfg["dtype"]) for _ in range(7)]
    kernel(fp, ip, cfg["ctrl"], keys, tau_t, G_t, tmpl, *ints, *flts)
    return ints, flts


def _numba_seed(seed: int) -> None:
    global _SEED_FN
    if _SEED_FN is None:
        numba = _numba()

        @numba.njit
        def _seed(s):  # seeds the calling thread's generator (Numba keeps one per thread)
            np.random.seed(s)
        _SEED_FN = _seed
    _SEED_FN(int(seed) & _M32)


_SEED_FN = None


def numba_compile(dtype="float32", structure: str = "trials", rng: str = "hash",
                  options: tuple = ()) -> float:
    """Build and compile one Numba kernel (once per process); returns the seconds this call
    spent (0.0 when it was already compiled)."""
    key = (np.dtype(dtype).name, structure, rng, tuple(sorted(options)))
    if key in _NUMBA_COMPILE_S and key in _NUMBA_KERNELS:
        return 0.0
    t0 = time.perf_counter()
    kernel = _kernel(dtype, structure, rng, options)
    cfg = _prepare(resolve({"duration": 0.002, "dtype": key[0], "release_band": math.inf}))
    _numba_call(kernel, cfg, 1, 0, rng=rng)
    _NUMBA_COMPILE_S[key] = time.perf_counter() - t0
    return _NUMBA_COMPILE_S[key]


def numba_run(resolved: Mapping[str, Any], n_trials: int, seed: int = 0,
              structure: str = "trials", rng: str = "hash",
              per_trial: Mapping[str, Any] | None = None,
              options: tuple = ()) -> dict[str, np.ndarray]:
    """The closed loop of jaxsim.model.loop.run for ``n_trials`` trials in a Numba kernel;
    returns arrays keyed by :data:`FIELDS`.

    ``structure``: ``"trials"`` (``prange`` over trials, each trial's time loop inside it, the
    reference evaluated per trial and step) or ``"steps"`` (the time loop outside, a
    ``prange`` over trials inside each step, the reference evaluated once per step) or
    ``"tuned"`` (what a careful user writes with the engine's algorithmic choices: see
    :func:`_tuned`; counter hash only).
    ``rng``: ``"hash"`` (jaxsim's counter hash, the engine's noise stream) or ``"numpy"``
    (Numba's NumPy-compatible ``np.random``, one generator per thread: the same
    distribution, another stream, not reproducible across thread counts).
    ``per_trial``: optional [n] arrays ``tau`` and/or ``G``, one value per trial.
    ``options``: the tuned kernel's ablation switches (:data:`TUNED_OPTIONS`).
    The first call per (dtype, structure, rng, options) compiles (:func:`numba_compile`)."""
    cfg = _prepare(resolved)
    numba_compile(cfg["dtype"], structure, rng, options)
    (last_out, last_tau, div_step), (peak_e, sum_sq, peak_v, peak_w, tau_hat, log_g, g_w) = \
        _numba_call(_kernel(cfg["dtype"], structure, rng, options), cfg, int(n_trials), seed,
                    per_trial, rng)
    return _finalize_np(cfg["f"], last_out, last_tau, div_step, peak_e, sum_sq, peak_v, peak_w,
                        tau_hat, cfg["p"]["dt"], cfg["ints"]["n_k"], cfg["ints"]["rms_from"],
                        log_g, g_w)
