"""``jaxsim bench``: throughput of the engine beside hand-written baselines, in one run.

Every measurement runs in its own worker process (``python -m jaxsim.bench IMPL ...``), so that
each reports its own peak RSS and the device count is set before JAX starts; the repeats are
interleaved (a, b, c, d, a, b, c, d, …) and medians reported, because these machines are
shared and noisy. All implementations run the same model, dt, horizon and trials: the paper's
scenario (Section 4) on the chosen path, the trials differing in nothing but their noise
(``--axis none``), or also in their delay τ or their gain G (``--axis tau|G``: AXIS_CELLS
values, each shared by an equal run of consecutive trials, as the cells of a sweep).
"""

from __future__ import annotations

import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..engine import blocks as B
from ..engine import devices, plan, study
from ..errors import JaxsimError
from ..model import params
from . import baselines

IMPLS = {
    "jaxsim-workers": "jaxsim engine, one pinned worker process per core",
    "jaxsim": "jaxsim engine, all local devices, one process",
    "jaxsim-1": "jaxsim engine, one device",
    "jaxsim-core": "jaxsim engine, one device pinned to one core",
    "jaxsim-gpu": "jaxsim engine, all local GPUs",
    "numpy": "NumPy, vectorised over trials, Python time loop",
    "numba-trials-hash": "Numba prange over trials, time inside; counter hash",
    "numba-trials-numpy": "Numba prange over trials, time inside; np.random",
    "numba-steps-hash": "Numba time outer, prange over trials; counter hash",
    "numba-steps-numpy": "Numba time outer, prange over trials; np.random",
    "numba-tuned-hash": "Numba tuned: prange over trials, time inside; counter hash",
}
AXES = ("none", "tau", "G")
AXIS_CELLS = 16  # values of the swept parameter (--axis tau|G)
REFERENCE = "jaxsim-workers"  # what `jaxsim sweep` runs by default on a multi-core CPU


def scenario(duration: float, dtype: str, noise: str, trajectory: str = "bezier") -> dict:
    # release_band = inf: τ̂ is released at hold_until alone, the rule the baselines implement
    # (the transient rule costs the engine a few operations a step)
    over = {"duration": duration, "dtype": dtype, "trajectory": trajectory,
            "release_band": math.inf}
    if noise == "off":
        over["noise_std"] = 0.0
    return params.resolve(over)


def axis_values(axis: str) -> np.ndarray | None:
    """The AXIS_CELLS values of the swept parameter: τ across [0.05, 0.15] s (inside the
    default tau_max), G from half to twice its default."""
    if axis == "tau":
        return np.linspace(0.05, 0.15, AXIS_CELLS)
    if axis == "G":
        return params.DEFAULT_G * np.geomspace(0.5, 2.0, AXIS_CELLS)
    return None


def trial_count(trials: int, axis: str) -> int:
    """Trials actually run: a whole number per cell when the trials differ in a parameter."""
    return trials if axis == "none" else -(-trials // AXIS_CELLS) * AXIS_CELLS


def _plan(resolved: dict, trials: int, axis: str, block: int):
    doc = {"name": "bench", "trials_per_cell": trials,
           "params": {k: v for k, v in resolved.items() if k not in params.DERIVED}}
    values = axis_values(axis)
    if values is not None:
        doc["trials_per_cell"] = trials // AXIS_CELLS
        doc["params"].pop(axis, None)  # G is derived (from w_source): not among them
        doc["grid"] = {axis: [float(v) for v in values]}
    pl = plan.plan(study.from_dict(doc), block=block)
    return pl, np.arange(pl.study.n_cells)


def _inputs(pl, cells, size: int) -> list:
    combo = next(iter(pl.statics))
    return [B.inputs(pl, combo, c, size) for c in plan.blocks(cells, pl.study.trials_per_cell,
                                                               size)]


def run_jaxsim(resolved: dict, trials: int, axis: str, n_devices: int | None,
               block: int | None) -> dict:
    import jax

    n_devices = len(devices.local(n_devices))
    block = plan.block_size(trials, n_devices, block, devices.platform())  # as `jaxsim sweep`
    pl, cells = _plan(resolved, trials, axis, block)
    inputs = _inputs(pl, cells, block * n_devices)
    with devices.x64():
        t0 = time.perf_counter()
        fn = B.function(inputs[0], n_devices)
        compiled = fn.compile(inputs[0].params, inputs[0].keys)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = [compiled(b.params, b.keys) for b in inputs]
        jax.block_until_ready(out)
        wall = time.perf_counter() - t0
    stable = np.concatenate([np.asarray(o.stable)[:b.n] for o, b in zip(out, inputs)])
    return {"wall": wall, "compile": compile_s, "stable": float(stable.mean()),
            "devices": n_devices, "block": block}


def run_workers(resolved: dict, trials: int, axis: str, block: int | None) -> dict:
    """One pinned single-device worker per core, fed blocks as `jaxsim sweep` feeds them;
    every worker runs one block first (its compilation, reported apart)."""
    from ..engine.workers import ProcessExecutor, default_workers

    n = max(default_workers(), 1)
    block = plan.block_size(trials, n, block)
    pl, cells = _plan(resolved, trials, axis, block)
    inputs = _inputs(pl, cells, block)
    def start(ex) -> float:  # worker start, JAX import, compilation (or loading), one block
        t0 = time.perf_counter()
        ex.warm_up(inputs[0])
        return time.perf_counter() - t0

    # the compilation cache (a new folder: see measure) is empty for the first executor and
    # holds what it compiled for the second
    with ProcessExecutor(n) as ex:
        cold = start(ex)
    with ProcessExecutor(n) as ex:
        warm = start(ex)
        t0 = time.perf_counter()
        out = ex.run_all(inputs)
        wall = time.perf_counter() - t0
    stable = np.concatenate([np.asarray(o.stable) for o in out])
    block_s = wall * n / len(inputs)  # one block's steady time on one worker
    return {"wall": wall, "compile": cold - block_s, "compile_warm": warm - block_s,
            "stable": float(stable.mean()), "devices": n, "block": block}


def run_baseline(kind: str, resolved: dict, trials: int, axis: str) -> dict:
    values = axis_values(axis)
    per_trial = None if values is None else {axis: np.repeat(values, trials // AXIS_CELLS)}
    compile_s = 0.0
    if kind == "numpy":
        run = lambda: baselines.numpy_run(resolved, trials, per_trial=per_trial)  # noqa: E731
    else:
        _, structure, rng = kind.split("-")
        compile_s = baselines.numba_compile(resolved["dtype"], structure, rng)
        run = lambda: baselines.numba_run(resolved, trials, 0, structure, rng,  # noqa: E731
                                          per_trial)
    t0 = time.perf_counter()
    out = run()
    return {"wall": time.perf_counter() - t0, "compile": compile_s,
            "stable": float(np.mean(out["stable"]))}


def worker(impl: str, trials: int, duration: float, dtype: str, noise: str,
           block: int | None, axis: str = "none", trajectory: str = "bezier") -> dict:
    resolved = scenario(duration, dtype, noise, trajectory)
    trials = trial_count(trials, axis)
    if impl == "jaxsim-workers":
        r = run_workers(resolved, trials, axis, block)
    elif impl.startswith("jaxsim"):
        r = run_jaxsim(resolved, trials, axis, 1 if impl in ("jaxsim-1", "jaxsim-core")
                       else None, block)
    else:
        r = run_baseline(impl, resolved, trials, axis)
    steps = int(params.n_steps(duration, resolved["dt"], dtype))
    peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
               resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)  # the largest process
    r.update(impl=impl, rate=trials * steps / r["wall"], rss_mb=peak / 1024)
    return r


def measure(impl: str, trials: int, duration: float, dtype: str, noise: str,
            block: int | None = None, env: dict | None = None, axis: str = "none",
            trajectory: str = "bezier") -> dict:
    """One measurement in a fresh worker process."""
    cmd = [sys.executable, "-m", "jaxsim.bench", impl, str(trials), str(duration), dtype, noise,
           str(block or 0), axis, trajectory]
    env = {**os.environ, **(env or {})}
    cache = None
    if impl == "jaxsim-workers":  # a new, empty compilation cache: cold, then warm
        cache = tempfile.mkdtemp(prefix="jaxsim-bench-cache-")
        env["JAXSIM_CACHE_DIR"] = cache
    else:  # the other rows' compile time is a compilation's
        env["JAXSIM_CACHE_DIR"] = "off"
    if impl != "jaxsim-gpu":
        env["JAX_PLATFORMS"] = "cpu"  # the CPU rows stay on the CPU where a GPU is installed
    if impl == "jaxsim-core":  # the whole process on one core, with one XLA device
        core = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
        cmd = ["taskset", "-c", str(core), *cmd]
        env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    finally:
        if cache:
            shutil.rmtree(cache, ignore_errors=True)
    if p.returncode != 0:
        return {"impl": impl, "error": (p.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def gpu_present() -> bool:
    """A GPU JAX can use (asked of a fresh process, so that this one starts no backend)."""
    if not devices.gpu_installed():
        return False
    p = subprocess.run([sys.executable, "-c", "import jax; print(jax.default_backend())"],
                       capture_output=True, text=True)
    return p.returncode == 0 and p.stdout.strip().endswith("gpu")


def implementations(gpu: bool | None = None) -> list[str]:
    """The rows this machine can run (Numba's only where Numba is installed, the pinned core
    where taskset exists, the GPU row where a GPU is present)."""
    gpu = gpu_present() if gpu is None else gpu
    out = []
    for i in IMPLS:
        if i.startswith("numba") and not baselines.HAVE_NUMBA:
            continue
        if i == "jaxsim-core" and not shutil.which("taskset"):
            continue
        if i == "jaxsim-gpu" and not gpu:
            continue
        if i == "jaxsim-workers" and devices.usable_cores() < 2:
            continue
        out.append(i)
    return out


def select(impls: list[str], rows: str | None) -> list[str]:
    """The rows of ``impls`` that ``--rows`` names (all of them without it), in table order;
    an unknown name, or one this machine cannot run, is refused in one line."""
    if not rows:
        return impls
    want = [r.strip() for r in rows.split(",") if r.strip()]
    for r in want:
        if r not in IMPLS:
            raise JaxsimError(f"--rows {r}: not a row (one of {', '.join(IMPLS)})")
        if r not in impls:
            raise JaxsimError(f"--rows {r}: this machine cannot run it")
    return [i for i in impls if i in want]


def check(args) -> None:
    """Refuse, in one line, options the parser cannot check."""
    if not (0 < args.duration <= 3600):
        raise JaxsimError(f"--duration {args.duration}: must be in (0, 3600] s")
    axis, trajectory = getattr(args, "axis", "none"), getattr(args, "trajectory", "bezier")
    if axis not in AXES:
        raise JaxsimError(f"--axis {axis}: must be one of {', '.join(AXES)}")
    if trajectory not in params.SPECS["trajectory"].choices:
        raise JaxsimError(f"--trajectory {trajectory}: must be one of "
                          f"{', '.join(params.SPECS['trajectory'].choices)}")


def settings(args, impls: list[str]) -> dict:
    """What a bench measures (the head of its report)."""
    axis = getattr(args, "axis", "none")
    return {"trials": trial_count(args.trials, axis), "duration": float(args.duration),
            "dt": float(scenario(args.duration, args.dtype, args.noise)["dt"]),
            "dtype": args.dtype, "noise": args.noise,
            "trajectory": getattr(args, "trajectory", "bezier"), "axis": axis,
            "cores": devices.usable_cores(), "repeats": args.repeats,
            "numba": bool(baselines.HAVE_NUMBA), "gpu": "jaxsim-gpu" in impls}


def heading(d: dict) -> str:
    differ = {"none": "their noise only", "tau": f"τ ({AXIS_CELLS} values) and noise",
              "G": f"G ({AXIS_CELLS} values) and noise"}[d["axis"]]
    return (f"jaxsim bench: {d['trials']} trials × {d['duration']:g} s at dt = "
            f"{1000 * d['dt']:g} ms, {d['dtype']}, noise {d['noise']}, path {d['trajectory']}, "
            f"trials differ in {differ}; {d['cores']} cores; median of {d['repeats']} "
            f"interleaved runs")


def measure_all(args, impls: list[str], log) -> dict[str, list[dict]]:
    """Every row, ``args.repeats`` times, interleaved; ``log`` hears each run's line."""
    axis, trajectory = getattr(args, "axis", "none"), getattr(args, "trajectory", "bezier")
    results: dict[str, list[dict]] = {i: [] for i in impls}
    for r in range(args.repeats):
        for impl in impls:
            results[impl].append(measure(impl, args.trials, args.duration, args.dtype,
                                         args.noise, axis=axis, trajectory=trajectory))
            log(f"  run {r + 1}/{args.repeats} {impl}: {_short(results[impl][-1])}")
    return results


def report(head: dict, results: dict[str, list[dict]]) -> dict:
    """The bench as data: its settings, one row per implementation (medians, every rate,
    the speed-up of the reference) and the targets; :func:`text` renders it."""
    med = medians(results)
    ref_impl = REFERENCE if REFERENCE in med else "jaxsim"
    ref = med.get(ref_impl, {}).get("rate")
    rows = []
    for impl, runs in results.items():
        m = med.get(impl)
        row = {"impl": impl, "description": IMPLS[impl],
               "error": None if m else runs[-1].get("error") if runs else "not run",
               "rates": [r["rate"] for r in runs if "error" not in r]}
        row.update({k: (m[k] if m else None) for k in ("rate", "wall", "compile", "rss_mb",
                                                       "stable")})
        row["ref_speedup"] = ref / m["rate"] if m and ref else None
        rows.append(row)
    return {**head, "reference": ref_impl, "rows": rows, "targets": target_data(results)}


def text(d: dict) -> str:
    """The table, the targets and what was skipped, as ``jaxsim bench`` prints them."""
    lines = [f"{'implementation':<54} {'trial-steps/s':>13} {'wall s':>8} {'compile s':>9} "
             f"{'peak RSS MB':>11} {'stable':>6} {'ref ×':>6}"]
    for r in d["rows"]:
        if r["rate"] is None:
            continue
        ratio = "-" if r["ref_speedup"] is None else f"{r['ref_speedup']:.2f}"
        lines.append(f"{r['description']:<54} {r['rate']:>13.3g} {r['wall']:>8.2f} "
                     f"{r['compile']:>9.2f} {r['rss_mb']:>11.0f} {r['stable']:>6.3f} "
                     f"{ratio:>6}")
    for r in d["rows"]:
        if r["rate"] is None:
            lines.append(f"{r['description']:<54} failed: {r['error']}")
    lines.append(f"(ref × = how many times faster the reference row, "
                 f"{IMPLS[d['reference']]!r}, is)")
    lines += target_lines(d["targets"])
    if not d["numba"]:
        lines.append("Numba baselines skipped: numba is not installed (pip install '.[bench]')")
    if not d["gpu"]:
        lines.append("no GPU row: JAX sees no GPU here (pip install '.[cuda]' on a CUDA "
                     "machine)")
    return "\n".join(lines)


def _short(r: dict) -> str:
    return r.get("error") or f"{r['rate']:.3g} trial-steps/s"


def medians(results: dict[str, list[dict]]) -> dict[str, dict[str, float]]:
    med = {}
    for impl, runs in results.items():
        ok = [r for r in runs if "error" not in r]
        if ok:
            med[impl] = {k: float(np.median([r[k] for r in ok]))
                         for k in ("rate", "wall", "compile", "compile_warm", "rss_mb",
                                   "stable") if all(k in r for r in ok)}
    return med


def target_data(results: dict[str, list[dict]]) -> list[dict]:
    """The issue's targets, each with its measured value and whether it is met."""
    med = medians(results)
    rate = {k: m["rate"] for k, m in med.items()}
    out = []

    def target(name, value, unit, op, goal):
        met = value >= goal if op == "≥" else value <= goal
        out.append({"name": name, "value": value, "unit": unit, "op": op, "target": goal,
                    "met": bool(met)})

    eng = rate.get(REFERENCE) or rate.get("jaxsim")
    nb = {k: v for k, v in rate.items() if k.startswith("numba")}
    if eng and nb:
        best = max(nb, key=nb.get)
        target(f"engine / strongest Numba ({best})", eng / nb[best], "×", "≥", 1.5)
    if rate.get(REFERENCE) and rate.get("jaxsim-core"):
        n = devices.usable_cores()
        target(f"{n} cores / one pinned core", rate[REFERENCE] / rate["jaxsim-core"], "×", "≥",
               round(0.9 * n, 1))
    if REFERENCE in med:  # the workers' start-up: an empty compilation cache, then a warm one
        target("worker start + compile", med[REFERENCE]["compile"], "s", "≤", 3.0)
        if "compile_warm" in med[REFERENCE]:
            target("worker start + compile, warm compilation cache",
                   med[REFERENCE]["compile_warm"], "s", "≤", 3.0)
    return out


def target_lines(targets: list[dict]) -> list[str]:
    return [f"{t['name']}: {t['value']:.2f}{'×' if t['unit'] == '×' else ' s'} (target "
            f"{t['op']} {t['target']:g}: {'met' if t['met'] else 'NOT met'})" for t in targets]


def targets(results: dict[str, list[dict]]) -> str:
    return "\n".join(target_lines(target_data(results)))
