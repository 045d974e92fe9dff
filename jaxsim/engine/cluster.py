"""Scale-out: a sweep's blocks as tasks on a Dask distributed cluster (``jaxsim sweep --dask``).

The client plans the study as usual and keeps the HDF5 file to itself; each block becomes one
task that carries only what the block needs (:class:`~jaxsim.engine.blocks.BlockInputs`: the
hashable static configuration, the batched parameters as NumPy arrays and the uint32 noise
keys) and the number of devices to shard it over. A worker needs only the installed package:
it compiles each static configuration once (:func:`jaxsim.engine.blocks.compiled` is a
per-process cache) and sends back the block's per-trial outcome.

Results are those of the local engine, bit for bit: every block is a multiple of 16 lanes and a
trial's noise depends only on (seed, global trial index), so neither the block size, nor the
worker, nor the order of arrival matters. Blocks are written as they arrive, each exactly once,
with :func:`jaxsim.engine.sweep.write`; the one ordering it needs is kept: a block that completes a
cell begun in earlier blocks is written only after them, so ``done`` never claims a cell with
a trial missing, and a killed client resumes with ``--resume`` on a cluster of any size (or
none). A worker lost mid-block costs nothing but time: the scheduler runs its tasks elsewhere.

``distributed`` is an optional dependency (``pip install 'jaxsim[cluster]'``); workers started
by ``LocalCluster`` are spawned, never forked (JAX does not survive a fork).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
import uuid
from typing import Iterator


from ..errors import JaxsimError, WorkerFailure
from . import blocks, devices, sweep
from .ordered import InOrder, numbered_blocks
from .plan import Plan

LOCAL = "local:"
WINDOW_PER_THREAD = 2  # blocks in flight per worker thread: one running, one queued
MIN_WINDOW = 4


# --- the worker side --------------------------------------------------------------------

def run_block(b: blocks.BlockInputs, n_devices: int):
    """A task: run one block on this worker's local devices (its real trials, as NumPy)."""
    return blocks.run(b, n_devices)


def device_count() -> int:
    """This worker's local JAX devices (run on every worker before a sweep)."""
    import jax

    return len(jax.local_devices())


def dask_setup(worker=None) -> None:
    """Worker preload (``LocalCluster(preload=["jaxsim.engine.cluster"])``): a Ctrl-C typed at the
    client's terminal reaches its local worker processes too; they ignore it and let the
    client stop the sweep after the blocks in flight. It also asks for one XLA CPU device per
    core, as the command line does, so that ``--devices`` means the same on a worker."""
    devices.configure_cpu_devices()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


# --- the client side --------------------------------------------------------------------

class DaskExecutor:
    """Runs a sweep's work list on a Dask cluster; a ``sweep.execute`` executor."""

    def __init__(self, client, window: int | None = None):
        self.client = client
        self.window = window  # blocks in flight; default: WINDOW_PER_THREAD per worker thread
        self._threads, self._asked = 0, -1e9
        self.writes = 0  # blocks written (tests read it)

    def check_devices(self, n_devices: int) -> None:
        """Every worker (so far) has the ``n_devices`` local devices a block is sharded over."""
        counts = self.client.run(device_count)
        if counts and min(counts.values()) < n_devices:
            worker, have = min(counts.items(), key=lambda kv: kv[1])
            raise JaxsimError(f"--devices {n_devices}: Dask worker {worker} has {have} "
                              f"local device(s); choose 1 to {have}")

    def threads(self) -> int:
        """Worker threads of the cluster now (asked at most once a second: it may grow)."""
        now = time.monotonic()
        if now - self._asked > 1.0:
            self._threads = int(sum(self.client.nthreads().values()))
            self._asked = now
        return self._threads

    def _window(self) -> int:
        return self.window or max(MIN_WINDOW, WINDOW_PER_THREAD * self.threads())

    def __call__(self, f, pl: Plan, todo, per_device: int, n_devices: int, bar,
                 interrupt=None) -> bool:
        """Run ``todo`` into the open file ``f``; False when interrupted (the file then holds
        every finished cell, as after an interrupted local sweep)."""
        from distributed import as_completed

        size = per_device * n_devices
        tag = uuid.uuid4().hex[:8]
        specs = numbered_blocks(pl, todo, size)
        if self.threads() == 0:
            print("note: the Dask scheduler has no workers yet; the blocks wait for them",
                  file=sys.stderr)
        ac = as_completed(loop=self.client.loop, with_results=True, raise_errors=False)
        running: dict[int, object] = {}  # block → its future, until its result arrives

        def write(trials, result):
            sweep.write(f, pl, trials, result)
            self.writes += 1
            bar.update(len(trials))

        order = InOrder(write)
        exhausted = False
        try:
            while True:
                while not exhausted and order.pending < self._window():
                    nxt = next(specs, None)
                    if nxt is None:
                        exhausted = True
                        break
                    i, combo, trials, need = nxt
                    fut = self.client.submit(run_block, blocks.inputs(pl, combo, trials, size),
                                             n_devices, key=f"jaxsim-block-{tag}-{i}")
                    running[i] = fut
                    order.expect(i, trials, need)
                    ac.add(fut)
                if not running:
                    break
                fut, result = next(ac)
                i = int(fut.key.rsplit("-", 1)[1])
                if running.pop(i, None) is None:
                    continue  # already seen: a block is written once
                _check(fut, result, i)
                order.arrive(i, result)
                del fut, result
                if interrupt is not None and interrupt.requested:
                    return False
            assert order.pending == 0  # every block, written once
            return True
        finally:
            if running:
                with contextlib.suppress(Exception):
                    self.client.cancel(list(running.values()))


    def run_blocks(self, specs, n_devices: int, bar, interrupt=None):
        """Run independent blocks (a round of ``jaxsim edge``); their outcomes in the order
        of ``specs``, or None when interrupted (the blocks in flight are cancelled)."""
        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        results: list = [None] * len(specs)
        ac = as_completed(loop=self.client.loop, with_results=True, raise_errors=False)
        running: dict[int, object] = {}
        nxt, got = 0, 0
        try:
            while got < len(specs):
                while nxt < len(specs) and len(running) < self._window():
                    fut = self.client.submit(run_block, specs[nxt], n_devices,
                                             key=f"jaxsim-edge-{tag}-{nxt}")
                    running[nxt] = fut
                    ac.add(fut)
                    nxt += 1
                fut, result = next(ac)
                i = int(fut.key.rsplit("-", 1)[1])
                if running.pop(i, None) is None:
                    continue
                _check(fut, result, i)
                results[i] = result
                got += 1
                bar.update(specs[i].n)
                if interrupt is not None and interrupt.requested:
                    return None
            return results
        finally:
            if running:
                with contextlib.suppress(Exception):
                    self.client.cancel(list(running.values()))


def _check(fut, result, i: int) -> None:
    """Raise what the block raised; a lost cluster or a block that keeps killing its workers
    as one line."""
    if fut.status == "error":
        _, exc, tb = result
        from distributed.scheduler import KilledWorker

        if isinstance(exc, KilledWorker):
            last = getattr(exc.last_worker, "address", exc.last_worker)
            raise WorkerFailure(f"block {i}: {exc.allowed_failures + 1} Dask workers died "
                              f"running it (the last {last}; see its log); the output "
                              f"holds every finished cell: continue with --resume") from None
        raise exc.with_traceback(tb)
    if fut.status != "finished":
        raise WorkerFailure(f"block {i} was {fut.status} by the Dask cluster (scheduler lost "
                          f"or restarted?); the output holds every finished cell: continue "
                          f"with --resume")


def _local_workers(address: str) -> int:
    text = address[len(LOCAL):]
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise JaxsimError(f"--dask {address}: expected local:N with N ≥ 1 worker processes, "
                          f"or a scheduler address such as tcp://host:8786")
    return n


@contextlib.contextmanager
def connect(address: str, n_devices: int = 1) -> Iterator[DaskExecutor]:
    """An executor on the Dask scheduler at ``address``, or on a new local cluster of N
    single-threaded worker processes for ``local:N``, whose workers have ``n_devices`` local
    devices for a block; closed (and the local cluster stopped) on exit."""
    n_local = _local_workers(address) if address.startswith(LOCAL) else 0
    try:
        import dask
        import distributed
    except ImportError:
        raise JaxsimError("--dask needs the optional package 'distributed': "
                          "pip install 'jaxsim[cluster]'") from None
    with contextlib.ExitStack() as stack:
        if n_local:
            dask.config.set({"distributed.worker.multiprocessing-method": "spawn"})
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=n_local, threads_per_worker=1, processes=True,
                dashboard_address=None, preload=["jaxsim.engine.cluster"]))
            client = stack.enter_context(distributed.Client(cluster))
        else:
            timeout = dask.config.get("distributed.comm.timeouts.connect")
            try:
                client = distributed.Client(address, timeout=timeout)
            except (OSError, ValueError, TypeError) as e:  # TimeoutError is an OSError
                reason = (str(e).strip().splitlines() or [type(e).__name__])[0]
                raise JaxsimError(f"--dask {address}: no Dask scheduler there ({reason}); "
                                  f"start one with `dask scheduler`, or use --dask local:N"
                                  ) from None
            stack.enter_context(client)
        executor = DaskExecutor(client)
        executor.check_devices(n_devices)
        yield executor
