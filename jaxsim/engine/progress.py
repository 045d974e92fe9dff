"""What a long run shows and hears: a progress bar on stderr, and Ctrl-C (SIGINT) or SIGTERM
as a request to stop after the block in flight."""

from __future__ import annotations

import math
import signal
import sys
import time


class Interrupt:
    """A request to stop after the block in flight, and the signal that made it.

    :meth:`request` is what a signal calls (the command line's signal handling calls it from
    its own thread). Used as a context manager in-process, it takes SIGINT and SIGTERM itself:
    the first sets the flag, a second raises KeyboardInterrupt (stop now; the file stays
    valid)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self.signum: int | None = None

    def request(self, signum: int = signal.SIGINT) -> None:
        self.signum = self.signum or signum
        self.requested = True

    def __enter__(self):
        self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, _frame):
        if self.requested:  # a second signal: stop now (the file stays valid)
            raise KeyboardInterrupt
        self.request(signum)

    def __exit__(self, *exc):
        for s, old in self._old.items():
            signal.signal(s, old)


class Progress:
    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.done, self.t0 = total, enabled, 0, time.perf_counter()

    def update(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        dt = max(time.perf_counter() - self.t0, 1e-9)
        rate = self.done / dt
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        frac = self.done / max(self.total, 1)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r[{bar:<30}] {self.done}/{self.total} trials  {rate:,.0f} trials/s"
                         f"  ETA {_duration(eta)}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    m, s = divmod(int(s), 60)
    return f"{m}:{s:02d}"
