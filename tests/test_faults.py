"""Faults a user meets (issue 14), one section per family: signals; two runs on one file; the
file system's limits and refusals; damaged and foreign files; outputs that hold something else;
an environment JAX cannot start in.

The contract (docs/failures.md): every case ends with one line on stderr and a documented exit
status (0 done, 1 the system refused a write, 2 bad input, 3 a worker process lost, 130
SIGINT, 141 stdout closed, 143 SIGTERM); no traceback, no crash, no file replaced or changed that the user did not ask for,
nothing lost that was finished. Cases are generated (random signal timings, random byte flips,
random attribute retypings, every command × every kind of existing output) on top of the
examples of the issue. Studies are tiny; processes are real where the fault is the process's.
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import stat
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsim import cli
from jaxsim.engine import outputs
from sweep_helpers import assert_same, datasets

ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}
EXITS = {0, 1, 2, 3, 129, 130, 141, 143}
FEW = settings(max_examples=12, deadline=None, database=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture,
                                      HealthCheck.too_slow])

TINY = """\
name = "tiny"
seed = 5
trials_per_cell = 2
[params]
duration = 0.3
[grid]
tau = [0.05, 0.1]
L = [5, 10]
"""
# a sweep of 60 blocks of 16 trials that runs a few seconds: signals land mid-run
LONG = TINY.replace("trials_per_cell = 2", "trials_per_cell = 160").replace(
    "duration = 0.3", "duration = 1.5")


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err}"
    assert "Traceback" not in err and "Segmentation" not in err
    return lines[0]


def jaxsim(capsys, *argv) -> tuple[int, str, str]:
    """In-process: (status, stdout, stderr); an escaping exception fails the test."""
    capsys.readouterr()
    try:
        rc = cli.main([str(a) for a in argv])
    except BaseException as e:  # noqa: BLE001 - anything escaping is a traceback for the user
        pytest.fail(f"jaxsim {' '.join(map(str, argv))}: {type(e).__name__} escaped: {e}")
    out, err = capsys.readouterr()
    return rc, out, err


def proc(*argv, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "jaxsim", *map(str, argv)], env=kw.pop(
        "env", ENV), stdout=kw.pop("stdout", subprocess.PIPE), stderr=subprocess.PIPE,
        text=True, **kw)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(study, a complete sweep file of it, a run file)."""
    d = tmp_path_factory.mktemp("faults")
    src = d / "tiny.toml"
    src.write_text(TINY)
    sweep_file, run_file = d / "tiny.h5", d / "run.h5"
    assert cli.main(["sweep", str(src), "-o", str(sweep_file), "--quiet", "--devices", "1"]) == 0
    assert cli.main(["simulate", "--set", "duration=0.05", "-o", str(run_file)]) == 0
    return src, sweep_file, run_file


def _wait_for(path, p, timeout=90):
    deadline = time.time() + timeout
    while not path.exists() and p.poll() is None and time.time() < deadline:
        time.sleep(0.05)


# =============================================================================================
# 1. Signals
# =============================================================================================

@pytest.fixture(scope="module")
def long_ref(tmp_path_factory):
    """The LONG study with --set G=0.02, uninterrupted (what every resumed run must equal)."""
    d = tmp_path_factory.mktemp("with space")
    src = d / "long study.toml"
    src.write_text(LONG)
    ref = d / "ref.h5"
    assert cli.main(["sweep", str(src), "-o", str(ref), "--quiet", "--set", "G=0.02",
                     "--devices", "1"]) == 0
    return src, datasets(ref)


@pytest.mark.slow
@pytest.mark.parametrize("signum, status, delay", [
    (signal.SIGINT, 130, 0.3), (signal.SIGTERM, 143, 1.2), (signal.SIGINT, 130, 1.6),
], ids=["int-early", "term-mid", "int-later"])
def test_a_signal_stops_a_sweep_after_its_block_and_the_printed_command_resumes_it(
        signum, status, delay, long_ref, tmp_path):
    """SIGINT and SIGTERM at drawn moments (before and after the file exists): one line, the
    documented status, a valid file, and the resume command, run as printed through a shell
    (spaces in the paths, the --set option), completes it to the uninterrupted result."""
    src, ref = long_ref
    d = tmp_path / "out dir"
    d.mkdir()
    out = d / "out file.h5"
    p = proc("sweep", src, "-o", out, "--set", "G=0.02", "--block", "16", "--devices", "1",
             "--quiet")
    if delay > 1:
        _wait_for(out, p)
    time.sleep(delay % 1)
    p.send_signal(signum)
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:  # finished before the signal: nothing to stop
        pytest.skip("the sweep ended before the signal")
    assert p.returncode == status, err
    line = one_line(err)
    assert line.startswith("jaxsim sweep: " + ("interrupted" if status == 130 else "terminated"))
    assert not list(d.glob(".*"))  # no temporary, no lock left
    if not out.exists():
        return  # stopped before anything was written
    with h5py.File(out, "r") as f:
        assert f["done"][()].sum() < f["done"].size
    command = line.split("continue with: ", 1)[1]
    r = subprocess.run(command, shell=True, env=ENV, capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, r.stderr
    assert_same(ref, datasets(out))


@pytest.mark.slow
def test_two_signals_20_ms_apart_stop_at_once_with_one_line(tmp_path):
    src = tmp_path / "long.toml"
    src.write_text(LONG)
    out = tmp_path / "o.h5"
    p = proc("sweep", src, "-o", out, "--block", "16", "--devices", "1", "--quiet")
    _wait_for(out, p)
    p.send_signal(signal.SIGINT)
    time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "--resume" in one_line(err)
    assert "atexit" not in err
    r = subprocess.run([sys.executable, "-m", "jaxsim", "info", str(out)], env=ENV,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "incomplete" in r.stdout  # the file stays valid


# The races behind the two-signal test, made certain: the signal watcher thread and the main
# thread each try to end the process. Each script is run in its own interpreter (the guard
# takes the process's signals); the sleeps only order the two threads, the assertion does not
# depend on their length.
# a sweep's first signal asks it to stop (the soft section), and its last line
_SOFT_STOP = """
asked = threading.Event()
with guard.soft(lambda s: asked.set(), lambda: "o.h5 holds every finished cell; continue "
                "with: jaxsim sweep s.toml -o o.h5 --resume"):
    os.kill(os.getpid(), signal.SIGINT)
    assert asked.wait(20)
"""
_LAST_WORD = """
guard.last_word("jaxsim sweep: interrupted: o.h5 holds every finished cell; continue with: "
                "jaxsim sweep s.toml -o o.h5 --resume")
"""
RACES = {
    # a signal's stop removes temporaries and closes the lock file under the main thread's
    # feet (in CI: "Bad file descriptor"); the main thread's failure that follows must not
    # print a second line or change the status
    "stop-then-main-fails": """
ev = threading.Event()
guard.on_exit(lambda: (ev.set(), time.sleep(0.5)))
os.kill(os.getpid(), signal.SIGINT)
assert ev.wait(20)
guard.say("jaxsim sweep: error: [Errno 9] Bad file descriptor")
guard.finish(1)
""",
    # the second signal lands after the sweep stopped at its block, before its last line:
    # the stop still says how to resume
    "second-signal-between": _SOFT_STOP + """
os.kill(os.getpid(), signal.SIGINT)
time.sleep(0.5)
""" + _LAST_WORD + "guard.finish(130)\n",
    # the second signal lands after that last line: nothing more is said
    "second-signal-after": _SOFT_STOP + _LAST_WORD + """
os.kill(os.getpid(), signal.SIGINT)
time.sleep(0.5)
guard.finish(130)
""",
}


@pytest.mark.parametrize("race", sorted(RACES))
def test_when_a_signal_and_the_main_thread_both_end_the_process_one_line_and_130(race):
    head = ("import os, signal, threading, time\nfrom jaxsim.cli import guard\n"
            "guard.install('sweep')\n")
    r = subprocess.run([sys.executable, "-c", head + RACES[race]], env=ENV,
                       capture_output=True, text=True, timeout=60)
    line = one_line(r.stderr)
    assert r.returncode == 130, (r.returncode, r.stderr)
    assert line.startswith("jaxsim sweep: interrupted")
    assert race == "stop-then-main-fails" or line.endswith("--resume")


@pytest.mark.slow
def test_the_first_signal_is_acknowledged_at_once_and_the_stop_still_says_how_to_resume(
        tmp_path):
    """Without --quiet a sweep names its output when it starts, and the first Ctrl-C is
    answered at once (stopping after this block; press again to stop now), before the sweep
    ends with status 130 and its one-line resume command; the command resumes it."""
    src = tmp_path / "long.toml"
    src.write_text(LONG)
    out = tmp_path / "o.h5"
    p = proc("sweep", src, "-o", out, "--block", "16", "--devices", "1")
    _wait_for(out, p)
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:
        pytest.skip("the sweep ended before the signal")
    assert p.returncode == 130, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines[0] == f"writing {out}"
    ack = ("jaxsim sweep: Ctrl-C heard: stopping after this block; press Ctrl-C again to stop "
           "now (the file stays valid)")
    assert ack in lines, err
    assert lines[-1].startswith("jaxsim sweep: interrupted: ") and "--resume" in lines[-1]
    assert lines.index(ack) < len(lines) - 1  # said before the stop, not with it
    assert len(lines) == 3, err  # nothing else: stderr is not a terminal, so no bar
    r = subprocess.run(lines[-1].split("continue with: ", 1)[1], shell=True, env=ENV,
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines()[0] == f"resuming {out}"
    with h5py.File(out, "r") as f:
        assert f.attrs["complete"]


@pytest.mark.parametrize("delay", np.random.default_rng(14).uniform(0.0, 2.5, 4).round(2))
def test_a_signal_at_any_moment_of_simulate_ends_it_in_one_line(delay, tmp_path):
    """Drawn moments cover Python starting, NumPy and JAX importing, compiling and running:
    status 130 (or a finished run), one line, no output file and no temporary when stopped."""
    out = tmp_path / "run.h5"
    p = proc("simulate", "--set", "duration=30", "-o", out, stdout=subprocess.DEVNULL)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode in (0, 130), err
    if p.returncode == 130:
        assert one_line(err) == "jaxsim simulate: interrupted"
        assert list(tmp_path.iterdir()) == []


# =============================================================================================
# 2. Two runs, one file
# =============================================================================================

@pytest.mark.slow
def test_a_second_writer_is_refused_and_readers_see_the_file_in_progress(tiny, tmp_path,
                                                                          capsys):
    src = tmp_path / "long.toml"
    src.write_text(LONG)
    out = tmp_path / "o.h5"
    p = proc("sweep", src, "-o", out, "--block", "16", "--devices", "1", "--quiet",
             env={**ENV, "HDF5_USE_FILE_LOCKING": "FALSE"})
    try:
        _wait_for(out, p)
        assert p.poll() is None
        for extra in (["--overwrite"], ["--resume"], ["--overwrite", "--set", "seed=9"]):
            rc, _, err = jaxsim(capsys, "sweep", src, "-o", out, "--quiet", *extra)
            assert rc == 2 and "another jaxsim" in one_line(err) and "is writing it" in err
        rc, _, err = jaxsim(capsys, "simulate", "--set", "duration=0.05", "-o", out,
                            "--overwrite")  # refused: locked, and not a run file either
        assert rc == 2 and str(out) in one_line(err)
        rc, text, err = jaxsim(capsys, "info", out)  # a reader is not refused
        assert rc == 0 and "in progress" in one_line(err) and "cells done" in text
        rc, _, err = jaxsim(capsys, "plot", out, "-o", tmp_path / "now.png")
        assert rc == 0 and "in progress" in one_line(err)
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    assert p.returncode in (0, 143), err
    rc, text, _ = jaxsim(capsys, "info", out)
    assert rc == 0 and "jaxsim sweep file" in text


def test_the_writer_lock_is_exclusive_and_released(tmp_path):
    target = tmp_path / "x.h5"
    with outputs.WriterLock(target):
        assert outputs.writer(target) == os.getpid()
        with pytest.raises(Exception, match="another jaxsim"):
            outputs.WriterLock(target).__enter__()
    assert outputs.writer(target) is None and list(tmp_path.iterdir()) == []


# =============================================================================================
# 3. Resources and the file system
# =============================================================================================

def test_a_file_size_limit_is_one_line_and_leaves_nothing_half_written(tiny, tmp_path):
    """``ulimit -f 8`` (8 KiB): the file cannot be laid out (a sweep allocates all of its file
    when it creates it; ``simulate`` and ``reproduce`` write through the same temporary)."""
    out = tmp_path / "o.h5"
    argv = ["sweep", str(tiny[0]), "--quiet"]
    cmd = " ".join(shlex.quote(a) for a in [sys.executable, "-m", "jaxsim", *argv, "-o",
                                            str(out)])
    r = subprocess.run(f"ulimit -f 8; exec {cmd}", shell=True, executable="/bin/bash",
                       env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr
    line = one_line(r.stderr)  # refused up front: the file could not be laid out
    assert "file-size limit of 8.0 KiB (ulimit -f 8)" in line and str(out) in line
    assert list(tmp_path.iterdir()) == []  # no output, no temporary, no lock


@given(n=st.integers(200, 300))
@FEW
def test_any_name_the_file_system_accepts_is_accepted(n, tiny, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("names")
    out = d / ("n" * (n - 3) + ".h5")
    rc, _, err = jaxsim(capsys, "sweep", tiny[0], "-o", out, "--quiet", "--devices", "1")
    if n <= os.pathconf(d, "PC_NAME_MAX"):
        assert rc == 0, err
        assert [p.name for p in d.iterdir()] == [out.name]
    else:
        assert rc == 2 and "cannot write here" in one_line(err)
        assert list(d.iterdir()) == []


@pytest.mark.parametrize("command", ["sweep", "simulate", "plot"])
@pytest.mark.parametrize("special", ["fifo", "/dev/null"])
@pytest.mark.parametrize("flag", [(), ("--overwrite",)], ids=["plain", "overwrite"])
def test_special_files_as_output_are_refused_and_left_alone(command, special, flag, tiny,
                                                            tmp_path, capsys):
    if special == "fifo":
        target = tmp_path / ("f.png" if command == "plot" else "f.h5")
        os.mkfifo(target)
    else:
        target = special
    argv = {"sweep": ["sweep", tiny[0], "--quiet"],
            "simulate": ["simulate", "--set", "duration=0.05"],
            "plot": ["plot", tiny[1]]}[command]
    rc, _, err = jaxsim(capsys, *argv, "-o", target, *flag)
    assert rc == 2, err
    line = one_line(err)
    if command == "plot" and special == "/dev/null":  # no figure extension: refused first
        assert "no extension" in line and ".png" in line
    else:
        assert ("not a regular file" in line) or ("exists" in line and not flag)
    assert stat.S_ISFIFO(os.stat(target).st_mode) or stat.S_ISCHR(os.stat(target).st_mode)


def test_a_fifo_or_directory_as_input_is_one_line_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "in.h5"
    os.mkfifo(fifo)
    for path in (fifo, tmp_path):
        for argv in (["info", path], ["plot", path, "-o", tmp_path / "x.png"]):
            rc, _, err = jaxsim(capsys, *argv)
            assert rc == 2 and str(path) in one_line(err)


def test_a_file_the_user_may_not_read_is_one_line(tiny, tmp_path, capsys, monkeypatch):
    p = tmp_path / "secret.h5"
    shutil.copy(tiny[1], p)
    p.chmod(0)
    if os.geteuid() == 0:  # root reads every file: let the check see what a user would
        real = os.access
        monkeypatch.setattr(os, "access", lambda path, mode, *a, **k: False
                            if os.fspath(path) == os.fspath(p) else real(path, mode, *a, **k))
    rc, _, err = jaxsim(capsys, "info", p)
    assert rc == 2 and "cannot read" in one_line(err)


@pytest.mark.parametrize("reader", ["head", "true"])
def test_output_into_a_closed_pipe_ends_quietly(reader, tiny):
    r = subprocess.run(f"{sys.executable} -m jaxsim info {tiny[1]} | {reader} -c 1 >/dev/null"
                       if reader == "head" else
                       f"{sys.executable} -m jaxsim info {tiny[1]} | true; "
                       f"echo ${{PIPESTATUS[0]}} >&2",
                       shell=True, executable="/bin/bash", env=ENV, capture_output=True,
                       text=True, timeout=60)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr
    assert r.stderr.strip() in ("", "0", "141")


# =============================================================================================
# 4. Files that are not what they claim
# =============================================================================================

def _call(command, path, tiny, tmp_path):
    return {"info": ["info", path],
            "plot": ["plot", path, "-o", tmp_path / "m.png", "--overwrite"],
            "resume": ["sweep", tiny[0], "-o", path, "--resume", "--quiet", "--devices", "1"]
            }[command]


@pytest.mark.slow
@given(flips=st.lists(st.tuples(st.integers(0, 2559), st.integers(1, 255)), min_size=1,
                      max_size=3),
       command=st.sampled_from(["info", "plot", "resume"]))
@settings(max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
def test_flipped_bytes_in_the_metadata_are_read_or_refused_in_one_line(flips, command, tiny,
                                                                       tmp_path, capsys):
    """Random byte changes in the first 2.5 KB (superblock, object headers, attributes):
    every reader either reads the file or refuses it in one line; a refused --resume leaves
    every byte as it was."""
    path = tmp_path / "flipped.h5"
    data = bytearray(tiny[1].read_bytes())
    for pos, xor in flips:
        data[pos] ^= xor
    path.write_bytes(bytes(data))
    rc, _, err = jaxsim(capsys, *_call(command, path, tiny, tmp_path))
    assert rc in (0, 2), err
    if rc == 2:
        assert str(path) in one_line(err)
        if command == "resume":
            assert path.read_bytes() == bytes(data)


def _retype(value):
    """What another tool saving the file back may make of an attribute."""
    return st.sampled_from([
        np.bytes_(str(value).encode()), np.array([value]) if not isinstance(value, str)
        else np.array([value.encode()]), np.int32(7), np.float32(0.5), "text", np.bool_(True)])


ATTRS = ["jaxsim_kind", "axes", "trials_per_cell", "seed", "study_name", "complete",
         "fingerprint", "tau_max", "trajectory", "dtype"]


@given(name=st.sampled_from(ATTRS), data=st.data(),
       command=st.sampled_from(["info", "plot", "resume"]))
@FEW
def test_attributes_retyped_by_another_tool_are_read_or_refused_in_one_line(
        name, data, command, tiny, tmp_path, capsys):
    path = tmp_path / "retyped.h5"
    shutil.copy(tiny[1], path)
    with h5py.File(path, "r+") as f:
        old = f.attrs[name]
        f.attrs[name] = data.draw(_retype(old))
    before = path.read_bytes()
    rc, _, err = jaxsim(capsys, *_call(command, path, tiny, tmp_path))
    assert rc in (0, 2), err
    if rc == 2:
        assert str(path) in one_line(err)
        if command == "resume":
            assert path.read_bytes() == before


@pytest.mark.parametrize("command", ["info", "plot", "resume"])
def test_done_flags_without_data_are_refused(command, tiny, tmp_path, capsys):
    path = tmp_path / "hollow.h5"
    shutil.copy(tiny[1], path)
    with h5py.File(path, "r+") as f:
        for k in ("t_conv", "rms_error", "stable_fraction"):
            f[k][...] = np.nan  # as allocated, never written
    before = path.read_bytes()
    rc, _, err = jaxsim(capsys, *_call(command, path, tiny, tmp_path))
    assert rc == 2 and "marked done has no" in one_line(err)
    assert path.read_bytes() == before


# =============================================================================================
# 5. Outputs that hold something else
# =============================================================================================

KINDS = {"sweep": lambda t, p: shutil.copy(t[1], p), "run": lambda t, p: shutil.copy(t[2], p),
         "png": lambda t, p: p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 32),
         "text": lambda t, p: p.write_text("my notes\n"),
         "hdf5": lambda t, p: h5py.File(p, "w").close()}
WRITES = {"sweep": ("sweep", "out.h5"), "simulate": ("run", "out.h5"), "plot": ("png", "out.png")}


@pytest.mark.slow
@given(command=st.sampled_from(sorted(WRITES)), existing=st.sampled_from(sorted(KINDS)),
       overwrite=st.booleans())
@settings(max_examples=20, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
def test_an_existing_output_is_replaced_only_with_overwrite_and_only_by_its_kind(
        command, existing, overwrite, tiny, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("outs")
    kind, name = WRITES[command]
    out = d / name
    KINDS[existing](tiny, out)
    before = out.read_bytes()
    argv = {"sweep": ["sweep", tiny[0], "--devices", "1"],
            "simulate": ["simulate", "--set", "duration=0.05"],
            "plot": ["plot", tiny[1]]}[command]
    rc, stdout, err = jaxsim(capsys, *argv, "-o", out, *(["--overwrite"] if overwrite else []))
    if overwrite and existing == kind:
        assert rc == 0, err
        assert f"wrote {out}" in stdout
    else:
        assert rc == 2 and str(out) in one_line(err)
        assert out.read_bytes() == before
    assert sorted(p.name for p in d.iterdir()) == [name]


@pytest.mark.parametrize("name", ["out.txt", "x.xyz", "noext", "a.h5", "fig."])
def test_unsupported_figure_formats_are_refused_up_front_listing_the_supported(
        name, tiny, tmp_path, capsys):
    rc, _, err = jaxsim(capsys, "plot", tiny[1], "-o", tmp_path / name)
    line = one_line(err)
    assert rc == 2 and ".png" in line and ".pdf" in line and ".svg" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["m.pdf", "m.svg", "m.PNG"])
def test_the_printed_path_is_the_path_written(name, tiny, tmp_path, capsys):
    out = tmp_path / name
    rc, stdout, _ = jaxsim(capsys, "plot", tiny[1], "-o", out)
    assert rc == 0 and stdout.strip() == f"wrote {out}"
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_reproduce_refuses_an_existing_output_before_running(tiny, tmp_path, capsys):
    d = tmp_path / "paper"
    d.mkdir()
    shutil.copy(tiny[1], d / "paper.h5")  # a sweep file where the run file would go
    for flag in ([], ["--overwrite"]):
        t0 = time.perf_counter()
        rc, _, err = jaxsim(capsys, "reproduce", "-o", d, *flag)
        assert rc == 2 and "paper.h5" in one_line(err)
        assert time.perf_counter() - t0 < 5  # refused up front, not after the run
    assert sorted(p.name for p in d.iterdir()) == ["paper.h5"]


# =============================================================================================
# 6. The environment, and usage errors
# =============================================================================================

@pytest.mark.parametrize("env", [
    {"XLA_FLAGS": "--xla_force_host_platform_device_count=0"},
    {"XLA_FLAGS": "--xla_force_host_platform_device_count=-2"},
    {"JAX_PLATFORMS": "cuda"},
    {"JAX_PLATFORMS": "nosuchplatform"},
], ids=["zero-devices", "negative-devices", "cuda-without-gpu", "unknown-platform"])
def test_an_environment_jax_cannot_start_in_is_one_line_naming_it(env, tmp_path):
    r = subprocess.run([sys.executable, "-m", "jaxsim", "simulate", "--set", "duration=0.05",
                        "-o", str(tmp_path / "r.h5")], env={**os.environ, **env},
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    line = one_line(r.stderr)
    name, value = next(iter(env.items()))
    assert name in line and value.split("=")[-1] in line
    assert list(tmp_path.iterdir()) == []


USAGE = [["sweep", "x.toml", "--block", "0"], ["sweep"], ["nosuch"], [], ["sweep", "a", "--bogus"],
         ["simulate", "--every", "abc"], ["plot", "f.h5", "--select", "novalue"],
         ["sweep", "a", "--resume", "--overwrite"], ["bench", "--dtype", "float16"]]


@given(argv=st.one_of(st.sampled_from(USAGE), st.lists(st.sampled_from(
    ["sweep", "simulate", "info", "plot", "bench", "-o", "--block", "-1", "--set", "k", "=",
     "--every", "--devices", "0", "--quiet", "--zzz", "--select", "--trials"]), max_size=5)))
@settings(max_examples=60, deadline=None, database=None)
def test_usage_errors_are_one_line(argv):
    """Any command line the parser refuses: status 2 and exactly one line (no usage text)."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            cli.build_parser().parse_args(argv)
            return  # accepted: not a usage error
        except SystemExit as e:
            code = e.code
    assert code == 2
    assert len(err.getvalue().strip().splitlines()) == 1, err.getvalue()


def test_every_beyond_the_run_is_refused_before_it(capsys, tmp_path):
    t0 = time.perf_counter()
    rc, _, err = jaxsim(capsys, "simulate", "--set", "duration=0.05", "--every", 10**20,
                        "-o", tmp_path / "r.h5")
    assert rc == 2 and "--every" in one_line(err)
    assert list(tmp_path.iterdir()) == [] and time.perf_counter() - t0 < 10
