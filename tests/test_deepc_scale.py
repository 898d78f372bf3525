"""DeePC with many lights (issue 11, item 2): the fast path of many chosen inputs.

A smaller version of the city-size case (40 chosen inputs and 2 exogenous ones, 4 outputs):
the fast path (QR build, the "lowrank" interior point: see ``toolbox.deepc.LARGE``) gives the
solution of the reference path (SVD build, "daqp-native", an exact active-set solver) on every
solve of a receding-horizon sequence, every solve succeeds, and the path is picked by the
documented size rule. No timing is asserted.
"""
import numpy as np
import pytest

import toolbox.deepc as tdeepc
from models import LTIPlant
from models.lti import random_system
from toolbox import DeePC, available_solvers
from toolbox.native import LowRankBoxWorkspace

MC, NE, P, ORDER = 40, 2, 4, 8
T_INI, N = 4, 12  # 40 x 12 = 480 chosen-input variables: above LARGE (400)
T = 1100
EXO = list(range(MC, MC + NE))
BASE = dict(Q=1.0, R=0.1, u_min=0.1, u_max=0.9, exogenous=EXO, lambda_g=1.0, g_norm="projection", lambda_y=1e3)


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(5)
    demand = rng.uniform(0.2, 1.0, (T + 200, NE))
    plant = LTIPlant(random_system(n=ORDER, m=MC + NE, p=P, seed=4), n_exogenous=NE, exogenous_signal=demand,
                     u_min=0.1, u_max=0.9, u_nominal=0.5, measurement_noise=1e-2, seed=6)
    plant.reset()
    green = rng.uniform(0.1, 0.9, (T, MC))
    d, y = [], []
    for g in green:
        d.append(plant.exogenous())
        y.append(plant.step(g))
    u = np.hstack([green, np.array(d)])
    y = np.array(y)
    # windows of a receding-horizon sequence (the data's continuation) and a reference that puts
    # most inputs on a bound
    windows = []
    for k in range(8):
        j = T - 200 + 17 * k
        windows.append((u[j:j + T_INI], y[j:j + T_INI], u[j + T_INI:j + T_INI + N, MC:]))
    y_ref = y.mean(axis=0) + 1.5 * y.std(axis=0)
    return u, y, windows, y_ref


def _reference(monkeypatch, u, y, **kw):
    """The existing formulation: the size rule switched off (SVD build, daqp-native)."""
    with monkeypatch.context() as mp:
        mp.setattr(tdeepc, "LARGE", 10 ** 9)
        ctrl = DeePC(u, y, T_INI, N, **{**BASE, **kw})
        ctrl.setup()
    return ctrl


def _compare(fast, ref, windows, y_ref, u_ref=0.5):
    active = []
    for ui, yi, d in windows:
        a = fast.solve(ui, yi, y_ref, u_ref=np.full(MC + NE, u_ref), d=d)
        b = ref.solve(ui, yi, y_ref, u_ref=np.full(MC + NE, u_ref), d=d)
        assert a.success, a.status
        assert b.success, b.status
        scale_u = np.abs(b.u).max()
        scale_y = np.abs(b.y).max()
        assert np.abs(a.u - b.u).max() <= 1e-6 * scale_u, np.abs(a.u - b.u).max()
        assert np.abs(a.y - b.y).max() <= 1e-6 * scale_y, np.abs(a.y - b.y).max()
        assert abs(a.cost - b.cost) <= 1e-6 * abs(b.cost)
        assert np.abs(a.sigma_y - b.sigma_y).max() <= 1e-6 * max(np.abs(b.sigma_y).max(), 1e-3)
        uc = a.u[:, :MC]
        assert uc.min() >= 0.1 - 1e-9 and uc.max() <= 0.9 + 1e-9
        active.append(np.mean((uc <= 0.1 + 1e-7) | (uc >= 0.9 - 1e-7)))
    return active


def test_path_selection_follows_the_size_rule(case):
    u, y, _, _ = case
    ctrl = DeePC(u, y, T_INI, N, **BASE)
    assert ctrl.nv == MC * N >= tdeepc.LARGE and ctrl.large
    assert ctrl.factorization == "qr"
    ctrl.setup()
    assert ctrl.solver == "lowrank" and ctrl.qp.solver_used == "lowrank"
    assert isinstance(ctrl.qp._solver, LowRankBoxWorkspace)
    assert ctrl.qp._solver.k <= P * N  # the regulariser's rank: p * horizon
    # hold 2: 40 x 6 = 240 variables, below the rule: the lattice's path, unchanged
    small = DeePC(u, y, T_INI, N, hold=2, **BASE)
    assert not small.large and small.factorization == "svd"
    small.setup()
    assert small.solver == "daqp-native"
    # a solver given by name is kept; the build still takes the fast path
    named = DeePC(u, y, T_INI, N, solver="daqp-native", **BASE)
    assert named.factorization == "qr"
    named.setup()
    assert named.solver == "daqp-native"
    # a QP without the structure (an increment cost couples the inputs) falls back to daqp-native
    coupled = DeePC(u, y, T_INI, N, R_delta=0.05, **BASE)
    coupled.setup()
    assert coupled.solver == "daqp-native"
    assert "lowrank" not in available_solvers()  # special-purpose: not run by the solver-wide tests


def test_fast_path_matches_the_reference(case, monkeypatch):
    u, y, windows, y_ref = case
    fast = DeePC(u, y, T_INI, N, **BASE)
    ref = _reference(monkeypatch, u, y)
    assert ref.factorization == "svd" and ref.solver == "daqp-native"
    assert fast.pe_report.input_rank == ref.pe_report.input_rank
    assert fast.pe_report.io_rank == ref.pe_report.io_rank == fast.rank
    np.testing.assert_allclose(fast.pe_report.io_singular_values, ref.pe_report.io_singular_values, rtol=1e-6)
    active = _compare(fast, ref, windows, y_ref)
    assert max(active) > 0.5  # many active bounds: the hard case for an active-set method
    assert fast.solver == "lowrank"
    res = fast.solve(*windows[0][:2], y_ref, d=windows[0][2])
    np.testing.assert_allclose(fast.H @ res.g, np.concatenate([windows[0][0].reshape(-1),
                               (windows[0][1] + res.sigma_y).reshape(-1), res.u.reshape(-1), res.y.reshape(-1)]),
                               atol=1e-7)


def test_fast_path_with_output_bounds_matches_the_reference(case, monkeypatch):
    """Output bounds are imposed lazily: the second stage (bounded outputs) is low-rank too."""
    u, y, windows, y_ref = case
    y_max = y.mean(axis=0) + 0.5 * y.std(axis=0)
    fast = DeePC(u, y, T_INI, N, y_max=y_max, **BASE)
    fast.setup()
    assert [st.name for st in fast.qp._stages] == ["lowrank", "lowrank"]
    ref = _reference(monkeypatch, u, y, y_max=y_max)
    _compare(fast, ref, windows, y_ref)
    res = fast.solve(*windows[0][:2], y_ref, d=windows[0][2])
    assert res.y.max(axis=0).max() <= y_max.max() + 1e-7 and np.all(res.y <= y_max + 1e-7)


def test_lowrank_workspace_against_a_dense_reference():
    """The interior point alone, on random box QPs with a diagonal-plus-low-rank Hessian."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(3)
    for n, k in ((30, 4), (80, 10)):
        d = rng.uniform(0.1, 1.0, n)
        U = rng.standard_normal((n, k)) * 3.0
        g = rng.standard_normal(n) * 20.0
        lo, hi = np.full(n, -0.5), np.full(n, 0.5)
        lo[0], hi[1] = -np.inf, np.inf
        ws = LowRankBoxWorkspace(d, U)
        sol = ws(g=g, lbx=lo, ubx=hi)
        assert ws.stats()["success"], ws.stats()
        H = np.diag(d) + U @ U.T
        ref = minimize(lambda x: 0.5 * x @ H @ x + g @ x, np.zeros(n), jac=lambda x: H @ x + g,
                       bounds=list(zip(lo, hi)), method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12,
                                                                              "maxiter": 20000})
        assert sol["cost"] <= ref.fun + 1e-8 * abs(ref.fun)
        assert np.all(sol["x"] >= lo) and np.all(sol["x"] <= hi)
        # optimality: the projected gradient vanishes
        r = H @ sol["x"] + g
        x = sol["x"]
        pg = np.where(x <= lo, np.minimum(r, 0), np.where(x >= hi, np.maximum(r, 0), r))
        assert np.abs(pg).max() <= 1e-8 * (1 + np.abs(g).max())
        # the same QP again: the kept active set is reused and gives the same point
        again = ws(g=g, lbx=lo, ubx=hi)
        np.testing.assert_allclose(again["x"], sol["x"], atol=1e-10)
    with pytest.raises(ValueError, match="positive"):
        LowRankBoxWorkspace(np.array([1.0, 0.0]), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="unknown"):
        LowRankBoxWorkspace(np.ones(2), np.zeros((2, 1)), {"bogus": 1})
