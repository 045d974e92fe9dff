"""Faults, third round (issue 29): a killed worker, a damaged compilation cache, odd study
files, odd output paths, the terminal's width, and a wider battery of the same families.

The contract is that of tests/test_faults.py (docs/failures.md): one line on stderr and a
documented exit status, nothing written on bad input, nothing lost that was finished.
"""

from __future__ import annotations

import codecs
import os
import signal
import subprocess
import sys
import time

import pytest

from jaxsim import cli
from jaxsim.engine import study
from jaxsim.errors import JaxsimError
from test_faults import ENV, TINY, jaxsim, one_line, proc

STUDY = TINY  # 2 × 2 cells × 2 trials × 0.3 s


@pytest.fixture
def tiny(tmp_path):
    src = tmp_path / "tiny.toml"
    src.write_text(STUDY)
    return src


# =============================================================================================
# Study files: encodings, empty files, where a value came from
# =============================================================================================

def test_a_study_file_with_a_utf8_byte_order_mark_is_read(tmp_path, capsys):
    """Windows editors save UTF-8 with a BOM: the file is read as without it (the same
    study, the same fingerprint, so --resume of either works on the other's file)."""
    plain = tmp_path / "plain.toml"
    plain.write_text(STUDY)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(codecs.BOM_UTF8 + STUDY.encode())
    a, b = study.load(bom), study.load(plain)
    assert a.text == b.text and a.resolved == b.resolved and list(a.grid) == list(b.grid)
    out = tmp_path / "o.h5"
    rc, _, err = jaxsim(capsys, "sweep", bom, "-o", out, "--quiet", "--devices", "1")
    assert rc == 0, err
    rc, _, err = jaxsim(capsys, "sweep", plain, "-o", out, "--quiet", "--devices", "1",
                        "--resume")
    assert rc == 0, err  # the same study: its fingerprint matches


@pytest.mark.parametrize("bom", [codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE],
                         ids=["utf16-le", "utf16-be"])
def test_a_utf16_study_file_is_refused_naming_its_encoding(bom, tmp_path, capsys):
    path = tmp_path / "u16.toml"
    path.write_bytes(bom + STUDY.encode("utf-16-le" if bom == codecs.BOM_UTF16_LE
                                        else "utf-16-be"))
    rc, _, err = jaxsim(capsys, "sweep", path, "-o", tmp_path / "o.h5", "--quiet")
    line = one_line(err)
    assert rc == 2 and "UTF-16" in line and "save it as UTF-8" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["u16.toml"]


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", 'name = "x"\nseed = 3\n'],
                         ids=["0-byte", "blank", "comment", "no-tables"])
def test_a_study_that_sets_nothing_is_refused_in_one_line(text, tmp_path, capsys):
    """An empty or cut-short study file would run one default trial of 20 s silently."""
    path = tmp_path / "empty.toml"
    path.write_text(text)
    for command in ("sweep", "edge", "converge", "simulate"):
        rc, _, err = jaxsim(capsys, command, path, *([] if command == "simulate" else
                                                      ["--quiet"]), "-o", tmp_path / "o.h5")
        line = one_line(err)
        assert rc == 2 and "sets nothing" in line and str(path) in line, (command, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.toml"]


def test_an_empty_params_table_is_one_cell_of_the_defaults():
    s = study.from_dict({"params": {}})
    assert s.n_cells == 1 and s.n_trials == 1
    assert study.from_dict({}, overrides={"G": 0.01}).n_trials == 1  # --set gave something


@pytest.mark.parametrize("value, says", [
    ("G=nan", "G=nan is not allowed"), ("G=inf", "G=inf is not finite"),
    ("tau=-0.01", "tau=-0.01 is out of range"), ("seed=-1", "seed=-1 is out of range"),
    ("tau_max=0.01", "tau_hat0=0.04 is above tau_max=0.01"),
    ("L=5", "sets L1, which"),
])
def test_a_refused_set_value_is_blamed_on_set(value, says, tmp_path, capsys):
    src = tmp_path / "s.toml"
    src.write_text(STUDY.replace("[grid]\n", "[grid]\nL1 = [1.0, 2.0]\n").replace(
        "L = [5, 10]\n", ""))
    for command in ("sweep", "edge", "converge"):
        rc, _, err = jaxsim(capsys, command, src, "--set", value, "-o", tmp_path / "o.h5")
        line = one_line(err)
        assert rc == 2 and says in line, (command, line)
        if "above" in says:  # a relation between a file value and a --set value: both named
            assert f"{src}: [params] with --set" in line
        else:
            assert line.startswith(f"jaxsim {command}: error: --set: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_a_refused_file_value_is_blamed_on_the_file_and_a_python_value_on_overrides(tmp_path,
                                                                                     capsys):
    src = tmp_path / "s.toml"
    src.write_text(STUDY.replace("duration = 0.3", "duration = 0.3\nG = -1.0"))
    assert study.load(src, {"G": 0.5}, origin="--set").resolved["G"] == 0.5  # replaced
    rc, _, err = jaxsim(capsys, "sweep", src, "--set", "tau_max=0.2", "-o", tmp_path / "p.h5")
    assert rc == 2 and one_line(err).startswith(f"jaxsim sweep: error: {src}: [params]: G=-1")
    with pytest.raises(JaxsimError, match=r"^overrides: G=nan is not allowed"):
        study.from_dict({"params": {}}, overrides={"G": float("nan")})
    with pytest.raises(JaxsimError, match=r"^<study>: \[params\]: G=nan"):
        study.from_dict({"params": {"G": float("nan")}})
    rc, _, err = jaxsim(capsys, "simulate", "--set", "G=nan", "-o", tmp_path / "r.h5")
    assert rc == 2 and one_line(err).startswith("jaxsim simulate: error: --set: G=nan")


# =============================================================================================
# Odd output paths
# =============================================================================================

@pytest.mark.parametrize("command", ["sweep", "edge", "simulate", "converge"])
def test_dash_as_output_is_refused_not_written_as_a_file_named_dash(command, tiny, tmp_path,
                                                                    capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if command == "edge":
        tiny.write_text(EASY_EDGE)
    argv = {"simulate": ["simulate", "--set", "duration=0.05"]}.get(command, [command, tiny])
    rc, out, err = jaxsim(capsys, *argv, "-o", "-")
    line = one_line(err)
    assert rc == 2 and "cannot write to stdout" in line and out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]


@pytest.mark.parametrize("command, flag", [
    ("sweep", ()), ("sweep", ("--resume",)), ("sweep", ("--overwrite",)),
    ("simulate", ()), ("simulate", ("--overwrite",))])
def test_a_dangling_symlink_as_output_says_so_and_advises_nothing_contradictory(
        command, flag, tiny, tmp_path, capsys):
    link = tmp_path / "out.h5"
    link.symlink_to(tmp_path / "gone" / "target.h5")
    argv = ([command, tiny, "--quiet"] if command == "sweep"
            else [command, "--set", "duration=0.05"])
    rc, _, err = jaxsim(capsys, *argv, "-o", link, *flag)
    line = one_line(err)
    assert rc == 2 and "dangling symbolic link" in line and "gone/target.h5" in line
    assert "--resume" not in line and "--overwrite" not in line  # no advice that fails
    assert os.path.islink(link) and sorted(p.name for p in tmp_path.iterdir()) == [
        "out.h5", "tiny.toml"]


EASY_EDGE = """name = "easy"
seed = 3
trials_per_cell = 4
[params]
duration = 0.5
tau_known = 1
tau_max = 0.3
[grid]
tau = [0.1]
[edge]
along = "L"
lo = 2.0
hi = 40.0
log = true
rtol = 0.3
probes = 2
"""


@pytest.mark.slow
def test_info_of_a_file_being_written_names_its_writer_by_kind(tmp_path, capsys):
    """`info` of an edge file in progress says an edge trace writes it (not "a sweep")."""
    from jaxsim.engine import outputs

    src = tmp_path / "e.toml"
    src.write_text(EASY_EDGE)
    out = tmp_path / "e.h5"
    rc, _, err = jaxsim(capsys, "edge", src, "-o", out, "--quiet", "--devices", "1")
    assert rc == 0, err
    with outputs.WriterLock(out):  # as while `jaxsim edge` writes it
        rc, _, err = jaxsim(capsys, "info", out)
    line = one_line(err)
    assert rc == 0 and f"{out} is in progress: an edge trace (pid {os.getpid()})" in line


# =============================================================================================
# A worker process killed during a sweep
# =============================================================================================

def _children(pid: int) -> list[int]:
    """The worker processes of sweep ``pid`` (its children running jaxsim.engine.workers)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid and b"jaxsim.engine.workers" in cmd:
            found.append(int(entry))
    return found


@pytest.mark.bench  # about 30 s: two worker processes start on a loaded machine
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the workers through /proc")
def test_kill_9_of_a_worker_is_survived_and_the_file_is_the_uninterrupted_one(tmp_path):
    """kill -9 of one worker of a running `jaxsim sweep`: a note says so, a new worker runs
    its blocks again, the sweep ends with status 0 and the file of an uninterrupted run."""
    from sweep_helpers import assert_same, datasets
    src = tmp_path / "long.toml"  # 16 blocks of 16 trials
    src.write_text(STUDY.replace("trials_per_cell = 2", "trials_per_cell = 64"))
    ref, out = tmp_path / "ref.h5", tmp_path / "o.h5"
    assert cli.main(["sweep", str(src), "-o", str(ref), "--quiet", "--devices", "1"]) == 0
    p = proc("sweep", src, "-o", out, "--workers", "2", "--block", "16", "--quiet")
    try:
        deadline = time.time() + 120
        while time.time() < deadline and p.poll() is None and not (
                out.exists() and len(_children(p.pid)) == 2):
            time.sleep(0.05)
        victims = _children(p.pid)
        assert victims and p.poll() is None, "the sweep ended before a worker could be killed"
        os.kill(victims[0], signal.SIGKILL)
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, err
    notes = [ln for ln in err.splitlines() if ln.strip()]
    assert len(notes) == 1 and notes[0].startswith("note: worker process ") and (
        "died (killed by SIGKILL); a new worker took its place" in notes[0]), err
    assert_same(datasets(ref), datasets(out))


# =============================================================================================
# A file-size limit (ulimit -f) just below what a sweep needs
# =============================================================================================

def _limited(kib: int):
    def limit():
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (kib * 1024, kib * 1024))
    return limit


BIG = STUDY.replace("trials_per_cell = 2", "trials_per_cell = 100").replace(
    "duration = 0.3", "duration = 0.05").replace(
    "tau = [0.05, 0.1]", "tau = { start = 0.01, stop = 0.1, num = 40 }").replace(
    "L = [5, 10]", "L = { start = 1, stop = 10, num = 20 }")  # 800 cells: a 3.9 MiB file


def _sweep_under(kib, *argv):
    return subprocess.run([sys.executable, "-m", "jaxsim", "sweep", *map(str, argv),
                           "--quiet", "--workers", "0"], env=ENV, capture_output=True,
                          text=True, timeout=180, preexec_fn=_limited(kib))


def test_a_sweep_past_the_file_size_limit_is_status_1_naming_the_file_and_the_limit(
        tmp_path):
    from jaxsim.engine import plan as P
    from jaxsim.engine import sweep_file

    src = tmp_path / "big.toml"
    src.write_text(BIG)
    s = study.load(src)
    pl = P.plan(s)
    need = sweep_file.sweep_bytes(s.shape, s.trials_per_cell, pl.base["dtype"], P.study_attrs(pl))
    out = tmp_path / "o.h5"
    # just past the limit: refused up front, before any allocation
    kib = need // 1024 - 8
    r = _sweep_under(kib, src, "-o", out)
    assert r.returncode == 1, r.stderr
    line = one_line(r.stderr)
    assert str(out) in line and "file-size limit of" in line and f"ulimit -f {kib}" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]
    # an HDF5 write that fails all the same (the limit set below the estimate's own margin)
    # is the same one line, status 1, never "unexpected RuntimeError"
    r = subprocess.run([sys.executable, "-c", (
        "import sys; from jaxsim.engine import outputs, store; "
        "outputs.check_room = lambda *a, **k: None; from jaxsim.cli import run; "
        f"sys.argv = ['jaxsim', 'sweep', {str(src)!r}, '-o', {str(out)!r}, '--quiet', "
        "'--workers', '0']; run()")], env=ENV, capture_output=True, text=True, timeout=180,
        preexec_fn=_limited(kib := (need - sweep_file.METADATA_BYTES) // 1024 - 8))
    assert r.returncode == 1, r.stderr
    line = one_line(r.stderr)
    assert "File too large" in line and f"ulimit -f {kib}" in line
    assert "RuntimeError" not in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]


@pytest.mark.slow
def test_resuming_a_file_larger_than_the_limit_is_refused_and_the_file_kept(tmp_path):
    src = tmp_path / "big.toml"
    src.write_text(BIG)
    out = tmp_path / "o.h5"
    r = subprocess.run([sys.executable, "-c", (
        "import sys; from jaxsim.engine import sweep; from jaxsim.cli import main; "
        "real = sweep.write; n = []\n"
        "def write(*a):\n    real(*a); n.append(1)\n    if len(n) == 2: raise KeyboardInterrupt\n"
        f"sweep.write = write\nsys.exit(main(['sweep', {str(src)!r}, '-o', {str(out)!r}, "
        "'--quiet', '--devices', '1', '--block', '16']))")],
        env=ENV, capture_output=True, text=True, timeout=180)
    assert r.returncode == 130, r.stderr  # stopped after two blocks: a file to resume
    before = out.read_bytes()
    kib = len(before) // 1024 - 8
    r = _sweep_under(kib, src, "-o", out, "--resume")
    assert r.returncode == 1, r.stderr
    line = one_line(r.stderr)
    assert f"ulimit -f {kib}" in line and "--resume continues it" in line
    assert out.read_bytes() == before
    from jaxsim.engine import plan as P
    from jaxsim.engine import sweep

    sweep.check_resumable(out, P.plan(study.load(src)))  # still resumable, without the limit


# =============================================================================================
# A damaged compilation cache
# =============================================================================================

@pytest.mark.bench  # about 35 s: three sweeps in fresh processes, two of them compiling
def test_a_cache_entry_damaged_inside_a_valid_frame_is_replaced_silently(tiny, tmp_path):
    """Bits flipped inside a still-valid compressed frame: the entry no longer matches the
    checksum jaxsim keeps beside it, so it is compiled again and replaced, with nothing on
    stderr (XLA would print its deserialisation errors on every run), the same results; an
    entry without a checksum (written by another program) is replaced the same way."""
    import zlib

    from jax._src import compilation_cache as cc
    from sweep_helpers import assert_same, datasets

    cache = tmp_path / "cache"
    env = {**ENV, "JAXSIM_CACHE_DIR": str(cache)}

    def sweep_to(out):
        r = subprocess.run([sys.executable, "-m", "jaxsim", "sweep", str(tiny), "-o", str(out),
                            "--quiet", "--workers", "0"], env=env, capture_output=True,
                           text=True, timeout=180)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        return datasets(out)

    cold = sweep_to(tmp_path / "cold.h5")
    entries = sorted(cache.rglob("*-cache"))
    assert entries and all(e.with_name(e.name[:-len("-cache")] + "-jaxsim-sum").exists()
                           for e in entries)
    damaged = {}
    for e in entries:
        raw = bytearray(cc.decompress_executable(e.read_bytes()))
        for k in range(200, len(raw), 997):
            raw[k] ^= 0x5A
        e.write_bytes(cc.compress_executable(bytes(raw)))  # a valid frame of wrong bytes
        damaged[e] = e.read_bytes()
    entries[0].with_name(entries[0].name[:-len("-cache")] + "-jaxsim-sum").unlink()
    assert_same(cold, sweep_to(tmp_path / "again.h5"))
    for e, bad in damaged.items():
        value = e.read_bytes()
        assert value != bad  # replaced
        summed = e.with_name(e.name[:-len("-cache")] + "-jaxsim-sum").read_text().strip()
        assert summed == f"{zlib.crc32(value):08x}"
    assert_same(cold, sweep_to(tmp_path / "warm.h5"))


# =============================================================================================
# The wider battery: other signals
# =============================================================================================

def test_sighup_is_a_stop_like_sigterm_not_a_kill(tmp_path):
    """SIGHUP's default action would end the process at once, leaving the temporary and the
    lock file behind: it is heard as SIGTERM is, one line, status 129."""
    out = tmp_path / "run.h5"
    p = proc("simulate", "--set", "duration=30", "-o", out, stdout=subprocess.DEVNULL)
    deadline = time.time() + 120  # until the run holds its lock (it is then past start-up)
    while time.time() < deadline and p.poll() is None and not any(
            x.name.endswith(".lock") for x in tmp_path.iterdir()):
        time.sleep(0.05)
    p.send_signal(signal.SIGHUP)
    _, err = p.communicate(timeout=120)
    assert p.returncode in (0, 129), err
    if p.returncode == 129:
        assert one_line(err) == "jaxsim simulate: hung up"
        assert list(tmp_path.iterdir()) == []
