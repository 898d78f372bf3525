"""Tests for identification.sysid."""
import control
import numpy as np
import pytest

from identification.sysid import (
    arx, estimate_initial_state, estimate_lag, estimate_order, markov_parameters,
    minimal_realization, n4sid, nrmse, predict, prediction_error, simulate,
)


def _system(seed, n, m=2, p=2, strictly_proper=False):
    np.random.seed(seed)  # control.drss draws from NumPy's global generator
    sys = control.drss(n, p, m, strictly_proper=strictly_proper)
    # keep it comfortably stable so 1e-6 comparisons are well conditioned
    rho = np.max(np.abs(np.linalg.eigvals(sys.A)))
    if rho > 0.95:
        sys = control.ss(sys.A * 0.95 / rho, sys.B, sys.C, sys.D, True)
    return sys


def _data(sys, T, seed, noise=0.0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((T, sys.ninputs))
    y = simulate(sys, u, rng.standard_normal(sys.nstates))
    return u, y + noise * rng.standard_normal(y.shape) * y.std(axis=0)


def _rel(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


CASES = [(0, 3), (1, 4), (2, 4), (3, 3)]


@pytest.mark.parametrize("seed,n", CASES)
def test_arx_recovers_markov_parameters_and_outputs(seed, n):
    sys = _system(seed, n)
    u, y = _data(sys, 300, seed + 10)
    res = arx(u, y, na=n, nb=n, direct=True)
    assert res.A.shape == (n, 2, 2) and res.B.shape == (n, 2, 2) and res.D.shape == (2, 2)
    assert np.all(res.fit < 1e-8)
    ss = res.to_state_space()
    assert ss.dt == 1.0 and ss.nstates == 4 * n
    assert _rel(markov_parameters(ss, 10), markov_parameters(sys, 10)) < 1e-6
    # outputs on fresh data, state estimated from the first samples
    u2, y2 = _data(sys, 100, seed + 99)
    y_hat = predict(ss, u2[2 * n:], u2[: 2 * n], y2[: 2 * n])
    assert _rel(y_hat, y2[2 * n:]) < 1e-6
    mini = res.to_state_space(minimal=True)
    assert mini.nstates == n
    assert _rel(markov_parameters(mini, 10), markov_parameters(sys, 10)) < 1e-6


def test_arx_strictly_proper_without_direct_term_and_trajectory_lists():
    sys = _system(5, 3, strictly_proper=True)
    parts = [_data(sys, 80, k) for k in range(4)]
    res = arx([p[0] for p in parts], [p[1] for p in parts], na=3, nb=3, dt=0.5)
    assert res.n_equations == 4 * (80 - 3)
    assert len(res.residuals) == 4
    ss = res.to_state_space()
    assert ss.dt == 0.5
    assert np.allclose(ss.D, 0)
    assert _rel(markov_parameters(ss, 10), markov_parameters(sys, 10)) < 1e-6
    # one-step predictions agree with the data
    pred = res.predict_one_step(parts[0][0], parts[0][1])[0]
    assert _rel(pred, parts[0][1][3:]) < 1e-8


def test_arx_regressors_do_not_cross_boundaries():
    sys = _system(6, 3, strictly_proper=True)
    (u1, y1), (u2, y2) = _data(sys, 60, 1), _data(sys, 60, 2)
    separate = arx([u1, u2], [y1, y2], 3, 3)
    glued = arx(np.vstack([u1, u2]), np.vstack([y1, y2]), 3, 3)
    assert np.all(separate.fit < 1e-8)
    assert np.any(glued.fit > 1e-6)  # the glued data contain a spurious jump


def test_arx_ridge_and_noisy_data():
    sys = _system(1, 4)
    u, y = _data(sys, 3000, 3, noise=0.01)
    res = arx(u, y, 6, 6, direct=True, ridge=1e-6)
    assert _rel(markov_parameters(res.to_state_space(), 10), markov_parameters(sys, 10)) < 0.05
    assert np.all(res.fit < 0.05)


@pytest.mark.parametrize("seed,n", CASES)
def test_n4sid_noise_free(seed, n):
    sys = _system(seed, n)
    u, y = _data(sys, 400, seed + 20)
    est = n4sid(u, y, n, dt=2.0)
    assert est.nstates == n and est.dt == 2.0
    assert _rel(markov_parameters(est, 10), markov_parameters(sys, 10)) < 1e-6
    u2, y2 = _data(sys, 120, seed + 7)
    x0 = estimate_initial_state(est, u2[:10], y2[:10])
    assert _rel(simulate(est, u2, x0), y2) < 1e-6
    pe = prediction_error(est, u2, y2, horizon=20)
    assert pe.n_windows > 0 and np.all(pe.nrmse < 1e-6)


def test_n4sid_several_trajectories_and_noise():
    sys = _system(2, 4)
    parts = [_data(sys, 1500, k, noise=0.02) for k in range(3)]
    est = n4sid([p[0] for p in parts], [p[1] for p in parts], 4, horizon=10)
    assert _rel(markov_parameters(est, 10), markov_parameters(sys, 10)) < 0.05
    u2, y2 = _data(sys, 500, 77)
    assert np.all(prediction_error(est, u2, y2, 20).nrmse < 0.05)


def test_order_and_lag_estimation_noise_free():
    for seed, n in CASES:
        sys = _system(seed, n)
        u, y = _data(sys, 400, seed)
        w = np.hstack([u, y])
        est = estimate_order(w, depth=8, n_inputs=2)
        assert est.order == n
        assert est.rank == 2 * 8 + n
        assert est.singular_values.shape == (32,)
        assert estimate_order(w, depth=8, n_inputs=2, tol=1e-9).order == n
        lag = estimate_lag(w, n_inputs=2, max_depth=6)
        assert lag.order == n and 1 <= lag.lag <= n
    # autonomous response: rank of the output Hankel matrix is n
    sys = _system(0, 3)
    y = simulate(sys, np.zeros((200, 2)), np.ones(3))
    assert estimate_order(y, depth=10).order == 3


def test_minimal_realization_and_nrmse():
    sys = _system(4, 3)
    big = control.append(sys, control.ss(np.eye(2) * 0.5, np.zeros((2, 0)), np.zeros((0, 2)),
                                         np.zeros((0, 0)), True))
    assert big.nstates == 5
    big = control.ss(big.A, big.B, big.C, big.D, True)
    assert minimal_realization(big).nstates == 3
    assert np.allclose(nrmse(np.array([[1.0], [3.0]]), np.array([[1.0], [3.0]])), 0)


def test_errors():
    sys = _system(0, 3)
    u, y = _data(sys, 50, 0)
    with pytest.raises(ValueError, match="too little data"):
        arx(u[:10], y[:10], 3, 3)
    with pytest.raises(ValueError, match="NaN"):
        y_bad = y.copy()
        y_bad[5, 1] = np.nan
        arx(u, y_bad, 2, 2)
    with pytest.raises(ValueError, match="samples"):
        arx(u, y[:-1], 2, 2)
    with pytest.raises(ValueError, match="dimensions"):
        arx(u[:, :, None], y, 2, 2)
    with pytest.raises(ValueError, match="trajectories"):
        arx([u, u], [y], 2, 2)
    with pytest.raises(ValueError, match="nb"):
        arx(u, y, 2, 0)
    with pytest.raises(ValueError, match="ridge"):
        arx(u, y, 2, 2, ridge=-1)
    with pytest.raises(ValueError, match="too little data"):
        n4sid(u[:30], y[:30], 3)
    with pytest.raises(ValueError, match="horizon"):
        n4sid(u, y, 4, horizon=2)
    with pytest.raises(ValueError, match="NaN"):
        n4sid(u, np.full_like(y, np.nan), 3)
    with pytest.raises(ValueError, match="signals"):
        simulate(sys, np.zeros((10, 3)))
    with pytest.raises(ValueError, match="long enough"):
        prediction_error(sys, u[:5], y[:5], horizon=10)
