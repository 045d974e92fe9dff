"""What every command shares: exit statuses and the parsing of ``--set KEY=VALUE``."""

from __future__ import annotations

import argparse
from typing import Any, Sequence

from ..model import params

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def key_value(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE")
    key, value = text.split("=", 1)
    return key.strip(), value


def parse_sets(pairs: Sequence[tuple[str, str]]) -> dict[str, Any]:
    """``--set`` pairs as typed parameter values (range checks come with the study)."""
    return {key: params.parse_value(key, text, where="--set") for key, text in pairs}


def positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def nonnegative_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{n} must be at least 0")
    return n
