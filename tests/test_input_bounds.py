"""Input bounds per run: set_input_bounds on every controller, ParametricQP.set_bounds, closed_loop(u_bounds=)
and the pipeline's floor at the plan (settings.plan_floor)."""
import types

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system, simulate
from models import LTIPlant
from toolbox import (ConstantController, DeePC, FeedbackGating, LinearMPC, NonlinearMPC, OnlineDeePC, RegimeDeePC,
                     closed_loop)
from toolbox.studies.data import data_key
from toolbox.studies.pipeline import _input_indices, input_bounds
from toolbox.studies.settings import LatticeSettings, parse_overrides

T_INI, N = 4, 8
FLOOR = np.array([0.2, -1.0])


@pytest.fixture(scope="module")
def data():
    sys = random_system(3, 2, 1, seed=12)
    u = np.random.default_rng(13).uniform(-1, 1, (200, 2))
    y, _ = simulate(sys, u)
    return sys, u, y


def _pair(kind, data, solver, **bounds):
    sys, u, y = data
    kw = dict(u_min=-1.0, u_max=1.0, solver=solver)
    kw.update(bounds)
    if kind == "deepc":
        return DeePC(u, y, T_INI, N, 1.0, 0.1, **kw)
    return LinearMPC(sys, N, 1.0, 0.1, T_ini=T_INI, **kw)


@pytest.mark.parametrize("kind", ["deepc", "mpc"])
def test_new_bounds_solve_as_a_controller_built_with_them(kind, data, solver):
    sys, u, y = data
    ctrl = _pair(kind, data, solver)
    free = ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0])
    assert free.success and free.u[:, 0].min() < FLOOR[0] - 0.1  # the floor below binds
    old = ctrl.set_input_bounds(FLOOR, 1.0)
    assert_allclose(old[0], [-1.0, -1.0])
    assert_allclose(old[1], [1.0, 1.0])
    moved = ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0])
    fresh = _pair(kind, data, solver, u_min=FLOOR).solve(u[-T_INI:], y[-T_INI:], [-3.0])
    assert moved.success and fresh.success
    assert moved.u[:, 0].min() >= FLOOR[0] - 1e-6
    assert_allclose(moved.u, fresh.u, atol=1e-5)
    ctrl.set_input_bounds(*old)  # given back: the first answer again
    assert_allclose(ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0]).u, free.u, atol=1e-5)


def test_new_bounds_on_the_two_stage_qp_of_lazy_output_bounds(data):
    sys, u, y = data
    y = y + 0.05 * np.random.default_rng(5).standard_normal(y.shape)  # full-rank data: y free but for its bounds
    # hard output bounds, imposed lazily: a first stage solves without them
    kw = dict(y_min=-2.0, y_max=2.0, y_soft=None, lambda_g=0.5, lambda_y=100.0)
    ctrl = DeePC(u, y, T_INI, N, 1.0, 0.1, u_min=-1.0, u_max=1.0, **kw)
    assert len(ctrl.qp._stages) == 2
    ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0])
    ctrl.set_input_bounds(FLOOR, 1.0)
    got = ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0])
    want = DeePC(u, y, T_INI, N, 1.0, 0.1, u_min=FLOOR, u_max=1.0, **kw).solve(u[-T_INI:], y[-T_INI:], [-3.0])
    assert got.success and want.success
    assert np.isclose(got.u[:, 0], FLOOR[0], atol=1e-6).any()  # the new floor binds
    assert_allclose(got.u, want.u, atol=1e-5)
    assert np.isinf(ctrl.qp._stages[0].lbx[np.isin(ctrl.qp._stages[0].keep, ctrl.qp._lazy)]).all()


def test_a_bound_turning_finite_builds_the_qp_again(data):
    sys, u, y = data
    ctrl = DeePC(u, y, T_INI, N, 1.0, 0.1, u_min=-np.inf, u_max=np.inf)
    ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0])
    ctrl.set_input_bounds(FLOOR, np.inf)
    got = ctrl.solve(u[-T_INI:], y[-T_INI:], [-3.0])
    want = DeePC(u, y, T_INI, N, 1.0, 0.1, u_min=FLOOR, u_max=np.inf).solve(u[-T_INI:], y[-T_INI:], [-3.0])
    assert_allclose(got.u, want.u, atol=1e-5)


def test_bad_bounds_name_the_problem(data):
    ctrl = _pair("deepc", data, None)
    with pytest.raises(ValueError, match="u_min must be a scalar or have 2 entries"):
        ctrl.set_input_bounds([0.0, 0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="NaN"):
        ctrl.set_input_bounds([np.nan, 0.0], 1.0)
    with pytest.raises(ValueError, match="u_min"):
        ctrl.set_input_bounds(0.5, 0.2)
    qp = ctrl.qp
    with pytest.raises(ValueError, match="between finite and infinite"):
        qp.set_bounds(np.full(qp.nx, -np.inf), None)
    with pytest.raises(ValueError, match="NaN"):
        qp.set_bounds(np.where(np.isfinite(qp.lbx), np.nan, -np.inf), None)
    with pytest.raises(ValueError, match="lower above upper"):
        qp.set_bounds(np.where(np.isfinite(qp.lbx), 5.0, -np.inf), None)


def test_gating_nmpc_online_and_regime_controllers_take_new_bounds(data):
    sys, u, y = data
    gating = FeedbackGating(2, 0.0, 1.0, K_P=0.0, K_I=10.0)
    gating.set_input_bounds([0.3, 0.0], 1.0)
    res = gating.solve(np.zeros((2, 2)), np.array([[5.0], [5.0]]), [0.0])  # far above: closes the gates
    assert_allclose(res.u[0], [0.3, 0.0])

    x, v = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    nmpc = NonlinearMPC(ca.Function("f", [x, v], [0.9 * x + v]), ca.Function("h", [x], [x]), 1, 4, 1.0, 0.01,
                        u_min=-1.0, u_max=1.0, dt=1.0)
    low = nmpc.solve(np.zeros((1, 1)), np.array([[2.0]]), [-5.0], x0=[2.0])
    assert low.u[:, 0].min() < -0.5
    old = nmpc.set_input_bounds(0.1, 1.0)
    high = nmpc.solve(np.zeros((1, 1)), np.array([[2.0]]), [-5.0], x0=[2.0])
    assert_allclose(high.u[:, 0], 0.1, atol=1e-6)
    assert_allclose(old[0], [-1.0])

    online = OnlineDeePC([u], [y], T_INI, N, Q=1.0, R=0.1, u_min=-1.0, u_max=1.0, every=1)
    online.set_input_bounds(FLOOR, 1.0)
    assert online.solve(u[-T_INI:], y[-T_INI:], [-3.0]).u[:, 0].min() >= FLOOR[0] - 1e-6
    online._rebuild()  # a rebuild keeps the new bounds
    assert_allclose(online.controller.u_min, FLOOR)

    regimes = RegimeDeePC([u], [y], T_INI, N, output_index=0, edges=[np.median(y)], Q=1.0, R=0.1,
                          u_min=-1.0, u_max=1.0)
    regimes.set_input_bounds(FLOOR, 1.0)
    assert all(np.array_equal(r.u_min, FLOOR) for r in regimes.regimes)


def test_closed_loop_holds_the_run_bounds_and_gives_the_controller_its_own_back(data):
    sys, u, y = data
    plant = LTIPlant(sys, u_min=-1.0, u_max=1.0, seed=3)
    ctrl = DeePC(u, y, T_INI, N, 1.0, 0.1, u_min=-1.0, u_max=1.0)
    seen = []
    res = closed_loop(plant, ctrl, 30, [-3.0], apply=1, progress=False,
                      u_bounds=lambda p: (seen.append(p) or FLOOR, np.ones(2)))
    assert seen == [plant]  # called once, with the plant after its reset
    assert_allclose(res.u[~res.controlled], np.tile(np.clip(plant.u_nominal, FLOOR, 1.0), (T_INI, 1)))  # warm-up
    applied = res.u[res.controlled]
    assert applied[:, 0].min() >= FLOOR[0] - 1e-9
    assert np.isclose(applied[:, 0], FLOOR[0], atol=1e-6).any()  # the floor binds
    assert_allclose(ctrl.u_min, [-1.0, -1.0])  # given back
    free = closed_loop(plant, ctrl, 30, [-3.0], apply=1, progress=False)
    assert free.u[free.controlled][:, 0].min() < FLOOR[0] - 0.1


def test_closed_loop_refuses_bounds_it_cannot_apply(data):
    sys, u, y = data
    plant = LTIPlant(sys, u_min=-1.0, u_max=1.0, seed=3)
    with pytest.raises(TypeError, match="set_input_bounds; ConstantController has none"):
        closed_loop(plant, ConstantController([0.0, 0.0], T_ini=T_INI), 10, [0.0], progress=False,
                    u_bounds=(FLOOR, np.ones(2)))
    ctrl = DeePC(u, y, T_INI, N, 1.0, 0.1, u_min=-1.0, u_max=1.0)
    with pytest.raises(ValueError, match="within the plant's bounds"):
        closed_loop(plant, ctrl, 10, [0.0], progress=False, u_bounds=(np.full(2, -2.0), np.ones(2)))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        closed_loop(plant, ctrl, 10, [0.0], progress=False, u_bounds=(np.zeros(3), np.ones(3)))
    assert_allclose(ctrl.u_min, [-1.0, -1.0])


def _grouped(nominal):
    return types.SimpleNamespace(input_names=("boundary", "interior"), u_min=np.array([0.1, 0.1]),
                                 u_max=np.array([0.9, 0.9]), u_nominal=np.asarray(nominal, float))


def test_the_plan_floor_is_the_plan_read_after_the_reset():
    settings = LatticeSettings(plant="mfd", **parse_overrides(["plan_floor=interior"]))
    assert settings.plan_floor == ("interior",)
    bounds = input_bounds(settings)
    lo, hi = bounds(_grouped([0.4, 0.55]))
    assert_allclose(lo, [0.1, 0.55])
    assert_allclose(hi, [0.9, 0.9])
    lo, _ = bounds(_grouped([0.4, 0.95]))  # a plan above the box: the floor stays inside it
    assert_allclose(lo, [0.1, 0.9])
    assert input_bounds(LatticeSettings(plant="mfd")) is None


def test_a_plan_floor_on_an_unknown_input_is_named():
    settings = LatticeSettings(plant="mfd", plan_floor=("interior", "ramp"))
    with pytest.raises(ValueError, match="plan_floor: ramp not among the controllers' inputs"):
        _input_indices(settings, _grouped([0.4, 0.5]))
    with pytest.raises(ValueError, match="plan_floor must be input names"):
        LatticeSettings(plant="mfd", plan_floor=("",))


def test_the_plan_floor_leaves_the_data_key_alone():
    assert data_key(LatticeSettings(plant="mfd", plan_floor=("interior",))) == data_key(LatticeSettings(plant="mfd"))
