"""The feedback-gating baseline: the PI law, its clipping, the loop protocol, and bad input."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from models.lti import LTIPlant
from toolbox import FeedbackGating, closed_loop


def test_pi_law_in_velocity_form():
    ctrl = FeedbackGating(2, [0.1, 0.1], [0.9, 0.9], K_P=0.02, K_I=0.01, output_index=0, input_index=0, horizon=3)
    u_ini = np.array([[0.5, 0.4, 100.0], [0.6, 0.4, 120.0]])  # two chosen inputs and a demand column
    y_ini = np.array([[20.0, 50.0], [25.0, 60.0]])
    res = ctrl.solve(u_ini, y_ini, y_ref=[30.0, 70.0], d=np.full((3, 1), 130.0))
    expected = 0.6 - 0.02 * (25.0 - 20.0) + 0.01 * (30.0 - 25.0)  # 0.55
    assert res.success and res.u.shape == (3, 3)
    assert_allclose(res.u[:, 0], expected)
    assert_allclose(res.u[:, 1], 0.4)  # the other chosen input keeps its last value ...
    assert_allclose(res.u[:, 2], 130.0)  # ... and the forecast is appended
    res = ctrl.solve(u_ini, y_ini, y_ref=[30.0, 70.0], u_ref=[0.5, 0.5])
    assert_allclose(res.u[0], [expected, 0.5])  # ... or takes its reference when one is given
    # far above the reference: clipped at the lower bound (the velocity form's anti-windup)
    res = ctrl.solve(u_ini, np.array([[20.0, 0.0], [200.0, 0.0]]), y_ref=[30.0, 0.0])
    assert_allclose(res.u[0, 0], 0.1)


def test_gating_regulates_an_integrating_plant():
    # y(k+1) = y(k) + 2 u(k) - 1: the input that holds the output is 0.5
    plant = LTIPlant((np.array([[1.0]]), np.array([[2.0, -1.0]]), np.array([[1.0]]), np.zeros((1, 2))),
                     n_exogenous=1, exogenous_signal=lambda k: np.ones(1), u_nominal=0.2, u_min=0.0, u_max=1.0)
    ctrl = FeedbackGating(1, 0.0, 1.0, K_P=0.2, K_I=0.1, horizon=1)
    rec = closed_loop(plant, ctrl, 200, y_ref=np.array([5.0]), progress=False)
    assert abs(rec.y[-1, 0] - 5.0) < 1e-2
    assert_allclose(rec.u[-1, 0], 0.5, atol=1e-2)


@pytest.mark.parametrize("kw, msg", [
    (dict(K_I=0.0), "K_I"), (dict(K_P=-1.0), "K_P"), (dict(K_I=np.nan), "K_I"),
    (dict(input_index=2), "input_index"),
    (dict(n_inputs=0), "n_inputs"), (dict(u_min=[0.9, 0.9], u_max=[0.1, 0.1]), "u_min above u_max"),
    (dict(horizon=0), "horizon"), (dict(u_min=[0.1, 0.1, 0.1]), "u_min must be a scalar or have 2"),
    (dict(u_max=np.nan), "u_max contains NaN")])
def test_bad_construction(kw, msg):
    base = dict(n_inputs=2, u_min=0.1, u_max=0.9, K_P=0.0, K_I=0.01)
    with pytest.raises(ValueError, match=msg):
        FeedbackGating(**{**base, **kw})


def test_bad_solve_arguments():
    ctrl = FeedbackGating(1, 0.1, 0.9, K_P=0.0, K_I=0.01)
    with pytest.raises(ValueError, match="y_ini"):
        ctrl.solve(np.zeros((2, 1)), np.zeros((1, 1)), [1.0])  # one output sample: no increment
    with pytest.raises(ValueError, match="y_ini contains NaN"):
        ctrl.solve(np.zeros((2, 1)), np.array([[1.0], [np.nan]]), [1.0])
    with pytest.raises(ValueError, match="y_ref"):
        ctrl.solve(np.zeros((2, 1)), np.zeros((2, 1)), [np.nan])
    with pytest.raises(ValueError, match="u_ini"):
        ctrl.solve(np.zeros((2, 0)), np.zeros((2, 1)), [1.0])
