"""What a long run shows and hears: a progress bar on stderr, and Ctrl-C as a request to stop
after the block in flight."""

from __future__ import annotations

import math
import signal
import sys
import time


class Interrupt:
    """Ctrl-C sets a flag; the sweep stops after the block in flight."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, *_):
        if self.requested:  # a second Ctrl-C: stop now (the file stays valid)
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._old)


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
