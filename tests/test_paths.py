import jax.numpy as jnp
import numpy as np
import pytest

from jaxsim.model import params, paths

T = np.arange(0.0, 40.0, 1e-3)


def flat(kind, **over):
    p = params.Params(*(params.resolve(over)[k] for k in params.TRACED_KEYS))
    return paths.Flat(*(np.asarray(a, float) for a in paths.reference(kind, p, jnp.asarray(T))))


def test_eight_and_circle_are_exactly_the_spec_formulas():
    f = flat("eight", eight_A=3.0, eight_omega=0.4)
    np.testing.assert_allclose(f.x, 3.0 * np.sin(0.4 * T), atol=1e-12)
    np.testing.assert_allclose(f.y, 1.5 * np.sin(0.8 * T), atol=1e-12)
    c = flat("circle", circle_R=2.0, circle_omega=0.5)
    np.testing.assert_allclose(c.x, 2.0 * np.sin(0.5 * T), atol=1e-12)
    np.testing.assert_allclose(c.y, 2.0 * (1 - np.cos(0.5 * T)), atol=1e-12)


@pytest.mark.parametrize("kind", paths.TRAJECTORIES)
def test_derivatives_match_finite_differences(kind):
    f = flat(kind)
    h = T[1] - T[0]
    # central differences are O(h²): |x'''| h²/6 ≲ 1e-6 for these paths; 1e-5 leaves room.
    # A cubic spline's x''' jumps at the segment joins, where the difference of x' is only
    # O(h): those two samples per join are left out.
    t_seg = paths.BEZIER_SEGMENT_TIME
    near_join = np.abs(T / t_seg - np.rint(T / t_seg)) * t_seg < 1.5 * h
    keep = ~near_join if kind == "bezier" else np.ones_like(T, bool)
    keep[[0, -1]] = False
    for v, dv in ((f.x, f.dx), (f.dx, f.ddx), (f.y, f.dy), (f.dy, f.ddy)):
        np.testing.assert_allclose(np.gradient(v, h)[keep], dv[keep], atol=1e-5)


@pytest.mark.parametrize("kind", paths.TRAJECTORIES)
def test_paths_start_at_the_origin(kind):
    f = flat(kind)
    assert abs(f.x[0]) < 1e-12 and abs(f.y[0]) < 1e-12


def test_bezier_is_c2_periodic_and_identifiable():
    f = flat("bezier")
    # C²: second derivatives continuous across the segment joins (every 2 s); a jump would show
    # as a step of ~0.1 m/s² between neighbouring samples, the smooth change is < 1e-3
    for d in (f.ddx, f.ddy):
        assert np.max(np.abs(np.diff(d))) < 1e-3
    period = int(round(paths.BEZIER_PERIOD / 1e-3))
    np.testing.assert_allclose(f.x[period:2 * period], f.x[:period], atol=1e-9)
    v = np.hypot(f.dx, f.dy)
    assert 0.3 <= v.min() and v.max() <= 1.0  # issue: about 0.3–1 m/s
    w = np.asarray(paths.yaw_rate(f))
    dw = np.gradient(w, 1e-3)
    assert np.mean(np.abs(dw) > 0.01) > 0.99  # condition (9): w' ≠ 0 most of the time


def test_circle_has_constant_yaw_rate():
    w = np.asarray(paths.yaw_rate(flat("circle")))
    np.testing.assert_allclose(w, 0.3, atol=1e-12)  # w' = 0: delay unidentifiable (Remark 4)
