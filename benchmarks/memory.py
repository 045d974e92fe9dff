"""Peak memory of `jaxsim sweep` as a study grows: the parent and each worker process apart.

    python benchmarks/memory.py                   # about 3 minutes on 2 cores
    python benchmarks/memory.py --trials 10000,1000000 --workers 2

A one-cell study (0.5 s horizon) of N trials is swept in a fresh process, with worker
processes (--workers 2, what a large study gets by default on 2 cores) and in one process
(--workers 0). While it runs, the peak resident set (VmHWM in /proc/PID/status, the kernel's
high-water mark) of the command and of each of its children is read every 50 ms; the table
gives the parent's and the largest worker's. Compiling takes memory that loading a compiled
program does not, so the runs use the compilation cache as --cache says: off (every run
compiles, the default) or warm (filled by a first, unreported run).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = 'name = "memory"\ntrials_per_cell = {n}\n[params]\nduration = {duration}\n[grid]\ntau = [0.1]\n'


def _hwm_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def sweep_peaks(n: int, duration: float, workers: int, root: Path, cache: str) -> dict:
    """(parent MB, largest worker MB or None, wall s) of one sweep of n trials."""
    with tempfile.TemporaryDirectory() as d:
        study = Path(d) / "memory.toml"
        study.write_text(STUDY.format(n=n, duration=duration))
        cmd = [sys.executable, "-m", "jaxsim", "sweep", str(study), "-o",
               str(Path(d) / "memory.h5"), "--quiet", "--workers", str(workers)]
        env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(root),
               "JAXSIM_CACHE_DIR": cache}
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
        peaks: dict[int, int] = {}
        while proc.poll() is None:
            for pid in [proc.pid, *_children(proc.pid)]:
                kb = _hwm_kb(pid)
                if kb:
                    peaks[pid] = max(peaks.get(pid, 0), kb)
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"sweep failed: {proc.stderr.read().decode()[-500:]}")
    workers_kb = [kb for pid, kb in peaks.items() if pid != proc.pid]
    return {"parent": peaks.get(proc.pid, 0) / 1024,
            "worker": max(workers_kb) / 1024 if workers_kb else None,
            "n_workers": len(workers_kb), "wall": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", default="10000,100000,1000000")
    ap.add_argument("--workers", default="2,0", help="worker counts to run (0: in-process)")
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout whose code runs")
    ap.add_argument("--cache", choices=("off", "warm"), default="off")
    a = ap.parse_args()
    print(f"jaxsim sweep, one cell, {a.duration:g} s horizon, compilation cache {a.cache}; "
          f"load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as d:
        cache = "off" if a.cache == "off" else d
        if a.cache == "warm":
            for w in {int(x) for x in a.workers.split(",")}:
                sweep_peaks(2048, a.duration, w, a.root.resolve(), cache)  # same blocks
        table(a, cache)


def table(a, cache: str) -> None:
    print(f"{'trials':>9} {'workers':>7} {'parent MB':>9} {'worker MB':>9} {'wall s':>7}")
    for n in (int(float(t)) for t in a.trials.split(",")):
        for w in (int(x) for x in a.workers.split(",")):
            r = sweep_peaks(n, a.duration, w, a.root.resolve(), cache)
            worker = f"{r['worker']:.0f}" if r["worker"] is not None else "—"
            print(f"{n:>9} {w:>7} {r['parent']:>9.0f} {worker:>9} {r['wall']:>7.1f}",
                  flush=True)
    print(f"(load after: {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
