"""CPU devices, float64 and a compilation cache: the pieces of JAX configuration a sweep
needs.

Importing jaxsim configures nothing. The command line calls :func:`configure_cpu_devices`
as it starts; a library user who wants one XLA CPU device per core (so that a sweep keeps
every core busy) calls it before anything initialises JAX's backend::

    import jaxsim
    jaxsim.configure_cpu_devices()      # before the first JAX computation

:func:`compilation_cache` keeps compiled blocks on disk (``$XDG_CACHE_HOME/jaxsim``), so
that a command that runs a configuration compiled before loads it instead of compiling it
again (``JAXSIM_CACHE_DIR`` moves it; ``JAXSIM_CACHE_DIR=off`` turns it off).

float64 needs no global switch: the engine runs every block inside ``jax.enable_x64(True)``
(:func:`x64`), so a study with ``dtype = "float64"`` works in any session.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import platform as _platform
import re
from functools import lru_cache
from pathlib import Path

from ..errors import JaxsimError

_FLAG = "--xla_force_host_platform_device_count"


def usable_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return max(len(os.sched_getaffinity(0)), 1)
    return max(os.cpu_count() or 1, 1)


def configure_cpu_devices(n: int | None = None) -> None:
    """Ask XLA for ``n`` CPU devices (default: one per usable core) unless ``XLA_FLAGS``
    already sets a count and ``n`` is not given. Sets ``XLA_FLAGS`` in this process's
    environment; has no effect once JAX's backend is initialised."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG in flags and n is None:
        asked = re.findall(_FLAG + r"=(\S*)", flags)
        bad = [a for a in asked if not (a.isdigit() and int(a) >= 1)]
        if bad or not asked:
            raise JaxsimError(f"XLA_FLAGS asks for {_FLAG}={bad[0] if bad else ''}: the count "
                              f"of host devices must be a whole number ≥ 1; fix XLA_FLAGS or "
                              f"unset it (jaxsim then uses one device per core)")
        return
    n = usable_cores() if n is None else max(int(n), 1)
    flags = re.sub(_FLAG + r"=\d+", "", flags).strip()
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={n}".strip()


def start() -> None:
    """Start JAX's backend now, so that an environment it cannot start in (``JAX_PLATFORMS``
    naming a platform this machine lacks, an XLA flag it refuses) is one line before any
    work, naming what the environment asked for."""
    env = {k: os.environ[k] for k in ("JAX_PLATFORMS", "JAX_PLATFORM_NAME", "XLA_FLAGS")
           if os.environ.get(k)}
    asked = ", ".join(f"{k}={v!r}" for k, v in env.items()) or "the default platform"
    try:
        import jax

        jax.devices()
    except Exception as e:  # RuntimeError, or an AssertionError from a failed plugin
        why = " ".join(str(e).split()) or "no platform it was asked for could start here"
        raise JaxsimError(f"JAX cannot start with {asked}: {why[:300]}; unset or fix these "
                          f"(JAX_PLATFORMS=cpu always works)") from None


CACHE_ENV = "JAXSIM_CACHE_DIR"


def cache_dir() -> Path | None:
    """Where compiled programs are kept: ``$JAXSIM_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/jaxsim`` (``~/.cache/jaxsim``), one folder per machine type (XLA's CPU
    code is compiled for this CPU's features); None when ``JAXSIM_CACHE_DIR`` is ``off``
    or empty."""
    asked = os.environ.get(CACHE_ENV)
    if asked is not None and asked.strip().lower() in ("", "off", "0", "none"):
        return None
    base = Path(asked) if asked else (
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "jaxsim")
    return base / f"xla-{_machine()}"


def _machine() -> str:
    """A short name for this machine's CPU type: the architecture and its feature flags."""
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln for ln in f if ln.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    return hashlib.sha256(f"{_platform.machine()} {flags}".encode()).hexdigest()[:12]


def compilation_cache() -> Path | None:
    """Keep compiled programs in :func:`cache_dir` (before the first compilation). A cache
    that cannot be created or written is skipped: everything is compiled as without one.
    The cached program is the one XLA compiled, so results do not depend on the cache;
    an unreadable entry is compiled again. Returns the folder in use, or None."""
    where = cache_dir()
    if where is None:
        return None
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(where, os.W_OK | os.X_OK):
        return None
    import warnings

    import jax

    # an entry that cannot be read or written is compiled as without a cache (JAX's own
    # behaviour); its warning would only repeat on every run (remove the folder to heal it)
    warnings.filterwarnings("ignore", message="Error (reading|writing) persistent "
                            "compilation cache")
    jax.config.update("jax_compilation_cache_dir", str(where))
    _checked_entries()
    # every program of a block (its start and outcome compile in well under JAX's default 1 s)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return where


SUM_SUFFIX = "-jaxsim-sum"  # beside each entry NAME-cache: NAME-jaxsim-sum, its CRC-32


class _Checked:
    """JAX's file cache with a checksum of jaxsim's own beside each entry: an entry whose
    bytes do not match it (bits flipped inside a still-valid compressed frame, which XLA
    would deserialize with errors on stderr on every run), or that has none, is removed and
    compiled again, so a damaged entry is replaced once, silently."""

    def __init__(self, base):
        self._base = base

    def __getattr__(self, name):
        return getattr(self._base, name)

    def _files(self, key: str):
        folder = Path(self._base.path)
        return folder / f"{key}-cache", folder / f"{key}{SUM_SUFFIX}"

    def get(self, key: str):
        import zlib

        value = self._base.get(key)
        if value is None:
            return None
        entry, summed = self._files(key)
        try:
            ok = summed.read_text().strip() == f"{zlib.crc32(value):08x}"
        except (OSError, UnicodeDecodeError):
            ok = False
        if not ok:  # damaged, or not written through this check: compiled and written again
            for p in (entry, summed):
                try:
                    p.unlink()
                except OSError:
                    pass
            return None
        return value

    def put(self, key: str, value: bytes) -> None:
        import zlib

        self._base.put(key, value)
        entry, summed = self._files(key)
        try:
            if entry.read_bytes() == value:  # ours (another process may have written it)
                tmp = summed.with_name(f".{summed.name}.{os.getpid()}")
                tmp.write_text(f"{zlib.crc32(value):08x}\n")
                os.replace(tmp, summed)
        except OSError:
            pass


def _checked_entries() -> None:
    """Put :class:`_Checked` around the file cache JAX builds (a private hook of JAX's;
    where it is missing, the cache works as JAX's own, unchecked)."""
    try:
        from jax._src import compilation_cache as cc
    except ImportError:
        return
    make = getattr(cc, "get_file_cache", None)
    if make is None or getattr(make, "jaxsim_checked", False):
        return

    def checked(path, _make=make):
        made = _make(path)
        if made is None:
            return None
        cache, where = made
        return (_Checked(cache) if hasattr(cache, "get") and hasattr(cache, "path")
                else cache), where

    checked.jaxsim_checked = True
    cc.get_file_cache = checked


# JAX's CUDA plugins (``pip install '.[cuda]'`` installs one): without one, no GPU backend
CUDA_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin")


def gpu_installed() -> bool:
    """A CUDA plugin for JAX is installed and ``JAX_PLATFORMS`` does not rule it out.
    Cheap: starts no backend."""
    platforms = os.environ.get("JAX_PLATFORMS", "").lower()
    if platforms and not any(p in platforms for p in ("cuda", "gpu")):
        return False
    return any(importlib.util.find_spec(m) is not None for m in CUDA_PLUGINS)


def gpu_backend() -> bool:
    """JAX's default backend is a GPU: the local devices are the GPUs. Starts JAX's
    backends only where a CUDA plugin is installed (so never on a CPU-only machine)."""
    if not gpu_installed():
        return False
    import jax

    return jax.default_backend() == "gpu"


def platform() -> str:
    """"gpu" where the local devices are GPUs, else "cpu" (decides the default block)."""
    return "gpu" if gpu_backend() else "cpu"


# XLA CPU's copy insertion by region analysis: it proves that a loop body reads the carried
# pose, estimate and speed (for the metrics) before it writes their next values, where the
# default inserts a copy of each every step (−3 % a step, measured); copies only, so the
# numbers are the same bits either way. A compile-time option, not an XLA_FLAGS entry: a
# jaxlib that does not know it refuses it with an error, where an unknown flag would abort.
_CPU_OPTIONS = {"xla_cpu_copy_insertion_use_region_analysis": True}


@lru_cache(maxsize=None)
def compiler_options() -> dict:
    """The compiler options the engine compiles its blocks with ({} where XLA refuses them
    or the devices are not CPUs)."""
    import jax

    if gpu_backend():
        return {}
    try:
        jax.jit(lambda x: x + 1, compiler_options=_CPU_OPTIONS).lower(1.0).compile()
    except Exception:  # an XLA that lacks the option
        return {}
    return dict(_CPU_OPTIONS)


def x64():
    """The context the engine traces and runs in: float64 available, float32 unchanged."""
    import jax

    return jax.enable_x64(True)


def local(n: int | None = None):
    """The first ``n`` local devices (all by default)."""
    import jax

    devs = jax.local_devices()
    if n is None:
        return devs
    if not 1 <= n <= len(devs):
        raise JaxsimError(f"--devices {n}: this machine has {len(devs)} device(s); "
                          f"choose 1 to {len(devs)}")
    return devs[:n]
