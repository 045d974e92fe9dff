"""``jaxsim info``, ``jaxsim plot`` and ``jaxsim params``: reading result files and the
parameter namespace."""

from __future__ import annotations

from ..analysis import plots, summary
from ..model import params


def cmd_info(args) -> int:
    print(summary.info(args.file))
    return 0


def cmd_plot(args) -> int:
    out = plots.main(args.file, args.output, args.metric, dict(args.select))
    print(f"wrote {out}")
    return 0


def cmd_params(args) -> int:
    if args.markdown:
        print(params.markdown_table())
        return 0
    print(summary.parameters_text())
    return 0
