"""What a long run shows and hears: a progress bar on stderr, and Ctrl-C (SIGINT) or SIGTERM
as a request to stop after the block in flight."""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from typing import Callable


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
    """A progress bar on ``stream`` (default stderr) that tells the truth about compilation.

    The first block of a run is mostly XLA compiling it, so until it ends the bar says
    ``compiling…``; the rate and the ETA are measured from the end of the first block, over
    the trials finished since, and are shown from the second update on. ``block`` (trials per
    block) and ``blocks`` (how many), where known, are said at the start; a run of one block is
    one XLA call that cannot report from inside, so it says that no progress comes until it
    ends. ``clock`` and ``stream`` are for tests."""

    def __init__(self, total: int, enabled: bool, block: int | None = None,
                 blocks: int | None = None, stream=None,
                 clock: Callable[[], float] = time.perf_counter):
        self.total, self.enabled, self.block, self.blocks = total, enabled, block, blocks
        self.stream, self.clock = stream, clock
        self.done, self.t0 = 0, clock()
        self.first: tuple[float, int] | None = None  # (time, trials) when the first block ended
        self.drawn = False
        if enabled and total > 0:
            self._write(self.opening() + "\n")

    def opening(self) -> str:
        if self.blocks == 1:
            return (f"compiling… then one block of {self.total} trials: no progress until it "
                    f"ends")
        what = f"the first block of {self.block} trials" if self.block else "the first block"
        return f"compiling… ({what}; the rate and ETA start when it ends)"

    def rate(self) -> float | None:
        """Trials per second since the first block ended (None until a later one has)."""
        if self.first is None or self.done <= self.first[1]:
            return None
        return (self.done - self.first[1]) / max(self.clock() - self.first[0], 1e-9)

    def update(self, n: int) -> None:
        self.done += n
        if self.first is None:
            self.first = (self.clock(), self.done)
        if not self.enabled:
            return
        rate = self.rate()
        if rate is None:
            speed = f"first block {self.first[0] - self.t0:.1f} s, compiling included"
            eta = "--"
        else:
            speed = f"{rate:,.0f} trials/s"
            eta = _duration((self.total - self.done) / rate if rate > 0 else math.inf)
        self._write("\r" + self.line(speed, eta, width(self.stream or sys.stderr)) + "\x1b[K")
        self.drawn = True

    def line(self, speed: str, eta: str, columns: int) -> str:
        """The bar's line, fitted to ``columns`` (one short of them, so that the terminal
        never wraps it): a bar of up to 30 columns while it fits, then the counts alone,
        then cut."""
        room = max(columns - 1, 1)
        tail = f"{self.done}/{self.total} trials  {speed}  ETA {eta}"
        n = min(30, room - len(tail) - 3)
        if n < 5:  # no room for a bar worth drawing
            return tail if len(tail) <= room else (
                f"{self.done}/{self.total} ETA {eta}"[:room])
        bar = "#" * int(n * min(self.done / max(self.total, 1), 1.0))
        return f"[{bar:<{n}}] {tail}"

    def close(self) -> None:
        if self.enabled and self.drawn:
            self._write("\n")
            self.drawn = False

    def _write(self, text: str) -> None:
        stream = self.stream or sys.stderr
        stream.write(text)
        stream.flush()


def width(stream) -> int:
    """The columns of the terminal ``stream`` draws on: ``$COLUMNS`` if set, else the
    terminal's own width, else 80."""
    try:
        columns = int(os.environ.get("COLUMNS", ""))
        if columns > 0:
            return columns
    except ValueError:
        pass
    try:
        return os.get_terminal_size(stream.fileno()).columns or 80
    except (AttributeError, OSError, ValueError):
        return 80


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    m, s = divmod(int(s), 60)
    return f"{m}:{s:02d}"
