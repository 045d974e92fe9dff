"""Where the time of one closed-loop step goes: remove one part at a time and time the rest.

    python benchmarks/ablation.py [--trials 256] [--duration 5]

Each variant monkeypatches one piece of the step with a trivial stand-in of the same shape
(the numbers it computes are meaningless; only the time is of interest), runs a block of
trials pinned to one core, and prints ns per trial-step beside the full step. Variants are
interleaved and the median of 3 repeats is reported. Times are the process's CPU time, which
on a pinned one-device process is its wall time on a quiet machine and stays meaningful on a
shared one.

The last rows ask what a τ-swept sweep costs against a G-swept one: the same full step with
16 values of τ (resp. G), each shared by a run of consecutive trials as the cells of a sweep.
A per-trial τ turns the measurement's delay-line reads (z from the pose line, the oracle's
w(t − τ) from the w line: 8 reads a step) from row reads into per-trial gathers; τ̂ is
per-trial in every sweep, so its reads are gathers in all rows. The last row keeps τ per
trial everywhere but in those 8 reads: the gap between it and the τ row is what the per-trial
reads at τ cost.

    python benchmarks/ablation.py --lines [--trials 1024]

times the delay-line primitives alone (a [512, 3, B] line in a loop of 5000 steps: one row
written and two taps read per step) three ways: the taps at a shared delay (row reads), at a
per-trial delay (gathers, what the engine does), and the line written at a per-trial
position k + d (a scatter) so that both taps are row reads.

    python benchmarks/ablation.py --numba [--trials 1024] [--duration 2]

the same question for the Numba baselines (``jaxsim/bench/baselines.py``), one thread: the
tuned kernel, then the tuned kernel with one of the plain kernels' choices put back at a time
(its ``TUNED_OPTIONS``), then the plain kernel; CPU ns per trial-step, interleaved, median and
minimum of the repeats.

    python benchmarks/ablation.py --blocks [--duration 2]

the engine's step on one pinned core at blocks of 256 … 4096 trials: the CPU time of a step
fitted as a + b·B says what a step costs whatever the block (a: the per-step dispatch of the
loop body's fused kernels) and what each trial adds (b).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

VARIANTS = {
    "full step": "",
    "no noise generation": "noise",
    "delay-line gathers as row reads": "gather",
    "no sin/cos (cheap polynomial stand-in)": "trig",
    "no metrics accumulation": "metrics",
    "τ per trial (16 values, as a τ sweep)": "tau",
    "G per trial (16 values, as a G sweep)": "G",
    "τ per trial, every delay-line read a row read": "tau+gather",
    "τ per trial, the reads at τ (z, oracle w) row reads": "tau+taurow",
}


def worker(variant: str, trials: int, duration: float) -> float:
    axis = variant.split("+")[0] if variant.split("+")[0] in ("tau", "G") else None
    variant = variant.split("+")[-1] if "+" in variant else ("" if axis else variant)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxsim

    jaxsim.configure_cpu_devices(1)
    jax.config.update("jax_enable_x64", True)  # as the engine runs its blocks
    from jaxsim.model import delay_line, loop, metrics, params
    from jaxsim.model.keys import trial_key

    if variant == "noise":
        loop._noise = lambda keys, k, p, dtype, *held: loop.Pose(*(jnp.zeros(keys.shape, dtype)
                                                            for _ in range(3)))
    if variant == "gather":
        orig = delay_line.read_at

        def row_read(line, i):
            i = jnp.asarray(i)
            return orig(line, i if i.ndim == 0 else i.reshape(-1)[0])
        delay_line.read_at = row_read
    if variant == "trig":  # the step's only sin/cos: trig.sincos, called by loop and plant
        from jaxsim.model import plant

        def cheap_sincos(x):
            return x - x * x * x * (1 / 6), 1 - x * x * 0.5
        loop.sincos = plant.sincos = cheap_sincos
    if variant == "metrics":
        metrics.update = lambda acc, *a, **k: acc
    if variant == "taurow":  # the measurement reads at the first trial's τ: row reads
        measure = loop._measure

        def shared_tau(static, p, *a, **k):
            return measure(static, p._replace(tau=jnp.asarray(p.tau).reshape(-1)[0]), *a, **k)
        loop._measure = shared_tau

    r = params.resolve({"duration": duration})
    st = params.static_for(r)
    values = {k: np.asarray(r[k], np.float32) for k in params.TRACED_KEYS}
    cells = {"tau": np.linspace(0.05, 0.15, 16), "G": params.DEFAULT_G * np.geomspace(0.5, 2, 16)}
    if axis:  # 16 cells of trials/16 consecutive trials each, as blocks of a sweep hold them
        values[axis] = np.repeat(cells[axis], -(-trials // 16))[:trials].astype(np.float32)
    p = params.Params(*(values[k] for k in params.TRACED_KEYS))
    keys = trial_key(0, jnp.arange(trials, dtype=jnp.uint32))
    f = jax.jit(loop.run, static_argnums=0)
    jax.block_until_ready(f(st, p, keys))
    ts = []
    for _ in range(3):
        t0 = time.process_time()
        jax.block_until_ready(f(st, p, keys))
        ts.append(time.process_time() - t0)
    return float(np.median(ts)) / (st.n_steps * trials) * 1e9


def lines(trials: int, steps: int = 5000, slots: int = 512) -> dict[str, float]:
    """ns per trial-step of one write and two taps of a [slots, 3, B] line, three ways."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax import lax

    jax.config.update("jax_enable_x64", True)
    from jaxsim.model import delay_line

    d = jnp.asarray(np.repeat(np.arange(50, 150, 100 // 16)[:16], -(-trials // 16))[:trials],
                    jnp.int32)
    x0 = jnp.linspace(0, 1, 3 * trials, dtype=jnp.float32).reshape(3, trials)

    def run(kind):
        def body(k, c):
            line, x, acc = c
            x = x * 0.999 + 0.001  # a new sample each step
            if kind == "scatter":  # sample k stored at k + d: rows k and k − 1 are the taps
                rows = (k + d) & (slots - 1)
                line = line.at[rows[None, :], jnp.arange(3)[:, None],
                               jnp.arange(trials)[None, :]].set(x, mode="promise_in_bounds",
                                                                unique_indices=True)
                a, b = delay_line.read_at(line, k), delay_line.read_at(line, k - 1)
            else:
                line = delay_line.write(line, k, x)
                w = d[0] if kind == "row" else d[None]
                a, b = delay_line.read_at(line, k - w), delay_line.read_at(line, k - w - 1)
            return line, x, acc + a + 0.3 * (b - a)
        c = (delay_line.filled(slots, x0), x0, jnp.zeros_like(x0))
        return jax.jit(lambda c: lax.fori_loop(0, steps, body, c))(c)[2]

    out = {}
    for kind in ("row", "gather", "scatter"):
        jax.block_until_ready(run(kind))
        ts = []
        for _ in range(5):
            t0 = time.process_time()
            jax.block_until_ready(run(kind))
            ts.append(time.process_time() - t0)
        out[kind] = float(np.median(ts)) / (steps * trials) * 1e9
    return out


def numba_worker(option: str, trials: int, duration: float, repeats: int) -> list[float]:
    """CPU ns per trial-step of one Numba kernel on one thread (``option``: ``plain`` for the
    plain kernel, ``tuned`` or ``tuned+OPTION``)."""
    import math

    import numba

    from jaxsim.bench import baselines
    from jaxsim.model import params

    numba.set_num_threads(1)
    r = params.resolve({"duration": duration, "release_band": math.inf})
    steps = int(params.n_steps(duration, r["dt"], "float32"))
    if option == "plain":
        kw = dict(structure="trials")
    else:
        kw = dict(structure="tuned", options=tuple(option.split("+")[1:]))
    baselines.numba_run(r, 16, **kw)  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.process_time()
        baselines.numba_run(r, trials, **kw)
        ts.append((time.process_time() - t0) / (trials * steps) * 1e9)
    return ts


def main_numba(a) -> None:
    from jaxsim.bench.baselines import TUNED_OPTIONS

    names = ["tuned", *(f"tuned+{o}" for o in TUNED_OPTIONS), "plain"]
    res: dict[str, list[float]] = {k: [] for k in names}
    for _ in range(a.repeats):  # one process per kernel and repeat, interleaved
        for name in names:
            out = subprocess.run([sys.executable, __file__, "--numba-worker", name,
                                  str(a.trials), str(a.duration)], capture_output=True,
                                 text=True, check=True)
            res[name].extend(float(x) for x in out.stdout.split())
    import numpy as np

    print(f"{'Numba kernel (one thread, float32, noise on, ' + str(a.trials) + ' trials)':<58}"
          f"{'median ns':>10}{'min ns':>8}")
    for name, xs in res.items():
        print(f"{name:<58}{np.median(xs):>10.1f}{np.min(xs):>8.1f}")


def main_blocks(a) -> None:
    sizes = (256, 512, 1024, 2048, 4096)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    res: dict[int, list[float]] = {b: [] for b in sizes}
    for _ in range(a.repeats):
        for b in sizes:
            out = subprocess.run(["taskset", "-c", "0", sys.executable, __file__, "--worker",
                                  "-", str(b), str(a.duration)], capture_output=True,
                                 text=True, env=env, check=True)
            res[b].append(float(out.stdout.strip().splitlines()[-1]))
    import numpy as np

    ns = np.array([np.median(res[b]) for b in sizes])
    per_step = ns * np.array(sizes) / 1e3  # µs of CPU per step
    slope, icpt = np.polyfit(np.array(sizes, float), per_step, 1)
    print(f"{'trials per block (one core, full step)':<40}{'ns/trial-step':>14}"
          f"{'µs/step':>9}")
    for b, x, s in zip(sizes, ns, per_step):
        print(f"{b:<40}{x:>14.1f}{s:>9.1f}")
    print(f"fit µs/step = {icpt:.1f} + {slope * 1e3:.2f} ns × trials")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=256)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lines", action="store_true", help="time the delay-line primitives")
    ap.add_argument("--numba", action="store_true", help="the Numba kernels' ablation")
    ap.add_argument("--blocks", action="store_true", help="the engine's step by block size")
    a = ap.parse_args()
    if a.numba:
        return main_numba(a)
    if a.blocks:
        return main_blocks(a)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    if a.lines:
        out = subprocess.run(["taskset", "-c", "0", sys.executable, __file__, "--lines-worker",
                              str(a.trials)], capture_output=True, text=True, env=env,
                             check=True)
        print(out.stdout.strip())
        return
    res: dict[str, list[float]] = {k: [] for k in VARIANTS}
    for _ in range(a.repeats):
        for name, v in VARIANTS.items():
            out = subprocess.run(["taskset", "-c", "0", sys.executable, __file__, "--worker",
                                  v or "-", str(a.trials), str(a.duration)],
                                 capture_output=True, text=True, env=env, check=True)
            res[name].append(float(out.stdout.strip().splitlines()[-1]))
    import numpy as np

    full = np.median(res["full step"])
    print(f"{'variant (one core, float32, noise on, ' + str(a.trials) + ' trials)':<58}"
          f"{'ns/trial-step':>14}{'saved':>8}")
    for name, xs in res.items():
        m = np.median(xs)
        print(f"{name:<58}{m:>14.1f}{(1 - m / full) * 100:>7.0f}%")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--lines-worker":
        r = lines(int(sys.argv[2]))
        print(f"one write + two taps of a [512, 3, {sys.argv[2]}] line, ns per trial-step "
              f"(one core): shared delay (row reads) {r['row']:.2f}, per-trial delay "
              f"(gathers) {r['gather']:.2f}, written at k + d (scatter, row reads) "
              f"{r['scatter']:.2f}")
    elif len(sys.argv) > 1 and sys.argv[1] == "--numba-worker":
        print(" ".join(f"{x:.2f}" for x in numba_worker(sys.argv[2], int(sys.argv[3]),
                                                          float(sys.argv[4]), 3)))
    elif len(sys.argv) > 1 and sys.argv[1] == "--worker":
        v = sys.argv[2]
        print(worker("" if v == "-" else v, int(sys.argv[3]), float(sys.argv[4])))
    else:
        main()
