"""The lag of Remark 3's differentiator under the paper's noise (docs/estimator.md).

The delay estimator with ``w_source = "differentiator"`` compares w_m(t − τ), estimated by a
super-twisting differentiator of the measured heading, with the controller's w(t − τ̂). A
differentiator that lags by ℓ makes σ vanish at τ̂ = τ + ℓ, not at τ: the estimator then
converges on τ + ℓ, clipped at τ_max. This script measures ℓ on the estimator's own
differentiator (jaxsim.model.delay_estimator.super_twisting), fed by a known heading: the
integral of the bezier path's w_r (θ' = w_r, θ(0) = θ_r(0)), plus the paper's clipped noise held
at 1 kHz (jaxsim.model.noise), for several Lipschitz constants L. The lag is the shift d that
minimises the mean squared difference between the estimate d1(t) and w_r(t − d) over
t ∈ [2, 10] s (a grid of shifts, 0.5 ms apart); it also prints that difference's RMS.

    python benchmarks/differentiator_lag.py [--seeds 32] [--dt 1e-3]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsim.model import delay_estimator, noise, paths, params
from jaxsim.model.keys import trial_key

LIPSCHITZ = (2.0, 20.0, 50.0, 200.0)
DURATION = 10.0


def estimates(lipschitz: float, dt: float, seeds: int, noisy: bool):
    """(t, w_r(t), d1(t) per seed [steps, seeds])."""
    r = params.resolve({"dt": dt})
    p = params.Params(*(jnp.asarray(r[k], jnp.float64) for k in params.TRACED_KEYS))
    n = int(round(DURATION / dt))
    t = jnp.arange(n) * dt
    ref = jax.vmap(lambda s: paths.reference("bezier", p, s))(t)
    w_r = paths.yaw_rate(ref)
    theta = paths.heading(ref)[0] + jnp.concatenate([jnp.zeros(1), jnp.cumsum(w_r)[:-1] * dt])
    keys = trial_key(0, jnp.arange(seeds, dtype=jnp.uint32))
    std = r["noise_std"] if noisy else 0.0

    def body(c, k):
        d0, d1 = c
        i = noise.sample_index(k, dt, r["noise_rate"])
        z = theta[k] + noise.clipped_normal(keys, i, 2, std, r["noise_bound"], jnp.float64)
        d0, d1 = delay_estimator.super_twisting(d0, d1, z, lipschitz, dt)
        return (d0, d1), d1

    start = (jnp.full(seeds, theta[0]), jnp.zeros(seeds))
    _, d1 = lax.scan(body, start, jnp.arange(n))
    return np.asarray(t), np.asarray(w_r), np.asarray(d1)


def lag(t, w_r, d1, dt):
    """The shift d ≥ 0 that best aligns d1(t) with w_r(t − d), per seed, and the RMS left."""
    use = t >= 2.0
    shifts = np.arange(0.0, 0.3, 5e-4)
    errors = []
    for d in shifts:
        ref = np.interp(t[use] - d, t, w_r)
        errors.append(np.sqrt(np.mean((d1[use] - ref[:, None]) ** 2, axis=0)))
    errors = np.asarray(errors)  # [shifts, seeds]
    best = errors.argmin(axis=0)
    return shifts[best], errors[best, np.arange(errors.shape[1])]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--dt", type=float, default=1e-3)
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    print(f"super-twisting differentiator of θ = ∫ w_r (bezier path), dt = {a.dt:g} s, "
          f"{a.seeds} seeds, lag over t ∈ [2, {DURATION:g}] s")
    print(f"{'L [rad/s²]':>10}  {'noise':>9}  {'lag median [ms]':>15}  {'lag range [ms]':>15}  "
          f"{'RMS error [rad/s]':>17}")
    for lipschitz in LIPSCHITZ:
        for noisy in (False, True):
            t, w_r, d1 = estimates(lipschitz, a.dt, a.seeds, noisy)
            shift, rms = lag(t, w_r, d1, a.dt)
            print(f"{lipschitz:>10g}  {'paper' if noisy else 'none':>9}  "
                  f"{1e3 * np.median(shift):>15.1f}  "
                  f"{1e3 * shift.min():>7.1f}–{1e3 * shift.max():<7.1f}  "
                  f"{np.median(rms):>17.3f}")


if __name__ == "__main__":
    main()
