"""Reliability of the core solvers (issue 13): large l1-regularised DeePC, unstable linear MPC, failed solves.

Each test checks against an independent CVXPY solution where there is an optimum to check.
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system, simulate
from toolbox import DeePC, LinearMPC, available_solvers

cp = pytest.importorskip("cvxpy")
SOLVERS = available_solvers()


def _clarabel(prob):
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    return prob.value


@pytest.fixture(scope="module")
def l1_problem():
    """2,000 data columns of a noisy 3-input (one exogenous), 2-output system of order 4."""
    sys = random_system(4, 3, 2, seed=21)
    rng = np.random.default_rng(22)
    T_ini, N = 3, 6
    u = rng.uniform(-1, 1, (2000 + T_ini + N - 1, 3))
    y, _ = simulate(sys, u, noise=0.01, seed=23)
    up = rng.uniform(-0.5, 0.5, (20, 3))
    yp, _ = simulate(sys, up)
    return dict(u=u, y=y, T_ini=T_ini, N=N, u_ini=up[-T_ini:], y_ini=yp[-T_ini:] + 0.01,
                d=0.3 * np.ones((N, 1)), y_ref=np.array([0.4, -0.3]))


def _cvxpy_l1(pb, H, lam_g, lam_y, u_lim, y_max):
    """DeePC with ||g||_1 and a squared-l2 slack on y_ini, written independently in CVXPY."""
    T_ini, N, m, p = pb["T_ini"], pb["N"], 3, 2
    L = T_ini + N
    cols = pb["u"].shape[0] - L + 1
    Hu = np.column_stack([pb["u"][j:j + L].reshape(-1) for j in range(cols)])
    Hy = np.column_stack([pb["y"][j:j + L].reshape(-1) for j in range(cols)])
    assert cols == H.shape[1] == 2000
    g, uf, yf, sig = cp.Variable(cols), cp.Variable((N, m)), cp.Variable((N, p)), cp.Variable((T_ini, p))
    cons = [Hu[: m * T_ini] @ g == pb["u_ini"].reshape(-1), Hy[: p * T_ini] @ g == cp.vec(pb["y_ini"] + sig, order="C"),
            Hu[m * T_ini:] @ g == cp.vec(uf, order="C"), Hy[p * T_ini:] @ g == cp.vec(yf, order="C"),
            uf[:, :2] >= -u_lim, uf[:, :2] <= u_lim, uf[:, 2] == pb["d"][:, 0], yf <= y_max]
    cost = (cp.sum_squares(yf - pb["y_ref"][None, :]) + 0.1 * cp.sum_squares(uf[:, :2])
            + lam_g * cp.norm1(g) + lam_y * cp.sum_squares(sig))
    prob = cp.Problem(cp.Minimize(cost), cons)
    return _clarabel(prob), uf.value, yf.value


def test_l1_deepc_at_2000_columns_solves_and_matches_cvxpy(l1_problem):
    pb = l1_problem
    kw = dict(u_min=-0.5, u_max=0.5, y_max=0.35, exogenous=[2], lambda_g=0.05, g_norm="l1", lambda_y=100.0)
    ctrl = DeePC(pb["u"], pb["y"], pb["T_ini"], pb["N"], Q=1.0, R=0.1, **kw)
    assert ctrl.n_columns == 2000 and ctrl.formulation == "full"
    res = ctrl.solve(pb["u_ini"], pb["y_ini"], pb["y_ref"], d=pb["d"])
    assert res.success, res.status
    cost, u_ref, y_ref = _cvxpy_l1(pb, ctrl.H, 0.05, 100.0, 0.5, 0.35)
    assert_allclose(res.cost, cost, rtol=1e-6)
    assert_allclose(res.u, u_ref, atol=1e-5)
    assert_allclose(res.y, y_ref, atol=1e-5)
    assert res.y.max() <= 0.35 + 1e-8  # the output bound is active and met
    assert np.abs(res.u[:, :2]).max() <= 0.5 + 1e-9
    # the same QP again: the same solution (no state kept between solves that could drift)
    again = ctrl.solve(pb["u_ini"], pb["y_ini"], pb["y_ref"], d=pb["d"])
    assert_allclose(again.u, res.u, atol=1e-9)


@pytest.mark.parametrize("solver", [s for s in SOLVERS if s not in ("highs", "qrqp")])
def test_unstable_mpc_is_well_posed_and_matches_cvxpy(solver):
    """Eigenvalue 5 over 40 steps: the condensed prediction reaches 5**40 ~ 1e28; the state form does not."""
    A = np.array([[5.0, 1.0], [0.0, 0.5]])
    B = np.array([[1.0], [0.5]])
    C = np.array([[1.0, 0.0]])
    D = np.zeros((1, 1))
    N, x0 = 40, np.array([0.05, 0.1])
    ctrl = LinearMPC((A, B, C, D), N, 1.0, 0.1, u_min=-1.0, u_max=1.0, solver=solver)
    assert ctrl.prediction == "sparse"
    res = ctrl.solve(y_ref=[0.2], x0=x0)
    assert res.success, res.status
    x, u = cp.Variable((N, 2)), cp.Variable((N, 1))
    cons = [x[0] == x0, u >= -1, u <= 1] + [x[k + 1] == A @ x[k] + B @ u[k] for k in range(N - 1)]
    cost = _clarabel(cp.Problem(cp.Minimize(cp.sum_squares(x[:, 0] - 0.2) + 0.1 * cp.sum_squares(u)), cons))
    tol = 1e-4 if solver == "daqp" else 1e-6  # CasADi's daqp plugin: proximal iterations (semi-definite)
    assert_allclose(res.u, u.value, atol=tol)
    assert_allclose(res.cost, cost, rtol=tol)
    # the predicted outputs are the model's response to those inputs (over the first steps: an open-loop
    # simulation of an unstable model amplifies the solution's rounding by 5 per step)
    xs, ys = x0.copy(), []
    for uk in res.u[:6]:
        ys.append(C @ xs + D @ uk)
        xs = A @ xs + B @ uk
    assert_allclose(res.y[:6], np.array(ys), atol=1e-6)


def test_stable_mpc_keeps_the_condensed_form():
    sys = random_system(3, 1, 1, seed=8)
    assert LinearMPC(sys, 8, 1.0, 0.1).prediction == "condensed"
    with pytest.raises(ValueError, match="prediction"):
        LinearMPC(sys, 8, 1.0, 0.1, prediction="dense")


@pytest.fixture(scope="module")
def data():
    sys = random_system(4, 2, 2, seed=3, direct=True)
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (400, 2))
    y, _ = simulate(sys, u)
    return sys, u, y


def _assert_failed(res, m):
    assert not res.success
    assert res.status
    assert res.u.shape[1] == m and np.isnan(res.u).all()
    assert np.isnan(res.y).all() and np.isnan(res.cost)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("form", ["deepc-reduced", "deepc-l1", "mpc"])
def test_failed_solve_returns_nan_inputs(data, solver, form):
    """Infeasible hard output bounds: success False and u NaN on every solver and formulation (incl. the
    reduced DeePC's lazy output bounds, whose relaxed first stage succeeds)."""
    if form == "deepc-l1" and solver not in ("ipm", "daqp-native", "qpoases"):
        # highs reports 'Not Set'; qrqp, osqp and proxqp take minutes to give up on this infeasible QP
        pytest.skip(f"{solver} on the infeasible l1 QP: not a cheap test")
    sys, u, y = data
    tight = dict(u_min=-1e-3, u_max=1e-3, y_min=5.0, y_max=6.0, solver=solver)
    if form == "mpc":
        ctrl = LinearMPC(sys, 10, 1.0, 1.0, **tight)
    elif form == "deepc-l1":
        ctrl = DeePC(u, y, 4, 10, 1.0, 1.0, lambda_g=0.1, g_norm="l1", **tight)
    else:
        ctrl = DeePC(u, y, 4, 10, 1.0, 1.0, **tight)
    res = ctrl.solve(u[-4:], y[-4:], [5.5, 5.5])
    _assert_failed(res, 2)
    if form == "deepc-l1":
        assert np.isnan(res.g).all()


def test_solver_exception_is_a_failed_solve(data, monkeypatch):
    """An exception inside the solver is a failure with NaN inputs, not an error or a stale iterate."""
    sys, u, y = data
    ctrl = DeePC(u, y, 4, 10, 1.0, 1.0, u_min=-0.5, u_max=0.5).setup()
    ok = ctrl.solve(u[-4:], y[-4:], [0.1, 0.1])
    assert ok.success

    def broken(**_kw):
        raise RuntimeError("solver crashed")

    for stage in ctrl._qp._stages:
        monkeypatch.setattr(stage, "solver", broken)
    res = ctrl.solve(u[-4:], y[-4:], [0.1, 0.1])
    _assert_failed(res, 2)
    assert "solver crashed" in res.status
