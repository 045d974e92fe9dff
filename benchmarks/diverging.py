"""Throughput of a block in which half the trials diverge, against a block in which none do.

    python benchmarks/diverging.py

A diverged trial's metrics freeze but its lanes keep computing (with inf/NaN values, which
cost the same as finite ones on x86): the block's throughput must not collapse.
Both blocks: 4096 trials × 10 s, float32, noise on, all devices, tau known to the observer;
"half" sets L = 40 (L·τ = 4 ≫ π/2) for every other trial. Median of 3, interleaved.
"""

from __future__ import annotations

import time

import numpy as np


def main() -> None:
    import jax

    import jaxsim

    jaxsim.configure_cpu_devices()
    from jaxsim.engine import blocks as B
    from jaxsim.engine import devices, plan, study

    blocks = {}
    for name, grid in (("none diverge", {"L": [10.0, 10.5]}), ("half diverge", {"L": [10.0, 40.0]})):
        doc = {"name": name, "trials_per_cell": 2048,
               "params": {"duration": 10.0, "tau_known": 1}, "grid": grid}
        pl = plan.plan(study.from_dict(doc), block=1024)
        n_dev = len(jax.local_devices())
        chunks = list(plan.blocks(np.arange(2), 2048, 1024 * n_dev))
        inputs = [B.inputs(pl, (), c, 1024 * n_dev) for c in chunks]
        with devices.x64():
            compiled = B.function(inputs[0], n_dev).lower(inputs[0].params,
                                                          inputs[0].keys).compile()
        blocks[name] = (compiled, [(b.params, b.keys) for b in inputs],
                        pl.statics[()].n_steps)
    times = {k: [] for k in blocks}
    diverged = {}
    for _ in range(3):
        for name, (compiled, inputs, _) in blocks.items():
            t0 = time.perf_counter()
            with devices.x64():
                out = [compiled(p, k) for p, k in inputs]
            jax.block_until_ready(out)
            times[name].append(time.perf_counter() - t0)
            diverged[name] = float(np.mean(np.concatenate([np.asarray(o.diverged)
                                                           for o in out])))
    for name, (_, _, steps) in blocks.items():
        rate = 4096 * steps / np.median(times[name])
        print(f"{name:<14} diverged fraction {diverged[name]:.2f}   {rate:.3g} trial-steps/s")

if __name__ == "__main__":
    main()
