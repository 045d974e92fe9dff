"""Every core busy: one pinned, single-device JAX process per core, fed blocks by the parent,
which alone writes the file (the default executor of ``jaxsim sweep``).

XLA's CPU runtime spreads one computation's kernels over every core it may use, so two XLA
devices in one process fight over the same cores; a process pinned to one core with one
device runs a block about twice as fast as a device of a two-device process. Here each worker
is such a process (``python -m jaxsim.engine.workers CORE``): it pins itself before JAX starts,
then reads pickled :class:`~jaxsim.engine.blocks.BlockInputs` from its stdin and writes each
block's outcome to its stdout. The parent keeps two blocks in flight per worker and writes the
results in an order the file accepts (:class:`~jaxsim.engine.ordered.InOrder`).

Results are bit-identical to the in-process engine: a block's numbers depend only on its
trials (every block is a multiple of the lane width, a trial's noise key is a function of
(seed, global trial index)). Workers run in their own session, so a Ctrl-C at the terminal
reaches only the parent, which stops after the blocks in flight; a worker whose parent dies
sees its stdin close and exits.

A worker that dies (``kill -9``, the out-of-memory killer, a crash) is replaced at once by a
new worker on its core, which runs the blocks it had in flight again (the results do not
change: a block's numbers depend only on its trials); a note on stderr says so. A block in
flight in :data:`MAX_DEATHS` deaths, or more than :data:`MAX_RESTARTS` per worker in all,
stops the sweep with :class:`~jaxsim.errors.WorkerFailure` (status 3), the file holding
every finished cell for ``--resume``.
"""

from __future__ import annotations

import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
from collections import deque

from ..errors import WorkerFailure
from .devices import gpu_backend, usable_cores

# This module imports no JAX, and neither does anything the parent runs: the command line
# starts the workers (``start``) first, then plans, makes the blocks' inputs, unpickles their
# outcomes and writes the file in NumPy and HDF5 (docs/design.md, where JAX is imported).

IN_FLIGHT = 2  # blocks per worker: one running, one queued
# Below this many trial-steps (about a second of one core) a sweep is not worth starting
# workers for (each imports JAX and compiles or loads the block: about 1 s with a warm
# compilation cache, 3.5 s with an empty one).
MIN_TRIAL_STEPS = 5e7
POLL_S = 0.2  # how often the parent looks at Ctrl-C and dead workers while it waits
MAX_DEATHS = 2  # a block in flight in this many worker deaths stops the sweep
MAX_RESTARTS = 3  # restarts per worker (on average) before the sweep stops


def default_workers() -> int:
    """One worker per usable core where there is more than one; 0 (run in this process)
    on a single core, or where JAX's default backend is a GPU (the GPUs are the devices)."""
    if gpu_backend():
        return 0
    n = usable_cores()
    return n if n > 1 else 0


class _Worker:
    def __init__(self, index: int, core: int | None, results: queue.Queue):
        env = dict(os.environ)
        env.pop("XLA_FLAGS", None)  # the worker asks for exactly one device itself
        env["JAX_PLATFORMS"] = "cpu"  # a worker is a CPU core, even where a GPU is installed
        self.index, self.core = index, core
        self.sent: dict[int, object] = {}  # blocks in flight: number → inputs (for a rerun)
        self.proc = subprocess.Popen(self.command(core), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                                     start_new_session=True)
        self.stderr: deque[str] = deque(maxlen=20)
        threading.Thread(target=self._read, args=(results,), daemon=True).start()
        self._drainer = threading.Thread(target=self._drain, daemon=True)
        self._drainer.start()

    @staticmethod
    def command(core: int | None) -> list[str]:
        return [sys.executable, "-m", "jaxsim.engine.workers", str(-1 if core is None else core)]

    @property
    def in_flight(self) -> int:
        return len(self.sent)

    def _read(self, results: queue.Queue) -> None:
        try:
            while True:
                i, outcome = pickle.load(self.proc.stdout)
                results.put((self, i, outcome))
        except Exception:  # EOF, a pipe error, half a pickle: the worker is gone
            results.put((self, None, None))

    def _drain(self) -> None:
        for line in self.proc.stderr:
            self.stderr.append(line.decode(errors="replace").rstrip())

    def send(self, i: int, b) -> None:
        """Send block ``i``; a worker already dead keeps it in flight (run again when the
        worker is replaced)."""
        self.sent[i] = b
        try:
            pickle.dump((i, b), self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()
        except OSError:  # its death is reported by its reader (end of its stdout)
            pass

    def died(self) -> str:
        """How the worker ended: its exit status or signal, and its last line on stderr."""
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.kill()
        # its stderr ends with it: wait for the last lines to be read (the thread reading them
        # may still be behind the exit, and the last line is what the message names)
        self._drainer.join(timeout=5)
        rc = self.proc.returncode
        if rc is not None and rc < 0:
            try:
                how = f"killed by {signal.Signals(-rc).name}"
            except ValueError:
                how = f"killed by signal {-rc}"
        else:
            how = f"exit status {rc}"
        last = next((ln for ln in reversed(self.stderr) if ln.strip()), "")
        return how + (f": {last[:200]}" if last else "")

    def close(self) -> None:
        """Close its stdin (it exits after the block it is running)."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass

    def wait(self) -> None:
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.kill()

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


class ProcessExecutor:
    """Runs a sweep's work list on local worker processes; a ``sweep.execute`` executor
    (each block is ``per_device`` trials on one worker; ``n_devices`` must be 1)."""

    def __init__(self, n_workers: int):
        self.n_workers = n_workers
        self.workers: list[_Worker] = []
        self.results: queue.Queue = queue.Queue()
        self.writes = 0  # blocks written (tests read it)
        self.restarts = 0  # workers replaced (tests read it)
        self.deaths: dict[int, int] = {}  # block → worker deaths it was in flight in

    def start(self) -> ProcessExecutor:
        """Start the worker processes (once; entering the executor starts them too)."""
        if self.workers:
            return self
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        for w in range(self.n_workers):
            core = cores[w % len(cores)] if len(cores) >= self.n_workers else None
            self.workers.append(_Worker(w, core, self.results))
        return self

    def keep(self, n: int) -> ProcessExecutor:
        """Keep the first ``n`` workers of a started executor, stopping the others."""
        for w in self.workers[n:]:
            w.kill()
        self.workers, self.n_workers = self.workers[:n], n
        return self

    def abandon(self) -> None:
        """Stop every worker now, without waiting for a block (an executor left unused)."""
        self.keep(0)

    def __enter__(self) -> ProcessExecutor:
        return self.start()

    def __exit__(self, *exc) -> None:
        for w in self.workers:  # all at once: each exits after its block, in parallel
            w.close()
        for w in self.workers:
            w.wait()

    def __call__(self, f, pl, todo, per_device: int, n_devices: int, bar,
                 interrupt=None) -> bool:
        """Run ``todo`` (of the :class:`~jaxsim.engine.plan.Plan` ``pl``) into the open file
        ``f``; False when interrupted (the file then holds every finished cell and the
        blocks that were in flight)."""
        from ..model import confidence
        from . import blocks, sweep
        from .ordered import InOrder, numbered_blocks

        size = per_device * n_devices

        def write(trials, result):
            sweep.write(f, pl, trials, result)
            self.writes += 1
            bar.update(len(trials))

        order = InOrder(write)

        def jobs():  # a block's inputs are made when a worker has room for it
            for i, combo, trials, need in numbered_blocks(pl, todo, size):
                order.expect(i, trials, need)
                yield i, blocks.inputs(pl, combo, trials, size)
        specs = jobs()
        exhausted, preloaded = False, False
        while True:
            stopping = interrupt is not None and interrupt.requested
            if not (exhausted or stopping):
                exhausted = self._fill(specs)
            if not preloaded:  # the workers start (a second or more): load what a cell needs
                confidence.preload()
                preloaded = True
            if not any(w.in_flight for w in self.workers):
                return exhausted and not stopping
            try:
                worker, i, outcome = self.results.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if worker not in self.workers:
                continue  # a worker stopped on purpose, or already replaced
            if i is None:
                self._replace(worker, bar, "the output holds every finished cell: continue "
                              "with --resume")
                continue
            del worker.sent[i]
            order.arrive(i, outcome)
            if interrupt is not None and interrupt.requested and worker.sent:
                # its next blocks were queued before the stop, not started by the user's
                # wish: stop the worker rather than wait for them (they stay to do)
                worker.kill()
                self.workers.remove(worker)

    def _replace(self, dead: _Worker, bar=None, then: str = "") -> None:
        """Start a worker in the place of ``dead`` (on its core) and send it the blocks
        ``dead`` had in flight; a block in flight in MAX_DEATHS deaths, or too many restarts,
        is a WorkerFailure (``then`` says what the user can do)."""
        why = dead.died()
        what = f"worker process {dead.index} died ({why})"
        again = {i: b for i, b in dead.sent.items()}
        for i in again:
            self.deaths[i] = self.deaths.get(i, 0) + 1
        tail = f"; {then}" if then else ""
        worst = max(again, key=self.deaths.get, default=None)
        if worst is not None and self.deaths[worst] >= MAX_DEATHS:
            raise WorkerFailure(f"{what}; block {worst} was in flight in "
                                f"{self.deaths[worst]} worker deaths, so it seems to kill its "
                                f"worker (out of memory?){tail}")
        if self.restarts >= MAX_RESTARTS * max(self.n_workers, 1):
            raise WorkerFailure(f"{what}, after {self.restarts} workers were replaced "
                                f"already{tail}")
        try:
            new = _Worker(dead.index, dead.core, self.results)
        except OSError as e:
            raise WorkerFailure(f"{what}, and a new one cannot start ({e.strerror or e})"
                                f"{tail}") from None
        self.workers[self.workers.index(dead)] = new
        self.restarts += 1
        redraw = "\r\x1b[K" if bar is not None and getattr(bar, "drawn", False) else ""
        blocks = f"its {len(again)} block{'s' * (len(again) != 1)} in flight run again" \
            if again else "it had no block in flight"
        try:
            sys.stderr.write(f"{redraw}note: {what}; a new worker took its place and "
                             f"{blocks}\n")
            sys.stderr.flush()
        except Exception:
            pass
        for i in sorted(again):
            new.send(i, again[i])

    def run_all(self, inputs: list) -> list:
        """Run blocks without a file (``jaxsim bench``): their outcomes in the order given,
        at most IN_FLIGHT blocks per worker at a time."""
        out: list = [None] * len(inputs)
        todo = iter(enumerate(inputs))
        exhausted = False
        while True:
            if not exhausted:
                exhausted = self._fill(todo)
            if not any(w.in_flight for w in self.workers):
                return out
            worker, i, outcome = self.results.get()
            if worker not in self.workers:
                continue
            if i is None:
                self._replace(worker)
                continue
            del worker.sent[i]
            out[i] = outcome

    def warm_up(self, b) -> None:
        """Run ``b`` once on every worker (each compiles its block function)."""
        for w in self.workers:
            self._send(w, 0, b)
        left = len(self.workers)
        while left:
            worker, i, _outcome = self.results.get()
            if worker not in self.workers:
                continue
            if i is None:
                self._replace(worker)
                continue
            del worker.sent[i]
            left -= 1

    def _fill(self, jobs) -> bool:
        """Send blocks ``(index, inputs)`` from the iterator ``jobs``, each to the least busy
        worker, while one has fewer than IN_FLIGHT in flight; True once ``jobs`` is empty."""
        while True:
            free = min(self.workers, key=lambda w: w.in_flight)
            if free.in_flight >= IN_FLIGHT:
                return False
            job = next(jobs, None)
            if job is None:
                return True
            self._send(free, *job)

    def _send(self, worker: _Worker, i: int, b) -> None:
        worker.send(i, b)


def serve(core: int) -> None:
    """A worker's life: pin to ``core`` (−1: no pinning), one XLA device, the compilation
    cache, then blocks in and outcomes out until stdin closes."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    if core >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    from .devices import compilation_cache, configure_cpu_devices

    configure_cpu_devices(1)
    compilation_cache()
    from . import blocks
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing but outcomes may reach the parent's pipe
    while True:
        try:
            i, b = pickle.load(stdin)
        except EOFError:  # every outcome is flushed, every compiled program in the cache:
            sys.stderr.flush()  # nothing to tear down (JAX's teardown would take 0.2 s)
            os._exit(0)
        pickle.dump((i, blocks.run(b, 1)), stdout, protocol=pickle.HIGHEST_PROTOCOL)
        stdout.flush()


if __name__ == "__main__":
    serve(int(sys.argv[1]))
