"""The process around a command: signals, a closed stdout, and how the process ends.

Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread happens to be,
while XLA may be running a computation on its own threads; the interpreter's teardown that
follows can then crash ("Segmentation fault"), and a second Ctrl-C can land in an atexit
callback. So the command line (:func:`jaxsim.cli.run`, not :func:`jaxsim.cli.main`, which
library code and tests call in-process) takes over before anything heavy is imported:

- SIGINT and SIGTERM are noted at C level (``signal.set_wakeup_fd``) and acted on by a watcher
  thread, so a signal is heard at once even while the main thread waits in XLA;
- outside a sweep a signal ends the process at once: one line, temporaries removed, status 130
  (SIGINT) or 143 (SIGTERM); during a sweep (:func:`soft`) the first signal asks the sweep to
  stop after the block in flight, a second ends it at once (the file stays valid);
- the process always ends through :func:`finish`, ``os._exit`` after flushing, so no atexit
  callback or library destructor runs while XLA threads are alive;
- errors Python cannot raise (``sys.unraisablehook``: h5py objects released after a failed
  write, which Cython reports through ``sys.excepthook``) are not printed: the failure
  itself is the command's one line (``JAXSIM_DEBUG=1`` shows them);
- SIGXFSZ is ignored, so that a file-size limit (``ulimit -f``) makes a write fail with EFBIG
  (one line) instead of killing the process.

Only the standard library is imported here.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import Callable

from .args import EXIT_BROKEN_PIPE, EXIT_HANGUP, EXIT_INTERRUPTED, EXIT_TERMINATED

STATUS = {signal.SIGINT: EXIT_INTERRUPTED, signal.SIGTERM: EXIT_TERMINATED}
WORD = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}
if hasattr(signal, "SIGHUP"):  # a closed terminal: as SIGTERM (its default would leave the
    STATUS[signal.SIGHUP] = EXIT_HANGUP  # temporaries and the lock behind)
    WORD[signal.SIGHUP] = "hung up"


class _State:
    installed = False
    command = "jaxsim"
    soft: Callable[[int], None] | None = None  # first signal of a sweep: ask it to stop
    message: Callable[[], str] | None = None  # what a hard stop during a sweep says
    ack: Callable[[int], str] | None = None  # what the first signal of a sweep says at once
    heard: int | None = None
    cleanups: list[Callable[[], None]] = []
    lock = threading.Lock()
    # held by the thread that ends the process, from its first step until os._exit: a stop's
    # cleanups close the lock file and remove temporaries under the main thread's feet, so
    # the main thread's own failure that follows must neither print nor pick the status
    ending = threading.RLock()


def install(command: str = "jaxsim") -> None:
    """Take over SIGINT, SIGTERM and SIGXFSZ for the rest of the process (main thread only)."""
    _State.command = command
    if _State.installed:
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    for sig in STATUS:
        if signal.getsignal(sig) is not signal.SIG_IGN:  # ignored by our parent (nohup, `&`
            signal.signal(sig, _noted)  # in a script): stays ignored. A Python handler must
            # be set for the wakeup fd to fire.
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    if not os.environ.get("JAXSIM_DEBUG"):
        sys.unraisablehook = _unraisable
        sys.excepthook = _unraisable  # Cython prints its unraisable errors through this
    threading.Thread(target=_watch, args=(r,), name="jaxsim-signals", daemon=True).start()
    _State.installed = True


def _unraisable(*info) -> None:
    """Errors Python can only report, not raise (h5py closing objects of a file whose write
    failed, a callback interrupted at exit): the command reports its own failure in one line,
    so these stay quiet instead of printing a traceback each."""


def active() -> bool:
    return _State.installed


def name(command: str) -> None:
    """The command the one-line messages name (``jaxsim sweep: interrupted``)."""
    _State.command = command


def _noted(signum, frame) -> None:
    """The main thread's handler: nothing to do, the watcher thread has acted already."""


def _watch(fd: int) -> None:
    while True:
        try:
            data = os.read(fd, 64)
        except OSError:
            return
        for signum in data:
            if signum in STATUS:
                _heard(signum)


def _heard(signum: int) -> None:
    with _State.lock:
        first = _State.heard is None
        _State.heard = _State.heard or signum
        soft = _State.soft
    if soft is not None and first:
        soft(signum)
        _acknowledge(signum)
        return
    stop_now(_State.heard)


def heard() -> int | None:
    """The first signal heard (SIGINT or SIGTERM), or None."""
    return _State.heard


def status(signum: int) -> int:
    return STATUS.get(signum, EXIT_INTERRUPTED)


def stop_now(signum: int) -> None:
    """End the process now: one line, cleanups, status 130 or 143."""
    _State.ending.acquire()  # never released: this thread ends the process
    who = "jaxsim" if _State.command == "jaxsim" else f"jaxsim {_State.command}"
    line = f"{who}: {WORD.get(signum, 'interrupted')}"
    if _State.message is not None:
        with contextlib.suppress(Exception):
            line = f"{line}: {_State.message()}"
    for fn in reversed(_State.cleanups):
        with contextlib.suppress(Exception):
            fn()
    say(line)
    finish(status(signum))


@contextlib.contextmanager
def soft(request: Callable[[int], None], message: Callable[[], str],
         ack: Callable[[int], str] | None = None):
    """During a sweep: the first signal calls ``request(signum)`` and prints ``ack(signum)``
    at once (that the signal was heard and what happens next); a second stops at once with
    ``message()`` (how to resume). A signal heard before entering is passed on."""
    with _State.lock:
        _State.soft, _State.message, _State.ack = request, message, ack
        early = _State.heard
    if early is not None:
        request(early)
        _acknowledge(early)
    try:
        yield
    finally:
        with _State.lock:  # after a stop was asked for, a second signal still says how to
            _State.soft = _State.ack = None  # resume, until the command's own last word
            if _State.heard is None:
                _State.message = None


def last_word(line: str) -> None:
    """Say the command's final line (a stopped run's resume command); from here on no signal
    adds a line of its own or changes the status the command returns. If a signal's stop
    is under way already, waits for it to end the process (its line says the same)."""
    if _State.installed:
        _State.ending.acquire()  # kept until finish(): this thread ends the process
    say(line)


def _acknowledge(signum: int) -> None:
    ack = _State.ack
    if ack is not None:
        with contextlib.suppress(Exception):
            say(ack(signum))


def acknowledgement(command: str, progress: bool, unit: str = "block") -> Callable[[int], str]:
    """What a sweep, an edge trace or a search says when the first signal is heard: that it
    stops after the ``unit`` in flight, and how to stop at once (over the progress bar's line,
    if drawn)."""
    def ack(signum: int) -> str:
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        again = "press Ctrl-C again" if signum == signal.SIGINT else "send it again"
        return (("\r\x1b[K" if progress else "") + f"jaxsim {command}: {name} heard: stopping "
                f"after this {unit}; {again} to stop now (the file stays valid)")
    return ack


def on_exit(fn: Callable[[], None]) -> Callable[[], None]:
    """Run ``fn`` if a signal ends the process (remove a temporary, release a lock)."""
    _State.cleanups.append(fn)
    return fn


def forget(fn: Callable[[], None]) -> None:
    with contextlib.suppress(ValueError):
        _State.cleanups.remove(fn)


def say(line: str) -> None:
    """One line on stderr; a closed stderr is not an error. While another thread ends the
    process (a signal's stop), waits for that end instead: the stop's line is the one line."""
    _wait_if_ending()
    with contextlib.suppress(Exception):
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _wait_if_ending() -> None:
    with _State.ending:  # at once if free or this thread's; another's: until its os._exit
        pass


def quiet_stdout() -> None:
    """After a reader closed our stdout (`| head -1`): send what is left to /dev/null, so that
    neither our output nor the interpreter's last flush raise BrokenPipeError again."""
    with contextlib.suppress(Exception):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def finish(code: int) -> None:
    """Flush stdout and stderr and end the process with ``code``, skipping interpreter
    teardown (see the module docstring). A closed stdout turns status 0 into 141. If another
    thread is ending the process already (a signal's stop), waits for it: its status wins."""
    _State.ending.acquire()  # never released: os._exit follows
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        quiet_stdout()
        code = code or EXIT_BROKEN_PIPE
    except Exception:
        pass
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    os._exit(code)
