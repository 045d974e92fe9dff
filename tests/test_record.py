"""One program for recorded and swept runs (issue 12): the recorder runs the sweep's own
compiled block programs in chunks, so what it records is what a sweep computes, bit for bit."""

import numpy as np
import pytest

from jaxsim.engine import blocks, plan, record, study
from jaxsim.model import params
from jaxsim.model.metrics import OUTCOME_FIELDS

# noise on, τ off the 1 ms grid, a camera at 120 Hz: every branch that carries state
OVER = {"duration": 1.0, "tau": 0.1003, "frame_rate": 120.0}


@pytest.fixture(scope="module")
def every_one():
    return record.simulate(params.resolve(OVER), every=1)


@pytest.mark.slow
@pytest.mark.parametrize("every", [2, 3, 10, 7])
def test_every_n_records_the_same_states_as_every_step(every_one, every):
    """Not "equal to rounding": equal. Sample k of ``--every N`` is sample k of ``--every 1``
    in every series and in the outcome."""
    outcome1, series1 = every_one
    outcome, series = record.simulate(params.resolve(OVER), every=every)
    at = np.arange(0, len(series1["t"]), every)
    assert len(series["t"]) == len(at)
    for name, values in series.items():
        np.testing.assert_array_equal(values, series1[name][at], err_msg=name)
    assert outcome == outcome1


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_simulate_is_trial_zero_of_a_sweep_block_bit_for_bit(dtype):
    """A study with these parameters, 16 trials, one device, one block of 16 (the sweep's own
    inputs and programs): its trial 0 has simulate's outcome exactly, floats included."""
    over = {**OVER, "dtype": dtype}
    outcome, _ = record.simulate(params.resolve(over), every=5)
    doc = {"name": "one", "seed": 0, "trials_per_cell": 16, "params": over}
    pl = plan.plan(study.from_dict(doc), block=16)
    got = blocks.run(blocks.inputs(pl, (), np.arange(16), 16), 1)
    for field in OUTCOME_FIELDS:
        assert np.asarray(getattr(got, field))[0].item() == outcome[field], field
    # and the trial really ran: noise on, τ̂ moved from τ̂0 = 0.04 to τ
    assert abs(outcome["final_tau_hat"] - 0.1003) < 0.005


@pytest.mark.slow
def test_the_recorder_compiles_once_whatever_every_is():
    r = params.resolve({**OVER, "duration": 0.3})
    record.simulate(r, every=1)
    before = record.compiled_count()
    for every in (2, 5, 9):
        record.simulate(r, every=every)
    assert record.compiled_count() == before


def test_recorded_times_are_exact_multiples_of_the_recording_step():
    """Issue 30: ``t`` was k·float32(dt), 0.010000000474974513 for 0.01."""
    _, series = record.simulate(params.resolve({**OVER, "duration": 0.5}), every=10)
    assert series["t"][:4].tolist() == [0.0, 0.01, 0.02, 0.03]
    assert series["t"].tolist() == [round(0.01 * k, 2) for k in range(len(series["t"]))]
    assert record.multiples(0.1, np.arange(4)).tolist() == [0.0, 0.1, 0.2, 0.3]
