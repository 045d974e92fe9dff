"""``jaxsim bench``: the measurements of :mod:`jaxsim.bench.throughput`, as text or JSON."""

from __future__ import annotations

import sys

from ..bench import throughput as T
from . import guard, jsonout


def cmd_bench(args) -> int:
    T.check(args)
    impls = T.select(T.implementations(), getattr(args, "rows", None))
    head = T.settings(args, impls)
    if args.json:  # stdout holds the document alone: the heading goes with the run lines
        guard.say(T.heading(head))
    else:
        print(T.heading(head), flush=True)
    results = T.measure_all(args, impls, guard.say)
    data = T.report(head, results)
    if args.json:
        jsonout.emit("bench", data)
    else:
        print(T.text(data))
    sys.stdout.flush()
    return 0
