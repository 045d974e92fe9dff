"""Start-up of `jaxsim sweep` with worker processes: how much of the whole command is not
the blocks' steady compute, cold (an empty compilation cache) and warm.

    python benchmarks/startup.py                      # about 2 minutes on 2 cores
    python benchmarks/startup.py --root OTHER_CHECKOUT  # the same, another version's code
    python benchmarks/startup.py --phases             # one worker's phases, one and two at once

Start-up is defined as the command's wall time minus its steady compute: the study (one
cell, 5 s horizon) is run with r = 1, 2 and 3 rounds of blocks (r × workers × block trials),
and the wall time is fitted as a + b·r; the intercept a is the start-up (the start of the
processes, importing JAX, planning, compiling, writing and closing the file, exiting), b the
time of one round. Each size runs `repeats` times, interleaved, in fresh processes; medians.
Cold runs use a new, empty JAXSIM_CACHE_DIR each time; warm runs one filled beforehand.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STUDY = 'name = "startup"\ntrials_per_cell = {n}\n[params]\nduration = {duration}\n[grid]\ntau = [0.1]\n'


def sweep_wall(root: Path, d: Path, n: int, duration: float, workers: int, block: int,
               cache: Path | None) -> float:
    study = d / f"s{n}.toml"
    study.write_text(STUDY.format(n=n, duration=duration))
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(root)}
    env["JAXSIM_CACHE_DIR"] = str(cache) if cache else "off"
    cmd = [sys.executable, "-m", "jaxsim", "sweep", str(study), "-o", str(d / "o.h5"),
           "--overwrite", "--quiet", "--workers", str(workers), "--block", str(block)]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=root, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def startup(runs: list[tuple[str, Path, str]], repeats: int, duration: float, workers: int,
            block: int) -> dict[str, dict]:
    """Start-up of each (label, checkout, cache mode) in ``runs``, all interleaved."""
    rounds = (1, 2, 3)
    walls = {label: {r: [] for r in rounds} for label, _, _ in runs}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for label, root, mode in runs:
            if mode == "warm":  # filled once, before the measured runs
                sweep_wall(root, d, workers * block, duration, workers, block, d / label)
        for k in range(repeats):
            for label, root, mode in runs:
                for r in rounds:
                    cache = {"warm": d / label, "cold": d / f"cold-{label}-{k}-{r}"}.get(mode)
                    walls[label][r].append(sweep_wall(root, d, r * workers * block, duration,
                                                      workers, block, cache))
    out = {}
    for label, w in walls.items():
        med = np.array([np.median(w[r]) for r in rounds])
        b, a = np.polyfit(rounds, med, 1)
        out[label] = {"walls": dict(zip(rounds, med)), "startup": float(a), "round": float(b),
                      "spread": float(max(np.ptp(w[r]) for r in rounds))}
    return out


PHASES = r'''
import os, sys, time, pickle
t0 = float(sys.argv[1]); core = int(sys.argv[2])
def mark(what): print(f"worker {core}: {what:<22} {time.time() - t0:5.2f} s", flush=True)
mark("python started")
os.sched_setaffinity(0, {core})
from jaxsim.engine.devices import configure_cpu_devices
configure_cpu_devices(1)
import jax; mark("jax imported")
from jaxsim.engine import blocks; mark("engine imported")
jax.devices(); mark("backend started")
b = pickle.load(open(sys.argv[3], "rb"))
with jax.enable_x64(True):
    c = blocks.function(b, 1).compile(b.params, b.keys); mark("block compiled")
    jax.block_until_ready(c(b.params, b.keys)); mark("block 1 run")
    jax.block_until_ready(c(b.params, b.keys)); mark("block 2 run")
'''


def phases(root: Path, duration: float, block: int) -> None:
    """One worker's life, timed: alone, then two at once (as `jaxsim sweep` starts them)."""
    import pickle

    sys.path.insert(0, str(root))
    from jaxsim.bench import throughput as T

    pl, cells = T._plan(T.scenario(duration, "float32", "on"), block, "none", block)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "block.pkl"
        path.write_bytes(pickle.dumps(T._inputs(pl, cells, block)[0]))
        env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(root),
               "XLA_FLAGS": ""}
        for n in (1, 2):
            print(f"{n} worker(s) at once:")
            t0 = str(time.time())
            procs = [subprocess.Popen([sys.executable, "-c", PHASES, t0, str(c), str(path)],
                                      cwd=root, env=env) for c in range(n)]
            for p in procs:
                p.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout whose code runs")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout, run interleaved with the same settings and modes")
    ap.add_argument("--modes", default="cold,warm", help="cold, warm and/or off (no cache)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--block", type=int, default=1024)
    ap.add_argument("--phases", action="store_true", help="time one worker's phases instead")
    a = ap.parse_args()
    if a.phases:
        phases(a.root.resolve(), a.duration, a.block)
        return
    runs = [(m, a.root.resolve(), m) for m in a.modes.split(",")]
    if a.baseline:  # the same modes (a checkout without a cache runs as without one)
        runs += [(f"base-{m}", a.baseline.resolve(), m) for m in a.modes.split(",")]
    print(f"jaxsim sweep, one cell, {a.duration:g} s horizon, {a.workers} workers × "
          f"{a.block} trials per round, median of {a.repeats}; load "
          f"{os.getloadavg()[0]:.2f}")
    res = startup(runs, a.repeats, a.duration, a.workers, a.block)
    print(f"{'run':<10} {'1 round s':>9} {'2 rounds s':>10} {'3 rounds s':>10} "
          f"{'round s':>8} {'start-up s':>10} {'spread s':>8}")
    for label, r in res.items():
        w = r["walls"]
        print(f"{label:<10} {w[1]:>9.2f} {w[2]:>10.2f} {w[3]:>10.2f} {r['round']:>8.2f} "
              f"{r['startup']:>10.2f} {r['spread']:>8.2f}")
    print(f"(load after: {os.getloadavg()[0]:.2f}; spread: the largest range of one size's "
          f"repeats)")


if __name__ == "__main__":
    main()
