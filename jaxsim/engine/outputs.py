"""Where results go on disk: one rule for every output, a writer's lock, temporaries that never
outlive their run, and the file system's refusals as one line.

- **The rule.** An existing output is replaced only with ``--overwrite``, and only if it is a
  regular file of the same kind (a jaxsim sweep file by a sweep, a run file by ``simulate``, a
  PNG by a PNG, …); a directory, FIFO or device is never replaced (:func:`check_output`).
- **One writer.** A run that writes a file holds an advisory lock (``fcntl.flock``) on a hidden
  file beside it for the whole run (:class:`WriterLock`); a second writer is refused up front,
  whatever ``HDF5_USE_FILE_LOCKING`` says. Readers do not lock; :func:`writer` tells them that
  a file is in progress.
- **Temporaries** are hidden siblings (``.NAME.part``; a hash of NAME when that would be longer
  than the file system allows), removed when their run fails or is stopped.
- **Refusals.** :func:`os_error` turns an ``OSError`` into a one-line error: a full disk, a
  file-size limit, a quota or an I/O error is a :class:`~jaxsim.errors.ResourceFailure`
  (status 1), anything else (permissions, a name too long, …) a JaxsimError (status 2).
"""

from __future__ import annotations

import contextlib
import errno as E
import hashlib
import os
import re
import stat
from pathlib import Path
from typing import Callable, Iterator

from ..errors import JaxsimError, ResourceFailure

RESOURCE = {E.ENOSPC, E.EFBIG, E.EDQUOT, E.EIO}
# live temporaries and held locks of this process: what a signal's stop removes
LIVE: dict[str, Callable[[], None]] = {}


def release_all() -> None:
    """Remove this process's temporaries and release its locks (a signal's stop calls this)."""
    for fn in list(LIVE.values()):
        with contextlib.suppress(Exception):
            fn()
    LIVE.clear()


def _name_max(directory: Path) -> int:
    try:
        return os.pathconf(directory if directory.is_dir() else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def sibling(path: Path, tag: str) -> Path:
    """A hidden file beside ``path``: ``.NAME.TAG``, or ``.HASH.TAG`` when that name would be
    longer than the directory allows (so any name the file system accepts works)."""
    path = Path(path)
    name = f".{path.name}.{tag}"
    if len(os.fsencode(name)) > _name_max(path.parent):
        digest = hashlib.sha256(os.fsencode(path.name)).hexdigest()[:20]
        name = f".{digest}.jaxsim-{tag}"
    return path.with_name(name)


def _errno(e: OSError) -> int | None:
    if e.errno is not None:
        return e.errno
    m = re.search(r"errno = (\d+)", str(e))  # HDF5 puts the system's errno in its message
    return int(m.group(1)) if m else None


def os_error(path: Path, e: OSError, doing: str = "cannot write here") -> JaxsimError:
    """One line for an OSError while writing or reading ``path``."""
    code = _errno(e)
    why = os.strerror(code) if code else (e.strerror or " ".join(str(e).split())[:200])
    if code == E.EFBIG:
        limit = _fsize_limit()
        if limit is not None:
            why += f": the file-size limit is {_mib(limit)}, ulimit -f {limit // 1024}"
    if code in RESOURCE:
        return ResourceFailure(f"{path}: {doing} ({why}); free space or raise the limit, then "
                               f"run again (a sweep continues with --resume)")
    return JaxsimError(f"{path}: {doing} ({why})")


@contextlib.contextmanager
def refusals(path: Path, doing: str = "cannot write here") -> Iterator[None]:
    """Turn an OSError raised inside into the one-line error of :func:`os_error`, and so a
    RuntimeError of HDF5 that carries the system's errno (h5py raises one when closing or
    flushing a file whose write failed: "Can't decrement id ref count (… errno = 27 …)")."""
    try:
        yield
    except OSError as e:
        raise os_error(path, e, doing) from None
    except RuntimeError as e:
        m = re.search(r"errno = (\d+)", str(e))
        if m is None:
            raise
        raise os_error(path, OSError(int(m.group(1)), os.strerror(int(m.group(1)))),
                       doing) from None


def _fsize_limit() -> int | None:
    """The file-size limit of this process in bytes (``ulimit -f``), or None for none."""
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):
        return None
    return None if limit in (-1, resource.RLIM_INFINITY) else int(limit)


def _mib(n: float) -> str:
    return f"{n / 2**10:,.1f} KiB" if n < 2**20 else f"{n / 2**20:,.2f} MiB"


def check_room(path: Path, need: int, grows: bool = True) -> None:
    """Refuse up front (ResourceFailure, status 1) a file of ``need`` bytes that the
    file-size limit (``ulimit -f``) or, when it ``grows`` (a new file), the free space of
    its file system cannot hold: every write past the limit would fail with EFBIG."""
    path = Path(path)
    limit = _fsize_limit()
    if limit is not None and need > limit:
        raise ResourceFailure(f"{path}: the file needs {_mib(need)}, more than the file-size "
                              f"limit of {_mib(limit)} (ulimit -f {limit // 1024}); raise the "
                              f"limit (ulimit -f unlimited) or make the study smaller"
                              + ("" if grows else "; the file is unchanged: --resume "
                                 "continues it under a larger limit"))
    if grows:
        try:
            free = __import__("shutil").disk_usage(path.parent if path.parent.exists()
                                                    else ".").free
        except OSError:
            return
        if need > free:
            raise ResourceFailure(f"{path}: the file needs {_mib(need)}, more than the "
                                  f"{_mib(free)} free on its file system; free space or "
                                  f"choose another output")


def kind_of(path: Path) -> str | None:
    """What an existing regular file holds: "sweep", "run", "edge" or "falsify" (jaxsim
    HDF5), "hdf5" (another HDF5 file), "json" (a JSON object), a figure format by its magic bytes ("png", "pdf", "svg", "ps", "jpg",
    "tif"), "empty", or None (unknown)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return None
    if not head:
        return "empty"
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        import h5py

        try:
            with h5py.File(path, "r", locking=False) as f:
                k = f.attrs.get("jaxsim_kind")
        except Exception:
            return "hdf5"
        k = k.decode() if isinstance(k, bytes) else k
        return k if k in ("sweep", "run", "edge", "falsify") else "hdf5"
    if head.lstrip().startswith(b"{"):
        return "json"
    for magic, kind in ((b"\x89PNG", "png"), (b"%PDF", "pdf"), (b"%!PS", "ps"),
                        (b"\xff\xd8\xff", "jpg"), (b"II*\x00", "tif"), (b"MM\x00*", "tif"),
                        (b"\x1f\x8b", "svgz")):
        if head.startswith(magic):
            return kind
    if b"<svg" in head or head.lstrip().startswith(b"<?xml"):
        return "svg"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    return None


KINDS = {"sweep": "a jaxsim sweep file", "run": "a jaxsim run file",
         "edge": "a jaxsim edge file", "falsify": "a jaxsim falsify file",
         "json": "a JSON report"}
SAME = {"eps": "ps", "jpeg": "jpg", "tiff": "tif"}  # extensions of one format


def check_name(path: Path) -> None:
    """Refuse, in one line, a name that cannot be an output: ``-`` (jaxsim's outputs are
    HDF5 files, figures and reports, which cannot go to stdout), a dangling symbolic link
    (writing would replace the link, not create its target), a name longer than its
    directory allows."""
    path = Path(path)
    if str(path) == "-":
        raise JaxsimError("-o -: jaxsim cannot write to stdout (its outputs are files it "
                          "must seek in and move into place); give a file name (a file named '-' "
                          "as $PWD/-)")
    if os.path.islink(path) and not os.path.exists(path):
        try:
            target = os.readlink(path)
        except OSError:
            target = "?"
        raise JaxsimError(f"{path}: is a dangling symbolic link (to {target}, which does not "
                          f"exist); remove the link, create its target, or choose another "
                          f"output")
    name_max = _name_max(path.parent)
    if len(os.fsencode(path.name)) > name_max:
        raise JaxsimError(f"{path}: cannot write here (the name is {len(os.fsencode(path.name))}"
                          f" bytes; this file system allows {name_max})")


# the kinds of output that are HDF5 files, and suffixes that name something else: such a
# name is refused (an HDF5 file named m.png would be opened as a picture and fail)
HDF5_KINDS = ("run", "sweep", "edge", "falsify")
NOT_HDF5 = (".png", ".pdf", ".svg", ".svgz", ".jpg", ".jpeg", ".tif", ".tiff", ".webp",
            ".eps", ".ps", ".pgf", ".raw", ".rgba", ".gif", ".bmp", ".json", ".toml", ".txt",
            ".csv", ".md", ".html", ".npy", ".npz", ".py", ".yaml", ".yml")


def check_hdf5_name(path: Path) -> None:
    """Refuse an HDF5 output whose name says it is something else (``-o m.png``)."""
    suffix = Path(path).suffix.lower()
    if suffix in NOT_HDF5:
        raise JaxsimError(f"{path}: a {suffix} name for an HDF5 file; this command writes "
                          f"HDF5: give a name ending in .h5 (a figure of it: jaxsim plot "
                          f"FILE.h5 -o {Path(path).name})")


def check_output(path: Path, kind: str, overwrite: bool, flag: str = "--overwrite") -> None:
    """The rule for every output (module docstring); raises a one-line JaxsimError."""
    path = Path(path)
    check_name(path)
    if kind in HDF5_KINDS:
        check_hdf5_name(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise os_error(path, e) from None
    if stat.S_ISDIR(st.st_mode):
        raise JaxsimError(f"{path}: is a directory; give a file name")
    if not stat.S_ISREG(st.st_mode):
        raise JaxsimError(f"{path}: is not a regular file (a FIFO, device or socket); jaxsim "
                          f"writes regular files only: choose another output")
    if not overwrite:
        raise JaxsimError(f"{path}: exists; use {flag} to replace it")
    found = kind_of(path)
    if found == "empty" or SAME.get(found or "", found) == SAME.get(kind, kind):
        return
    what = {**KINDS, "hdf5": "an HDF5 file jaxsim did not write"}.get(
        found or "", f"a {found} file" if found else "of unknown kind")
    want = KINDS.get(kind, f"a {kind} file")
    raise JaxsimError(f"{path}: is {what}, not {want}; --overwrite replaces only a file of the "
                      f"same kind: remove it yourself or choose another output")


@contextlib.contextmanager
def temporary(path: Path) -> Iterator[Path]:
    """A hidden temporary beside ``path``, removed unless the body moved it into place."""
    tmp = sibling(path, "part")
    key = f"tmp:{tmp}"
    LIVE[key] = lambda: tmp.unlink(missing_ok=True)
    try:
        yield tmp
    finally:
        LIVE.pop(key, None)
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def place(tmp: Path, path: Path) -> None:
    """Move a finished temporary into place (atomic on one file system)."""
    with refusals(path):
        os.replace(tmp, path)


class WriterLock:
    """An exclusive advisory lock on ``.NAME.lock`` beside ``path``, held while the body runs;
    a second writer of the same path is refused with a JaxsimError. The lock file is removed
    on release (a lock file left by a killed run is stale and reused)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.file = sibling(self.path, "lock")
        self.fd: int | None = None

    def __enter__(self) -> "WriterLock":
        import fcntl

        with refusals(self.path):
            self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(50):
            with refusals(self.path):
                fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                pid = writer(self.path)
                if pid is None:  # a reader's brief look, or a writer just releasing: retry
                    import time

                    time.sleep(0.02)
                    continue
                raise JaxsimError(f"{self.path}: another jaxsim (pid {pid}) is writing it; "
                                  f"wait for it to finish, or choose another output") from None
            try:  # the file we locked must still be the one at its name (see release)
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self.fd = fd
            LIVE[f"lock:{self.file}"] = self.release
            return self
        raise JaxsimError(f"{self.path}: cannot take the writer lock {self.file.name}")

    def release(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                self.file.unlink()  # before unlocking: a waiting writer then retries
            os.close(self.fd)
            self.fd = None
        LIVE.pop(f"lock:{self.file}", None)

    def __exit__(self, *exc) -> None:
        self.release()


def writer(path: Path) -> int | None:
    """The pid of the jaxsim process writing ``path`` now, or None (0 if it cannot be read)."""
    import fcntl

    lock = sibling(Path(path), "lock")
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            text = os.pread(fd, 32, 0).decode(errors="replace").strip()
            return int(text) if text.isdigit() else 0
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` into a hidden temporary, then move it to ``path``: an interrupted or
    failed write leaves nothing at ``path`` (the caller has applied :func:`check_output`)."""
    path = Path(path)
    with refusals(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    with temporary(path) as tmp, refusals(path):
        write(tmp)
        place(tmp, path)
    return path
