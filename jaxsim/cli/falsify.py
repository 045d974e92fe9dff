"""``jaxsim falsify``: the worst case of a metric within bounds, by a search, to HDF5."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

from ..engine import falsify, outputs, store
from ..engine.progress import Interrupt, Progress
from ..errors import JaxsimError
from ..analysis.summary import falsify_data
from . import guard, jsonout, resumable
from .args import parse_sets


def cmd_falsify(args) -> int:
    overrides = parse_sets(args.set)
    pb = falsify.load(args.study, overrides, origin="--set")
    out = args.output or Path("results") / f"{pb.study.name}.h5"
    resumable.check_output(out, args, "falsify")  # before the lock: a refused output gets no lock file
    with outputs.WriterLock(out):  # one writer per file, for the whole search
        resumable.check_output(out, args, "falsify")  # and again as the file is now
        return _search(pb, out, args, overrides)


def _search(pb, out: Path, args, overrides) -> int:
    if args.resume:
        with store.open_jaxsim(out, "falsify") as f:
            if f.attrs.get("fingerprint") != pb.fingerprint():
                raise JaxsimError(f"{out}: made by another study or other settings (study "
                                  f"{f.attrs.get('study_name')!r}); refusing to resume it "
                                  f"with {args.study}. Use --overwrite or another -o")
    else:
        attrs = {k: v for k, v in pb.resolved.items() if k not in pb.search.bounds}
        attrs.update(study_name=pb.study.name, study_description=pb.study.description,
                     study_text=pb.text, study_source=str(args.study),
                     study_overrides=json.dumps(overrides), seed=pb.study.seed,
                     fingerprint=pb.fingerprint(), maximize=pb.search.maximize,
                     optimizer=pb.search.optimizer, budget=pb.search.budget,
                     population=pb.search.population, restarts=pb.search.restarts,
                     noise=pb.search.noise, noise_segments=pb.search.noise_segments,
                     noise_channels=",".join(pb.search.noise_channels),
                     threshold=pb.search.threshold if pb.search.threshold is not None
                     else float("nan"),
                     bounds=json.dumps(pb.search.bounds))
        store.create_falsify(out, pb, attrs)
    s = pb.search
    resumable.starting(out, args)  # "writing …" / "resuming …", as sweep and edge say
    progress = not args.quiet and sys.stderr.isatty()
    intr = Interrupt()
    stops = resumable.stops("falsify", args, out, intr, progress, "generation",
                            "generation")
    with store.open_jaxsim(out, "falsify", mode="r+") as f, stops:
        left = s.restarts * s.generations - int(f["generations_done"][()].sum())
        bar = Progress(left * s.population, progress)
        complete = falsify.run(pb, f, intr, lambda r, g: bar.update(s.population))
        bar.close()
        report = _report(f, pb) if complete else ""
        doc = {"output": str(out), **falsify_data(f)} if complete and args.json else None
    if not complete:
        signum = intr.signum or signal.SIGINT
        guard.say(f"jaxsim falsify: {guard.WORD.get(signum, 'interrupted')}: "
                  f"{resumable.stopped('falsify', args, out, 'generation')}")
        return guard.status(signum)
    if doc is not None:
        jsonout.emit("falsify", doc)
    elif not args.quiet:
        print(report)
    if not args.quiet:
        (guard.say if args.json else print)(f"wrote {out}")
    return 0


def _report(f, pb) -> str:
    s = pb.search
    lines = [f"maximize {s.maximize} by {s.optimizer}: {int(f.attrs['trials_used_total'])} "
             f"trials in {s.restarts} restart(s)"]
    for r in range(s.restarts):
        params = ", ".join(f"{k} = {v:.6g}" for k, v in zip(pb.param_names,
                                                              f["best_params"][r]))
        lines.append(f"  restart {r}: best {float(f['best_objective'][r]):.6g}"
                     + (f" ({params})" if params else ""))
    r = int(f.attrs["overall_restart"])
    lines.append(f"overall best {float(f['overall_objective'][()]):.6g} (case {r})")
    if s.threshold is not None:
        n = int(f["falsified"][()].sum())
        lines.append(f"requirement {s.maximize} ≤ {s.threshold:g}: "
                     + (f"falsified in {n} of {s.restarts} restart(s)" if n
                        else "not falsified"))
    return "\n".join(lines)
