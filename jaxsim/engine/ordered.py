"""Blocks that finish out of order, written in an order the file accepts.

An executor that runs several blocks at once (worker processes, a Dask cluster) receives their
results in any order. :func:`sweep.write` needs one ordering only: a block that completes a
cell begun in earlier blocks reads that cell's earlier trials back from the file, so it is
written after them. :func:`numbered_blocks` says, for every block, which earlier block it
waits for; :class:`InOrder` holds results until they may be written, and writes each once.
"""

from __future__ import annotations

from typing import Callable, Iterator

import numpy as np

from .plan import Plan, blocks


def numbered_blocks(pl: Plan, todo, size: int) -> Iterator[tuple]:
    """(i, combo, trials, need) for every block of the work list, in the local engine's order.

    ``need`` is the first block that must be written before block i: block i itself, unless
    its first cell began in an earlier block and ends in this one.
    """
    tpc = pl.study.trials_per_cell
    i = 0
    for combo, cells in todo:
        tail_cell, tail_first = -1, -1  # the last cell seen, and the first block holding it
        for trials in blocks(cells, tpc, size):
            head, last = trials[0] // tpc, trials[-1] // tpc
            ends_here = last != head or trials[-1] % tpc == tpc - 1
            need = tail_first if head == tail_cell and ends_here else i
            if last != tail_cell:
                tail_cell, tail_first = last, i
            yield i, combo, trials, need
            i += 1


class Written:
    """The set of written block indices: everything below ``low``, plus ``above``."""

    def __init__(self):
        self.low, self.above, self.count = 0, set(), 0

    def add(self, i: int) -> None:
        self.above.add(i)
        self.count += 1
        while self.low in self.above:
            self.above.discard(self.low)
            self.low += 1

    def all_of(self, start: int, stop: int) -> bool:
        return all(j < self.low or j in self.above for j in range(start, stop))


class InOrder:
    """Results of numbered blocks in, writes out: each block written once, after the blocks
    it needs. ``write(trials, result)`` does the writing (and the progress bar)."""

    def __init__(self, write: Callable[[np.ndarray, object], None]):
        self.write = write
        self.info: dict[int, tuple] = {}  # block → (trials, need), until written
        self.arrived: dict[int, object] = {}  # block → result, until written
        self.written = Written()

    def expect(self, i: int, trials: np.ndarray, need: int) -> None:
        self.info[i] = (trials, need)

    def arrive(self, i: int, result) -> None:
        self.arrived[i] = result
        for j in sorted(self.arrived):  # dependencies point backwards: one pass
            trials, need = self.info[j]
            if self.written.all_of(need, j):
                self.write(trials, self.arrived.pop(j))
                del self.info[j]
                self.written.add(j)

    @property
    def pending(self) -> int:
        """Blocks expected and not yet written."""
        return len(self.info)
