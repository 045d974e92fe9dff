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


def main(per_cell: int = 2048, duration: float = 10.0, repeats: int = 3) -> dict:
    """Print and return (rate, diverged fraction) of each block."""
    import jax

    import jaxsim

    jaxsim.configure_cpu_devices()
    from jaxsim.engine import blocks as B
    from jaxsim.engine import devices, plan, study

    blocks = {}
    for name, grid in (("none diverge", {"L": [10.0, 10.5]}), ("half diverge", {"L": [10.0, 40.0]})):
        doc = {"name": name, "trials_per_cell": per_cell,
               "params": {"duration": duration, "tau_known": 1}, "grid": grid}
        block = min(1024, per_cell)
        pl = plan.plan(study.from_dict(doc), block=block)
        n_dev = len(jax.local_devices())
        chunks = list(plan.blocks(np.arange(2), per_cell, block * n_dev))
        combo = next(iter(pl.statics))
        with devices.x64():
            inputs = [B.inputs(pl, combo, c, block * n_dev) for c in chunks]
            compiled = B.function(inputs[0], n_dev).compile(inputs[0].params, inputs[0].keys)
        blocks[name] = (compiled, [(b.params, b.keys) for b in inputs],
                        pl.statics[combo].n_steps)
    times = {k: [] for k in blocks}
    diverged = {}
    for _ in range(repeats):
        for name, (compiled, inputs, _) in blocks.items():
            t0 = time.perf_counter()
            with devices.x64():
                out = [compiled(p, k) for p, k in inputs]
            jax.block_until_ready(out)
            times[name].append(time.perf_counter() - t0)
            diverged[name] = float(np.mean(np.concatenate([np.asarray(o.diverged)
                                                           for o in out])))
    out = {}
    for name, (_, _, steps) in blocks.items():
        rate = 2 * per_cell * steps / np.median(times[name])
        print(f"{name:<14} diverged fraction {diverged[name]:.2f}   {rate:.3g} trial-steps/s")
        out[name] = (rate, diverged[name])
    return out

if __name__ == "__main__":
    main()
