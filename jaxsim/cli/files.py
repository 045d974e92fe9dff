"""``jaxsim info``, ``jaxsim plot`` and ``jaxsim params``: reading result files and the
parameter namespace.

Readers never lock: a file that a sweep is writing is read as it stands (its ``done`` flags are
written last) and said to be in progress. A damaged file is one line (status 2)."""

from __future__ import annotations

from pathlib import Path

from ..analysis import plots, summary
from ..engine import outputs, store
from ..errors import JaxsimError
from ..model import params
from . import guard, jsonout


# who writes a file of each kind, as the note on a file in progress says it
WRITERS = {"sweep": "a sweep", "edge": "an edge trace", "falsify": "a falsify search",
           "run": "a simulate run"}


def _in_progress(path: Path) -> None:
    pid = outputs.writer(path)
    if pid is not None:
        who = WRITERS.get(outputs.kind_of(path) or "", "a jaxsim run")
        guard.say(f"note: {path} is in progress: {who} (pid {pid or '?'}) is writing it; "
                  f"this shows what it holds now")


def cmd_info(args) -> int:
    with store.reading(args.file):
        data = summary.info_data(args.file)
    _in_progress(args.file)
    if args.json:
        jsonout.emit(f"info.{data['kind']}", data)
    else:
        print(summary.info_text(data))
    return 0


def figure_format(path: Path) -> str:
    """The figure format named by ``path``'s extension, or a one-line refusal listing the
    formats matplotlib can write."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    supported = FigureCanvasAgg(Figure()).get_supported_filetypes()
    fmt = Path(path).suffix[1:].lower()
    if fmt not in supported:
        what = f"format {fmt!r}" if fmt else "no extension"
        raise JaxsimError(f"{path}: {what}; give a figure file ending in one of: "
                          f"{', '.join('.' + k for k in sorted(supported))}")
    return fmt


def cmd_plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(args.output) if args.output else plots.default_output(args.file, args.metric)
    fmt = figure_format(out)
    with store.reading(args.file):
        fig = plots.build(args.file, args.metric, dict(args.select), args.over)
    try:
        outputs.check_output(out, fmt, args.overwrite)
        outputs.atomic_write(out, lambda tmp: fig.savefig(tmp, format=fmt, dpi=110))
    finally:
        plt.close(fig)
    _in_progress(args.file)
    print(f"wrote {out}")
    return 0


def cmd_params(args) -> int:
    from ..model import registry

    registry.import_modules(getattr(args, "components", []), "--components")
    if args.markdown:
        print(params.markdown_table())
        return 0
    print(summary.parameters_text())
    return 0
