import math

import pytest

from jaxsim import JaxsimError
from jaxsim.model import params


def test_defaults_are_the_paper_scenario():
    r = params.resolve({})
    # the paper's Section 4
    assert (r["k1"], r["k2"]) == (150.0, 25.0)
    assert r["L1"] == r["L2"] == r["L3"] == 10.0
    assert (r["tau"], r["tau_max"], r["tau_hat0"]) == (0.1, 0.15, 0.04)
    assert (r["e0_x"], r["e0_y"], r["e0_theta_deg"]) == (0.2, 0.0, 45.0)
    assert r["noise_std"] == pytest.approx(math.sqrt(0.001))
    assert r["noise_bound"] == 0.02
    assert r["hold_until"] == r["tau_max"]  # the documented default
    assert r["w_source"] == "oracle" and r["trajectory"] == "bezier"


def test_L_sets_all_three_and_hold_until_follows_tau_max():
    r = params.resolve({"L": 7, "tau_max": 0.2})
    assert r["L1"] == r["L2"] == r["L3"] == 7.0
    assert r["hold_until"] == 0.2
    with pytest.raises(JaxsimError, match="both 'L' and 'L1'"):
        params.resolve({"L": 7, "L1": 3})


@pytest.mark.parametrize("key, value, fragment", [
    ("dt", 0.0, "dt=0 is out of range; dt must be a number in (0, 0.1]"),
    ("tau", -0.1, "tau=-0.1 is out of range"),
    ("duration", 0.0, "duration=0 is out of range"),
    ("noise_std", -1.0, "noise_std=-1 is out of range"),
    ("trajectory", "square", "one of 'bezier', 'eight', 'circle'"),
    ("w_source", "camera", "one of 'oracle', 'differentiator'"),
    ("G", math.inf, "G=inf is not finite"),
    ("k1", math.nan, "k1=nan is not allowed"),
    ("L1", "ten", "L1='ten' is not a number"),
    ("seed", 1.5, "seed=1.5 is not an integer"),
])
def test_bad_values_name_key_value_and_what_is_allowed(key, value, fragment):
    with pytest.raises(JaxsimError) as e:
        params.resolve({key: value})
    assert fragment in str(e.value)


def test_tau_hat0_must_lie_in_0_tau_max():
    with pytest.raises(JaxsimError, match=r"tau_hat0=0.2 is above tau_max=0.15"):
        params.resolve({"tau_hat0": 0.2})


def test_unknown_key_suggests_the_closest_and_lists_all():
    with pytest.raises(JaxsimError) as e:
        params.resolve({"tua": 0.1})
    msg = str(e.value)
    assert "did you mean 'tau'?" in msg and "noise_std" in msg


def test_parse_value():
    assert params.parse_value("tau", "0.25") == 0.25
    assert params.parse_value("noise_bound", "inf") == math.inf
    assert params.parse_value("trajectory", "eight") == "eight"
    with pytest.raises(JaxsimError, match="is not a number"):
        params.parse_value("tau", "abc")


def test_noise_bound_inf_means_no_clipping_but_other_infs_are_refused():
    assert params.resolve({"noise_bound": math.inf})["noise_bound"] == math.inf
    with pytest.raises(JaxsimError):
        params.resolve({"tau": math.inf})


def test_delay_slots_hold_the_longest_delay_and_are_a_power_of_two():
    for delay, dt in [(0.1, 1e-3), (0.15, 1e-3), (0.3, 7e-4), (0.0, 1e-3)]:
        s = params.delay_slots(delay, dt)
        assert s & (s - 1) == 0
        assert s >= math.ceil(delay / dt) + 3  # interpolation + w' taps
