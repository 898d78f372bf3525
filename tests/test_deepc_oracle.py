"""DeePC against an independent oracle: the paper's problem written directly in CVXPY.

The oracle builds the Hankel matrices itself, keeps ``g`` and the slack as variables and
states every constraint as written in eq. (4) of the paper (and Coulson et al. 2019 for the
regularisers): no reduction, no hold parametrisation, no shared code with the toolbox. It is
solved by Clarabel at tight tolerances, and compared with DeePC's solution on every QP solver
that loads here (the hard-constraint case by CVXPY's DAQP interface: see :func:`_oracle`).
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import linalg

from conftest import random_system, simulate
from toolbox import DeePC, SOLVERS, available_solvers

cp = pytest.importorskip("cvxpy")

T_INI, N, HOLD = 3, 6, 2
EXO = 2  # input 2 is exogenous: fixed to the forecast d
Q_W, R_W = np.array([1.0, 2.0]), np.array([0.1, 0.3])
U_LIM = 0.35  # active at the optimum (checked)

CASES = {
    # name: (lambda_g, g_norm, lambda_y, noisy data)
    "hard": (0.0, "l2", 0.0, False),
    "l1": (0.05, "l1", 200.0, True),
    "l2": (0.5, "l2", 200.0, True),
    "projection": (0.5, "projection", 200.0, True),
}


def _problem(noisy: bool) -> dict:
    """A random 3-input (one exogenous), 2-output system of order 3, its data and a window."""
    sys = random_system(3, 3, 2, seed=31, direct=True)
    rng = np.random.default_rng(32)
    u = rng.uniform(-1, 1, (160, 3))
    y, _ = simulate(sys, u, noise=0.02 if noisy else 0.0, seed=33)
    up = rng.uniform(-0.5, 0.5, (20, 3))
    yp, _ = simulate(sys, up, noise=0.02 if noisy else 0.0, seed=34)
    return dict(u=u, y=y, u_ini=up[-T_INI:], y_ini=yp[-T_INI:], d=0.2 * np.cos(np.arange(N))[:, None],
                y_ref=np.array([0.6, -0.4]), u_ref=np.array([0.05, -0.05, 0.0]))


def _oracle(pb: dict, lambda_g: float, g_norm: str, lambda_y: float) -> tuple:
    """The paper's DeePC problem in CVXPY: ``(cost, u, y)``."""
    m, p, L = 3, 2, T_INI + N
    cols = pb["u"].shape[0] - L + 1
    Hu = np.column_stack([pb["u"][j:j + L].reshape(-1) for j in range(cols)])
    Hy = np.column_stack([pb["y"][j:j + L].reshape(-1) for j in range(cols)])
    Up, Uf, Yp, Yf = Hu[: m * T_INI], Hu[m * T_INI:], Hy[: p * T_INI], Hy[p * T_INI:]
    g, u, y = cp.Variable(cols), cp.Variable((N, m)), cp.Variable((N, p))
    sigma = cp.Variable((T_INI, p)) if lambda_y > 0 else np.zeros((T_INI, p))
    cons = [Up @ g == pb["u_ini"].reshape(-1), Yp @ g == cp.vec(pb["y_ini"] + sigma, order="C"),
            Uf @ g == cp.vec(u, order="C"), Yf @ g == cp.vec(y, order="C"),
            u[:, :EXO] >= -U_LIM, u[:, :EXO] <= U_LIM, u[:, EXO] == pb["d"][:, 0]]
    cons += [u[k, :EXO] == u[k - k % HOLD, :EXO] for k in range(N) if k % HOLD]  # hold blocks
    cost = sum(Q_W[i] * cp.sum_squares(y[:, i] - pb["y_ref"][i]) for i in range(p))
    cost += sum(R_W[j] * cp.sum_squares(u[:, j] - pb["u_ref"][j]) for j in range(EXO))
    if lambda_g > 0:
        if g_norm == "l1":
            cost += lambda_g * cp.norm1(g)
        elif g_norm == "l2":
            cost += lambda_g * cp.sum_squares(g)
        else:  # projection: ||(I - Pi) g||^2 = g' B B' g, Pi the projector onto the row space of
            # [Up; Yp; Uf] and B an orthonormal basis of its null space (as a quadratic form: Clarabel
            # fails on the equivalent sum of squares of B'g, an extra cone per column)
            B = linalg.null_space(np.vstack([Up, Yp, Uf]))
            cost += lambda_g * cp.quad_form(g, cp.psd_wrap(B @ B.T))
    if lambda_y > 0:
        cost += lambda_y * cp.sum_squares(sigma)
    prob = cp.Problem(cp.Minimize(cost), cons)
    if lambda_g == 0 and lambda_y == 0:
        # noise-free data: the equalities are redundant (rank-deficient H), which the interior point
        # solves only to ~1e-5 ('optimal_inaccurate'); an active-set method solves them exactly
        if "DAQP" not in cp.installed_solvers():
            pytest.skip("the hard-constraint oracle needs CVXPY's DAQP interface")
        prob.solve(solver="DAQP")
    else:
        prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal", prob.status
    return prob.value, u.value, y.value


@pytest.fixture(scope="module")
def oracle():
    """The oracle's solution of each case, computed once."""
    out = {}
    for name, (lg, norm, ly, noisy) in CASES.items():
        pb = _problem(noisy)
        out[name] = (pb, _oracle(pb, lg, norm, ly))
    return out


def _tolerance(solver: str, semidefinite: bool) -> float:
    """Relative accuracy expected: about 1e-9 for active-set and interior-point methods (1e-5 asked);
    first-order (ADMM) methods reach their tolerances only; DAQP solves a semi-definite QP by
    proximal iterations (``eps_prox`` 1e-6), measured 1.1e-4 relative on the l1 QP."""
    if semidefinite and solver in ("daqp", "daqp-native"):
        return 3e-4
    return 1e-5 if SOLVERS[solver].exact else 1e-4


@pytest.mark.parametrize("formulation", ["auto", "full"])
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("solver", available_solvers())
def test_deepc_matches_the_oracle(oracle, case, solver, formulation):
    lg, norm, ly, _ = CASES[case]
    if formulation == "full" and case == "l1":
        pytest.skip("the l1 regulariser is always the full formulation ('auto' covers it)")
    # the full formulation without a quadratic regulariser is semi-definite (no curvature on g)
    semidefinite = case == "l1" or (case == "hard" and formulation == "full")
    if solver == "qrqp" and (case == "l1" or formulation == "full"):
        pytest.skip("qrqp on a QP with one variable per data column takes minutes: not a cheap test")
    if semidefinite and solver == "osqp":
        pytest.skip("osqp on the semi-definite full QP does not reach its 1e-9 tolerances within 200,000 iterations")
    if case == "hard" and formulation == "full" and solver == "qpoases":
        pytest.skip("qpoases reports the semi-definite QP with redundant equalities (noise-free data) unbounded")
    pb, (cost, u_ref, y_ref) = oracle[case]
    ctrl = DeePC(pb["u"], pb["y"], T_INI, N, Q=Q_W, R=R_W, u_min=-U_LIM, u_max=U_LIM, hold=HOLD,
                 exogenous=[EXO], lambda_g=lg, g_norm=norm, lambda_y=ly, formulation=formulation,
                 solver=solver, pe_check="warn")
    res = ctrl.solve(pb["u_ini"], pb["y_ini"], pb["y_ref"], u_ref=pb["u_ref"], d=pb["d"])
    assert res.success, res.status
    tol = _tolerance(solver, semidefinite)
    scale_u, scale_y = np.abs(u_ref).max(), np.abs(y_ref).max()
    assert np.abs(res.u - u_ref).max() <= tol * scale_u + 1e-7, np.abs(res.u - u_ref).max()
    assert np.abs(res.y - y_ref).max() <= tol * scale_y + 1e-7, np.abs(res.y - y_ref).max()
    assert_allclose(res.cost, cost, rtol=tol)
    assert np.isclose(np.abs(u_ref[:, :EXO]).max(), U_LIM, atol=1e-6)  # the input bound is active


def test_oracle_cases_differ():
    """The regularisers matter here: each case's optimum differs from the others (the comparison is sharp)."""
    pbs = {name: _problem(noisy) for name, (_, _, _, noisy) in CASES.items()}
    sols = {name: _oracle(pbs[name], *CASES[name][:3])[1] for name in CASES if CASES[name][3]}
    names = list(sols)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert np.abs(sols[a] - sols[b]).max() > 1e-3, (a, b)
