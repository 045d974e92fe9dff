"""Falsification benchmark, ARCH-COMP style: each question, 10 runs per optimiser at equal
budget, side by side.

    python benchmarks/falsify.py [--runs 10] [--out results/falsify_benchmark.md]
    python benchmarks/falsify.py --memory      # peak RSS of one gradient of a 10 s run

Per (question, optimiser): the median over runs of the best objective, the falsification
rate (runs whose best case breaks the requirement metric ≤ threshold) and the median number
of trials to the first falsifying case (over the runs that falsified). Run r uses seed r
for the optimiser (and for the noise key, which adversarial noise does not use). Every
search is the engine's own (:mod:`jaxsim.engine.falsify`), in one process, so each program
is compiled once and the wall times compare the searches, not the compilers.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

QUESTIONS = {  # name → (study file, the sentence of the table)
    "known": ("studies/falsify_known.toml",
              "worst peak |θ̂ − θ| with τ̂ = τ (known answer 0.06568 rad)"),
    "tracking": ("studies/falsify_tracking.toml",
                 "worst RMS tracking error over [2, 4] s, τ ∈ [0, 0.15] s, initial errors in a "
                 "box, adversarial noise ≤ 0.02"),
    "tau": ("studies/falsify_tau.toml",
            "worst final |τ̂ − τ| after 4 s, τ, τ̂(0) ∈ [0.05, 0.15] s, adversarial noise "
            "≤ 0.02"),
}
OPTIMIZERS = ("cmaes", "gradient", "random")


def known_bound() -> float:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_falsify import l1_bound

    return float(l1_bound())


def one(doc: dict, seed: int, optimizer: str) -> dict:
    import h5py

    from jaxsim.engine import falsify, store

    doc = {**doc, "seed": seed, "search": {**doc["search"], "optimizer": optimizer}}
    pb = falsify.from_dict(doc)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.h5"
        store.create_falsify(path, pb, {"study_text": "", "study_overrides": "{}",
                                        "fingerprint": pb.fingerprint()})
        t0 = time.perf_counter()
        with h5py.File(path, "r+") as f:
            falsify.run(pb, f)
            wall = time.perf_counter() - t0
            return dict(best=float(f["overall_objective"][()]),
                        falsified=bool(f["falsified"][0]),
                        trials_to_falsify=int(f["trials_to_falsify"][0]),
                        trials=int(f["trials_used"][0]), wall_s=wall,
                        params=dict(zip(pb.param_names, map(float, f["overall_params"][()]))))


def table(results: dict, runs: int) -> str:
    rows = ["| question | optimiser | budget | median best | falsified | median trials to "
            "falsify | median wall s |", "|---|---|---|---|---|---|---|"]
    for q, per in results.items():
        for opt, rs in per.items():
            best = np.median([r["best"] for r in rs])
            fals = [r for r in rs if r["falsified"]]
            ttf = np.median([r["trials_to_falsify"] for r in fals]) if fals else float("nan")
            thr = rs[0].get("threshold")
            rows.append(f"| {q} | {opt} | {rs[0]['trials']} | {best:.4g} | "
                        f"{len(fals)}/{len(rs)}" + (f" (> {thr:g})" if thr is not None else "")
                        + f" | {'—' if not fals else f'{ttf:.0f}'} | "
                        f"{np.median([r['wall_s'] for r in rs]):.1f} |")
    return "\n".join(rows)


def memory(duration: float, chunk: int, trials: int) -> int:
    """Peak RSS (KiB) of a fresh process computing one gradient of the tracking question
    (``trials`` trials, dt = 1 ms) over ``duration`` s with checkpointed chunks of ``chunk``
    steps (the whole run: no checkpointing; −1: the forward block only, for reference)."""
    code = f"""
import resource, sys, tomllib
sys.path.insert(0, {str(ROOT)!r})
import numpy as np
from jaxsim.engine import falsify
doc = tomllib.loads(open({str(ROOT / 'studies/falsify_tracking.toml')!r}).read())
doc['params']['duration'] = {duration}
doc['search'].update(optimizer='gradient', checkpoint=max({chunk}, 0))
pb = falsify.from_dict(doc)
X = np.full(({trials}, pb.dim), 0.5)
if {chunk} < 0:
    falsify.evaluate(pb, X)
else:
    assert np.isfinite(falsify.gradient(pb, X)).all()
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--questions", default=",".join(QUESTIONS))
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "falsify_benchmark.md")
    ap.add_argument("--memory", action="store_true", help="peak RSS of a 10 s gradient")
    args = ap.parse_args()
    if args.memory:
        n, trials = 10_000, 256
        for label, chunk in (("forward block only (reference)", -1),
                             ("gradient, checkpointed in chunks of 100 steps", 100),
                             ("gradient, not checkpointed (one chunk)", n)):
            print(f"10 s run at dt = 1 ms, {trials} trials, {label}: peak RSS "
                  f"{memory(10.0, chunk, trials) / 1024:.0f} MiB", flush=True)
        return
    results: dict = {}
    for q in args.questions.split(","):
        path, _ = QUESTIONS[q]
        doc = tomllib.loads((ROOT / path).read_text())
        results[q] = {}
        for opt in OPTIMIZERS:
            rs = []
            for seed in range(args.runs):
                r = one(doc, seed, opt)
                r["threshold"] = doc["search"].get("threshold")
                rs.append(r)
                print(f"{q} {opt} seed {seed}: best {r['best']:.6g} falsified {r['falsified']}"
                      f" after {r['trials_to_falsify']} trials, {r['wall_s']:.1f} s "
                      f"{r['params']}", flush=True)
            results[q][opt] = rs
    text = table(results, args.runs)
    if "known" in results:
        text += f"\n\nknown answer (b·ℓ1 of the θ̂ channel's map): {known_bound():.6g} rad"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n", encoding="utf-8")
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1), encoding="utf-8")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
