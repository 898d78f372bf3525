"""The receding-horizon loop on LTI plants: tracking, fallback, record."""
import logging

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system
from models import LTIPlant
from toolbox import ConstantController, DeePC, LinearMPC, closed_loop


def collect(plant, T, amplitude=1.0, seed=0):
    rng = np.random.default_rng(seed)
    plant.reset(seed)
    u = rng.uniform(-amplitude, amplitude, (T, plant.n_inputs))
    d, y = [], []
    for uk in u:
        d.append(plant.exogenous())
        y.append(plant.step(uk))
    return np.hstack([u, np.array(d).reshape(T, -1)]), np.array(y)


def test_lti_plant_interface_and_noise_determinism():
    sys = random_system(3, 2, 1, seed=1)
    plant = LTIPlant(sys, dt=2.0, measurement_noise=0.1, seed=4, u_min=-1, u_max=1)
    assert (plant.n_inputs, plant.n_exogenous, plant.n_outputs, plant.dt) == (2, 0, 1, 2.0)
    u1, y1 = collect(plant, 20, seed=3)
    u2, y2 = collect(plant, 20, seed=3)
    assert_allclose(y1, y2)
    with pytest.raises(ValueError, match="above its bound"):
        plant.step([2.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        plant.step([0.0])


def test_regularised_deepc_tracks_setpoint_on_noisy_plant():
    sys = random_system(4, 2, 2, seed=3)
    plant = LTIPlant(sys, measurement_noise=0.01, process_noise=0.002, u_min=-2, u_max=2, seed=0)
    u, y = collect(plant, 400, seed=1)
    ctrl = DeePC(u, y, T_ini=6, horizon=15, Q=10, R=0.01, u_min=-2, u_max=2,
                 lambda_g=1.0, g_norm="projection", lambda_y=1e4)
    # a reachable setpoint: the steady-state output of a constant input
    A, B, C, D = sys
    G0 = C @ np.linalg.solve(np.eye(4) - A, B) + D
    ref = G0 @ np.array([0.5, -0.3])
    res = closed_loop(plant, ctrl, 120, ref, apply=1, seed=7, progress=False)
    assert res.failures == 0 and len(res.solve_times) == 120 - 6
    err = np.abs(res.y[-30:] - ref).mean(axis=0)
    assert (err < 0.05 * np.abs(ref).max() + 0.02).all(), err
    assert res.u.min() >= -2 - 1e-9 and res.u.max() <= 2 + 1e-9
    assert res.controlled[6:].all() and not res.controlled[:6].any()


def test_loop_with_exogenous_input_and_hold_equals_mpc():
    sys = random_system(3, 3, 1, seed=8)
    dsig = lambda k: np.array([0.3 * np.sin(0.2 * k)])
    # data: a random (persistently exciting) exogenous input; loop: a smooth one
    rand = np.random.default_rng(9).uniform(-1, 1, (300, 1))
    u, y = collect(LTIPlant(sys, n_exogenous=1, exogenous_signal=rand), 300, seed=2)
    plant = LTIPlant(sys, n_exogenous=1, exogenous_signal=dsig)
    kw = dict(exogenous=plant.exogenous_indices, hold=2, u_min=-1, u_max=1)
    deepc = DeePC(u, y, 4, 8, Q=1, R=0.1, **kw)
    mpc = LinearMPC(sys, 8, Q=1, R=0.1, T_ini=4, **kw)
    r1 = closed_loop(plant, deepc, 40, [0.5], seed=0, progress=False)
    r2 = closed_loop(plant, mpc, 40, [0.5], seed=0, progress=False)
    assert plant.hold == 1
    assert_allclose(r1.u, r2.u, atol=1e-6)
    assert_allclose(r1.d[:, 0], [dsig(k)[0] for k in range(40)])


class FailingController:
    T_ini, horizon, dt, m, p = 2, 4, None, None, None

    def __init__(self):
        self.calls = 0

    def solve(self, u_ini, y_ini, y_ref, u_ref=None, d=None):
        self.calls += 1
        if self.calls % 2 == 0:
            raise RuntimeError("solver blew up")
        return ConstantController([0.25], horizon=4).solve(u_ini, y_ini, y_ref)


def test_failed_solves_fall_back_to_previous_input(caplog):
    plant = LTIPlant(random_system(2, 1, 1, seed=2), u_nominal=0.1)
    with caplog.at_level(logging.WARNING):
        res = closed_loop(plant, FailingController(), 12, [0.0], apply=1, progress=False)
    assert res.failures == 5
    assert "previous input" in caplog.text
    # warm-up uses the nominal input, then failures repeat the last applied one
    assert_allclose(res.u[:2, 0], 0.1)
    assert_allclose(res.u[2:, 0], 0.25)


def test_on_solve_sees_every_solve_with_its_sample_and_result():
    plant = LTIPlant(random_system(2, 1, 1, seed=2), u_nominal=0.1)
    seen = []
    res = closed_loop(plant, FailingController(), 12, [0.0], apply=2, progress=False,
                      on_solve=lambda k, r: seen.append((k, r)))
    assert [k for k, _ in seen] == [2, 4, 6, 8, 10]  # after the warm-up, every `apply` samples
    assert len(seen) == len(res.solve_times) == len(res.statuses)
    # the failing solves (the 2nd, 4th) hand over None, the others the controller's own result
    assert [r is None for _, r in seen] == [False, True, False, True, False]
    assert_allclose(seen[0][1].u, 0.25)
    assert res.extra == {}


def test_infeasible_deepc_in_loop_counts_failures():
    sys = random_system(2, 1, 1, seed=2)
    plant = LTIPlant(sys, u_min=-1, u_max=1, u_nominal=0.0)
    u, y = collect(plant, 100, seed=1)
    ctrl = DeePC(u, y, 3, 5, 1, 1, u_min=-1e-3, u_max=1e-3, y_min=50, y_max=60)
    res = closed_loop(plant, ctrl, 10, [55.0], apply=1, progress=False)
    assert res.failures == len(res.solve_times) == 7
    assert_allclose(res.u, 0.0)


def test_loop_rejects_bad_arguments():
    plant = LTIPlant(random_system(2, 1, 1, seed=2))
    with pytest.raises(ValueError, match="apply"):
        closed_loop(plant, ConstantController([0.0], horizon=3), 10, [0.0], apply=5, progress=False)
    with pytest.raises(ValueError, match="y_ref"):
        closed_loop(plant, ConstantController([0.0], horizon=3), 10, [0.0, 1.0], progress=False)


def test_nominal_reference_is_read_after_the_reset():
    """A SUMO plant learns its lights' own plans at reset: u_ref='nominal' and ConstantController(None) follow them."""

    class LearnsNominal(LTIPlant):
        def reset(self, seed=None):
            out = super().reset(seed)
            self.u_nominal = np.array([0.3])  # e.g. the programs' own green ratio
            return out

    sys_ = (np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]]))
    plant = LearnsNominal(sys_, u_nominal=0.5)
    rec = closed_loop(plant, ConstantController(None, horizon=2, T_ini=1), 6, [0.0], u_ref="nominal", progress=False)
    assert_allclose(rec.u[:, 0], 0.3)  # warm-up and controlled samples alike
    with pytest.raises(ValueError, match="u_ref"):
        ConstantController(None).solve(np.zeros((1, 1)), np.zeros((1, 1)), [0.0])
    with pytest.raises(ValueError, match="'nominal'"):
        closed_loop(plant, ConstantController([0.1]), 4, [0.0], u_ref="fixed", progress=False)


def test_a_callable_reference_is_read_from_the_reset_plant():
    sys_ = (np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]]))
    plant = LTIPlant(sys_, u_nominal=0.5)
    seen = []

    def ref(p):
        seen.append(float(p.u_nominal[0]))
        return p.u_nominal + 0.2
    rec = closed_loop(plant, ConstantController(None, horizon=2, T_ini=1), 6, [0.0], u_ref=ref, progress=False)
    assert seen == [0.5]  # called once, after the reset
    assert_allclose(rec.u[1:, 0], 0.7)  # ConstantController(None) applies the reference it is given
    assert_allclose(rec.u[0, 0], 0.5)  # the warm-up runs the plan
    with pytest.raises(ValueError, match=r"u_ref\(plant\) must return finite values shaped \(1,\)"):
        closed_loop(plant, ConstantController(None, horizon=2, T_ini=1), 6, [0.0], u_ref=lambda p: [0.1, 0.2],
                    progress=False)
    with pytest.raises(ValueError, match="finite"):
        closed_loop(plant, ConstantController(None, horizon=2, T_ini=1), 6, [0.0], u_ref=lambda p: [np.nan],
                    progress=False)
    with pytest.raises(ValueError, match=r"\(horizon, 1\) = \(2, 1\), got shape \(3, 1\)"):
        closed_loop(plant, ConstantController(None, horizon=2, T_ini=1), 6, [0.0], u_ref=lambda p: np.zeros((3, 1)),
                    progress=False)
