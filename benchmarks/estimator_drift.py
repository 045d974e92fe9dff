"""The delay estimator's mean drift field, E[τ̂'] / G as a function of δ = τ̂ − τ (docs/estimator.md).

One recorded run with G = 0 (τ̂ frozen at τ, so the loop is the one the estimator would see
near convergence) gives the controller's w at every step; for each δ the script forms, from
that history and with the loop's own interpolation, σ = w_m(t − τ) − w(t − τ̂) with the oracle
w_m and w'(t − τ̂) (backward or central difference), and averages −w'·sign(σ) over t ∈ [2, 6] s:
the mean of (10) per unit G, in rad/s². A positive value pushes τ̂ up, a negative one down;
an estimator that finds τ needs positive values for δ < 0 and negative ones for δ > 0.

    python benchmarks/estimator_drift.py                       # per-step noise, then held
    python benchmarks/estimator_drift.py --set noise_std=0     # the path's own w' alone
"""

from __future__ import annotations

import argparse

import numpy as np

from jaxsim.cli.args import parse_sets
from jaxsim.engine.record import simulate
from jaxsim.model import params

DELTAS_MS = (-20, -5, -2, -1, -0.5, -0.25, 0.25, 0.5, 1, 2, 5, 20)


def tap(w, k, d):
    """w(t_k − d·dt) by linear interpolation, and the samples one and two steps older."""
    whole = np.floor(d).astype(int)
    frac = d - whole
    a, b, c, up = w[k - whole], w[k - whole - 1], w[k - whole - 2], w[k - whole + 1]
    return a + frac * (b - a), b + frac * (c - b), up + frac * (a - up)


def drift(w, dt, tau, delta, scheme):
    k = np.arange(round(2.0 / dt), len(w) - 2)
    w_m = tap(w, k, tau / dt)[0]
    w_hat, w_before, w_after = tap(w, k, (tau + delta) / dt)
    dw = (w_hat - w_before) / dt if scheme == "backward" else (w_after - w_before) / (2 * dt)
    return float(np.mean(-dw * np.sign(w_m - w_hat)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], type=lambda s: tuple(s.split("=", 1)))
    args = ap.parse_args(argv)
    over = parse_sets(args.set)
    print("δ [ms]:", " ".join(f"{d:+6g}" for d in DELTAS_MS))
    for noise_rate in (0.0, 1000.0 if "dt" in over else 100.0):
        for tau in (0.1, 0.1005):
            r = params.resolve({"duration": 6.0, "dtype": "float64", "noise_rate": noise_rate,
                                **over, "G": 0.0, "tau": tau, "tau_hat0": tau})
            _, s = simulate(r, every=1)
            for scheme in ("backward", "central"):
                row = [drift(s["w"], r["dt"], tau, d * 1e-3, scheme) for d in DELTAS_MS]
                print(f"noise_rate {noise_rate:6g} τ = {tau} {scheme:8s}",
                      " ".join(f"{x:+6.2f}" for x in row))


if __name__ == "__main__":
    main()
