"""Ensemble DeePC (toolbox.ensemble.EnsembleDeePC): several data sets' predictors, one input sequence."""
import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import data_of, random_system, simulate
from models import LTIPlant
from toolbox import DeePC, EnsembleDeePC, PredictionMonitor, closed_loop

T_INI, N = 4, 6


def noisy_runs(sys, runs, seed, noise=0.02, length=120):
    rng = np.random.default_rng(seed)
    us = [rng.uniform(-1, 1, (length, sys[1].shape[1])) for _ in range(runs)]
    return us, [simulate(sys, u, noise=noise, seed=seed + i)[0] for i, u in enumerate(us)]


@pytest.fixture(scope="module")
def plant():
    return random_system(3, 1, 2, seed=5)


def window(sys, seed=11):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (T_INI, 1))
    return u, simulate(sys, u, x0=rng.standard_normal(3))[0]


@pytest.mark.parametrize("opts", [dict(lambda_g=3.0, lambda_y=1e3),
                                  dict(lambda_g=3.0, g_norm="l2", lambda_y=0.0),
                                  dict(lambda_g=3.0, lambda_y=1e3, tracking="upper", below_weight=0.2),
                                  dict(lambda_g=0.5, g_norm="l1", lambda_y=1e3)])
def test_one_data_set_is_deepc(plant, opts):
    us, ys = noisy_runs(plant, 2, seed=1)
    kw = dict(Q=[10.0, 1.0], R=0.1, u_min=-2, u_max=2, R_delta=0.05, **opts)
    ens = EnsembleDeePC([(us, ys)], T_INI, N, **kw)
    ref = DeePC(us, ys, T_INI, N, **kw)
    u_ini, y_ini = window(plant)
    a = ens.solve(u_ini, y_ini, [0.8, -0.2], u_ref=[0.1])
    b = ref.solve(u_ini, y_ini, [0.8, -0.2], u_ref=[0.1])
    assert a.success and b.success
    assert_allclose(a.u, b.u, atol=1e-5)
    assert_allclose(a.y, b.y, atol=1e-5)
    assert_allclose(a.cost, b.cost, rtol=1e-6, atol=1e-8)
    assert_allclose(a.members[0], a.y, atol=1e-9)
    uf = np.full((N, 1), 0.3)
    assert_allclose(ens.predict(u_ini, y_ini, uf), ref.predict(u_ini, y_ini, uf), atol=1e-9)


def test_the_same_data_set_twice_is_deepc(plant):
    us, ys = noisy_runs(plant, 2, seed=2)
    kw = dict(Q=10.0, R=0.1, u_min=-2, u_max=2, lambda_g=3.0, lambda_y=1e3)
    ens = EnsembleDeePC([(us, ys), (us, ys)], T_INI, N, risk=4.0, **kw)
    ref = DeePC(us, ys, T_INI, N, **kw)
    u_ini, y_ini = window(plant)
    a, b = ens.solve(u_ini, y_ini, [0.5, 0.5]), ref.solve(u_ini, y_ini, [0.5, 0.5])
    assert_allclose(a.u, b.u, atol=1e-5)
    assert_allclose(a.cost, b.cost, rtol=1e-6)
    assert_allclose(a.spread, 0.0, atol=1e-6)


def gain_variants():
    """Two exact plants that share (A, C) and differ in B: from rest, each predicts T_k u exactly."""
    A, B, C, D = random_system(2, 1, 1, seed=8)
    plants = [(A, B, C, D), (A, -0.4 * B, C, D)]
    rng = np.random.default_rng(4)
    sets = []
    for sys in plants:
        u = rng.uniform(-1, 1, (150, 1))
        sets.append((u, simulate(sys, u)[0]))
    toeplitz = []
    for sys in plants:
        cols = []
        for j in range(N):
            u = np.zeros((T_INI + N, 1))
            u[T_INI + j] = 1.0
            cols.append(simulate(sys, u)[0][T_INI:, 0])
        toeplitz.append(np.array(cols).T)  # (N, N): output k per unit input at j
    return sets, toeplitz


@pytest.mark.parametrize("risk", [0.0, 1.0, 3.0])
def test_the_cost_is_the_mean_prediction_plus_the_spread(risk):
    """Noise-free data of two plants with opposite input gains: with the window at rest each member
    predicts its plant's T_k u, and the optimum is that of
    ||mean_k T_k u - r||_Q^2 + (risk / K) sum_k ||T_k u - mean||_Q^2 + ||u||_R^2, solved by hand."""
    sets, Ts = gain_variants()
    q, rw, r = 5.0, 0.2, 1.0
    ens = EnsembleDeePC(sets, T_INI, N, Q=q, R=rw, risk=risk, lambda_g=0.0, lambda_y=0.0)
    res = ens.solve(np.zeros((T_INI, 1)), np.zeros((T_INI, 1)), [r])
    assert res.success
    Tm = (Ts[0] + Ts[1]) / 2
    Hm = q * Tm.T @ Tm + (risk / 2) * q * sum((T - Tm).T @ (T - Tm) for T in Ts) + rw * np.eye(N)
    u = np.linalg.solve(Hm, q * Tm.T @ np.full(N, r))
    assert_allclose(res.u[:, 0], u, atol=1e-5)
    assert_allclose(ens.spreads[-1], np.std(res.members, axis=0).mean(axis=0))
    assert len(ens.spreads) == 1 and ens.spreads[-1][0] > 0.01  # opposite gains: they disagree
    ens.reset()
    assert ens.spreads == []
    assert_allclose(res.members[0][:, 0], Ts[0] @ u, atol=1e-5)
    assert_allclose(res.members[1][:, 0], Ts[1] @ u, atol=1e-5)
    assert_allclose(ens.predict_members(np.zeros((T_INI, 1)), np.zeros((T_INI, 1)), res.u)[:, :, 0],
                    [Ts[0] @ u, Ts[1] @ u], atol=1e-5)


def test_disagreeing_predictors_make_it_move_less():
    sets, _ = gain_variants()
    moves = []
    for risk in (0.0, 1.0, 10.0):
        ens = EnsembleDeePC(sets, T_INI, N, Q=5.0, R=0.2, risk=risk, lambda_g=0.0, lambda_y=0.0, u_min=-1, u_max=1)
        moves.append(np.abs(ens.solve(np.zeros((T_INI, 1)), np.zeros((T_INI, 1)), [1.0]).u).sum())
    assert moves[0] > moves[1] > moves[2] > 0


def test_it_runs_in_the_loop_under_a_watch(plant):
    """Noise-free data: every member's predictor is exact, the spread is zero, and the loop is
    the one-predictor DeePC's; the watch sees no error and never switches."""
    sets = [noisy_runs(plant, 2, seed=s, noise=0.0, length=150) for s in (3, 4)]
    kw = dict(Q=np.diag([10.0, 0.0]), R=0.01, u_min=-3, u_max=3, lambda_g=0.0, lambda_y=1e6)
    ens = EnsembleDeePC(sets, T_INI, N, risk=5.0, **kw)
    watch = PredictionMonitor(ens, [0], [0.05], ahead=2, drift=0.5, threshold=5.0)
    rec = closed_loop(LTIPlant(plant, u_min=-3, u_max=3), watch, 40, [0.5, 0.0], progress=False)
    ref = closed_loop(LTIPlant(plant, u_min=-3, u_max=3), DeePC(*sets[0], T_INI, N, **kw), 40, [0.5, 0.0],
                      progress=False)
    assert rec.failures == 0 and watch.switched_at is None
    assert_allclose(rec.u, ref.u, atol=1e-4)
    assert len(ens.pe_reports) == 2


def test_bad_input_is_named(plant):
    sets = [noisy_runs(plant, 1, seed=s) for s in (5, 6)]
    kw = dict(Q=1.0, R=0.1)
    with pytest.raises(ValueError, match="non-empty list"):
        EnsembleDeePC([], T_INI, N, **kw)
    with pytest.raises(ValueError, match="risk"):
        EnsembleDeePC(sets, T_INI, N, risk=-1.0, **kw)
    with pytest.raises(ValueError, match="risk"):
        EnsembleDeePC(sets, T_INI, N, risk=float("nan"), **kw)
    with pytest.raises(ValueError, match="risk"):
        EnsembleDeePC(sets, T_INI, N, risk=True, **kw)
    with pytest.raises(ValueError, match="data set 1 must be"):
        EnsembleDeePC([sets[0], sets[1][0]], T_INI, N, **kw)
    short = (sets[1][0][0][:12], sets[1][1][0][:12])
    with pytest.raises(ValueError, match="data set 1: too little data"):
        EnsembleDeePC([sets[0], short], T_INI, N, **kw)
    other = (sets[1][0], [y[:, :1] for y in sets[1][1]])
    with pytest.raises(ValueError, match="data set 1 has 1 inputs and 1 outputs"):
        EnsembleDeePC([sets[0], other], T_INI, N, **kw)
    with pytest.raises(TypeError, match="lambda_gg"):
        EnsembleDeePC(sets, T_INI, N, lambda_gg=1.0, **kw)
    ens = EnsembleDeePC(sets, T_INI, N, **kw)
    with pytest.raises(ValueError, match="u_ini"):
        ens.solve(np.zeros((T_INI + 1, 1)), np.zeros((T_INI, 2)), [0.0, 0.0])


def test_the_study_runs_deepc_on_several_data_sets(tmp_path):
    from toolbox.lattice import LatticeSettings, run_lattice
    from toolbox.studies.data import collect_data, data_key
    from toolbox.studies.settings import parse_overrides

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0, data_cache=str(tmp_path / "cache"),
                        **parse_overrides(["deepc_ensemble=7,8", "deepc_risk=2"]))
    assert s.deepc_ensemble == (7, 8) and s.deepc_risk == 2.0
    assert data_key(s) == data_key(LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0))
    res = run_lattice(s, tmp_path / "run", scenarios=("congested",), controllers=("deepc", "none"))
    info = res["info"]["deepc_ensemble"]
    assert info["data_seeds"] == [0, 7, 8] and info["risk"] == 2.0 and len(info["pe"]) == 3
    assert len(list((tmp_path / "cache").glob("data-*.h5"))) == 3  # each data set collected and cached once
    deepc = res["scenarios"]["congested"]["deepc"]
    assert deepc["solver_failures"] == 0
    assert len(deepc["ensemble_spread_mean"]) == 2 and min(deepc["ensemble_spread_mean"]) > 0  # per region
    assert all(hi >= lo for hi, lo in zip(deepc["ensemble_spread_max"], deepc["ensemble_spread_mean"]))
    assert "ensemble_spread_mean" not in res["scenarios"]["congested"]["no_control"]
    # per sample in trajectories.h5: NaN in the warm-up, the run's figures its mean and max
    from identification.datasets import load_dataset

    runs = {t.metadata["controller"]: t for t in load_dataset(tmp_path / "run" / "trajectories.h5").trajectories}
    per_sample = runs["deepc"].extra["ensemble_spread"]
    assert per_sample.shape == runs["deepc"].y.shape and np.all(np.isnan(per_sample[:s.T_ini]))
    solved = np.all(np.isfinite(per_sample), axis=1)
    assert solved[s.T_ini:].all()
    assert_allclose(per_sample[solved].mean(axis=0), deepc["ensemble_spread_mean"], rtol=1e-12)
    assert_allclose(per_sample[solved].max(axis=0), deepc["ensemble_spread_max"], rtol=1e-12)
    assert "ensemble_spread" not in runs["no_control"].extra
    # a member is the data a run with that data seed learns from
    seven = collect_data(LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0, data_seed=7,
                                         data_cache=str(tmp_path / "cache")))[0]
    other = collect_data(LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0))[0]
    assert not np.allclose(seven[0].y, other[0].y)
    # the run folder holds every data set: its predictor is rebuilt from the folder alone
    from toolbox.studies.pipeline import deepc_validation_error
    from toolbox.studies.predictions import deepc_predictor, load_ensemble, run_prediction_errors

    sets = load_ensemble(tmp_path / "run")
    assert [len(d) for d in sets] == [4, 4] and np.allclose(sets[0][0].y, seven[0].y)
    rebuilt = deepc_predictor(s, data_of(tmp_path), 2, sets)
    assert isinstance(rebuilt, EnsembleDeePC) and len(rebuilt.members) == 3
    assert_allclose(deepc_validation_error(rebuilt, data_of(tmp_path)[-1], s.horizon),
                    res["info"]["deepc_validation_nrmse"], rtol=1e-9)
    errs = run_prediction_errors(tmp_path / "run", ahead=2)
    assert np.all(np.isfinite(errs["runs"][("congested", "deepc")]["rms"]))
    (tmp_path / "run" / "data_ensemble.h5").unlink()
    with pytest.raises(FileNotFoundError, match="has no data_ensemble.h5"):
        run_prediction_errors(tmp_path / "run")
    # pooled: one DeePC on the three sets' training runs, its columns theirs together
    import re

    pooled = run_lattice(dataclasses.replace(s, deepc_pool=True), tmp_path / "pooled", scenarios=("congested",),
                         controllers=("deepc", "none"))
    columns = [int(re.search(r"columns=(\d+)", pe).group(1)) for pe in info["pe"]]
    assert pooled["info"]["deepc_ensemble"] == {"data_seeds": [0, 7, 8], "pooled": True}
    assert int(re.search(r"columns=(\d+)", pooled["info"]["pe"]).group(1)) == sum(columns)
    assert len(list((tmp_path / "cache").glob("data-*.h5"))) == 3  # read back, not collected again
    assert pooled["scenarios"]["congested"]["deepc"]["time_in_system_min"] != \
        res["scenarios"]["congested"]["deepc"]["time_in_system_min"]


def test_mpc_can_learn_from_the_ensemble_s_data(tmp_path):
    from toolbox.lattice import LatticeSettings, run_lattice

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=1800.0, data_cache=str(tmp_path / "cache"),
                        deepc_ensemble=(7,))
    own = run_lattice(s, tmp_path / "own", scenarios=("congested",), controllers=("mpc",))
    pooled = run_lattice(dataclasses.replace(s, mpc_pool=True), tmp_path / "pooled", scenarios=("congested",),
                         controllers=("mpc",))
    assert "mpc_data_sets" not in own["info"] and pooled["info"]["mpc_data_sets"] == 2
    assert not (tmp_path / "own" / "data_ensemble.h5").exists()  # no controller of that run used the set
    assert (tmp_path / "pooled" / "data_ensemble.h5").is_file()
    assert not np.allclose(own["info"]["mpc_validation_nrmse"], pooled["info"]["mpc_validation_nrmse"])


def test_bad_ensemble_settings_are_named():
    from toolbox.lattice import LatticeSettings
    from toolbox.studies.settings import parse_overrides

    with pytest.raises(ValueError, match="other than the run's own data seed 3"):
        LatticeSettings(plant="mfd", seed=3, deepc_ensemble=(3, 4))
    with pytest.raises(ValueError, match="other than the run's own data seed 5"):
        LatticeSettings(plant="mfd", seed=3, data_seed=5, deepc_ensemble=(5,))
    with pytest.raises(ValueError, match="distinct"):
        LatticeSettings(plant="mfd", deepc_ensemble=(4, 4))
    with pytest.raises(ValueError, match="cannot be combined with deepc_regimes"):
        LatticeSettings(plant="mfd", deepc_ensemble=(4,), deepc_regimes=1.0)
    with pytest.raises(ValueError, match="True only with deepc_ensemble"):
        LatticeSettings(plant="mfd", deepc_pool=True)
    with pytest.raises(ValueError, match="mpc_pool must be True or False, and True only with deepc_ensemble"):
        LatticeSettings(plant="mfd", mpc_pool=True)
    with pytest.raises(ValueError, match="deepc_risk"):
        LatticeSettings(plant="mfd", deepc_ensemble=(4,), deepc_risk=-1.0)
    with pytest.raises(ValueError, match="integers separated by commas"):
        parse_overrides(["deepc_ensemble=4,x"])
    assert LatticeSettings(plant="mfd", deepc_ensemble=[4, 5]).deepc_ensemble == (4, 5)  # a list from JSON
