"""Scale-out on Dask (``jaxsim sweep --dask``): the same file as the local engine, each block
written once, a lost worker costs nothing, resume across engines, clear errors."""

import os
import signal
import subprocess
import sys
import threading
import time

import h5py
import numpy as np
import pytest

from jaxsim.engine import cluster, ordered, plan, progress, study, sweep
from sweep_helpers import assert_same, datasets, run  # noqa: E402

distributed = pytest.importorskip("distributed")

STUDY = """
name = "tiny"
seed = 7
trials_per_cell = 5
[params]
duration = 1.0
[grid]
tau = [0.05, 0.1, 0.2]
L = [5, 10]
"""

# 8 cells × 40 trials = 20 blocks of 16, about 0.2 s each on a worker: a kill lands mid-sweep
LONG = """
name = "long"
seed = 3
trials_per_cell = 40
[params]
duration = 2.0
[grid]
tau = [0.05, 0.1, 0.12, 0.2]
L = [5, 10]
"""


@pytest.fixture(scope="module")
def dask_cluster():
    """Two single-threaded worker processes, spawned, as ``--dask local:2`` starts them."""
    import dask

    dask.config.set({"distributed.worker.multiprocessing-method": "spawn"})
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, preload=["jaxsim.engine.cluster"]) as lc:
        with distributed.Client(lc) as client:
            yield lc, client


def test_blocks_and_their_dependencies():
    """A block that completes a cell begun in earlier blocks waits for them; no other."""

    class Pl:  # numbered_blocks reads only the trials per cell
        class study:
            trials_per_cell = 40

    todo = [((), np.array([0, 1, 2])), (("x",), np.array([5, 7]))]
    got = list(ordered.numbered_blocks(Pl, todo, 16))
    assert [i for i, *_ in got] == list(range(13))
    # cell 0: blocks 0–2, so block 2 needs 0; cell 1: blocks 2–4, so 4 needs 2; and so on
    assert [need for *_, need in got] == [0, 1, 0, 3, 2, 5, 6, 5, 8, 9, 8, 11, 10]
    i, combo, trials, need = got[8]  # a new static combination starts afresh
    assert combo == ("x",) and (trials[0], trials[-1]) == (200, 215) and need == 8
    assert np.array_equal(np.concatenate([t for _, _, t, _ in got[8:]]),
                          np.r_[200:240, 280:320])


@pytest.mark.bench
def test_same_file_as_the_local_engine(tmp_path):
    """--dask local:2 end to end, through the command line."""
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    ref, out = tmp_path / "ref.h5", tmp_path / "dask.h5"
    assert run(p, "-o", ref) == 0
    assert run(p, "-o", out, "--dask", "local:2", "--block", "16") == 0
    assert_same(datasets(ref), datasets(out))
    with h5py.File(out) as f:
        assert f.attrs["complete"] and f.attrs["fingerprint"]


@pytest.mark.bench
def test_interrupted_on_the_cluster_resumes_locally(tmp_path, dask_cluster):
    _, client = dask_cluster
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    ref, out = tmp_path / "ref.h5", tmp_path / "part.h5"
    assert run(p, "-o", ref, "--block", "16") == 0
    pl = plan.plan(study.load(p), block=16)
    stop = progress.Interrupt()
    stop.requested = True  # as if Ctrl-C came during the first block
    ex = cluster.DaskExecutor(client, window=1)  # one block at a time: stops after block 0
    assert not sweep.execute(pl, out, False, 16, 1, False, stop, ex)
    assert ex.writes == 1
    part = datasets(out)
    assert 0 < part["done"].sum() < part["done"].size
    assert run(p, "-o", out, "--resume") == 0  # a cluster of any size: here, none
    assert_same(datasets(ref), datasets(out))


@pytest.mark.bench
def test_killing_a_worker_mid_sweep_loses_and_duplicates_nothing(tmp_path, dask_cluster,
                                                               monkeypatch):
    lc, client = dask_cluster
    p = tmp_path / "long.toml"
    p.write_text(LONG)
    ref, out = tmp_path / "ref.h5", tmp_path / "dask.h5"
    assert run(p, "-o", ref, "--block", "64") == 0
    pl = plan.plan(study.load(p), block=16)
    n_blocks = sum(1 for _ in ordered.numbered_blocks(pl, plan.work(pl, np.zeros(
        pl.shape, bool)), 16))
    pids = client.run(os.getpid)  # worker address → pid
    writes = []
    real_write = sweep.write
    monkeypatch.setattr(sweep, "write", lambda f, pl, trials, result: (
        real_write(f, pl, trials, result), writes.append(trials.copy())))
    killed = {}

    def killer():
        deadline = time.time() + 120
        busy = {}
        while not (len(writes) >= 3 and busy) and time.time() < deadline:
            time.sleep(0.01)
            busy = {w: ks for w, ks in client.processing().items() if ks}  # running blocks
        victim = next(iter(busy), next(iter(pids)))
        killed.update(at=len(writes), busy=bool(busy), pid=pids[victim])
        os.kill(pids[victim], signal.SIGKILL)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    ex = cluster.DaskExecutor(client)
    assert sweep.execute(pl, out, False, 16, 1, False, None, ex)
    t.join(5)
    assert 3 <= killed["at"] < n_blocks and killed["busy"]  # the kill landed mid-sweep
    assert len(writes) == ex.writes == n_blocks  # every block written exactly once
    written = np.sort(np.concatenate(writes))
    np.testing.assert_array_equal(written, np.arange(pl.study.n_trials))
    assert_same(datasets(ref), datasets(out))
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker
    assert killed["pid"] not in client.run(os.getpid).values()


@pytest.mark.bench
def test_bad_address_is_one_line_and_exit_2(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s",
           "JAX_PLATFORMS": "cpu"}
    for address in ("tcp://127.0.0.1:9", "local:0"):
        t0 = time.time()
        r = subprocess.run([sys.executable, "-m", "jaxsim", "sweep", str(p), "-o",
                            str(tmp_path / "x.h5"), "--dask", address], env=env,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert f"--dask {address}" in r.stderr
        assert time.time() - t0 < 30
    assert not (tmp_path / "x.h5").exists()


def test_missing_distributed_is_one_line(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    code = ("import sys; sys.modules['distributed'] = None  # as if not installed\n"
            "from jaxsim import cli; sys.exit(cli.main(sys.argv[1:]))")
    r = subprocess.run([sys.executable, "-c", code, "sweep", str(p), "-o", str(tmp_path / "x.h5"),
                        "--dask", "local:2"], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 2, r.stderr
    assert "pip install 'jaxsim[cluster]'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_too_many_devices_per_block_is_one_line(tmp_path, dask_cluster, capsys):
    lc, _ = dask_cluster
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    assert run(p, "-o", tmp_path / "x.h5", "--dask", lc.scheduler_address,
               "--devices", "64") == 2
    err = capsys.readouterr().err
    assert "--devices 64: Dask worker tcp://" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.h5").exists()  # checked before the file is made


def test_a_block_that_keeps_killing_workers_is_one_line():
    from types import SimpleNamespace

    from distributed.scheduler import KilledWorker

    from jaxsim.errors import JaxsimError

    exc = KilledWorker("jaxsim-block-x-5", SimpleNamespace(address="tcp://w:1"), 3)
    with pytest.raises(JaxsimError, match=r"block 5: 4 Dask workers died .* --resume"):
        cluster._check(SimpleNamespace(status="error"), (KilledWorker, exc, None), 5)
    with pytest.raises(JaxsimError, match="cancelled by the Dask cluster"):
        cluster._check(SimpleNamespace(status="cancelled"), None, 5)
