"""``jaxsim info`` and ``jaxsim plot``: reading result files."""

from __future__ import annotations

from ..analysis import plots, summary


def cmd_info(args) -> int:
    print(summary.info(args.file))
    return 0


def cmd_plot(args) -> int:
    out = plots.main(args.file, args.output, args.metric, dict(args.select))
    print(f"wrote {out}")
    return 0
