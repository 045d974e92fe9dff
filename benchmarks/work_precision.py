"""Work–precision diagram of the two integrators: accuracy against cost, measured in one run.

    python benchmarks/work_precision.py [--duration 10] [--trials 1024] [--repeats 3]
                                        [-o results/work_precision.png] [--json OUT.json]

Accuracy: the paper's loop on the `eight` path with the noise off, G = 0 (τ̂ held at
τ̂(0) = 0.04 s against τ = 0.1 s, so the observer runs with a delay mismatch), the paper's
initial errors, float64. For each integrator and dt ∈ {5, 2, 1, 0.5, 0.2, 0.1} ms the
deviation is the largest |x − x*|, |y − y*| (m) and |θ − θ*| (rad) over the samples every
10 ms of the whole run, transient included, where (x*, y*, θ*) is the dt → 0 reference:
Richardson's extrapolation of two Heun runs at dt_ref and dt_ref/2 (Heun is second order, so
r = h/2-run + (h/2-run − h-run)/3); its own error is estimated as |h/2-run − h-run|/3 and
printed.

Cost: trial-steps per second of the engine (the compiled, sharded block of ``jaxsim sweep``,
all local devices, float64 as above), for every (integrator, dt), compilation excluded; the
configurations are timed interleaved, the median of ``--repeats`` is kept, and the cost of a
study is reported as seconds per 4096 trials over the run's duration.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

DTS = (5e-3, 2e-3, 1e-3, 5e-4, 2e-4, 1e-4)
INTEGRATORS = ("euler", "heun")
SCENARIO = dict(trajectory="eight", noise_std=0.0, G=0.0, tau=0.1, tau_hat0=0.04,
                dtype="float64")
EVERY_S = 0.01  # the comparison grid: a multiple of every dt
TARGET = 1e-3  # m, rad


def trajectory(integrator: str, dt: float, duration: float, over: dict | None = None):
    """The recorded pose (x, y, θ) every 10 ms, as an array [3, n]."""
    from jaxsim.engine import record
    from jaxsim.model import params

    r = params.resolve({**SCENARIO, **(over or {}), "duration": duration, "dt": dt,
                        "integrator": integrator})
    _, s = record.simulate(r, every=round(EVERY_S / dt))
    return np.stack([s["x"], s["y"], s["theta"]])


def reference(duration: float, dt_ref: float, over: dict | None = None):
    """Richardson extrapolation of Heun at dt_ref and dt_ref/2, and its estimated error."""
    a = trajectory("heun", dt_ref, duration, over)
    b = trajectory("heun", dt_ref / 2, duration, over)
    return b + (b - a) / 3, float(np.max(np.abs(b - a)) / 3)


def deviation(traj, ref) -> float:
    n = min(traj.shape[1], ref.shape[1])
    return float(np.max(np.abs(traj[:, :n] - ref[:, :n])))


def throughput(configs, trials: int, duration: float, repeats: int) -> dict:
    """Trial-steps/s of the engine per (integrator, dt), timed interleaved, median kept."""
    import jax

    from jaxsim.engine import blocks as B
    from jaxsim.engine import devices, plan, study
    from jaxsim.model import params

    n_devices = len(devices.local())
    block = plan.block_size(trials, n_devices)
    fns = {}
    for integrator, dt in configs:
        doc = {"name": "work_precision", "trials_per_cell": trials,
               "params": {**SCENARIO, "duration": duration, "dt": dt, "integrator": integrator}}
        pl = plan.plan(study.from_dict(doc), block=block)
        size = block * n_devices
        combo = next(iter(pl.statics))
        with devices.x64():
            inputs = [B.inputs(pl, combo, c, size)
                      for c in plan.blocks(np.arange(1), trials, size)]
            fn = B.function(inputs[0], n_devices)
            compiled = fn.compile(inputs[0].params, inputs[0].keys)
        steps = int(params.n_steps(duration, dt, SCENARIO["dtype"]))
        fns[integrator, dt] = (compiled, inputs, trials * steps)
    times = {c: [] for c in configs}
    for _ in range(repeats):
        for c in configs:
            compiled, inputs, work = fns[c]
            with devices.x64():
                t0 = time.perf_counter()
                jax.block_until_ready([compiled(b.params, b.keys) for b in inputs])
                times[c].append(time.perf_counter() - t0)
    return {c: fns[c][2] / float(np.median(times[c])) for c in configs}


def crossing(cost, dev, target=TARGET) -> tuple[float, bool]:
    """The cost at which the deviation falls to ``target``: log-log interpolation between the
    two measured points around it, or, where no measured dt reaches it, extrapolation along
    the line through the two most accurate points (returned with True)."""
    order = np.argsort(cost)
    c, d = np.log(np.asarray(cost)[order]), np.log(np.asarray(dev)[order])
    goal = np.log(target)
    if d[0] <= goal:
        return float(np.exp(c[0])), False
    for i in range(len(c) - 1):
        if d[i] > goal >= d[i + 1]:
            w = (goal - d[i]) / (d[i + 1] - d[i])
            return float(np.exp(c[i] + w * (c[i + 1] - c[i]))), False
    slope = (c[-1] - c[-2]) / (d[-1] - d[-2])
    return float(np.exp(c[-1] + slope * (goal - d[-1]))), True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time, s")
    ap.add_argument("--dt-ref", type=float, default=5e-5, help="reference: Heun at this dt "
                    "and half of it, Richardson-extrapolated")
    ap.add_argument("--trials", type=int, default=1024, help="trials per throughput run")
    ap.add_argument("--bench-duration", type=float, default=1.0,
                    help="simulated time of each throughput run, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("-o", "--output", type=Path, default=Path("results/work_precision.png"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    import jaxsim

    jaxsim.configure_cpu_devices()
    ref, ref_err = reference(args.duration, args.dt_ref)
    configs = [(i, dt) for dt in DTS for i in INTEGRATORS]
    dev = {c: deviation(trajectory(*c, args.duration), ref) for c in configs}
    rate = throughput(configs, args.trials, args.bench_duration, args.repeats)
    cost = {c: 4096 * args.duration / c[1] / rate[c] for c in configs}  # s per 4096 trials

    print(f"work-precision: eight path, noise off, G = 0, tau = 0.1 s, tau_hat = 0.04 s, "
          f"{args.duration:g} s, float64; reference Heun at {args.dt_ref * 1e3:g}/"
          f"{args.dt_ref * 500:g} ms, Richardson (estimated error {ref_err:.1e})")
    print(f"{'integrator':<10} {'dt ms':>6} {'max deviation':>14} {'trial-steps/s':>14} "
          f"{'s / 4096 trials':>16}")
    for c in configs:
        print(f"{c[0]:<10} {c[1] * 1e3:>6g} {dev[c]:>14.3e} {rate[c]:>14.3e} {cost[c]:>16.2f}")
    per_step = {dt: rate["euler", dt] / rate["heun", dt] for dt in DTS}
    print("cost per step, heun / euler: " + ", ".join(f"{dt * 1e3:g} ms {r:.2f}"
                                                     for dt, r in per_step.items()))
    at = {i: crossing([cost[i, dt] for dt in DTS], [dev[i, dt] for dt in DTS])
          for i in INTEGRATORS}
    note = {i: " (extrapolated)" if at[i][1] else "" for i in INTEGRATORS}
    print(f"cost to reach {TARGET:g}: euler {at['euler'][0]:.3g} s{note['euler']}, heun "
          f"{at['heun'][0]:.3g} s{note['heun']} per 4096 trials: heun "
          f"{at['euler'][0] / at['heun'][0]:.1f}x cheaper")
    order = {i: float(np.polyfit(np.log(DTS), np.log([dev[i, dt] for dt in DTS]), 1)[0])
             for i in INTEGRATORS}
    print("fitted order (slope of log deviation on log dt): " + ", ".join(
        f"{i} {order[i]:.2f}" for i in INTEGRATORS))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxsim.analysis import figstyle

    fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
    for i, marker in zip(INTEGRATORS, "os"):
        xs, ys = [cost[i, dt] for dt in DTS], [dev[i, dt] for dt in DTS]
        ax.loglog(xs, ys, marker=marker, label=i)
        for x, y, dt in zip(xs, ys, DTS):
            ax.annotate(f"{dt * 1e3:g} ms", (x, y), textcoords="offset points", xytext=(4, 4),
                        fontsize=7, annotation_clip=False)
    ax.axhline(TARGET, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("cost: seconds per 4096 trials of %g s (this machine, all cores)"
                  % args.duration)
    ax.set_ylabel("max deviation from the dt → 0 reference (m, rad)")
    ax.set_title("Work–precision: eight path, noise off, G = 0, τ̂ = 0.04 s, τ = 0.1 s",
                 fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.margins(x=0.12, y=0.1)  # room for the dt labels of the outermost points
    ax.legend()
    figstyle.finish(fig)
    from matplotlib.ticker import FuncFormatter, LogLocator

    ax.yaxis.set_major_locator(LogLocator(subs=(1,)))  # six decades: one label each
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=120)
    print(f"wrote {args.output}")
    if args.json:
        args.json.write_text(json.dumps({
            "reference_error": ref_err, "per_step_ratio": {str(k): v for k, v in per_step.items()},
            "cost_at_target": {i: {"cost": at[i][0], "extrapolated": at[i][1]}
                               for i in INTEGRATORS}, "order": order,
            "rows": [dict(integrator=c[0], dt=c[1], deviation=dev[c], rate=rate[c],
                          cost=cost[c]) for c in configs]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
