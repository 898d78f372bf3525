"""Shared fixtures: random stable LTI systems and noise-free / noisy data from them."""
import numpy as np
import pytest

from toolbox import available_solvers


def random_system(n=4, m=2, p=2, seed=0, direct=False):
    """A random stable, controllable and observable discrete-time system (A, B, C, D)."""
    rng = np.random.default_rng(seed)
    while True:
        A = rng.standard_normal((n, n))
        A *= 0.8 / max(abs(np.linalg.eigvals(A)))
        B = rng.standard_normal((n, m))
        C = rng.standard_normal((p, n))
        D = rng.standard_normal((p, m)) * 0.3 if direct else np.zeros((p, m))
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
        obsv = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
        if np.linalg.matrix_rank(ctrb) == n and np.linalg.matrix_rank(obsv) == n:
            return A, B, C, D


def simulate(sys, u, x0=None, noise=0.0, seed=0):
    """Simulate y(k) = C x(k) + D u(k), x(k+1) = A x(k) + B u(k); returns (y, x_final)."""
    A, B, C, D = sys
    rng = np.random.default_rng(seed)
    x = np.zeros(A.shape[0]) if x0 is None else np.asarray(x0, float)
    ys = []
    for uk in u:
        ys.append(C @ x + D @ uk)
        x = A @ x + B @ uk
    y = np.array(ys)
    if noise:
        y = y + noise * rng.standard_normal(y.shape)
    return y, x


@pytest.fixture(scope="session")
def lti_data():
    """Noise-free data of a 2-input, 2-output, order-4 system."""
    sys = random_system(4, 2, 2, seed=3, direct=True)
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (400, 2))
    y, _ = simulate(sys, u)
    return sys, u, y


SOLVER_NAMES = available_solvers()


@pytest.fixture(params=SOLVER_NAMES)
def solver(request):
    """Every supported QP plugin that loads in this CasADi build."""
    return request.param
