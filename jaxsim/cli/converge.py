"""``jaxsim converge``: is a study's dt fine enough? (some cells rerun at dt/2 and dt/4)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..engine import converge, study
from ..errors import JaxsimError
from .args import parse_sets


def cmd_converge(args) -> int:
    s = study.load(args.study, parse_sets(args.set))
    out: Path | None = args.output
    if out is not None and not out.parent.is_dir():
        raise JaxsimError(f"{out}: no such directory {str(out.parent)!r}")
    if not args.quiet:
        print(f"jaxsim converge: {min(args.cells, s.n_cells)} of {s.n_cells} cells of "
              f"{args.study}, {s.trials_per_cell} trials each, at dt, dt/2, dt/4",
              file=sys.stderr, flush=True)
    report = converge.converge(s, args.cells, args.devices)
    print(converge.table(report))
    if out is not None:
        tmp = out.with_name(out.name + ".part")
        try:
            tmp.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
            os.replace(tmp, out)
        except OSError as e:
            tmp.unlink(missing_ok=True)
            raise JaxsimError(f"{out}: cannot write the report ({e.strerror or e})") from None
        if not args.quiet:
            print(f"wrote {out}")
    return 0
