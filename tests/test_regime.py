"""Switched DeePC (toolbox.regime.RegimeDeePC): one predictor per regime of a scheduling output."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system, simulate
from models import LTIPlant
from toolbox import DeePC, closed_loop
from toolbox import RegimeDeePC

OPTIONS = dict(Q=10.0, R=0.01, u_min=-3, u_max=3, lambda_g=0.0, lambda_y=1e6)


@pytest.fixture(scope="module")
def case():
    sys = random_system(3, 1, 2, seed=5)
    rng = np.random.default_rng(2)
    runs = []
    for k in range(3):
        u = rng.uniform(-1, 1, (150, 1))
        y, _ = simulate(sys, u)
        runs.append((u, y))
    return sys, [r[0] for r in runs], [r[1] for r in runs]


def test_each_regime_predicts_its_windows_exactly_and_the_last_sample_chooses(case):
    sys, us, ys = case
    T_ini, N = 4, 5
    edge = float(np.median(np.concatenate(ys)[:, 0]))
    ctrl = RegimeDeePC(us, ys, T_ini, N, output_index=0, edges=[edge], **OPTIONS)
    L = T_ini + N
    assert sum(ctrl.columns) == sum(len(u) - L + 1 for u in us)  # every window in exactly one regime
    assert min(ctrl.columns) >= 2 * L  # a median split leaves both sides enough columns
    rng = np.random.default_rng(7)
    seen = set()
    for trial in range(6):
        u = rng.uniform(-1, 1, (L, 1))
        y, _ = simulate(sys, u, x0=rng.standard_normal(3))
        pred = ctrl.predict(u[:T_ini], y[:T_ini], u[T_ini:])
        assert_allclose(pred, y[T_ini:], atol=1e-6)  # noise-free LTI data: each regime is exact
        assert ctrl.last_regime == int(y[T_ini - 1, 0] >= edge)
        seen.add(ctrl.last_regime)
    assert seen == {0, 1}


def test_regimes_are_built_from_their_own_windows(case):
    """A regime's predictor holds only its windows: with a noisy plant the two regimes differ,
    and each equals a DeePC built from the same windows by hand."""
    sys, us, _ = case
    rng = np.random.default_rng(3)
    ys = [simulate(sys, u)[0] + 0.05 * rng.standard_normal((len(u), 2)) for u in us]
    T_ini, N = 3, 4
    L = T_ini + N
    ctrl = RegimeDeePC(us, ys, T_ini, N, output_index=1, edges=[0.0], **dict(OPTIONS, lambda_g=1.0))
    low = [(u[s:s + L], y[s:s + L]) for u, y in zip(us, ys) for s in range(len(u) - L + 1) if y[s + T_ini - 1, 1] < 0]
    ref = DeePC([w[0] for w in low], [w[1] for w in low], T_ini, N, **dict(OPTIONS, lambda_g=1.0))
    u_ini, y_ini = us[0][:T_ini], ys[0][:T_ini].copy()
    y_ini[-1, 1] = -0.5  # in the low regime
    uf = np.zeros((N, 1))
    assert_allclose(ctrl.predict(u_ini, y_ini, uf), ref.predict(u_ini, y_ini, uf), atol=1e-8)
    y_hi = y_ini.copy()
    y_hi[-1, 1] = 0.5
    assert ctrl.columns[0] == len(low)
    assert not np.allclose(ctrl.regimes[0].predict(u_ini, y_hi, uf), ctrl.regimes[1].predict(u_ini, y_hi, uf))


def test_it_runs_in_the_loop_and_names_the_regime(case):
    sys, us, ys = case
    opts = dict(OPTIONS, Q=np.diag([10.0, 0.0]))
    ctrl = RegimeDeePC(us, ys, 4, 5, output_index=0, edges=[0.0], **opts)
    rec = closed_loop(LTIPlant(sys, u_min=-3, u_max=3), ctrl, 40, [0.5, 0.0], progress=False)
    assert rec.failures == 0
    assert all(s.startswith("regime ") for s in rec.statuses)
    assert {s.split(":")[0] for s in rec.statuses} == {"regime 0", "regime 1"}  # it crossed the edge
    # noise-free LTI data: every regime's predictor is exact, so the loop is the one-predictor DeePC's
    ref = closed_loop(LTIPlant(sys, u_min=-3, u_max=3), DeePC(us, ys, 4, 5, **opts), 40, [0.5, 0.0], progress=False)
    assert_allclose(rec.u, ref.u, atol=1e-4)


def test_bad_regimes_are_named():
    sys = random_system(2, 1, 1, seed=1)
    u = np.random.default_rng(0).uniform(-1, 1, (120, 1))
    y, _ = simulate(sys, u)
    with pytest.raises(ValueError, match="edges must be increasing"):
        RegimeDeePC(u, y, 3, 3, output_index=0, edges=[1.0, 0.0], **OPTIONS)
    with pytest.raises(ValueError, match="output_index must be below the 1 outputs"):
        RegimeDeePC(u, y, 3, 3, output_index=1, edges=[0.0], **OPTIONS)
    with pytest.raises(ValueError, match=r"regime 1 \(y\[0\] >= 1000\) has no data window"):
        RegimeDeePC(u, y, 3, 3, output_index=0, edges=[1e3], **OPTIONS)
    top = np.sort(y[2:-3, 0])[-3]  # two windows above: too few columns
    with pytest.raises(ValueError, match=r"regime 1 \(y\[0\] >= .*, 2 data windows\): too little data"):
        RegimeDeePC(u, y, 3, 3, output_index=0, edges=[top + 1e-12], **OPTIONS)
    ctrl = RegimeDeePC(u, y, 3, 3, output_index=0, edges=[0.0], **OPTIONS)
    with pytest.raises(ValueError, match="no regime"):
        ctrl.solve(u[:3], np.array([[0.0], [0.0], [np.nan]]), [0.0])
