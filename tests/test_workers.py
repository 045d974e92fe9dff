"""Local worker processes (``jaxsim sweep --workers N``, the default for large studies):
the same file as the in-process engine, Ctrl-C and dead workers handled as the engine's."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from jaxsim import cli
from jaxsim.engine import plan, progress, study, sweep, workers
from sweep_helpers import assert_same, datasets, run  # noqa: E402

STUDY = """
name = "tiny"
seed = 7
trials_per_cell = 20
[params]
duration = 1.0
[grid]
tau = [0.05, 0.1, 0.2]
L = [5, 10]
"""


@pytest.fixture
def study_file(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    return p


@pytest.mark.slow
def test_workers_write_the_file_the_in_process_engine_writes(study_file, tmp_path):
    ref, out = tmp_path / "ref.h5", tmp_path / "w.h5"
    assert run(study_file, "-o", ref, "--workers", "0") == 0
    assert run(study_file, "-o", out, "--workers", "2", "--block", "16") == 0  # 8 blocks
    assert_same(datasets(ref), datasets(out))


@pytest.mark.slow
def test_the_parent_of_a_sweep_on_workers_never_imports_jax(study_file, tmp_path):
    """The parent plans, feeds its workers and writes the file, all NumPy and HDF5: importing
    JAX there (0.5–2 s, competing with the workers for the cores) would only delay the
    workers' first blocks. The file is the in-process engine's."""
    ref, out = tmp_path / "ref.h5", tmp_path / "w.h5"
    assert run(study_file, "-o", ref, "--workers", "0") == 0
    code = ("import json, sys\nfrom jaxsim.cli import main\n"
            f"status = main(['sweep', {str(study_file)!r}, '-o', {str(out)!r}, '--quiet', "
            "'--workers', '2', '--block', '16'])\n"
            "print(json.dumps([status, sorted(m for m in ('jax', 'jaxlib') if m in sys.modules)]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == '[0, []]'
    assert_same(datasets(ref), datasets(out))


def test_workers_with_devices_or_dask_is_refused_in_one_line(study_file, tmp_path, capsys):
    for extra in (("--devices", "1"), ("--dask", "local:1")):
        assert cli.main(["sweep", str(study_file), "-o", str(tmp_path / "x.h5"), "--workers",
                         "2", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--workers 2" in err[0]
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.slow
def test_a_dead_worker_is_replaced_and_its_blocks_run_again(study_file, tmp_path,
                                                             monkeypatch, capfd):
    """kill -9 of both workers after the first block: each is replaced on its core, the
    blocks they had in flight run again, and the file is the in-process engine's."""
    ref, out = tmp_path / "ref.h5", tmp_path / "dead.h5"
    assert run(study_file, "-o", ref, "--workers", "0") == 0
    pl = plan.plan(study.load(study_file), block=16)
    real_write = sweep.write
    with workers.ProcessExecutor(2) as ex:
        def write_then_kill(f, pl, trials, result):
            real_write(f, pl, trials, result)
            if ex.writes == 0:  # after the first block: kill both workers
                for w in ex.workers:
                    os.kill(w.proc.pid, signal.SIGKILL)
        monkeypatch.setattr(sweep, "write", write_then_kill)
        capfd.readouterr()
        assert sweep.execute(pl, out, False, 16, 1, False, progress.Interrupt(), ex)
    monkeypatch.undo()
    assert ex.restarts == 2
    notes = [ln for ln in capfd.readouterr().err.splitlines() if ln.startswith("note:")]
    assert len(notes) == 2 and all("died (killed by SIGKILL); a new worker took its place"
                                   in n for n in notes), notes
    assert_same(datasets(ref), datasets(out))


@pytest.mark.slow
def test_a_block_that_keeps_killing_its_worker_stops_the_sweep_resumably(
        study_file, tmp_path, monkeypatch):
    """Workers that die whatever they run (here: replacements that exit at once): the
    sweep stops with a WorkerFailure (status 3 on the command line) naming how the last one
    ended, and the file resumes to the in-process engine's result."""
    from jaxsim.errors import WorkerFailure

    ref, out = tmp_path / "ref.h5", tmp_path / "dead.h5"
    assert run(study_file, "-o", ref, "--workers", "0") == 0
    pl = plan.plan(study.load(study_file), block=16)
    real_write = sweep.write
    with workers.ProcessExecutor(2) as ex:
        def write_then_kill(f, pl, trials, result):
            real_write(f, pl, trials, result)
            if ex.writes == 0:
                monkeypatch.setattr(workers._Worker, "command", staticmethod(lambda core: [
                    sys.executable, "-c", "import sys; sys.stderr.write('boom\\n'); "
                    "sys.exit(7)"]))
                for w in ex.workers:
                    os.kill(w.proc.pid, signal.SIGKILL)
        monkeypatch.setattr(sweep, "write", write_then_kill)
        with pytest.raises(WorkerFailure, match=r"worker process \d died \(exit status 7: "
                           r"boom\); block \d+ was in flight in 2 worker deaths.*--resume"):
            sweep.execute(pl, out, False, 16, 1, False, progress.Interrupt(), ex)
    monkeypatch.undo()
    with h5py.File(out) as f:
        assert not f.attrs["complete"]
    assert run(study_file, "-o", out, "--resume", "--workers", "0") == 0
    assert_same(datasets(ref), datasets(out))


def test_workers_that_cannot_live_are_status_3_on_the_command_line(study_file, tmp_path,
                                                                    monkeypatch, capsys):
    monkeypatch.setattr(workers._Worker, "command", staticmethod(lambda core: [
        sys.executable, "-c", "import os; os.kill(os.getpid(), 9)"]))
    out = tmp_path / "o.h5"
    rc = cli.main(["sweep", str(study_file), "-o", str(out), "--workers", "2", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == cli.EXIT_WORKER == 3
    assert err[-1].startswith("jaxsim sweep: error: worker process ") and "SIGKILL" in err[-1]
    assert all(ln.startswith("note: worker process") for ln in err[:-1])
    with h5py.File(out) as f:  # laid out, nothing done: --resume starts it
        assert not f["done"][()].any()


@pytest.mark.slow
def test_interrupt_keeps_the_blocks_in_flight_and_resumes(study_file, tmp_path):
    ref, out = tmp_path / "ref.h5", tmp_path / "part.h5"
    assert run(study_file, "-o", ref, "--workers", "0") == 0
    pl = plan.plan(study.load(study_file), block=16)
    stop = progress.Interrupt()
    stop.requested = True  # as if Ctrl-C came before the first result: nothing new is sent
    with workers.ProcessExecutor(2) as ex:
        assert not sweep.execute(pl, out, False, 16, 1, False, stop, ex)
    assert ex.writes == 0
    assert run(study_file, "-o", out, "--resume", "--workers", "2", "--block", "16") == 0
    assert_same(datasets(ref), datasets(out))


@pytest.mark.slow
def test_sigint_at_the_terminal_stops_the_parent_and_its_workers(tmp_path):
    long = tmp_path / "long.toml"  # 150 blocks of 16: Ctrl-C lands mid-sweep
    long.write_text(STUDY.replace("trials_per_cell = 20", "trials_per_cell = 400")
                    .replace("duration = 1.0", "duration = 2.0"))
    out = tmp_path / "int.h5"
    proc = subprocess.Popen([sys.executable, "-m", "jaxsim", "sweep", str(long), "-o", str(out),
                             "--quiet", "--block", "16", "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 90
    while time.time() < deadline:  # until the first cell is done
        time.sleep(0.2)
        try:
            with h5py.File(out, "r", locking=False) as f:
                if f["done"][()].any():
                    break
        except (OSError, KeyError):
            pass
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == cli.EXIT_INTERRUPTED, err
    assert "--resume" in err and "Traceback" not in err
    with h5py.File(out) as f:
        done = f["done"][()]
        assert not f.attrs["complete"] and 0 < done.sum() < done.size
    assert np.isfinite(datasets(out)["t_conv"][done.astype(bool)]).any()


@pytest.mark.slow
def test_the_command_starts_its_workers_first_and_stops_unused_ones(study_file, tmp_path,
                                                                    monkeypatch):
    from jaxsim.cli import prestart

    started = []  # (executor, its processes) of each command

    def spy(args, real=prestart.start):
        ex = real(args)
        started.append((ex, [w.proc for w in ex.workers] if ex else []))
        return ex

    monkeypatch.setattr(prestart, "start", spy)
    out = tmp_path / "w.h5"
    assert run(study_file, "-o", out, "--workers", "2", "--block", "16") == 0
    ex, procs = started[-1]
    assert ex.writes == 8 and len(procs) == 2  # the early workers ran the sweep
    assert all(p.returncode == 0 for p in procs)  # and were closed and reaped
    # a refused output (exists, no --overwrite): the early workers are stopped at once
    assert run(study_file, "-o", out, "--workers", "2", "--block", "16") == 2
    ex, procs = started[-1]
    assert ex.writes == 0 and len(procs) == 2
    assert all(p.returncode is not None for p in procs)  # killed and reaped
    assert run(study_file, "-o", tmp_path / "in.h5", "--workers", "0") == 0
    assert started[-1] == (None, [])  # in this process: no workers started


def test_compilation_cache_location_and_switch(tmp_path, monkeypatch):
    from jaxsim.engine import devices

    monkeypatch.delenv("JAXSIM_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert devices.cache_dir().parent == tmp_path / "jaxsim"
    for off in ("off", ""):
        monkeypatch.setenv("JAXSIM_CACHE_DIR", off)
        assert devices.cache_dir() is None and devices.compilation_cache() is None
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("JAXSIM_CACHE_DIR", str(tmp_path / "file" / "cache"))
    assert devices.compilation_cache() is None  # cannot be created: no cache, no error


@pytest.mark.slow
def test_results_do_not_depend_on_the_compilation_cache(study_file, tmp_path):
    """Cold, warm and corrupted cache: the same file, bit for bit (each run a fresh
    process, so that each compiles or loads its programs)."""
    cache = tmp_path / "cache"
    env = {**os.environ, "JAXSIM_CACHE_DIR": str(cache)}

    def sweep_to(out):
        subprocess.run([sys.executable, "-m", "jaxsim", "sweep", str(study_file), "-o",
                        str(out), "--quiet", "--workers", "0"], env=env, check=True,
                       capture_output=True)
        return datasets(out)

    cold = sweep_to(tmp_path / "cold.h5")
    entries = sorted(cache.rglob("*-cache"))
    assert entries  # the block's programs were kept
    assert_same(cold, sweep_to(tmp_path / "warm.h5"))
    for e in entries:
        e.write_bytes(b"not an executable")
    assert_same(cold, sweep_to(tmp_path / "corrupt.h5"))  # compiled again, same numbers


@pytest.mark.slow
def test_ctrl_c_during_the_first_blocks_does_not_wait_for_the_queued_ones(study_file,
                                                                       tmp_path, monkeypatch):
    """Issue 30: Ctrl-C in the first block said "stopping after this block", then ran every
    block already queued on the workers (the whole of a small study) and ended "interrupted:
    … is complete". Only the blocks running when it came are finished and written."""
    ref, out = tmp_path / "ref.h5", tmp_path / "part.h5"
    assert run(study_file, "-o", ref, "--workers", "0") == 0
    pl = plan.plan(study.load(study_file), block=16)  # 8 blocks, 4 in flight at once
    stop = progress.Interrupt()
    real_write = sweep.write

    def write_then_stop(f, pl, trials, result):
        real_write(f, pl, trials, result)
        stop.request()  # Ctrl-C as the first block is written
    monkeypatch.setattr(sweep, "write", write_then_stop)
    with workers.ProcessExecutor(2) as ex:
        assert not sweep.execute(pl, out, False, 16, 1, False, stop, ex)
    monkeypatch.undo()
    # the first block and those running when the stop reached the workers: at most the 4 in
    # flight (a worker may start its queued block before the stop reaches it: 3 writes seen
    # on a loaded machine), never the study's 8
    assert 1 <= ex.writes <= 4
    with h5py.File(out) as f:
        assert not f.attrs["complete"]
    assert run(study_file, "-o", out, "--resume", "--workers", "2", "--block", "16") == 0
    assert_same(datasets(ref), datasets(out))


@pytest.mark.slow
def test_a_stop_heard_in_the_last_block_ends_0_with_the_summary(study_file, tmp_path,
                                                                 monkeypatch, capsys):
    """Issue 30: a sweep whose work finished although Ctrl-C came ended "interrupted: … is
    complete", status 130, without its summary. It is done: status 0, the summary."""
    out = tmp_path / "one.h5"
    real_write = sweep.write

    def write_and_signal(f, pl, trials, result):
        real_write(f, pl, trials, result)
        os.kill(os.getpid(), signal.SIGINT)  # heard by the sweep's Interrupt
    monkeypatch.setattr(sweep, "write", write_and_signal)
    rc = cli.main(["sweep", str(study_file), "-o", str(out), "--workers", "0",
                   "--block", "128"])  # one block: the stop comes as the work ends
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "stable" in cap.out and f"wrote {out}" in cap.out
    assert "is complete" in cap.err and "interrupted" not in cap.err
