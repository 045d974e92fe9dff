"""The committed results are what the current code computes: every shipped study has its file,
made from the same study and parameters (fingerprint), and two of its cells recomputed now
give the committed per-trial numbers bit for bit. When the model changes, this fails until
`benchmarks/make_results.sh` has regenerated results/."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxsim.engine import blocks, falsify, plan, store, study, trace
from jaxsim.model.metrics import OUTCOME_FIELDS

ROOT = Path(__file__).resolve().parents[1]
FALSIFY = sorted((ROOT / "studies").glob("falsify_*.toml"))  # [search]: jaxsim falsify
STUDIES = sorted(p for p in (ROOT / "studies").glob("*.toml") if p not in FALSIFY)
SWEEPS = [p for p in STUDIES if study.load(p).edge is None]
EDGES = [p for p in STUDIES if study.load(p).edge is not None]


def _committed(s):
    path = ROOT / "results" / f"{s.name}.h5"
    assert path.exists(), f"{path.name} is missing: run benchmarks/make_results.sh"
    return path


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_committed_result_is_of_this_study_and_complete(path):
    s = study.load(path)
    pl = plan.plan(s)
    with store.open_jaxsim(_committed(s), "sweep") as f:
        assert f.attrs["fingerprint"] == pl.fingerprint(), (
            f"results/{s.name}.h5 was made by another version of {path.name} or of the "
            f"parameter defaults: run benchmarks/make_results.sh")
        assert bool(f.attrs["complete"]) and f["done"][()].all()


@pytest.mark.parametrize("path", EDGES, ids=[p.stem for p in EDGES])
def test_committed_edge_is_of_this_study_and_complete(path):
    s = study.load(path)
    with store.open_jaxsim(_committed(s), "edge") as f:
        assert f.attrs["fingerprint"] == trace.edge_plan(s).fingerprint(), (
            f"results/{s.name}.h5 was made by another version of {path.name}: run "
            f"benchmarks/make_results.sh")
        assert bool(f.attrs["complete"])


@pytest.mark.slow
@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_committed_result_is_what_the_code_computes_now(path):
    """The first and the last cell, recomputed through the engine's own blocks (one block
    each, the same program a sweep runs; results do not depend on the block size)."""
    s = study.load(path)
    pl = plan.plan(s)
    tpc = s.trials_per_cell
    cells = sorted({0, s.n_cells - 1})
    with h5py.File(_committed(s), "r") as f:
        for cell in cells:
            combo = tuple(pl.axes[a][np.unravel_index(cell, pl.shape)[list(pl.axes).index(a)]]
                          for a in pl.static_axes)
            trials = np.arange(cell * tpc, (cell + 1) * tpc)
            got = blocks.run(blocks.inputs(pl, combo, trials, plan.block_size(tpc, 1)), 1)
            index = np.unravel_index(cell, pl.shape) if pl.axes else ()
            for k in OUTCOME_FIELDS:
                np.testing.assert_array_equal(
                    np.asarray(getattr(got, k)), f[k][index], err_msg=f"{s.name} cell {cell} {k}")


@pytest.mark.slow
@pytest.mark.parametrize("path", FALSIFY, ids=[p.stem for p in FALSIFY])
def test_committed_falsify_file_is_of_this_study_and_its_best_case_replays(path):
    """The committed search was made from this study, is complete, and its overall best case
    recomputed now through the search's own program gives the stored objective exactly."""
    pb = falsify.load(path)
    with store.open_jaxsim(_committed(pb.study), "falsify") as f:
        assert f.attrs["fingerprint"] == pb.fingerprint(), (
            f"results/{pb.study.name}.h5 was made by another version of {path.name}: run "
            f"benchmarks/make_results.sh")
        assert bool(f.attrs["complete"])
        _, _, x, stored = falsify.case(f, None)
    assert falsify.outcome_of(pb, x)[pb.search.maximize] == stored
