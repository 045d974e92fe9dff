"""``jaxsim bench``: throughput of the engine beside hand-written baselines, in one run.

Every measurement runs in its own worker process (``python -m jaxsim.bench IMPL ...``), so that
each reports its own peak RSS and the device count is set before JAX starts; the repeats are
interleaved (a, b, c, d, a, b, c, d, …) and medians reported, because these machines are
shared and noisy. All implementations run the same model, dt, horizon and trials: the paper's
scenario (Section 4) on the default path.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import time

import numpy as np

from ..engine import blocks as B
from ..engine import devices, plan, study
from ..errors import JaxsimError
from ..model import params
from . import baselines

IMPLS = {
    "jaxsim": "jaxsim engine, all local devices",
    "jaxsim-1": "jaxsim engine, one device",
    "jaxsim-core": "jaxsim engine, one device pinned to one core",
    "numpy": "NumPy, vectorised over trials, Python time loop",
    "numba": "Numba @njit(parallel=True), prange over trials",
}


def scenario(duration: float, dtype: str, noise: str) -> dict:
    over = {"duration": duration, "dtype": dtype}
    if noise == "off":
        over["noise_std"] = 0.0
    return params.resolve(over)


def run_jaxsim(resolved: dict, trials: int, n_devices: int | None, block: int | None) -> dict:
    import jax

    n_devices = len(devices.local(n_devices))
    block = plan.block_size(trials, n_devices, block)  # as `jaxsim sweep` sizes its blocks
    doc = {"name": "bench", "trials_per_cell": trials,
           "params": {k: v for k, v in resolved.items() if k not in params.DERIVED}}
    pl = plan.plan(study.from_dict(doc), block=block)
    size = block * n_devices
    chunks = list(plan.blocks(np.arange(1), trials, size))
    inputs = [B.inputs(pl, (), c, size) for c in chunks]
    with devices.x64():
        t0 = time.perf_counter()
        fn = B.function(inputs[0], n_devices)
        compiled = fn.compile(inputs[0].params, inputs[0].keys)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = [compiled(b.params, b.keys) for b in inputs]
        jax.block_until_ready(out)
        wall = time.perf_counter() - t0
    stable = np.concatenate([np.asarray(o.stable)[:len(c)] for o, c in zip(out, chunks)])
    return {"wall": wall, "compile": compile_s, "stable": float(stable.mean())}


def run_baseline(kind: str, resolved: dict, trials: int) -> dict:
    compile_s = 0.0
    if kind == "numba":
        compile_s = baselines.numba_compile(resolved["dtype"])
    run = baselines.numba_run if kind == "numba" else baselines.numpy_run
    t0 = time.perf_counter()
    out = run(resolved, trials)
    return {"wall": time.perf_counter() - t0, "compile": compile_s,
            "stable": float(np.mean(out["stable"]))}


def worker(impl: str, trials: int, duration: float, dtype: str, noise: str,
           block: int | None) -> dict:
    resolved = scenario(duration, dtype, noise)
    if impl.startswith("jaxsim"):
        r = run_jaxsim(resolved, trials, None if impl == "jaxsim" else 1, block)
    else:
        r = run_baseline(impl, resolved, trials)
    steps = int(params.n_steps(duration, resolved["dt"], dtype))
    r.update(impl=impl, rate=trials * steps / r["wall"],
             rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return r


def measure(impl: str, trials: int, duration: float, dtype: str, noise: str,
            block: int | None = None, env: dict | None = None) -> dict:
    """One measurement in a fresh worker process."""
    cmd = [sys.executable, "-m", "jaxsim.bench", impl, str(trials), str(duration), dtype, noise,
           str(block or 0)]
    env = {**os.environ, **(env or {})}
    if impl == "jaxsim-core":  # the whole process on one core, with one XLA device
        core = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
        cmd = ["taskset", "-c", str(core), *cmd]
        env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        return {"impl": impl, "error": (p.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(args) -> int:
    if not (0 < args.duration <= 3600):
        raise JaxsimError(f"--duration {args.duration}: must be in (0, 3600] s")
    impls = [i for i in IMPLS if (i != "numba" or baselines.HAVE_NUMBA)
             and (i != "jaxsim-core" or shutil.which("taskset"))]
    results: dict[str, list[dict]] = {i: [] for i in impls}
    print(f"jaxsim bench: {args.trials} trials × {args.duration:g} s at dt = 1 ms, "
          f"{args.dtype}, noise {args.noise}; median of {args.repeats} interleaved runs",
          flush=True)
    for r in range(args.repeats):
        for impl in impls:
            results[impl].append(measure(impl, args.trials, args.duration, args.dtype,
                                         args.noise))
            print(f"  run {r + 1}/{args.repeats} {impl}: "
                  f"{_short(results[impl][-1])}", file=sys.stderr, flush=True)
    print(table(results))
    if not baselines.HAVE_NUMBA:
        print("(d) Numba baseline skipped: numba is not installed (pip install '.[bench]')")
    return 0


def _short(r: dict) -> str:
    return r.get("error") or f"{r['rate']:.3g} trial-steps/s"


def table(results: dict[str, list[dict]]) -> str:
    med = {}
    for impl, runs in results.items():
        ok = [r for r in runs if "error" not in r]
        if ok:
            med[impl] = {k: float(np.median([r[k] for r in ok]))
                         for k in ("rate", "wall", "compile", "rss_mb", "stable")}
    ref = med.get("jaxsim", {}).get("rate")
    rows = [f"{'implementation':<52} {'trial-steps/s':>13} {'wall s':>8} {'compile s':>9} "
            f"{'peak RSS MB':>11} {'stable':>6} {'jaxsim ×':>8}"]
    for impl, m in med.items():
        ratio = f"{ref / m['rate']:.2f}" if ref else "-"
        rows.append(f"{IMPLS[impl]:<52} {m['rate']:>13.3g} {m['wall']:>8.2f} "
                    f"{m['compile']:>9.2f} {m['rss_mb']:>11.0f} {m['stable']:>6.3f} {ratio:>8}")
    for impl, runs in results.items():
        if impl not in med:
            rows.append(f"{IMPLS[impl]:<52} failed: {runs[-1].get('error')}")
    return "\n".join(rows)
