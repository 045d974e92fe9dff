"""``jaxsim converge``: is a study's dt fine enough? (some cells rerun at dt/2 and dt/4)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .. import api
from ..engine import converge, outputs, study
from ..errors import JaxsimError
from . import jsonout
from .args import parse_sets


def cmd_converge(args) -> int:
    s = study.load(args.study, parse_sets(args.set), origin="--set")
    out: Path | None = args.output
    if out is not None:  # the output rule, before any work
        if not out.parent.is_dir():
            raise JaxsimError(f"{out}: no such directory {str(out.parent)!r}")
        outputs.check_output(out, "json", args.overwrite)
    if not args.quiet:
        print(f"jaxsim converge: {min(args.cells, s.n_cells)} of {s.n_cells} cells of "
              f"{args.study}, {s.trials_per_cell} trials each, at dt, dt/2, dt/4",
              file=sys.stderr, flush=True)
    report = api.run_converge(s, args.cells, args.devices)
    if args.json:
        jsonout.emit("converge", {"output": None if out is None else str(out), **report})
    else:
        print(converge.table(report))
    if out is not None:
        text = json.dumps(report, indent=1) + "\n"
        with outputs.WriterLock(out):  # one writer per file; the report appears whole or not
            outputs.check_output(out, "json", args.overwrite)
            outputs.atomic_write(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))
        if not args.quiet:
            print(f"wrote {out}", file=sys.stderr if args.json else sys.stdout)
    return 0
