"""Falsification benchmark, ARCH-COMP style: each question, 10 runs per optimiser at equal
budget, side by side.

    python benchmarks/falsify.py [--runs 10] [--out results/falsify_benchmark.md]
                                 [--questions known,tracking,…] [--optimizers auto,random]
                                 [--merge]  # add questions to an earlier run's .json
    python benchmarks/falsify.py --memory      # peak RSS of one gradient of a 10 s run

Per (question, optimiser): the median over runs of the best objective (for a known answer
also as a percentage of it), the falsification rate (runs whose best case breaks the
requirement metric ≤ threshold; for a known answer: reaches 95 % of it) and the mean and
median number of trials to the first falsifying case (over the runs that falsified). Run r of
a question uses seed first_seed + r for the optimiser (and for the noise key, which
adversarial noise does not use). The file ends with the conclusions drawn from the table
(:func:`conclusions`), which docs/falsify.md includes. Every search is the engine's own
(:mod:`jaxsim.engine.falsify`), in one process, so each program
is compiled once and the wall times compare the searches, not the compilers.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# name → (study file, changes to it, first seed, the sentence of the table). The changes are
# {"params": {...}, "search": {...}, "bounds": {...}} merged over the study file; "known"
# questions have an exact answer (:func:`known_bound`), their threshold 95 % of it.
QUESTIONS = {
    "known": ("studies/falsify_known.toml", {}, 0,
              "worst peak |θ̂ − θ| with τ̂ = τ, 25 noise values (known answer)"),
    "known900": ("studies/falsify_known.toml",
                 {"params": {"duration": 3.0, "tau": 0.09, "L": 12.0},
                  "search": {"budget": 4096, "population": 64, "noise_segments": 300,
                             "noise_channels": ["x", "y", "theta"]}}, 0,
                 "the same with L3 = 12, τ = 0.09 s, 3 s, 300 segments on all three channels: "
                 "900 free noise values (known answer)"),
    "tracking": ("studies/falsify_tracking.toml", {}, 0,
                 "worst RMS tracking error over [2, 4] s, τ ∈ [0, 0.1] s, initial errors in a "
                 "box, adversarial noise ≤ 0.02 (20 segments)"),
    "tracking_6s": ("studies/falsify_tracking.toml",
                    {"params": {"duration": 6.0}, "search": {"noise_segments": 30}}, 100,
                    "not tuned for: the tracking question over [4, 6] s of a 6 s run, 30 "
                    "segments, seeds 100–109"),
    "tracking_box": ("studies/falsify_tracking.toml",
                     {"search": {"noise_segments": 40},
                      "bounds": {"tau": [0.0, 0.08], "e0_x": [-0.1, 0.1], "e0_y": [-0.1, 0.1],
                                 "e0_theta_deg": [-20.0, 20.0]}}, 200,
                     "not tuned for: τ ∈ [0, 0.08] s, initial errors ±0.1 m and ±20°, 40 "
                     "segments, seeds 200–209"),
    "tracking_5s": ("studies/falsify_tracking.toml",
                    {"params": {"duration": 5.0}, "search": {"noise_segments": 25},
                     "bounds": {"tau": [0.002, 0.12], "e0_x": [-0.15, 0.15],
                                "e0_y": [-0.15, 0.15], "e0_theta_deg": [-30.0, 30.0]}}, 300,
                    "not tuned for (added after auto's exploration was put on the bounds): "
                    "RMS over [3, 5] s of a 5 s run, τ ∈ [2 ms, 0.12 s], initial errors "
                    "±0.15 m and ±30°, 25 segments, seeds 300–309"),
    "tau": ("studies/falsify_tau.toml", {}, 0,
            "worst final |τ̂ − τ| after 4 s, τ, τ̂(0) ∈ [0.05, 0.15] s, adversarial noise "
            "≤ 0.02 in 200 ms segments"),
    "tau_1ms": ("studies/falsify_tau.toml",
                {"bounds": {"tau": [0.001, 0.15], "tau_hat0": [0.001, 0.15]}}, 0,
                "the same with τ, τ̂(0) ∈ [1 ms, 0.15 s]"),
    "tau_1ms_10ms": ("studies/falsify_tau.toml",
                     {"search": {"noise_segments": 400},
                      "bounds": {"tau": [0.001, 0.15], "tau_hat0": [0.001, 0.15]}}, 0,
                     "τ, τ̂(0) ∈ [1 ms, 0.15 s] and 10 ms noise segments (1 202 numbers)"),
}
OPTIMIZERS = ("auto", "cmaes", "gradient", "random")


def known_bound(params: dict) -> float:
    """b·max_k Σ_j |c_kj| of the θ̂ channel's noise-to-error map (tests/test_falsify.py)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_falsify import coefficients

    dt = float(params["dt"])
    n = int(round(float(params["duration"]) / dt))
    c = coefficients(n=n, delay=int(round(float(params["tau"]) / dt)), dt=dt,
                     gain=float(params["L"]))
    return float(params["noise_bound"]) * float(np.abs(c).sum(axis=1).max())


def question(name: str) -> tuple[dict, float | None]:
    """The study document of a question, and its known answer (None: not known)."""
    path, change, _, _ = QUESTIONS[name]
    doc = tomllib.loads((ROOT / path).read_text())
    doc["params"] = {**doc.get("params", {}), **change.get("params", {})}
    doc["search"] = {**doc["search"], **change.get("search", {})}
    if "bounds" in change:
        doc["search"]["bounds"] = dict(change["bounds"])
    known = None
    if name.startswith("known"):
        known = known_bound(doc["params"])
        doc["search"]["threshold"] = 0.95 * known
    return doc, known


def one(doc: dict, seed: int, optimizer: str) -> dict:
    import h5py

    from jaxsim.engine import falsify, falsify_file

    doc = {**doc, "seed": seed, "search": {**doc["search"], "optimizer": optimizer}}
    pb = falsify.from_dict(doc)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.h5"
        falsify_file.create_falsify(path, pb, {"study_text": "", "study_overrides": "{}",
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


def _stats(rs):
    fals = [r for r in rs if r["falsified"]]
    ttf = [r["trials_to_falsify"] for r in fals]
    return fals, (float(np.mean(ttf)) if ttf else math.nan), \
        (float(np.median(ttf)) if ttf else math.nan)


def table(results: dict, known: dict) -> str:
    rows = ["| question | optimiser | budget | median best | falsified | mean / median "
            "trials to falsify | median wall s |", "|---|---|---|---|---|---|---|"]
    for q, per in results.items():
        for opt, rs in per.items():
            best = float(np.median([r["best"] for r in rs]))
            fals, mean, med = _stats(rs)
            thr = rs[0].get("threshold")
            shown = f"{best:.4g}" + (f" ({100 * best / known[q]:.1f} %)" if known.get(q) else "")
            rows.append(f"| {q} | {opt} | {rs[0]['trials']} | {shown} | "
                        f"{len(fals)}/{len(rs)}" + (f" (> {thr:.4g})" if thr is not None else "")
                        + f" | {'—' if not fals else f'{mean:.0f} / {med:.0f}'} | "
                        f"{np.median([r['wall_s'] for r in rs]):.1f} |")
    return "\n".join(rows)


def conclusions(results: dict, known: dict) -> str:
    """The sentences the docs draw from the table, computed from it."""
    out = []
    for q, per in results.items():
        if "auto" not in per or "random" not in per:
            continue
        a, r = per["auto"], per["random"]
        fa, _, ma = _stats(a)
        fr, _, mr = _stats(r)
        covers = all(x["falsified"] for x, y in zip(a, r) if y["falsified"])
        line = (f"- **{q}**: auto falsified {len(fa)}/{len(a)} runs, random {len(fr)}/{len(r)}; "
                f"auto falsified in every run where random did: {'yes' if covers else 'no'}")
        if fa and fr:
            line += (f"; median trials to falsify {ma:.0f} (auto) against {mr:.0f} (random): "
                     f"{'no more' if ma <= mr else 'more'}")
        if known.get(q):
            pct = {o: 100 * float(np.median([x["best"] for x in rs])) / known[q]
                   for o, rs in per.items()}
            line += "; median best " + ", ".join(f"{o} {v:.1f} %" for o, v in pct.items()) + \
                f" of the known answer {known[q]:.6g}"
        out.append(line + ".")
    return "\n".join(out)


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
    ap.add_argument("--optimizers", default=",".join(OPTIMIZERS))
    ap.add_argument("--merge", action="store_true",
                    help="add to the questions already in the .json beside --out")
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
    qs = args.questions.split(",")
    opts = args.optimizers.split(",")
    results: dict = {}
    known: dict = {}
    partial = args.out.with_suffix(".json")
    if args.merge and partial.exists():  # keep the questions of an earlier, partial run
        saved = json.loads(partial.read_text())
        results, known = saved["results"], saved["known"]
    for q in qs:
        doc, known[q] = question(q)
        first_seed = QUESTIONS[q][2]
        results.setdefault(q, {})
        for opt in opts:
            rs = []
            for run in range(args.runs):
                r = one(doc, first_seed + run, opt)
                r["threshold"] = doc["search"].get("threshold")
                rs.append(r)
                print(f"{q} {opt} seed {first_seed + run}: best {r['best']:.6g} falsified "
                      f"{r['falsified']} after {r['trials_to_falsify']} trials, "
                      f"{r['wall_s']:.1f} s {r['params']}", flush=True)
            results[q][opt] = rs
        partial.write_text(json.dumps({"results": results, "known": known}, indent=1),
                           encoding="utf-8")
    order = [q for q in QUESTIONS if q in results]
    results = {q: {o: results[q][o] for o in OPTIMIZERS if o in results[q]} for q in order}
    text = (table(results, known) + "\n\n" + "\n".join(
        f"- **{q}**: {QUESTIONS[q][3]}." for q in order) + "\n\nGenerated conclusions "
        "(auto against random search at the same budget; known answers: best reached):\n\n"
        + conclusions(results, known))
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n", encoding="utf-8")
    print(f"wrote {args.out} and {partial}")


if __name__ == "__main__":
    main()
