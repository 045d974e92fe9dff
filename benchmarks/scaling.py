"""Throughput of the jaxsim engine against the number of trials and the horizon, and the
peak memory of whole sweeps; writes results/scaling.png and prints the tables.

    python benchmarks/scaling.py            # about 5 minutes on 2 cores

Each point runs in a fresh process (jaxsim.bench's worker): all local devices, float32, noise
on, dt = 1 ms, the paper's scenario; compilation is excluded from the throughput.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_of_sweep(n_trials: int, duration: float) -> tuple[float, float]:
    """Peak RSS (MB) and wall time of `jaxsim sweep` on a one-cell study of n_trials."""
    with tempfile.TemporaryDirectory() as d:
        study = Path(d) / "rss.toml"
        study.write_text(f'name = "rss"\ntrials_per_cell = {n_trials}\n[params]\n'
                         f'duration = {duration}\n[grid]\ntau = [0.1]\n')
        out = subprocess.run(["/usr/bin/time", "-f", "%M %e", sys.executable, "-m", "jaxsim",
                              "sweep", str(study), "-o", str(Path(d) / "rss.h5"), "--quiet"],
                             capture_output=True, text=True, check=True)
        kb, wall = out.stderr.strip().splitlines()[-1].split()
        return float(kb) / 1024, float(wall)


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxsim.bench import throughput as bench

    trials = [256, 1024, 4096, 16384, 65536]
    by_trials = [bench.measure("jaxsim", n, 10.0, "float32", "on") for n in trials]
    horizons = [1.0, 5.0, 10.0, 30.0, 60.0]
    by_horizon = [bench.measure("jaxsim", 4096, h, "float32", "on") for h in horizons]
    print("| trials (10 s horizon) | trial-steps/s | wall s | peak RSS MB |")
    print("|---|---|---|---|")
    for n, r in zip(trials, by_trials):
        print(f"| {n} | {r['rate']:.3g} | {r['wall']:.2f} | {r['rss_mb']:.0f} |")
    print("\n| horizon s (4096 trials) | trial-steps/s | wall s |")
    print("|---|---|---|")
    for h, r in zip(horizons, by_horizon):
        print(f"| {h:g} | {r['rate']:.3g} | {r['wall']:.2f} |")
    print("\n| sweep | trials | peak RSS MB | wall s |")
    print("|---|---|---|---|")
    for n in (10_000, 1_000_000):
        mb, wall = rss_of_sweep(n, 0.5)
        print(f"| one cell, 0.5 s horizon | {n} | {mb:.0f} | {wall:.1f} |")
    from matplotlib.ticker import FuncFormatter

    from jaxsim.analysis import figstyle

    fig, axs = plt.subplots(1, 2, figsize=(9, 3.6), layout="constrained")
    axs[0].plot(trials, [r["rate"] for r in by_trials], "o-", color="#0072B2")
    axs[0].set(xscale="log", xlabel="trials (10 s horizon)", title="Throughput against trials")
    axs[0].set_xticks(trials, [str(n) for n in trials])
    axs[0].minorticks_off()
    axs[1].plot(horizons, [r["rate"] for r in by_horizon], "o-", color="#D55E00")
    axs[1].set(xlabel="horizon [s] (4096 trials)", title="Throughput against horizon")
    for ax in axs:
        ax.set_ylim(0, None)
        ax.set_ylabel("million trial-steps / s")
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1e6:g}"))
        ax.grid(alpha=0.3)
    fig.suptitle(f"jaxsim engine, all {os.cpu_count()} CPU devices, float32, noise on, "
                 f"dt = 1 ms", fontsize=10)
    figstyle.finish(fig)
    fig.savefig(ROOT / "results" / "scaling.png", dpi=110)
    print("wrote results/scaling.png")


if __name__ == "__main__":
    main()
