"""Beyond the paper's assumptions: camera frames, delay jitter, actuator limits."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxsim.model import params
from jaxsim.engine import record as simulate

ROOT = Path(__file__).resolve().parents[1]


def test_the_paper_run_is_reproduced_from_its_own_parameters_bit_for_bit():
    """results/paper/paper.h5 records every parameter it was run with; rerunning those gives
    the same series to the last bit. A file older than some parameter cannot say which value
    it ran with, except for the choices added since at the value that was the only one
    before (params.QUIET_DEFAULTS: the integrator, the controller, the noise model); any
    other parameter it lacks fails this test until `jaxsim reproduce` regenerates it."""
    with h5py.File(ROOT / "results" / "paper" / "paper.h5") as f:
        attrs = {**params.QUIET_DEFAULTS, **dict(f.attrs)}
        missing = sorted(set(params.SPECS) - set(attrs))
        assert not missing, f"paper.h5 predates {missing}; regenerate it with `jaxsim reproduce`"
        given = {k: (v.decode() if isinstance(v, bytes) else v.item() if hasattr(v, "item")
                     else v) for k, v in attrs.items() if k in params.SPECS}
        r = params.resolve(given)
        st = params.static_for(r)
        assert not (st.framed or st.jittered or st.saturated)
        _, series = simulate.simulate(r, every=int(attrs["every"]))
        for name, values in series.items():
            np.testing.assert_array_equal(values, f[name][()], err_msg=name)


def run(**over):
    return simulate.simulate(params.resolve({"duration": 2.0, "noise_std": 0.0, **over}),
                             every=1)


@pytest.mark.slow
def test_frames_hold_the_measurement_between_frames():
    _, s = run(frame_rate=50.0)
    changes = np.flatnonzero(np.diff(s["z_x"]) != 0) + 1
    # a new frame every 20 ms: the measurement changes only at t = 0.02 n; the frames before
    # t = τ = 0.1 s see the constant pre-start history (noise off), so changes start at 0.12 s
    frame_times = s["t"][changes]
    np.testing.assert_allclose(frame_times, np.round(frame_times / 0.02) * 0.02, atol=1.5e-3)
    assert frame_times[0] == pytest.approx(0.12, abs=1.5e-3) and len(changes) == 94


@pytest.mark.slow
def test_jitter_keeps_each_frame_delay_within_its_bounds():
    tau, jitter = 0.1, 0.03
    _, s = run(tau_jitter=jitter, frame_rate=100.0)
    _, plain = run(frame_rate=100.0)
    frames = np.flatnonzero(np.diff(s["z_x"]) != 0) + 1
    lo_steps, hi_steps = round((tau - jitter) / 1e-3), round((tau + jitter) / 1e-3)
    inside = 0
    for i in frames[frames > hi_steps + 1]:
        window = s["x"][i - hi_steps - 1:i - lo_steps + 2]  # x over [t − τ − j, t − τ + j]
        # linear interpolation stays within the samples around it (1e-6: float32 rounding)
        inside += window.min() - 1e-6 <= s["z_x"][i] <= window.max() + 1e-6
    assert inside == len(frames[frames > hi_steps + 1])
    assert not np.array_equal(s["z_x"], plain["z_x"])  # the jitter did move the samples
    _, again = run(tau_jitter=jitter, frame_rate=100.0)
    np.testing.assert_array_equal(s["z_x"], again["z_x"])  # drawn from the trial's key


@pytest.mark.slow
@pytest.mark.parametrize("v_max, w_max", [(0.8, 2.0), (5.0, 1.0)])
def test_the_plant_receives_the_saturated_inputs(v_max, w_max):
    outcome, s = run(v_max=v_max, w_max=w_max)
    assert np.max(np.abs(s["v"])) <= v_max * (1 + 1e-6)
    assert np.max(np.abs(s["w"])) <= w_max * (1 + 1e-6)
    assert outcome["peak_w"] <= w_max * (1 + 1e-6)
    # the plant integrates exactly what was applied: θ(t) − θ(0) = Σ w dt
    np.testing.assert_allclose(s["theta"][1:] - s["theta"][0], np.cumsum(s["w"])[:-1] * 1e-3,
                               atol=1e-4)
