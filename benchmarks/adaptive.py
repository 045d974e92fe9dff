"""Adaptive trials per cell against the fixed allocation that gives the same guarantee.

    python benchmarks/adaptive.py                       # tau_L and noise_tau, ±0.03: ~10 min on 2 cores
    python benchmarks/adaptive.py --half-width 0.05 --studies tau_L

For each study the shipped study file is run with ``[adaptive] half_width = H`` (its
``trials_per_cell`` dropped): every cell gets rounds of trials until its exact 95 %
Clopper–Pearson interval of the stable fraction lies within ±H of the estimate. The fixed
allocation that guarantees the same ±H in *every* cell, whatever each cell's outcome, must
give every cell the trials the hardest cell (p = 1/2) needs:
``jaxsim.model.confidence.trials_for_half_width``. The table prints both side by side, and
checks from the written file that every adaptive cell did reach ±H. ``--run-fixed`` also runs
the fixed allocation (expensive: it is the point of the benchmark that it costs more) and
reports its widest half-width.
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def adaptive_text(text: str, half_width: float, round_: int) -> str:
    """The study file with trials_per_cell dropped and an [adaptive] table added."""
    text = re.sub(r"(?m)^trials_per_cell\s*=.*\n", "", text)
    return text.rstrip() + f"\n\n[adaptive]\nhalf_width = {half_width}\nround = {round_}\n"


def fixed_text(text: str, trials: int) -> str:
    return re.sub(r"(?m)^trials_per_cell\s*=.*$", f"trials_per_cell = {trials}", text)


def half_widths(path: Path) -> np.ndarray:
    with h5py.File(path, "r") as f:
        p, lo, hi = (f[k][()].astype(float) for k in ("stable_fraction", "stable_fraction_lo",
                                                      "stable_fraction_hi"))
    return np.maximum(p - lo, hi - p)


def run_sweep(text: str, d: Path, tag: str) -> Path:
    from jaxsim import cli

    study = d / f"{tag}.toml"
    study.write_text(text)
    out = d / f"{tag}.h5"
    assert cli.main(["sweep", str(study), "-o", str(out), "--quiet", "--overwrite"]) == 0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--studies", nargs="+", default=["tau_L", "noise_tau"])
    ap.add_argument("--half-width", type=float, default=0.03)
    ap.add_argument("--round", type=int, default=16)
    ap.add_argument("--run-fixed", action="store_true")
    args = ap.parse_args()

    from jaxsim.model.confidence import trials_for_half_width

    h = args.half_width
    need = trials_for_half_width(0.95, h)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name in args.studies:
            text = (ROOT / "studies" / f"{name}.toml").read_text()
            out = run_sweep(adaptive_text(text, h, args.round), d, f"{name}_adaptive")
            with h5py.File(out, "r") as f:
                n = f["n_trials"][()]
            hw = half_widths(out)
            fixed_hw = None
            if args.run_fixed:
                fixed_hw = float(half_widths(run_sweep(fixed_text(text, need), d,
                                                       f"{name}_fixed")).max())
            rows.append((name, n.size, int(n.sum()), int(n.min()), int(n.max()),
                         float(hw.max()), fixed_hw))
    print(f"Guarantee: the exact 95 % Clopper–Pearson interval of every cell's stable fraction "
          f"within ±{h:g}; fixed allocation: {need} trials in every cell (what p = 1/2 needs)")
    print("| study | cells | fixed: trials | adaptive: trials (per cell) | fewer trials | "
          "widest ± adaptive | widest ± fixed |")
    print("|---|---|---|---|---|---|---|")
    for name, cells, total, lo, hi, widest, fixed_hw in rows:
        fixed = cells * need
        print(f"| {name} | {cells} | {fixed} | {total} ({lo}–{hi}) | {fixed / total:.1f}× | "
              f"{widest:.4f} {'≤' if widest <= h else '>'} {h:g} | "
              + ("not run" if fixed_hw is None else f"{fixed_hw:.4f}") + " |")


if __name__ == "__main__":
    main()
