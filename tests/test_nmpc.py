"""Nonlinear MPC, the fitted MFD region model and the MFD oracle."""
import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from conftest import random_system
from identification.mfd_fit import fit_mfd
from identification.mfd_model import RegionModel, RegionStructure, fit_region_model, lattice_structure
from models import LTIPlant
from models.mfd import MFDRegionPlant
from models.mfd_symbolic import mfd_casadi_step, mfd_state
from toolbox.studies.oracle import OracleController
from models.wrappers import GroupedPlant
from toolbox import ConstantController, LinearMPC, closed_loop
from toolbox.lattice import LatticeSettings, make_plant
from toolbox.nmpc import NonlinearMPC, region_nmpc


# -- a linear model written in CasADi ------------------------------------------
def linear_functions(A, B, C, exo):
    """step (x, u_chosen, d) -> A x + B u_full and output x -> C x, exogenous columns ``exo``."""
    n, m = B.shape
    chosen = [i for i in range(m) if i not in exo]
    x, u, d = ca.SX.sym("x", n), ca.SX.sym("u", len(chosen)), ca.SX.sym("d", len(exo))
    parts = [None] * m
    for k, i in enumerate(chosen):
        parts[i] = u[k]
    for k, i in enumerate(exo):
        parts[i] = d[k]
    uf = ca.vertcat(*parts)
    step = ca.Function("f", [x, u, d], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), uf)])
    out = ca.Function("h", [x], [ca.mtimes(ca.DM(C), x)])
    return step, out


TIGHT = {"ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-12}


@pytest.fixture(scope="module")
def lin():
    A, B, C, _ = random_system(3, 3, 2, seed=8)
    return A, B, C


@pytest.mark.parametrize("shooting,y_soft,R_delta,solver", [("multiple", None, 0.0, "ipopt"),
                                                            ("single", None, 0.5, "ipopt"),
                                                            ("multiple", 10.0, 0.0, "ipopt"),
                                                            ("multiple", None, 0.0, "sqpmethod")])
def test_nmpc_on_linear_model_equals_linear_mpc(lin, shooting, y_soft, R_delta, solver):
    A, B, C = lin
    N = 8
    kw = dict(u_min=[-0.1, -0.3], u_max=[0.15, 0.4], hold=2, exogenous=[1], y_min=-0.25, y_max=0.25,
              y_soft=y_soft, R_delta=R_delta)
    # y_k = C x_{k+1} = C A x_k + C B u_k: the LinearMPC model (A, B, CA, CB)
    lm = LinearMPC((A, B, C @ A, C @ B), N, Q=[2.0, 1.0], R=0.1, **kw)
    step, out = linear_functions(A, B, C, [1])
    nm = NonlinearMPC(step, out, 3, N, [2.0, 1.0], 0.1, shooting=shooting, solver=solver,
                      solver_options=TIGHT if solver == "ipopt" else None, **kw)
    x0 = np.array([0.5, -0.3, 0.2])
    d = 0.2 * np.sin(np.arange(N))[:, None]
    ref = np.array([0.6, -0.4])
    r1 = lm.solve(x0=x0, y_ref=ref, d=d, u_prev=[0.0, 0.1, 0.0])
    r2 = nm.solve(x0=x0, y_ref=ref, d=d, u_prev=[0.0, 0.1, 0.0])
    assert r1.success and r2.success, (r1.status, r2.status)
    assert_allclose(r2.u, r1.u, atol=1e-5)
    assert_allclose(r2.y, r1.y, atol=1e-5)
    assert_allclose(r2.cost, r1.cost, rtol=1e-5, atol=1e-8)
    at_bound = np.isclose(r1.u[:, [0, 2]], [-0.1, -0.3], atol=1e-6) | np.isclose(r1.u[:, [0, 2]], [0.15, 0.4], atol=1e-6)
    assert at_bound.any()  # the comparison covers active input bounds


def test_nmpc_hold_exogenous_bounds_and_warm_start(lin):
    A, B, C = lin
    step, out = linear_functions(A, B, C, [1])
    N = 7
    nm = NonlinearMPC(step, out, 3, N, 1.0, 0.01, u_min=-0.2, u_max=0.2, hold=3, exogenous=[1],
                      y_min=-0.3, y_max=0.3, dt=30.0)
    assert (nm.m, nm.p, nm.horizon, nm.T_ini, nm.dt) == (3, 2, 7, 1, 30.0)
    d = np.linspace(-0.1, 0.1, N)[:, None]
    res = nm.solve(x0=[0.3, 0.1, -0.2], y_ref=[2.0, -2.0], d=d)
    assert res.success and res.u.shape == (N, 3) and res.y.shape == (N, 2)
    assert_allclose(res.u[:, 1], d[:, 0])  # exogenous columns are the forecast
    uc = res.u[:, [0, 2]]
    for blk in (slice(0, 3), slice(3, 6), slice(6, 7)):
        assert_allclose(uc[blk], np.tile(uc[blk][:1], (uc[blk].shape[0], 1)), atol=1e-12)
    assert uc.min() >= -0.2 and uc.max() <= 0.2
    assert res.y.min() >= -0.3 - 1e-6 and res.y.max() <= 0.3 + 1e-6
    assert np.isclose(np.abs(res.y), 0.3, atol=1e-6).any()  # an output bound is active
    # the predicted outputs are the model's response to the plan
    _, ysim = nm.simulate([0.3, 0.1, -0.2], res.u)
    assert_allclose(res.y, ysim, atol=1e-8)
    again = nm.solve(x0=[0.3, 0.1, -0.2], y_ref=[2.0, -2.0], d=d)  # warm-started
    assert_allclose(again.u, res.u, atol=1e-6)
    nm.reset()
    assert_allclose(nm.solve(x0=[0.3, 0.1, -0.2], y_ref=[2.0, -2.0], d=d).u, res.u, atol=1e-6)


def test_nmpc_failed_solve_is_flagged_and_stays_in_bounds(lin):
    A, B, C = lin
    step, out = linear_functions(A, B, C, [1])
    nm = NonlinearMPC(step, out, 3, 5, 1.0, 0.1, u_min=-0.1, u_max=0.1, exogenous=[1], y_min=50.0,
                      solver_options={"ipopt.max_iter": 50})
    res = nm.solve(x0=np.zeros(3), y_ref=[0.0, 0.0], d=np.zeros((5, 1)))
    assert not res.success
    uc = res.u[:, [0, 2]]
    assert np.isnan(uc).all() or (uc.min() >= -0.1 and uc.max() <= 0.1)


def test_nmpc_validation(lin):
    A, B, C = lin
    step, out = linear_functions(A, B, C, [1])
    ok = dict(u_min=-1, u_max=1, exogenous=[1])
    with pytest.raises(ValueError, match="3 states|entries"):
        NonlinearMPC(step, out, 4, 5, 1.0, 0.1, **ok)
    with pytest.raises(ValueError, match="exogenous must list 1"):
        NonlinearMPC(step, out, 3, 5, 1.0, 0.1, u_min=-1, u_max=1)
    with pytest.raises(ValueError, match="casadi.Function"):
        NonlinearMPC(lambda x, u, d: x, out, 3, 5, 1.0, 0.1, **ok)
    with pytest.raises(ValueError, match="Q"):
        NonlinearMPC(step, out, 3, 5, np.ones(3), 0.1, **ok)
    with pytest.raises(ValueError, match="horizon"):
        NonlinearMPC(step, out, 3, 0, 1.0, 0.1, **ok)
    with pytest.raises(ValueError, match="objective"):
        NonlinearMPC(step, out, 3, 5, 1.0, 0.1, objective="fastest", **ok)
    with pytest.raises(ValueError, match="inconsistent bounds"):
        NonlinearMPC(step, out, 3, 5, 1.0, 0.1, u_min=1, u_max=0, exogenous=[1])
    with pytest.raises(TypeError):
        NonlinearMPC(step, out, 3, 5, 1.0, 0.1, lambda_g=3.0, **ok)
    nm = NonlinearMPC(step, out, 3, 5, 1.0, 0.1, **ok)
    with pytest.raises(ValueError, match=r"x0 must have shape \(3, 1\)"):
        nm.solve(x0=np.zeros(2), y_ref=[0, 0], d=np.zeros((5, 1)))
    with pytest.raises(ValueError, match=r"d must have shape \(5, 1\)"):
        nm.solve(x0=np.zeros(3), y_ref=[0, 0], d=np.zeros((4, 1)))
    with pytest.raises(ValueError, match="y_ref contains NaN"):
        nm.solve(x0=np.zeros(3), y_ref=[np.nan, 0], d=np.zeros((5, 1)))
    with pytest.raises(ValueError, match="state_estimator"):
        nm.solve(np.zeros((2, 3)), np.zeros((2, 2)), y_ref=[0, 0], d=np.zeros((5, 1)))


# -- the fitted region model ---------------------------------------------------
LANE = np.array([4.8, 16.0])
TRUE_L = np.array([0.3, 0.6])


@pytest.fixture(scope="module")
def region_model():
    rho = np.linspace(0.0, 130.0, 60)
    fits = [fit_mfd(rho, 18.0 * rho * (1.0 - rho / 133.3), degree=2) for _ in range(2)]
    rates = np.zeros((2, 2))
    rates[0, 0], rates[1, 0] = 1.0 / TRUE_L[0], 1.0 / TRUE_L[1]
    return RegionModel(fits, LANE, 90.0, lattice_structure(), [0.49, 0.49], rates)


def test_fit_region_model_recovers_trip_lengths(region_model):
    rng = np.random.default_rng(0)
    us, ds, ys = [], [], []
    for k in range(3):
        u = rng.uniform(0.2, 0.8, (80, 2))
        d = rng.uniform(0.0, 8000.0, (80, 1))
        ys.append(region_model.simulate([10.0 * k, 50.0], u, d))
        us.append(u)
        ds.append(d)
    fm = fit_region_model(us, ds, ys, region_model.fits, LANE, 90.0, lattice_structure(), [0.49, 0.49])
    assert_allclose(fm.trip_length, TRUE_L, rtol=1e-6)
    assert_allclose(fm.shares, [[1.0, 0.0], [1.0, 0.0]], atol=1e-12)
    # the linear estimate alone (trapezoid rule) is close but not exact
    lin = fit_region_model(us[0], ds[0], ys[0], region_model.fits, LANE, 90.0, lattice_structure(),
                           [0.49, 0.49], refine=False)
    assert_allclose(lin.trip_length, TRUE_L, rtol=0.1)
    with pytest.raises(ValueError, match=r"y must have shape \(T, 2\)"):
        fit_region_model(us[0], ds[0], ys[0][:, :1], region_model.fits, LANE, 90.0, lattice_structure(), [0.49, 0.49])
    with pytest.raises(ValueError, match="u contains NaN"):
        fit_region_model(np.full((80, 2), np.nan), ds[0], ys[0], region_model.fits, LANE, 90.0,
                         lattice_structure(), [0.49, 0.49])
    with pytest.raises(ValueError, match="rank-deficient"):
        fit_region_model(us[0], np.zeros((80, 1)), np.zeros((80, 2)), region_model.fits, LANE, 90.0,
                         lattice_structure(), [0.49, 0.49])
    with pytest.raises(ValueError, match="not reachable"):
        RegionStructure(2, 2, exogenous=[(0, 1)], transfers={(1, 0): 0}, completions=[0, 1])


def test_fit_region_model_on_the_mfd_plant_recovers_its_trip_lengths():
    """Uncongested data (no receiving-capacity limit, no queues, interior lights nominal) of the plant."""
    plant = MFDRegionPlant.lattice("uncongested", peak=6000.0, dt=90.0, cycle=90.0)
    grouped = GroupedPlant(plant, {"boundary": list(range(4, 12)), "interior": list(range(4))},
                           exogenous=["d_outer_inner"])
    rng = np.random.default_rng(0)
    grouped.reset(0)
    u = np.column_stack([rng.uniform(0.2, 0.8, 60), np.full(60, 0.5)])
    d, y = [], []
    for uk in u:
        d.append(grouped.exogenous())
        y.append(grouped.step(uk))
    rho = np.linspace(0.0, 133.3, 100)
    fits = [fit_mfd(rho, r.mfd.production(rho * r.lane_km) / r.lane_km, degree=3) for r in plant.regions]
    model = fit_region_model(u, np.array(d), np.array(y), fits, plant.lane_km, 90.0, lattice_structure(),
                             grouped.u_nominal)
    assert_allclose(model.trip_length, plant.trip_length, rtol=0.02)


def _equilibrium(model):
    """A steady state below the critical density: outer at 15 veh/km, inner balancing it."""
    a = model.rates
    no = 15.0 * LANE[1]
    d0 = a[1, 0] * LANE[1] * model.fits[1](15.0)
    ni = brentq(lambda n: a[0, 0] * LANE[0] * model.fits[0](n / LANE[0]) - d0, 1e-6,
                model.fits[0].critical_density * LANE[0])
    return np.array([ni, no]), np.array([0.49, 0.49]), np.array([d0])


def test_linearisation_matches_finite_differences(region_model):
    x0, u0, d0 = _equilibrium(region_model)
    assert_allclose(region_model.step(x0, u0, d0), x0, rtol=1e-9)
    dev = region_model.linearize(x0, u0, d0, affine="drop")
    z0 = np.concatenate([x0, u0, d0])

    def f(z):
        return region_model.step(z[:2], z[2:4], z[4:])

    J = np.empty((2, 5))
    for k in range(5):
        h = 1e-5 * max(1.0, abs(z0[k]))
        e = np.zeros(5)
        e[k] = h
        J[:, k] = (f(z0 + e) - f(z0 - e)) / (2 * h)
    assert_allclose(dev.A, J[:, :2], rtol=1e-6, atol=1e-9)
    assert_allclose(dev.B, J[:, 2:], rtol=1e-6, atol=1e-9)
    assert dev.dt == 90.0
    # the augmented model reproduces the nonlinear map at (and to first order around) the point
    aug = region_model.linearize(x0, u0, d0)
    assert aug.A.shape == (3, 3) and aug.B.shape == (3, 3) and aug.dt == 90.0
    dz = np.array([5.0, -8.0, 0.01, -0.02, 50.0])
    xi = np.concatenate([x0 + dz[:2], [1.0]])
    x_next = (aug.A @ xi + aug.B @ (z0[2:] + dz[2:]))[:2]
    assert_allclose(x_next, f(z0 + dz), rtol=1e-3)
    assert_allclose(aug.C @ xi + aug.D @ (z0[2:] + dz[2:]), region_model.output(x_next), rtol=1e-12)


def test_linear_mpc_on_linearisation_predicts_nonlinear_response(region_model):
    x0, u0, d0 = _equilibrium(region_model)
    sys = region_model.linearize(x0, u0, d0)
    lm = LinearMPC(sys, 6, Q=[1.0, 0.0], R=100.0, T_ini=3, u_min=0.1, u_max=0.9, exogenous=[2])
    rng = np.random.default_rng(1)
    u_ini = np.hstack([u0 + 0.03 * rng.standard_normal((3, 2)), d0 * (1 + 0.05 * rng.standard_normal((3, 1)))])
    y_ini = region_model.simulate(x0 * (1 + 0.05 * rng.standard_normal(2)), u_ini[:, :2], u_ini[:, 2:])
    x_now = region_model.state_from_output(y_ini[-1])
    d = d0 * (1 + 0.05 * rng.standard_normal((6, 1)))
    res = lm.solve(u_ini, y_ini, y_ref=[0.9 * y_ini[-1, 0], 20.0], u_ref=[0.49, 0.49, 0.0], d=d)
    assert res.success
    assert np.abs(res.u[:, 0] - 0.49).max() > 0.02  # the plan moves the boundary input
    y_nl = region_model.simulate(x_now, res.u[:, :2], res.u[:, 2:])
    assert_allclose(res.y, y_nl, rtol=0.03)
    # on the nonlinear data the constant state is estimated close to 1; on the linear model's own data exactly
    Ku, Ky = lm.state_estimator(3)
    assert_allclose((Ku @ u_ini.reshape(-1) + Ky @ y_ini.reshape(-1))[-1], 1.0, rtol=1e-2)
    xi = np.concatenate([x0 * 1.03, [1.0]])
    y_lin = []
    for uk in u_ini:
        y_lin.append(sys.C @ xi + sys.D @ uk)
        xi = sys.A @ xi + sys.B @ uk
    assert_allclose(Ku @ u_ini.reshape(-1) + Ky @ np.array(y_lin).reshape(-1), xi, rtol=1e-8)


def test_region_nmpc(region_model):
    x0, u0, d0 = _equilibrium(region_model)
    ctrl = region_nmpc(region_model, 6, Q=[1.0, 0.0], R=10.0, u_min=0.1, u_max=0.9)
    y_ini = region_model.output(x0)[None, :]
    u_ini = np.concatenate([u0, d0])[None, :]
    res = ctrl.solve(u_ini, y_ini, y_ref=[20.0, 15.0], u_ref=u0, d=np.tile(d0, (6, 1)))
    assert res.success and res.u.shape == (6, 3)
    assert_allclose(res.y, region_model.simulate(x0, res.u[:, :2], res.u[:, 2:]), rtol=1e-8)
    assert res.y[-1, 0] < region_model.output(x0)[0]  # tracks the inner density down
    tts = region_nmpc(region_model, 6, Q=0.0, R=1.0, objective="tts", u_min=0.1, u_max=0.9)
    assert tts.solve(u_ini, y_ini, y_ref=None, u_ref=u0, d=np.tile(d0, (6, 1))).success


# -- the MFD plant in CasADi and the oracle --------------------------------------
@pytest.mark.parametrize("scenario", ["uncongested", "congested"])
def test_symbolic_mfd_step_matches_plant(scenario):
    peak = {"uncongested": 6000.0, "congested": 22000.0}[scenario]
    plant = MFDRegionPlant.lattice(scenario, peak=peak, dt=90.0, cycle=90.0)
    exact = mfd_casadi_step(plant, smoothing=0.0)
    smooth = mfd_casadi_step(plant)
    plant.reset(0)
    xe = xs = mfd_state(plant)
    err_e = err_s = 0.0
    top = 0.0
    for _ in range(80):
        r = plant._sub_rates().reshape(-1)
        u = plant.u_nominal
        plant.step(u)
        xe = np.asarray(exact(xe, u, r)).reshape(-1)
        xs = np.asarray(smooth(xs, u, r)).reshape(-1)
        x = mfd_state(plant)
        err_e = max(err_e, np.abs(xe - x).max())
        err_s = max(err_s, np.abs(xs - x).max())
        top = max(top, plant.n.sum(1).max())
    assert top > (100.0 if scenario == "uncongested" else 600.0)
    assert err_e < 1e-9 * top  # the exact equations: float precision
    assert err_s < 0.01 * top  # smoothed (0.01 veh): within 1% of the largest accumulation


def _lattice(scenario):
    return make_plant(LatticeSettings(plant="mfd", progress=False), scenario, 0)


@pytest.mark.parametrize("scenario", ["uncongested", "congested"])
def test_oracle_beats_nominal_plan_on_mfd_lattice(scenario):
    plant = _lattice(scenario)
    assert isinstance(plant, GroupedPlant) and plant.input_names == ("boundary", "interior")
    oracle = OracleController(plant, 10, R=1.0, objective="tts")
    assert (oracle.T_ini, oracle.horizon, oracle.m, oracle.p, oracle.dt) == (1, 10, 3, 2, 90.0)
    ref = plant.rho_critical
    # the controllers stay in the loop until the network is empty (cap 80 samples = 7200 s)
    res = closed_loop(plant, oracle, 80, ref, progress=False, until_done=True)
    tt = res.metrics["travel_time_min"]
    assert res.metrics["unfinished"] < 1.0
    assert res.failures == 0 and all(s == "Solve_Succeeded" for s in res.statuses)
    assert res.u.min() >= 0.1 - 1e-12 and res.u.max() <= 0.9 + 1e-12
    nominal = closed_loop(plant, ConstantController(None), 80, ref, u_ref="nominal", progress=False, until_done=True)
    tt0 = nominal.metrics["travel_time_min"]
    assert tt < 0.9 * tt0, (tt, tt0)


def test_oracle_sees_the_plants_own_demand_fluctuation():
    plant = MFDRegionPlant.lattice("congested", peak=22000.0, dt=90.0, cycle=90.0, demand_noise=0.2, seed=3)
    oracle = OracleController(plant, 4, R=1.0)
    plant.reset(3)
    for _ in range(22):
        plant.step(plant.u_nominal)
    ahead = oracle.demand(4)  # read ahead, then check against what the plant applies
    res = oracle.solve()
    assert res.success and res.u.shape == (4, plant.n_inputs + plant.n_exogenous)
    for k in range(4):
        assert_allclose(plant._sub_rates().reshape(-1), ahead[k], rtol=1e-12)
        plant.step(plant.u_nominal)


def test_oracle_rejects_other_plants():
    lti = LTIPlant(random_system(2, 2, 1, seed=0), u_min=-1, u_max=1)
    with pytest.raises(ValueError, match="MFDRegionPlant"):
        OracleController(lti, 5)
    with pytest.raises(ValueError, match="MFDRegionPlant"):
        OracleController(GroupedPlant(lti, {"a": [0, 1]}), 5)


def test_inexact_ipopt_endings_are_used_only_when_feasible_and_stationary():
    from toolbox.nmpc import accept_inexact

    def stats(status, pr, du):
        return {"return_status": status, "success": False, "iterations": {"inf_pr": [1.0, pr], "inf_du": [1.0, du]}}

    used = accept_inexact(stats("Search_Direction_Becomes_Too_Small", 1e-9, 1e-6))
    assert used.startswith("Search_Direction_Becomes_Too_Small (used: primal infeasibility 1.0e-09")
    assert accept_inexact(stats("Maximum_Iterations_Exceeded", 1e-9, 1e-6)) is not None
    # steps too small: IPOPT cannot move the feasible iterate any more, whatever its dual infeasibility
    assert accept_inexact(stats("Search_Direction_Becomes_Too_Small", 1e-14, 0.1)) is not None
    assert accept_inexact(stats("Search_Direction_Becomes_Too_Small", 1e-3, 0.1)) is None
    assert accept_inexact(stats("Maximum_Iterations_Exceeded", 1e-9, 11.0)) is None  # not stationary
    assert accept_inexact(stats("Maximum_Iterations_Exceeded", 1e-2, 1e-6)) is None  # not feasible
    assert accept_inexact(stats("Infeasible_Problem_Detected", 0.0, 0.0)) is None  # never a success
    assert accept_inexact({"return_status": "Maximum_Iterations_Exceeded"}) is None  # nothing recorded


def test_an_iteration_cap_far_from_the_optimum_is_still_a_failure():
    import casadi as ca

    from toolbox.nmpc import accept_inexact

    x = ca.MX.sym("x", 2)
    rosenbrock = ca.nlpsol("r", "ipopt", {"x": x, "f": (x[0] - 1) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2},
                           {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 5}})
    rosenbrock(x0=[-1.0, 1.0])
    st = rosenbrock.stats()
    assert st["return_status"] == "Maximum_Iterations_Exceeded" and accept_inexact(st) is None
