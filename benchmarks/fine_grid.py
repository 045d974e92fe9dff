"""Per-cell overhead of a fine map (issue 28): a τ × G grid with one trial per cell at 0.05 s,
swept and drawn by the command line in fresh processes, against a control of the same trials
in a few cells.

    python benchmarks/fine_grid.py                    # 300 × 300 cells: the acceptance case
    python benchmarks/fine_grid.py --side 1000 --no-plot --no-control   # 10⁶ cells
    python benchmarks/fine_grid.py --root OTHER_CHECKOUT   # the same, another version's code

Each command runs in a fresh process (its whole start-up included). Reported per command: the
wall time, the CPU time (user + sys of the command and every process it started, from
``wait4``), the peak resident set of the command and of its largest child (VmHWM, read every
50 ms), and the load average before and after. The control sweeps the same number of trials
of the same horizon in 16 cells (the same τ and G ranges, the trials spread over the cells),
so its trial-steps and start-up are the fine grid's and its per-cell work is negligible: the
difference in CPU, divided by the fine grid's cells, is the CPU per cell beyond its
trial-steps. The compilation cache is a fresh folder, filled by a first small run, so no
command compiles from nothing and none loads another's programs by chance.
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
STUDY = """name = "fine_grid"
description = "per-cell overhead: a fine tau x G map, {trials} trial(s) per cell"
seed = 0
trials_per_cell = {trials}
[params]
duration = {duration}
[grid]
tau = {{ start = 0.02, stop = 0.2, num = {n_tau} }}
G = {{ start = 1e-3, stop = 0.2, num = {n_g}, log = true }}
"""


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


def measure(cmd: list[str], root: Path, cache: Path) -> dict:
    """Wall s, CPU s (user + sys, the command and its children), peak MB of the command
    and of its largest child, load average before and after."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(root),
           "JAXSIM_CACHE_DIR": str(cache)}
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    peaks: dict[int, int] = {}
    status = None
    while status is None:
        for pid in [proc.pid, *_children(proc.pid)]:
            kb = _hwm_kb(pid)
            if kb:
                peaks[pid] = max(peaks.get(pid, 0), kb)
        pid, st, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            status = st
        else:
            time.sleep(0.05)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {proc.stderr.read().decode()[-800:]}")
    children = [kb for p, kb in peaks.items() if p != proc.pid]
    return {"wall": wall, "cpu": ru.ru_utime + ru.ru_stime,
            "parent_mb": peaks.get(proc.pid, ru.ru_maxrss) / 1024,
            "child_mb": max(children) / 1024 if children else None,
            "load": (load0, os.getloadavg()[0])}


def row(what: str, r: dict, cells: int | None = None, extra: str = "") -> str:
    child = f"{r['child_mb']:.0f}" if r["child_mb"] else "—"
    per = f"{1e3 * r['cpu'] / cells:7.3f}" if cells else "      —"
    return (f"{what:<30} {r['wall']:7.2f} {r['cpu']:7.2f} {per} {r['parent_mb']:9.0f} "
            f"{child:>9}   {r['load'][0]:.2f} → {r['load'][1]:.2f}{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=300, help="cells per axis (side × side)")
    ap.add_argument("--trials", type=int, default=1, help="trials per cell")
    ap.add_argument("--duration", type=float, default=0.05)
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout whose code runs")
    ap.add_argument("--no-plot", action="store_true", help="sweep only")
    ap.add_argument("--no-control", action="store_true", help="skip the 16-cell control")
    ap.add_argument("--keep", type=Path, help="also copy the fine grid's file here")
    ap.add_argument("--workers", help="passed to the sweeps (default: the command's choice: "
                    "worker processes from 5e7 trial-steps, else in-process)")
    a = ap.parse_args()
    root = a.root.resolve()
    jaxsim = [sys.executable, "-m", "jaxsim"]
    cells = a.side * a.side
    print(f"fine grid {a.side} × {a.side} = {cells} cells × {a.trials} trial(s), "
          f"{a.duration:g} s; code {root}; {os.cpu_count()} cores")
    print(f"{'command':<30} {'wall s':>7} {'CPU s':>7} {'CPU ms/cell':>7} {'parent MB':>9} "
          f"{'child MB':>9}   load before → after")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        cache = d / "cache"

        def study(name: str, n_tau: int, n_g: int, trials: int) -> Path:
            p = d / f"{name}.toml"
            p.write_text(STUDY.format(trials=trials, duration=a.duration, n_tau=n_tau,
                                      n_g=n_g))
            return p

        def sweep(p: Path, out: Path) -> list[str]:
            extra = ["--workers", a.workers] if a.workers is not None else []
            return [*jaxsim, "sweep", str(p), "-o", str(out), "--overwrite", *extra]  # + summary

        # fill the compilation cache for this configuration and block shape (1024 trials per
        # device), for both engines a sweep may use
        for w in ("0", "2"):
            measure([*sweep(study("warm", 4, 4, 128), d / "warm.h5"), "--workers", w], root,
                    cache)
        fine = d / "fine.h5"
        r = measure(sweep(study("fine", a.side, a.side, a.trials), fine), root, cache)
        print(row("sweep, fine grid", r, cells), flush=True)
        if not a.no_control:
            total = cells * a.trials
            c = measure(sweep(study("control", 4, 4, -(-total // 16)), d / "control.h5"),
                        root, cache)
            print(row("sweep, control (16 cells)", c, None), flush=True)
            print(f"CPU per cell beyond its trial-steps: "
                  f"{1e3 * (r['cpu'] - c['cpu']) / cells:.3f} ms "
                  f"(wall {1e3 * (r['wall'] - c['wall']) / cells:.3f} ms)")
        if not a.no_plot:
            p = measure([*jaxsim, "plot", str(fine), "-o", str(d / "fine.png"), "--overwrite"],
                        root, cache)
            print(row("plot, fine grid", p, cells), flush=True)
        if a.keep:
            import shutil

            shutil.copy(fine, a.keep)


if __name__ == "__main__":
    main()
