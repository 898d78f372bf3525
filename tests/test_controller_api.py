"""The one controller interface: the Controller protocol, typed keyword-only options, dt, predict."""
import dataclasses
import inspect
import warnings

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system, simulate
from identification.sysid import arx
from models import LTIPlant
from toolbox import (ConstantController, ControlResult, Controller, DeePC, DeePCOptions, ExcessFeedback, FeedbackGating,
                     LinearMPC, NonlinearMPC, PredictiveOptions, PredictiveResult, closed_loop)

T_INI, N = 4, 8
SOLVE_PARAMS = ["u_ini", "y_ini", "y_ref", "u_ref", "d"]


@pytest.fixture(scope="module")
def data():
    sys = random_system(3, 2, 1, seed=12)
    u = np.random.default_rng(13).uniform(-1, 1, (200, 2))
    y, _ = simulate(sys, u)
    return sys, u, y


def _nmpc():
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    step = ca.Function("f", [x, u], [0.9 * x + u])
    return NonlinearMPC(step, ca.Function("h", [x], [x]), 1, 4, 1.0, 0.1, u_min=-1.0, u_max=1.0, dt=3.0)


def _controllers(data):
    sys, u, y = data
    return {"deepc": DeePC(u, y, T_INI, N, 1.0, 0.1), "mpc": LinearMPC(sys, N, 1.0, 0.1), "nmpc": _nmpc(),
            "gating": FeedbackGating(2, 0.0, 1.0, K_P=0.1, K_I=0.1), "constant": ConstantController([0.0, 0.0]),
            "rule": ExcessFeedback(2, 0.0, 1.0, [0.1, -0.1])}


def test_every_controller_satisfies_the_protocol(data):
    for name, ctrl in _controllers(data).items():
        assert isinstance(ctrl, Controller), name
        params = list(inspect.signature(ctrl.solve).parameters)
        assert params[:5] == SOLVE_PARAMS, (name, params)
        assert all(inspect.signature(ctrl.solve).parameters[p].kind is inspect.Parameter.KEYWORD_ONLY
                   for p in params[5:]), name  # anything beyond the protocol's five is keyword-only
    assert not isinstance(object(), Controller)


def test_results_need_no_dummies(data):
    sys, u, y = data
    ctrls = _controllers(data)
    for name in ("gating", "constant", "rule"):
        res = ctrls[name].solve(u[-2:], y[-2:], [0.0], **({"u_ref": [0.5, 0.5]} if name == "rule" else {}))
        assert type(res) is ControlResult and res.success and res.y is None and res.cost is None
    res = ctrls["deepc"].solve(u[-T_INI:], y[-T_INI:], [0.0])
    assert isinstance(res, PredictiveResult) and isinstance(res, ControlResult) and res.y.shape == (N, 1)
    failed = PredictiveResult(u=np.ones((2, 1)), success=False, status="x", solve_time=0.0, y=np.ones((2, 1)), cost=1.0)
    assert np.isnan(failed.u).all() and np.isnan(failed.y).all() and np.isnan(failed.cost)  # never usable


def _keyword_only(cls):
    params = inspect.signature(cls.__init__).parameters
    return {n: p for n, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}


@pytest.mark.parametrize("cls, options", [(DeePC, DeePCOptions), (LinearMPC, PredictiveOptions)])
def test_every_option_is_a_typed_keyword_only_parameter(cls, options):
    kw = _keyword_only(cls)
    params = inspect.signature(cls.__init__).parameters
    assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    for f in dataclasses.fields(options):
        assert f.name in kw, f.name
        assert kw[f.name].annotation is not inspect.Parameter.empty, f.name
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        assert kw[f.name].default == default or (np.isinf(default) and kw[f.name].default == default), f.name
    assert "dt" in kw and kw["dt"].default is None


def test_shared_options_in_the_same_order():
    shared = list(PredictiveOptions.names())
    deepc = [n for n in _keyword_only(DeePC) if n in shared]
    mpc = [n for n in _keyword_only(LinearMPC) if n in shared]
    assert deepc == mpc == shared
    assert list(_keyword_only(LinearMPC))[:3] == ["T_ini", "dt", "prediction"]
    assert list(_keyword_only(DeePC))[0] == "dt"


def test_options_are_stored(data):
    sys, u, y = data
    ctrl = DeePC(u, y, T_INI, N, 1.0, 0.1, lambda_g=0.5, g_norm="projection", hold=2, dt=4.0)
    assert isinstance(ctrl.options, DeePCOptions)
    assert (ctrl.options.lambda_g, ctrl.options.g_norm, ctrl.options.hold, ctrl.dt) == (0.5, "projection", 2, 4.0)


def test_unknown_keyword_names_the_valid_options(data):
    sys, u, y = data
    with pytest.raises(TypeError, match=r"DeePC: unknown option\(s\) lambda_q; valid options: dt, u_min, .*lambda_g"):
        DeePC(u, y, T_INI, N, 1.0, 0.1, lambda_q=1.0)
    with pytest.raises(TypeError, match=r"LinearMPC: unknown option\(s\) lambda_g; valid options: T_ini, dt"):
        LinearMPC(sys, N, 1.0, 0.1, lambda_g=1.0)
    with pytest.raises(TypeError, match="valid options: dt, output, input"):
        FeedbackGating(1, 0.0, 1.0, 0.1, 0.1, gain=3)


def test_dt_on_every_controller_and_from_the_model(data):
    sys, u, y = data
    assert DeePC(u, y, T_INI, N, 1.0, 0.1).dt is None
    assert LinearMPC(sys, N, 1.0, 0.1).dt is None  # a tuple has no sampling time
    ss = arx(u, y, 3, 3, dt=5.0).to_state_space()
    assert LinearMPC(ss, N, 1.0, 0.1).dt == 5.0  # control.StateSpace.dt
    assert LinearMPC(arx(u, y, 3, 3, dt=5.0), N, 1.0, 0.1).dt == 5.0  # ArxResult.dt
    assert LinearMPC(ss, N, 1.0, 0.1, dt=5.0).dt == 5.0
    with pytest.raises(ValueError, match="dt = 2 s differs from the model's sampling time 5 s"):
        LinearMPC(ss, N, 1.0, 0.1, dt=2.0)
    for bad in (0.0, -1.0, np.nan, True):
        with pytest.raises(ValueError, match="dt must be None or a positive number"):
            DeePC(u, y, T_INI, N, 1.0, 0.1, dt=bad)
    assert _nmpc().dt == 3.0
    assert FeedbackGating(1, 0.0, 1.0, 0.1, 0.1, dt=60.0).dt == 60.0
    assert ConstantController([0.0], dt=60.0).dt == 60.0


def test_closed_loop_checks_dt_and_the_protocol(data):
    sys, u, y = data
    plant = LTIPlant(sys, dt=2.0)
    with pytest.raises(ValueError, match="DeePC has dt = 3 s but the plant samples every 2 s"):
        closed_loop(plant, DeePC(u, y, T_INI, N, 1.0, 0.1, dt=3.0), 10, [0.0], progress=False)
    rec = closed_loop(plant, DeePC(u, y, T_INI, N, 1.0, 0.1, dt=2.0), 10, [0.0], progress=False)
    assert rec.failures == 0

    class NoDt:
        T_ini, horizon = 1, 1

        def solve(self, u_ini, y_ini, y_ref, u_ref=None, d=None):
            return ControlResult(u=np.zeros((1, 2)), success=True, status="ok", solve_time=0.0)

    with pytest.raises(TypeError, match="NoDt is not a toolbox.controller.Controller: it has no dt"):
        closed_loop(plant, NoDt(), 5, [0.0], progress=False)


def test_predict_equals_the_true_plant(data):
    """Noise-free data of a known LTI system: DeePC's prediction is the plant's response."""
    sys, u, y = data
    ctrl = DeePC(u, y, 4, 8, 1.0, 0.1, dt=2.0)
    rng = np.random.default_rng(3)
    past = rng.uniform(-1, 1, (30, 2))
    future = rng.uniform(-1, 1, (8, 2))
    y_all, _ = simulate(sys, np.vstack([past, future]))
    pred = ctrl.predict(past[-4:], y_all[len(past) - 4:len(past)], future)
    assert pred.shape == (8, 1)
    assert np.abs(pred - y_all[len(past):]).max() <= 1e-6 * max(1.0, np.abs(y_all).max())
    with pytest.raises(ValueError, match="u must have shape"):
        ctrl.predict(past[-4:], y_all[26:30], future[:-1])


@pytest.mark.parametrize("kw", [dict(lambda_g=0.3, g_norm="l2", lambda_y=50.0),
                                dict(lambda_g=0.3, g_norm="projection", lambda_y=50.0),
                                dict(lambda_g=0.05, g_norm="l1", lambda_y=50.0),
                                dict(lambda_g=0.3, g_norm="l2", lambda_y=50.0, slack_norm="l1")])
def test_regularised_prediction_is_the_controller_prediction(kw):
    """With u fixed to the controller's optimum, predict returns the controller's own predicted y."""
    sys = random_system(3, 2, 1, seed=12)
    u = np.random.default_rng(13).uniform(-1, 1, (200, 2))
    y, _ = simulate(sys, u, noise=0.02, seed=14)
    ctrl = DeePC(u, y, T_INI, N, 1e-9, 1e-9, **kw)  # (almost) only the regulariser decides
    res = ctrl.solve(u[-T_INI:], y[-T_INI:], [0.3])
    assert res.success
    assert_allclose(ctrl.predict(u[-T_INI:], y[-T_INI:], res.u), res.y, atol=2e-4)


@pytest.mark.parametrize("kw", [dict(lambda_g=0.3, g_norm="l2", lambda_y=50.0),
                                dict(lambda_g=0.3, g_norm="projection", lambda_y=50.0),
                                dict(lambda_g=0.0, lambda_y=50.0),
                                dict(lambda_g=0.3, g_norm="projection", lambda_y=0.0),
                                dict(lambda_g=0.0, lambda_y=0.0)])
def test_the_prediction_map_is_the_prediction_solved_per_window(kw):
    """predict's linear map, built once, gives what solving each window gives (the reference path)."""
    sys = random_system(3, 2, 1, seed=12)
    u = np.random.default_rng(13).uniform(-1, 1, (200, 2))
    y, _ = simulate(sys, u, noise=0.02, seed=14)
    ctrl = DeePC(u, y, T_INI, N, 1.0, 0.1, **kw)
    rng = np.random.default_rng(5)
    for k in (20, 77, 150):  # recorded windows, and one pushed off the data
        ui, yi = u[k - T_INI:k], y[k - T_INI:k] + (0.3 if k == 150 else 0.0)
        uf = rng.uniform(-1, 1, (N, 2))
        assert_allclose(ctrl.predict(ui, yi, uf), ctrl._predict_direct(ui, yi, uf), rtol=1e-7, atol=1e-9)


def test_feedback_gating_old_names_warn():
    with pytest.warns(DeprecationWarning) as caught:
        old = FeedbackGating(2, 0.1, 0.9, K_P=0.02, K_I=0.01, output=1, input=1)
    names = sorted(str(w.message).split(")")[0] for w in caught)
    assert names == ["FeedbackGating(input=...", "FeedbackGating(output=..."]
    assert all(w.filename == __file__ for w in caught)  # the warning points at the caller
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        new = FeedbackGating(2, 0.1, 0.9, K_P=0.02, K_I=0.01, output_index=1, input_index=1)
    assert (old.output_index, old.input_index) == (new.output_index, new.input_index) == (1, 1)
    with pytest.raises(TypeError, match="both input= and input_index="):
        FeedbackGating(2, 0.1, 0.9, K_P=0.02, K_I=0.01, input=1, input_index=1)
