"""What tracing the edge saves: `jaxsim edge` against the uniform grid of the same resolution.

    python benchmarks/edge.py [--duration S] [--slice N]

The L-edge of ``studies/edge_tau_L.toml`` (20 delays, L in [1, 100] in log, rtol = 1e-3,
8 probes, criterion `decaying`) is traced in full. The grid that resolves the edge as finely
— L spaced by the factor 1 + rtol over [1, 100] at each of the 20 delays, ⌈ln 100 / ln 1.001⌉
+ 1 = 4 609 values, 92 180 cells — is run as a representative slice (``--slice`` values of L
at one delay, the same trials and horizon) and extrapolated by its trial count: every trial of
a grid costs the same steps, so trial-steps scale exactly and the time very nearly.
Printed side by side: trials, trial-steps, seconds, ratio. Each is run twice in this process
and the second (warm) run is timed, so compilation, paid once by either, is left out of both
(and is not multiplied into the grid's extrapolation).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import h5py

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "edge_tau_L.toml"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds per trial (default: the study's, 20 s)")
    ap.add_argument("--slice", type=int, default=160,
                    help="grid cells actually run for the extrapolation (default 160)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from jaxsim import cli
    from jaxsim.engine import study

    sets = [] if args.duration is None else ["--set", f"duration={args.duration}"]
    s = study.load(STUDY, {"duration": args.duration} if args.duration else None)
    spec, steps = s.edge, round(s.resolved["duration"] / s.resolved["dt"])
    taus = next(iter(s.base_grid.values()))
    per_tau = math.ceil(math.log(spec.hi / spec.lo) / math.log1p(spec.rtol)) + 1
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "edge.h5"
        t_edge = math.inf
        for _ in range(2):  # the first run compiles; the second is timed
            t0 = time.perf_counter()
            assert cli.main(["edge", str(STUDY), "-o", str(out), "--quiet", "--overwrite",
                             *sets]) == 0
            t_edge = min(t_edge, time.perf_counter() - t0)
        with h5py.File(out) as f:
            edge_trials = int(f["trials"][()].sum())
            rounds = int(f["round_done"][()].sum())
        grid = Path(d) / "grid.toml"
        grid.write_text(STUDY.read_text().split("[grid]")[0]
                        + f"[grid]\ntau = [{float(taus[len(taus) // 2])}]\n"
                        f"L = {{ start = {spec.lo}, stop = {spec.hi}, num = {args.slice}, "
                        f"log = true }}\n")
        t_slice = math.inf
        for _ in range(2):
            t0 = time.perf_counter()
            assert cli.main(["sweep", str(grid), "-o", str(Path(d) / "grid.h5"), "--quiet",
                             "--overwrite", "--workers", "0", *sets]) == 0
            t_slice = min(t_slice, time.perf_counter() - t0)
    tpc = s.trials_per_cell
    grid_trials = per_tau * len(taus) * tpc
    scale = grid_trials / (args.slice * tpc)
    rows = [("edge (traced)", edge_trials, edge_trials * steps, t_edge),
            (f"grid ({per_tau} L × {len(taus)} tau, extrapolated from {args.slice} cells)",
             grid_trials, grid_trials * steps, t_slice * scale)]
    print(f"L-edge over {len(taus)} delays to rtol = {spec.rtol:g}, {spec.probes} probes, "
          f"{tpc} trial(s) per probe, {steps} steps per trial; edge: {rounds} rounds")
    w = max(len(r[0]) for r in rows)
    print(f"{'':<{w}}  {'trials':>9}  {'trial-steps':>13}  {'seconds (warm)':>14}")
    for name, n, ts, t in rows:
        print(f"{name:<{w}}  {n:>9,}  {ts:>13.3e}  {t:>14.1f}")
    print(f"ratio (grid / edge): trial-steps {grid_trials / edge_trials:.0f}x, "
          f"time {t_slice * scale / t_edge:.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
