"""The hot-started DAQP workspace against CasADi's daqp plugin (the reference path)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system, simulate
from toolbox import DeePC, LinearMPC, available_solvers, closed_loop
from toolbox.native import DaqpWorkspace
from models import LTIPlant

pytestmark = pytest.mark.skipif("daqp-native" not in available_solvers(), reason="daqp package not installed")


def random_qp(rng, n=8, nc=3):
    M = rng.standard_normal((n, n))
    return M @ M.T + n * np.eye(n), rng.standard_normal((nc, n))


def test_workspace_sequence_matches_cold_solves():
    """A hot-started sequence of QPs (same H, A; new g and bounds) gives each cold solution."""
    import casadi as ca

    rng = np.random.default_rng(0)
    H, A = random_qp(rng)
    ws = DaqpWorkspace(H, A)
    ref = ca.conic("r", "daqp", {"h": ca.Sparsity.dense(8, 8), "a": ca.Sparsity.dense(3, 8)},
                   {"error_on_fail": False})
    iters = []
    for k in range(30):
        g = 5 * rng.standard_normal(8)
        lbx, ubx = -np.ones(8), np.ones(8)
        lba, uba = np.array([-np.inf, -0.5, 0.2]), np.array([0.5, np.inf, 0.2])  # one equality row
        sol = ws(g=g, lbx=lbx, ubx=ubx, lba=lba, uba=uba)
        assert ws.stats()["success"]
        iters.append(ws.stats()["iter_count"])
        r = ref(h=H, g=g, a=A, lbx=lbx, ubx=ubx, lba=lba, uba=uba)
        assert_allclose(sol["x"], np.asarray(r["x"]).ravel(), atol=1e-8)
        assert_allclose(sol["cost"], float(r["cost"]), rtol=1e-9, atol=1e-9)
        assert_allclose(A[2] @ sol["x"], 0.2, atol=1e-9)
    # hot start: DAQP is set up once, and later solves start from the previous active set
    assert ws.is_set_up and ws.setups == 1
    ws(g=g, lbx=lbx, ubx=ubx, lba=lba, uba=uba)
    assert ws.setups == 1 and ws.stats()["iter_count"] <= 1  # the same QP again: nothing to do


def test_workspace_handles_changing_equalities_empty_a_and_semidefinite():
    import casadi as ca

    rng = np.random.default_rng(5)
    H, _ = random_qp(rng, n=5, nc=0)
    ws = DaqpWorkspace(H, np.zeros((0, 5)))
    ref = ca.conic("r", "daqp", {"h": ca.Sparsity.dense(5, 5), "a": ca.Sparsity(0, 5)}, {"error_on_fail": False})
    for k in range(4):  # bounds that become equalities and back (the workspace is set up again)
        g = rng.standard_normal(5)
        lbx, ubx = -np.ones(5), np.ones(5)
        if k % 2:
            lbx[1] = ubx[1] = 0.3
        sol = ws(g=g, lbx=lbx, ubx=ubx)
        r = ref(h=H, g=g, lbx=lbx, ubx=ubx)
        assert ws.stats()["success"]
        assert_allclose(sol["x"], np.asarray(r["x"]).ravel(), atol=1e-9)
    Hs = np.diag([1.0, 1.0, 0.0])  # semi-definite: DAQP's proximal iterations
    ws = DaqpWorkspace(Hs, np.zeros((0, 3)), {"eps_prox": 1e-6})
    sol = ws(g=np.array([-1.0, 0.5, 1.0]), lbx=-2 * np.ones(3), ubx=2 * np.ones(3))
    assert ws.stats()["success"]
    assert_allclose(sol["x"], [1.0, -0.5, -2.0], atol=1e-5)
    with pytest.raises(ValueError, match="lower above upper"):
        ws(g=np.zeros(3), lbx=np.ones(3), ubx=np.zeros(3))
    with pytest.raises(ValueError, match="g must have 3"):
        ws(g=np.zeros(4))


def test_workspace_reports_infeasible_and_recovers():
    rng = np.random.default_rng(1)
    H, A = random_qp(rng, n=4, nc=1)
    ws = DaqpWorkspace(H, A)
    box = dict(lbx=-np.ones(4), ubx=np.ones(4))
    big = 10 * np.abs(A).sum()
    ws(g=np.zeros(4), lba=[big], uba=[np.inf], **box)  # A x >= big is out of the box
    assert not ws.stats()["success"] and ws.stats()["return_status"] == "infeasible"
    assert not ws.is_set_up  # the failed working set is dropped
    g = 0.1 * np.ones(4)  # small enough that the unconstrained optimum is inside the box
    sol = ws(g=g, lba=[-np.inf], uba=[np.inf], **box)  # the next QP is solved again
    assert ws.stats()["success"]
    x_free = np.linalg.solve(H, -g)
    assert np.all(np.abs(x_free) < 1)
    assert_allclose(sol["x"], x_free, atol=1e-10)


def test_workspace_rejects_unknown_option_and_bad_shapes():
    H, A = random_qp(np.random.default_rng(2), n=3, nc=1)
    with pytest.raises(ValueError, match="unknown daqp option"):
        DaqpWorkspace(H, A, {"eps_proxx": 1e-6})
    with pytest.raises(ValueError, match="columns"):
        DaqpWorkspace(H, np.ones((1, 4)))
    with pytest.raises(ValueError, match="iter_limit"):
        DaqpWorkspace(H, A, {"iter_limit": "many"})
    with pytest.raises(ValueError, match="unknown daqp option"):
        u = np.random.default_rng(3).uniform(-1, 1, (60, 1))
        DeePC(u, np.cumsum(u, axis=0), 2, 3, Q=1, R=1, solver="daqp-native",
              solver_options={"bogus": 1}).setup()


@pytest.mark.parametrize("g_norm", ["l2", "projection"])
def test_closed_loop_matches_casadi_daqp(g_norm):
    """Same closed loop, step by step, with the native workspace and with CasADi's plugin."""
    sys = random_system(4, 2, 2, seed=5)
    rng = np.random.default_rng(4)
    u = rng.uniform(-1, 1, (300, 2))
    y, _ = simulate(sys, u, noise=1e-3, seed=4)
    records = {}
    for solver in ("daqp-native", "daqp"):
        ctrl = DeePC(u, y, 4, 10, Q=1, R=0.1, u_min=-0.5, u_max=0.5, y_min=-0.3, y_max=0.3,
                     lambda_g=0.1, g_norm=g_norm, lambda_y=1e3, solver=solver)
        plant = LTIPlant(sys, measurement_noise=1e-3, u_min=-0.5, u_max=0.5, seed=1)
        records[solver] = closed_loop(plant, ctrl, 25, y_ref=np.array([0.25, -0.25]), progress=False)
    a, b = records["daqp-native"], records["daqp"]
    assert a.failures == 0 and b.failures == 0
    assert_allclose(a.u, b.u, atol=1e-6)
    assert_allclose(a.y, b.y, atol=1e-6)


def test_mpc_uses_native_by_default_and_agrees():
    sys = random_system(3, 1, 1, seed=8)
    m1 = LinearMPC(sys, 8, Q=1, R=0.1, u_min=-0.2, u_max=0.2)
    m2 = LinearMPC(sys, 8, Q=1, R=0.1, u_min=-0.2, u_max=0.2, solver="daqp")
    assert m1.solver == "daqp-native"
    x0 = np.array([1.0, -0.5, 0.2])
    r1, r2 = m1.solve(None, None, [0.5], x0=x0), m2.solve(None, None, [0.5], x0=x0)
    assert r1.success and r2.success
    assert_allclose(r1.u, r2.u, atol=1e-8)
