"""``jaxsim bench``: what the trials differ in (--axis), the path (--trajectory), the rows a
machine can run, the worker engine's block runner, and the default block per platform."""

import numpy as np
import pytest

from jaxsim import JaxsimError, cli
from jaxsim.bench import throughput as T
from jaxsim.engine import blocks, devices, plan, workers
from jaxsim.model import params


@pytest.mark.parametrize("axis", ["tau", "G"])
def test_every_row_runs_the_same_trials(axis):
    """The engine's plan and the baselines' per-trial arrays give every trial the same
    value of the swept parameter (AXIS_CELLS cells of equal runs of consecutive trials)."""
    n = T.trial_count(40, axis)
    assert n == 48 and n % T.AXIS_CELLS == 0
    pl, cells = T._plan(T.scenario(0.1, "float32", "on"), n, axis, plan.block_size(n, 1))
    got = np.concatenate([np.broadcast_to(getattr(b.params, axis), (len(b.keys),))[:b.n]
                          for b in T._inputs(pl, cells, plan.block_size(n, 1))])
    want = np.repeat(T.axis_values(axis), n // T.AXIS_CELLS).astype(np.float32)
    np.testing.assert_array_equal(got, want)
    assert T.trial_count(40, "none") == 40


def test_bench_rejects_an_unknown_axis_or_path_in_one_line(capsys):
    for bad in (["--axis", "L"], ["--trajectory", "square"]):
        with pytest.raises(SystemExit) as e:
            cli.build_parser().parse_args(["bench", *bad])
        assert e.value.code == 2
    args = cli.build_parser().parse_args(["bench"])
    args.trajectory = "square"
    with pytest.raises(JaxsimError, match="--trajectory square"):
        T.check(args)
    # the parser's choices are the parameter table's
    action = next(a for a in cli.build_parser()._subparsers._group_actions[0]
                  .choices["bench"]._actions if a.dest == "trajectory")
    assert tuple(action.choices) == params.SPECS["trajectory"].choices


def test_rows_follow_the_machine(monkeypatch):
    rows = T.implementations(gpu=False)
    assert "jaxsim-gpu" not in rows
    assert "jaxsim-gpu" in T.implementations(gpu=True)
    if T.baselines.HAVE_NUMBA:  # both loop structures with both generators, the tuned kernel
        assert {r for r in rows if r.startswith("numba")} == {
            f"numba-{s}-{g}" for s, g in T.baselines.KERNELS}
        assert "numba-tuned-hash" in rows
    monkeypatch.setattr(devices, "usable_cores", lambda: 1)
    assert "jaxsim-workers" not in T.implementations(gpu=False)


def test_targets_name_the_strongest_numba_row():
    fake = {k: [{"rate": r, "wall": 1.0, "compile": c, "rss_mb": 1.0, "stable": 1.0}]
            for k, r, c in (("jaxsim-workers", 6e7, 2.5), ("jaxsim-core", 3e7, 1.0),
                            ("numba-trials-hash", 3.5e7, 0), ("numba-steps-hash", 4e7, 0))}
    out = T.targets(fake)
    assert "numba-steps-hash): 1.50× (target ≥ 1.5: met)" in out
    assert "2.00×" in out or devices.usable_cores() != 2
    assert "2.50 s (target ≤ 3: met)" in out


def test_the_default_block_follows_the_platform(monkeypatch):
    assert plan.block_size(10**6, 2) == plan.DEFAULT_BLOCKS["cpu"] == plan.DEFAULT_BLOCK
    assert plan.block_size(10**6, 1, platform="gpu") == plan.DEFAULT_BLOCKS["gpu"]
    assert plan.block_size(100, 1, platform="gpu") == 112  # no more than the study needs
    assert plan.block_size(10**6, 1, 300, platform="gpu") == 304  # --block wins
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert not devices.gpu_installed() and devices.platform() == "cpu"
    monkeypatch.setattr(workers, "gpu_backend", lambda: True)
    assert workers.default_workers() == 0  # the GPUs are the devices: no CPU workers


@pytest.mark.bench
def test_worker_blocks_are_the_in_process_blocks():
    """ProcessExecutor.run_all (the bench's worker row) returns, in order, bit for bit what
    the in-process engine computes for the same blocks."""
    n = 64
    pl, cells = T._plan(T.scenario(0.2, "float32", "on"), n, "tau", 16)
    inputs = T._inputs(pl, cells, 16)
    with workers.ProcessExecutor(2) as ex:
        ex.warm_up(inputs[0])
        got = ex.run_all(inputs)
    assert len(got) == len(inputs) == 4
    for b, out in zip(inputs, got):
        ref = blocks.run(b, 1)
        for field in ref._fields:
            np.testing.assert_array_equal(getattr(out, field), getattr(ref, field), field)


@pytest.mark.bench
def test_the_benchmark_scripts_still_drive_the_engine():
    """benchmarks/work_precision.py and diverging.py compile and run engine blocks
    themselves; both had broken silently when the block API changed. This runs their engine
    path at a toy size (it checks that they run and measure something, not their figures)."""
    import importlib.util
    import math
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "work_precision.py"
    spec = importlib.util.spec_from_file_location("work_precision", path)
    wp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wp)
    rates = wp.throughput([("euler", 1e-3), ("heun", 1e-3)], 64, 0.05, 1)
    assert set(rates) == {("euler", 1e-3), ("heun", 1e-3)}
    assert all(math.isfinite(r) and r > 0 for r in rates.values())
    traj = wp.trajectory("heun", 1e-3, 0.05)
    assert traj.dtype == np.float64 and traj.shape == (3, 5)
    spec = importlib.util.spec_from_file_location("diverging", path.parent / "diverging.py")
    dv = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dv)
    out = dv.main(per_cell=32, duration=2.0, repeats=1)
    assert out["none diverge"][1] == 0.0 and out["half diverge"][1] == 0.5  # L·τ = 4 diverges
    assert all(math.isfinite(rate) and rate > 0 for rate, _ in out.values())


def test_rows_picks_rows_by_name_in_table_order():
    rows = ["jaxsim-workers", "jaxsim-core", "numpy", "numba-tuned-hash"]
    assert T.select(rows, None) == rows
    assert T.select(rows, "numba-tuned-hash, jaxsim-workers") == ["jaxsim-workers",
                                                                   "numba-tuned-hash"]
    with pytest.raises(JaxsimError, match="--rows bogus: not a row"):
        T.select(rows, "bogus")
    with pytest.raises(JaxsimError, match="--rows jaxsim-gpu: this machine cannot run it"):
        T.select(rows, "jaxsim-gpu")
    assert cli.build_parser().parse_args(["bench", "--rows", "numpy"]).rows == "numpy"


def test_same_bytes_finds_a_one_ulp_change_and_ignores_the_creation_time(tmp_path):
    """benchmarks/same_bytes.py, the check behind 'an engine change keeps the numbers': two
    files written alike are identical although their 'created' differs; one float32 element
    moved by one ulp, or an object dataset's value changed, is named with its count."""
    import importlib.util
    from pathlib import Path

    import h5py

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "same_bytes.py"
    spec = importlib.util.spec_from_file_location("same_bytes", path)
    sb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sb)

    def write(name, created, value, label):
        with h5py.File(tmp_path / name, "w") as f:
            f.attrs["created"] = created
            f.attrs["seed"] = 3
            f["tau"] = np.array([0.05, 0.1])
            f["tau"].make_scale("tau")
            f["rms_error"] = np.array([1.0, value], np.float32)
            f["rms_error"].dims[0].attach_scale(f["tau"])
            f.create_dataset("w_source", data=np.array([label], dtype=h5py.string_dtype()))
        return str(tmp_path / name)

    a = write("a.h5", "today", 0.25, "oracle")
    assert sb.differences(a, write("b.h5", "tomorrow", 0.25, "oracle")) == []
    moved = np.nextafter(np.float32(0.25), np.float32(1))
    assert sb.differences(a, write("c.h5", "today", moved, "oracle")) == [
        "rms_error: data differ in 1 of 2 elements (largest relative 1.2e-07)"]
    assert sb.differences(a, write("d.h5", "today", 0.25, "increments")) == [
        "w_source: data differ"]
