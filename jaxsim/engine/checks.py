"""The values of a study file's tables, checked: every number, integer and choice that the
``[params]``-free tables hold (``seed``, ``trials_per_cell``, ``[grid]``, ``[edge]``,
``[adaptive]``, ``[search]``) is read through one of these, so that a bad value is one line
naming where it stands, the key, the value and what is allowed. (Parameter values are checked
against their :class:`~jaxsim.model.params.Spec` by :func:`jaxsim.model.params.check_value`.)
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from ..errors import JaxsimError


def _is_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float))


def number(v: Any, key: str, where: str) -> float:
    """A finite number."""
    if not _is_number(v):
        raise JaxsimError(f"{where}: {key}={v!r} is not a number")
    try:
        finite = math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        finite = False
    if not finite:
        raise JaxsimError(f"{where}: {key}={v!r} is not finite")
    return float(v)


def inside(v: Any, key: str, where: str, lo: float, hi: float) -> float:
    """A number strictly inside (lo, hi)."""
    if not _is_number(v) or not lo < v < hi:
        raise JaxsimError(f"{where}: {key}={v!r} must be a number in ({lo:g}, {hi:g})")
    return float(v)


def within(v: Any, key: str, where: str, lo: float, hi: float, lo_open: bool = False) -> float:
    """A finite number in [lo, hi] ((lo, hi] with ``lo_open``)."""
    if not _is_number(v) or math.isnan(v):
        raise JaxsimError(f"{where}: {key}={v!r} is not a number")
    if v < lo or v > hi or (lo_open and v == lo) or math.isinf(v):
        lb = "(" if lo_open else "["
        raise JaxsimError(f"{where}: {key}={v!r} is out of range; {key} must be a number in "
                          f"{lb}{lo:g}, {hi:g}]")
    return float(v)


def integer(v: Any, key: str, where: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi] (a float such as 16.0 is not one)."""
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise JaxsimError(f"{where}: {key}={v!r} must be an integer in [{lo}, {hi}]")
    return v


def choice(v: Any, key: str, where: str, options: Sequence[Any]) -> Any:
    """One of ``options``."""
    if v not in options:
        raise JaxsimError(f"{where}: {key}={v!r} is not allowed; one of "
                          f"{', '.join(repr(o) for o in options)}")
    return v
