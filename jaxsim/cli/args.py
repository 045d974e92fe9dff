"""What every command shares: exit statuses and the parsing of ``--set KEY=VALUE``.

Importing this module is cheap (the standard library only): the command line installs its
signal handlers before anything heavy is imported."""

from __future__ import annotations

import argparse
from typing import Any, Sequence

EXIT_FAILED = 1  # the system refused: disk full, file-size limit, quota, I/O error
EXIT_BAD_INPUT = 2
EXIT_WORKER = 3  # a worker process died and could not be replaced (or died again)
EXIT_HANGUP = 129  # SIGHUP (the terminal closed, an ssh session lost): 128 + 1
EXIT_INTERRUPTED = 130  # SIGINT (Ctrl-C): 128 + 2
EXIT_BROKEN_PIPE = 141  # stdout closed by its reader (`| head`): 128 + SIGPIPE, like `cat`
EXIT_TERMINATED = 143  # SIGTERM (kill, systemd, SLURM): 128 + 15


def key_value(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE")
    key, value = text.split("=", 1)
    return key.strip(), value


def parse_sets(pairs: Sequence[tuple[str, str]]) -> dict[str, Any]:
    """``--set`` pairs as typed parameter values (range checks come with the study). A key
    that no parameter has yet is kept as a number (or text), checked once the study's
    ``components`` are imported (they may declare it)."""
    from ..model import params

    out = {}
    for key, text in pairs:
        if key in params.SPECS or key in params.ALIASES:
            out[key] = params.parse_value(key, text, where="--set")
        else:
            try:
                out[key] = float(text)
            except ValueError:
                out[key] = text.strip()
    return out


def int_at_least(lo: int):
    """An argparse type: an integer ≥ ``lo``, or one line saying what is wrong."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"{n} must be at least {lo}")
        return n
    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)
