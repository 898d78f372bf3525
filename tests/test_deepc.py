"""DeePC against true-model MPC on noise-free LTI data, regularisers, and bad input."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system, simulate
from toolbox import DeePC, LinearMPC, SOLVERS
from toolbox.mpc import prediction_matrices

T_INI, N = 4, 10


def window(sys, u_data, seed=7):
    """A fresh initial window (u_ini, y_ini) of the system, from a random past."""
    rng = np.random.default_rng(seed)
    up = rng.uniform(-0.1, 0.1, (30, sys[1].shape[1]))
    y, _ = simulate(sys, up)
    return up[-T_INI:], y[-T_INI:]


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


def tol_for(solver):
    return 1e-6 if SOLVERS[solver].exact else 1e-4


@pytest.mark.parametrize("constrained", [False, True])
def test_deepc_equals_true_mpc(lti_data, solver, constrained):
    sys, u, y = lti_data
    kw = dict(u_min=-0.4, u_max=0.4, y_min=-2.0, y_max=0.8) if constrained else {}
    ui, yi = window(sys, u)
    yref = np.array([1.0, -1.0])
    d = DeePC(u, y, T_INI, N, Q=[1.0, 2.0], R=0.1, solver=solver, **kw).solve(ui, yi, yref)
    m = LinearMPC(sys, N, Q=[1.0, 2.0], R=0.1, solver=solver, **kw).solve(ui, yi, yref)
    assert d.success and m.success
    assert rel(d.u, m.u) < tol_for(solver)
    assert rel(d.y, m.y) < tol_for(solver)
    assert_allclose(d.cost, m.cost, rtol=tol_for(solver))
    if constrained:
        assert np.isclose(np.abs(d.u).max(), 0.4, atol=1e-6)  # the bound is active
        assert d.u.min() >= -0.4 - 1e-8 and d.u.max() <= 0.4 + 1e-8
        assert d.y.max() <= 0.8 + 1e-6


def test_deepc_trajectory_is_consistent_with_g(lti_data):
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    ctrl = DeePC(u, y, T_INI, N, Q=1, R=0.1)
    res = ctrl.solve(ui, yi, [0.5, 0.5])
    w = np.concatenate([ui.ravel(), yi.ravel(), res.u.ravel(), res.y.ravel()])
    assert_allclose(ctrl.H @ res.g, w, atol=1e-8)
    # the predicted outputs are what the plant does with these inputs
    # recover the state from the window, then simulate
    Ku, Ky = LinearMPC(sys, N, 1, 1).state_estimator(T_INI)
    x = Ku @ ui.ravel() + Ky @ yi.ravel()
    ysim, _ = simulate(sys, res.u, x0=x)
    assert_allclose(res.y, ysim, atol=1e-8)


def test_hold_and_exogenous_honoured_and_equal_to_mpc(solver):
    sys = random_system(3, 3, 2, seed=11)  # input 2 is exogenous (a measured disturbance)
    rng = np.random.default_rng(2)
    u = rng.uniform(-1, 1, (500, 3))
    y, _ = simulate(sys, u)
    ui, yi = u[-T_INI:], y[-T_INI:]
    dfc = np.sin(np.arange(N))[:, None] * 0.5
    kw = dict(hold=3, exogenous=[2], u_min=-0.6, u_max=0.6, solver=solver)
    d = DeePC(u, y, T_INI, N, Q=1, R=[0.1, 0.2], **kw).solve(ui, yi, [1.0, 0.0], d=dfc)
    m = LinearMPC(sys, N, Q=1, R=[0.1, 0.2], **kw).solve(ui, yi, [1.0, 0.0], d=dfc)
    assert d.success and m.success
    assert_allclose(d.u[:, 2], dfc[:, 0], rtol=0, atol=0)  # exogenous columns are exactly d
    for blk in range(0, N, 3):
        seg = d.u[blk:blk + 3, :2]
        assert_allclose(seg, np.tile(seg[0], (len(seg), 1)), rtol=0, atol=0)  # held exactly
    assert rel(d.u, m.u) < tol_for(solver)


@pytest.mark.parametrize("g_norm", ["l2", "projection"])
def test_rank_deficient_reduced_equals_full(lti_data, g_norm):
    # noise-free data: H is rank deficient, the reduced form keeps the im(H) constraints
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    kw = dict(Q=1, R=0.1, u_min=-0.5, u_max=0.5, lambda_g=1e-3, g_norm=g_norm)
    red = DeePC(u, y, T_INI, N, **kw).solve(ui, yi, [1, 1])
    full = DeePC(u, y, T_INI, N, formulation="full", solver="highs", **kw).solve(ui, yi, [1, 1])
    assert red.success and full.success
    assert rel(red.u, full.u) < 1e-6


@pytest.fixture(scope="module")
def noisy():
    sys = random_system(4, 2, 2, seed=3)
    rng = np.random.default_rng(4)
    u = rng.uniform(-1, 1, (300, 2))
    y, _ = simulate(sys, u, noise=0.02, seed=5)
    return sys, u, y


@pytest.mark.parametrize("g_norm", ["l2", "projection"])
@pytest.mark.parametrize("slack", [None, "l2", "l1"])
def test_reduced_equals_full_with_regularisers(noisy, g_norm, slack):
    sys, u, y = noisy
    ui, yi = u[-T_INI:], y[-T_INI:]
    kw = dict(lambda_g=0.5, g_norm=g_norm, u_min=-1, u_max=1, y_max=1.5)
    if slack:
        kw.update(lambda_y=100.0, slack_norm=slack)
    a = DeePC(u, y, T_INI, N, Q=1, R=0.1, **kw)
    b = DeePC(u, y, T_INI, N, Q=1, R=0.1, formulation="full", solver="highs", **kw)
    ra, rb = a.solve(ui, yi, [1, -1]), b.solve(ui, yi, [1, -1])
    assert ra.success and rb.success
    assert a.formulation == "reduced" and b.formulation == "full"
    # daqp (default) solves the semi-definite l1-slack QP by proximal iterations: ~1e-6 accurate
    tol = 1e-5 if slack == "l1" else 1e-6
    assert rel(ra.u, rb.u) < 10 * tol
    assert_allclose(ra.cost, rb.cost, rtol=tol)
    if slack:
        assert ra.sigma_y.shape == (T_INI, 2)
        assert_allclose(ra.sigma_y, rb.sigma_y, atol=1e-5)
    # the least-norm g reproduces the trajectory
    w = np.concatenate([ui.ravel(), (yi + (ra.sigma_y if slack else 0)).ravel(), ra.u.ravel(), ra.y.ravel()])
    assert_allclose(a.H @ ra.g, w, atol=1e-6)


def test_l1_regulariser_uses_full_formulation(noisy):
    sys, u, y = noisy
    ctrl = DeePC(u, y, T_INI, N, Q=1, R=0.1, lambda_g=0.1, g_norm="l1", lambda_y=100.0, u_min=-1, u_max=1)
    assert ctrl.formulation == "full" and ctrl.solver == "ipm"
    res = ctrl.solve(u[-T_INI:], y[-T_INI:], [1, -1])
    assert res.success
    # l1 promotes sparsity: many g entries are (numerically) zero
    assert np.mean(np.abs(res.g) < 1e-8) > 0.5
    with pytest.raises(ValueError, match="l1"):
        DeePC(u, y, T_INI, N, Q=1, R=0.1, lambda_g=0.1, g_norm="l1", formulation="reduced")


def test_regularised_size_independent_of_data_length(noisy):
    sys, u, y = noisy
    uu = np.vstack([u] * 4)
    yy = np.vstack([y] * 4) + 0.02 * np.random.default_rng(0).standard_normal((len(u) * 4, 2))
    a = DeePC(u, y, T_INI, N, 1, 0.1, lambda_g=1.0)
    b = DeePC(uu, yy, T_INI, N, 1, 0.1, lambda_g=1.0)
    assert b.n_columns > 3 * a.n_columns
    assert a.n_variables == b.n_variables


# -- bad input ---------------------------------------------------------------------

def test_unknown_keyword_rejected(lti_data):
    sys, u, y = lti_data
    with pytest.raises(TypeError, match="lambda_q"):
        DeePC(u, y, T_INI, N, 1, 1, lambda_q=1.0)
    with pytest.raises(TypeError, match="lambda_g"):
        LinearMPC(sys, N, 1, 1, lambda_g=1.0)


@pytest.mark.parametrize("what, msg", [
    ("nan", "NaN"), ("inf", "inf"), ("shape", "samples"), ("long", "longer than"),
    ("short", "too little data"), ("pe", "persistently exciting"), ("bounds", "inconsistent bounds"),
    ("Q", "Q"), ("norm", "g_norm"), ("exo", "exogenous")])
def test_bad_construction(lti_data, what, msg):
    sys, u, y = lti_data
    u, y = u.copy(), y.copy()
    kw = {}
    if what == "nan":
        u[3, 0] = np.nan
    elif what == "inf":
        y[3, 0] = np.inf
    elif what == "shape":
        y = y[:-1]
    elif what == "long":
        u, y = u[:10], y[:10]
    elif what == "short":
        u, y = u[:40], y[:40]
    elif what == "pe":
        u[:, 1] = u[:, 0]
        y, _ = simulate(sys, u)
    elif what == "bounds":
        kw = dict(u_min=[0, 1], u_max=[1, 0])
    elif what == "norm":
        kw = dict(g_norm="l3", lambda_g=1)
    elif what == "exo":
        kw = dict(exogenous=[5])
    Q = np.array([[1, 2], [2, 1]]) if what == "Q" else 1.0
    with pytest.raises(ValueError, match=msg):
        DeePC(u, y, T_INI, N, Q, 1.0, **kw)


def test_not_pe_can_be_downgraded_to_warning(lti_data):
    sys, u, y = lti_data
    u = u.copy()
    u[:, 1] = 0.0
    y, _ = simulate(sys, u)
    with pytest.warns(RuntimeWarning, match="persistently"):
        DeePC(u, y, T_INI, N, 1, 1, pe_check="warn")


@pytest.mark.parametrize("arg, msg", [("u_ini", "u_ini"), ("y_ini", "y_ini"), ("y_ref", "y_ref"),
                                      ("d", "exogenous"), ("nan", "NaN")])
def test_bad_solve_arguments(lti_data, arg, msg):
    sys, u, y = lti_data
    ctrl = DeePC(u, y, T_INI, N, 1, 1)
    ui, yi, yref, d = u[-T_INI:], y[-T_INI:], np.zeros(2), None
    if arg == "u_ini":
        ui = ui[:-1]
    elif arg == "y_ini":
        yi = yi[:, :1]
    elif arg == "y_ref":
        yref = np.zeros((N + 1, 2))
    elif arg == "d":
        d = np.zeros((N, 1))
    elif arg == "nan":
        yi = yi.copy()
        yi[0, 0] = np.nan
    with pytest.raises(ValueError, match=msg):
        ctrl.solve(ui, yi, yref, d=d)


def test_infeasible_problem_reports_failure(lti_data, solver):
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    if not SOLVERS[solver].detects_infeasibility:
        pytest.skip(f"{solver} does not report infeasibility")  # none in the table today
    # outputs forced to stay in a tiny band the inputs cannot reach: infeasible
    ctrl = DeePC(u, y, T_INI, N, 1, 1, u_min=-1e-3, u_max=1e-3, y_min=5.0, y_max=6.0, solver=solver)
    res = ctrl.solve(ui, yi, [5.5, 5.5])
    assert not res.success
    assert res.status
    # the controller recovers on the next, feasible, problem
    ok = DeePC(u, y, T_INI, N, 1, 1, solver=solver)
    assert ok.solve(ui, yi, [0.1, 0.1]).success


@pytest.mark.parametrize("kw", [dict(lambda_g=0.5, g_norm="projection", lambda_y=10.0),
                                dict(lambda_g=0.5, g_norm="l1", lambda_y=10.0, slack_norm="l1"),
                                dict(hold=2, exogenous=[1])])
def test_assembled_qp_matches_symbolic_objective(noisy, kw):
    # reference path: the CasADi expression of the objective against the assembled matrices
    sys, u, y = noisy
    qp = DeePC(u, y, T_INI, N, Q=[1, 3], R=0.2, **kw).qp
    rng = np.random.default_rng(0)
    for _ in range(3):
        x, p = rng.standard_normal(qp.nx), rng.standard_normal(qp.np)
        assert_allclose(qp.objective(x, p), qp.evaluate(x, p), rtol=1e-9)


def test_upper_tracking_penalises_only_excess(lti_data, solver):
    # with the reference far above what the plant does, one-sided tracking costs nothing:
    # the inputs stay at their reference; two-sided tracking pulls the outputs up
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    kw = dict(Q=1, R=0.1, u_min=-0.5, u_max=0.5, solver=solver)
    up = DeePC(u, y, T_INI, N, tracking="upper", **kw).solve(ui, yi, [50.0, 50.0])
    two = DeePC(u, y, T_INI, N, **kw).solve(ui, yi, [50.0, 50.0])
    assert up.success and two.success
    # (the y variables carry no curvature here: daqp solves it by proximal iterations, ~1e-5)
    assert np.abs(up.u).max() < 1e-4 and np.abs(two.u).max() > 0.1
    # with the reference below the outputs it agrees with MPC using the same tracking
    m = LinearMPC(sys, N, tracking="upper", **kw).solve(ui, yi, [-0.2, -0.2])
    d = DeePC(u, y, T_INI, N, tracking="upper", **kw).solve(ui, yi, [-0.2, -0.2])
    assert rel(d.u, m.u) < 100 * tol_for(solver)
    with pytest.raises(ValueError, match="tracking"):
        DeePC(u, y, T_INI, N, tracking="lower", **kw)


def test_lazy_output_bounds_give_the_same_optimum(noisy):
    # full-rank data: y is free but for its bounds; the QP is first solved with y condensed out
    sys, u, y = noisy
    ui, yi = u[-T_INI:], y[-T_INI:]
    kw = dict(Q=1, R=0.1, u_min=-1, u_max=1, lambda_g=0.5, lambda_y=100.0)
    for y_max in (50.0, 0.3):  # inactive, then active at the optimum
        lazy = DeePC(u, y, T_INI, N, y_max=y_max, **kw)
        ref = DeePC(u, y, T_INI, N, y_max=y_max, formulation="full", solver="highs", **kw)
        a, b = lazy.solve(ui, yi, [1, 1]), ref.solve(ui, yi, [1, 1])
        assert lazy.n_solver_variables < lazy.n_variables  # y condensed out of the first QP
        assert a.success and b.success
        assert a.y.max() <= y_max + 1e-8
        assert rel(a.u, b.u) < 1e-5
        assert_allclose(a.cost, b.cost, rtol=1e-6)


@pytest.mark.parametrize("cls", ["deepc", "mpc"])
def test_soft_output_bounds(lti_data, cls):
    """Soft bounds: an infeasible hard problem becomes solvable, and inactive bounds change nothing."""
    sys, u, y = lti_data
    ui, yi = window(sys, u)

    def make(**kw):
        if cls == "deepc":
            return DeePC(u, y, T_INI, N, 1, 1, **kw)
        return LinearMPC(sys, N, 1, 1, **kw)

    tight = dict(u_min=-1e-3, u_max=1e-3, y_min=5.0, y_max=6.0)
    assert not make(**tight).solve(ui, yi, [5.5, 5.5]).success
    res = make(y_soft=100.0, **tight).solve(ui, yi, [5.5, 5.5])
    assert res.success
    assert res.y.min() < 5.0 - 1e-3  # the lower bound is violated, as it must be
    assert np.abs(res.u).max() <= 1e-3 + 1e-9  # input bounds stay hard
    loose = dict(u_min=-0.4, u_max=0.4, y_min=-50.0, y_max=50.0)
    hard, soft = make(**loose).solve(ui, yi, [1.0, -1.0]), make(y_soft=10.0, **loose).solve(ui, yi, [1.0, -1.0])
    assert hard.success and soft.success
    assert_allclose(soft.u, hard.u, atol=1e-6)
    assert_allclose(soft.cost, hard.cost, rtol=1e-6)
    # an active bound: with a weight above its multiplier the penalty is exact (the hard solution)
    active = dict(u_min=-0.4, u_max=0.4, y_min=-2.0, y_max=0.8)
    hard = make(**active).solve(ui, yi, [1.0, -1.0])
    soft = make(y_soft=1e3, **active).solve(ui, yi, [1.0, -1.0])
    assert hard.success and soft.success and hard.y.max() > 0.8 - 1e-6
    assert_allclose(soft.u, hard.u, atol=1e-6)
    assert soft.y.max() <= 0.8 + 1e-6
    for bad in (-1.0, "abc", True, np.inf):
        with pytest.raises(ValueError, match="y_soft"):
            make(y_soft=bad)


@pytest.mark.parametrize("cls", ["deepc", "mpc"])
def test_tracking_mode_per_output(lti_data, cls):
    """Output 0 tracked from above only, output 1 on both sides."""
    sys, u, y = lti_data
    ui, yi = window(sys, u)

    def make(**kw):
        base = dict(R=0.1, u_min=-0.5, u_max=0.5)
        if cls == "deepc":
            return DeePC(u, y, T_INI, N, **base, **kw)
        return LinearMPC(sys, N, **base, **kw)

    ref = [50.0, 0.3]  # output 0 stays far below 50: its upper-only term never acts
    mixed = make(Q=[1.0, 2.0], tracking=("upper", "two_sided")).solve(ui, yi, ref)
    only1 = make(Q=[0.0, 2.0]).solve(ui, yi, ref)
    both = make(Q=[1.0, 2.0]).solve(ui, yi, ref)
    assert mixed.success and only1.success and both.success
    assert_allclose(mixed.u, only1.u, atol=1e-5)
    assert np.abs(both.u - mixed.u).max() > 1e-2  # two-sided on output 0 would pull it up
    ref = [-5.0, 0.3]  # now output 0 is above its reference: the upper term acts as two-sided
    assert_allclose(make(Q=[1.0, 2.0], tracking=("upper", "two_sided")).solve(ui, yi, ref).u,
                    make(Q=[1.0, 2.0]).solve(ui, yi, ref).u, atol=1e-5)
    for modes in (("upper", "two_sided"), "upper"):
        with pytest.raises(ValueError, match="diagonal Q"):
            make(Q=[[1.0, 0.2], [0.2, 1.0]], tracking=modes)
    for bad in (("upper",), None, 5):
        with pytest.raises(ValueError, match="tracking"):
            make(Q=1.0, tracking=bad)


def _delta_reference(sys, ui, yi, yref, Q, R, Rd, u_prev):
    """Unconstrained optimum of the tracking cost plus the increment cost, by least squares."""
    Ku, Ky = LinearMPC(sys, N, Q=Q, R=R).state_estimator(T_INI)
    x = Ku @ ui.ravel() + Ky @ yi.ravel()
    O, G = prediction_matrices(*sys, N)
    m = G.shape[1] // N
    Dv = np.eye(N * m) - np.eye(N * m, k=-m)
    e0 = np.zeros(N * m)
    e0[:m] = u_prev
    sq = np.sqrt
    A = np.vstack([sq(Q) * G, sq(R) * np.eye(N * m), sq(Rd) * Dv])
    b = np.concatenate([sq(Q) * (np.tile(yref, N) - O @ x), np.zeros(N * m), sq(Rd) * e0])
    return np.linalg.lstsq(A, b, rcond=None)[0].reshape(N, m)


@pytest.mark.parametrize("cls", ["deepc", "mpc"])
def test_input_increment_cost(lti_data, solver, cls):
    """R_delta adds sum_k ||u_k - u_{k-1}||^2 with u_{-1} the last applied input: checked against least squares."""
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    yref = np.array([1.0, -1.0])

    def make(**kw):
        if cls == "deepc":
            return DeePC(u, y, T_INI, N, Q=1.0, R=0.1, solver=solver, **kw)
        return LinearMPC(sys, N, Q=1.0, R=0.1, solver=solver, **kw)

    ref = _delta_reference(sys, ui, yi, yref, 1.0, 0.1, 5.0, ui[-1])
    res = make(R_delta=5.0).solve(ui, yi, yref)
    assert res.success
    assert rel(res.u, ref) < tol_for(solver)
    plain = make().solve(ui, yi, yref)
    # the first move from the last input is smaller with the increment cost
    assert np.abs(res.u[0] - ui[-1]).max() < np.abs(plain.u[0] - ui[-1]).max()
    if cls == "mpc":
        up = np.array([0.3, -0.2])
        res = make(R_delta=5.0).solve(ui, yi, yref, u_prev=up)
        assert rel(res.u, _delta_reference(sys, ui, yi, yref, 1.0, 0.1, 5.0, up)) < tol_for(solver)


def test_input_increment_cost_bad_input(lti_data):
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    ctrl = LinearMPC(sys, N, Q=1.0, R=0.1, R_delta=1.0)
    x0 = np.zeros(sys[0].shape[0])
    with pytest.raises(ValueError, match="R_delta > 0 needs the last applied input"):
        ctrl.solve(y_ref=[0.0, 0.0], x0=x0)
    with pytest.raises(ValueError, match="u_prev must have 2 entries"):
        ctrl.solve(y_ref=[0.0, 0.0], x0=x0, u_prev=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="u_prev contains NaN"):
        ctrl.solve(y_ref=[0.0, 0.0], x0=x0, u_prev=[np.nan, 0.0])
    for bad in (-1.0, [1.0, -2.0], np.nan):
        with pytest.raises(ValueError, match="R_delta"):
            DeePC(u, y, T_INI, N, Q=1.0, R=0.1, R_delta=bad)
    # with exogenous inputs the weight may be given for all inputs or the chosen ones only
    ctrl = DeePC(u, y, T_INI, N, Q=1.0, R=0.1, R_delta=[2.0, 0.0], exogenous=[1])
    assert_allclose(ctrl.R_delta, [[2.0]])


@pytest.mark.parametrize("cls", ["deepc", "mpc"])
def test_below_weight_interpolates_upper_and_two_sided(lti_data, cls):
    """``below_weight`` w: w Q (y - r)^2 below the reference, Q (y - r)^2 above it."""
    sys, u, y = lti_data
    ui, yi = window(sys, u)

    def make(**kw):
        base = {**dict(Q=[1.0, 2.0], R=0.1, u_min=-0.5, u_max=0.5), **kw}
        if cls == "deepc":
            return DeePC(u, y, T_INI, N, **base)
        return LinearMPC(sys, N, **base)

    below = [3.0, 3.0]  # both outputs stay below: the term is w times the two-sided one
    w1 = make(tracking="upper", below_weight=1.0).solve(ui, yi, below)
    two = make().solve(ui, yi, below)
    assert w1.success and two.success
    assert_allclose(w1.u, two.u, atol=1e-5)
    quarter = make(tracking="upper", below_weight=0.25).solve(ui, yi, below)
    assert_allclose(quarter.u, make(Q=[0.25, 0.5]).solve(ui, yi, below).u, atol=1e-5)
    up = make(tracking="upper").solve(ui, yi, below)
    assert np.abs(up.u).max() < 1e-4 < np.abs(quarter.u).max() < np.abs(two.u).max()
    above = [-5.0, -5.0]  # above the reference the full weight acts, whatever w
    assert_allclose(make(tracking="upper", below_weight=0.25).solve(ui, yi, above).u,
                    make().solve(ui, yi, above).u, atol=1e-5)
    for bad in (-0.1, 1.5, np.nan, "half", True):
        with pytest.raises(ValueError, match="below_weight"):
            make(tracking="upper", below_weight=bad)
    with pytest.raises(ValueError, match="none is"):  # no output tracked 'upper': the weight would do nothing
        make(below_weight=0.5)
    # mixed modes: the weight acts on the 'upper' output alone
    mixed = make(tracking=("upper", "two_sided"), below_weight=0.25).solve(ui, yi, below)
    assert_allclose(mixed.u, make(Q=[0.25, 2.0]).solve(ui, yi, below).u, atol=1e-5)


@pytest.mark.parametrize("cls", ["deepc", "mpc"])
def test_linear_output_cost_shifts_the_reference(lti_data, cls):
    """``y_linear`` c: Q (y - r)^2 + c y = Q (y - (r - c / 2Q))^2 + const, so the economic term on
    the two-sided cost is a shifted reference, the cost differing by that constant."""
    sys, u, y = lti_data
    ui, yi = window(sys, u)
    Q, c, r = np.array([1.0, 2.0]), np.array([0.4, -0.6]), np.array([0.3, -0.2])

    def make(**kw):
        base = {**dict(Q=Q, R=0.1, u_min=-0.5, u_max=0.5), **kw}
        if cls == "deepc":
            return DeePC(u, y, T_INI, N, **base)
        return LinearMPC(sys, N, **base)

    econ = make(y_linear=c).solve(ui, yi, r)
    shifted = make().solve(ui, yi, r - c / (2 * Q))
    plain = make().solve(ui, yi, r)
    assert econ.success and shifted.success
    assert_allclose(econ.u, shifted.u, atol=1e-5)
    assert_allclose(econ.y, shifted.y, atol=1e-5)
    assert np.abs(econ.u - plain.u).max() > 1e-2  # the term acts
    assert_allclose(econ.cost - shifted.cost, N * np.sum(c * r - c ** 2 / (4 * Q)), rtol=1e-5, atol=1e-6)
    # a scalar weighs every output alike; 0 is the default cost
    assert_allclose(make(y_linear=0.4).solve(ui, yi, r).u, make().solve(ui, yi, r - 0.4 / (2 * Q)).u, atol=1e-5)
    assert_allclose(make(y_linear=0.0).solve(ui, yi, r).u, plain.u, atol=1e-9)
    for bad, why in (([1.0, 2.0, 3.0], "2 entries"), ([np.nan, 0.0], "NaN"), ([np.inf, 0.0], "finite"),
                     ("abc", "numbers")):
        with pytest.raises(ValueError, match=f"y_linear.*{why}|{why}.*y_linear" if why != "NaN" else "y_linear contains NaN"):
            make(y_linear=bad)
    # the side a weight pushes its output towards must be held: a bound or a tracking cost there
    with pytest.raises(ValueError, match=r"pushes output\(s\) \[0\] towards a side with no bound"):
        make(tracking="upper", y_linear=[0.4, 0.0])  # nothing costs output 0 going down
    with pytest.raises(ValueError, match=r"pushes output\(s\) \[1\]"):
        make(Q=[1.0, 0.0], y_linear=[0.0, -0.6])  # nor output 1 going up
    for held in (dict(y_min=-1.0), dict(below_weight=0.5)):
        assert make(tracking="upper", y_linear=[0.4, 0.0], **held).solve(ui, yi, r).success
    assert make(Q=[1.0, 0.0], y_linear=[0.0, -0.6], y_max=1.0).solve(ui, yi, r).success
