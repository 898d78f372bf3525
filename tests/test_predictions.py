"""toolbox.studies.predictions: DeePC's prediction errors along recorded runs, and a run's predictor rebuilt."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import simulate
from identification.datasets import Trajectory
from models.lti import random_system
from toolbox import DeePC
from toolbox.studies.predictions import prediction_errors, run_prediction_errors


def _lti(noise=0.0, seed=0):
    sys = random_system(3, 1, 1, seed=5)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (300, 1))
    y, _ = simulate(sys, u, noise=noise, seed=seed)
    return sys, u, y


def test_exact_data_predict_a_new_run_of_the_same_system_without_error():
    sys, u, y = _lti()
    ctrl = DeePC(u[:200], y[:200], 4, 5, Q=1.0, R=0.1)
    run = Trajectory(u=u[200:], y=y[200:], dt=1.0)
    for ahead in (1, 5):
        e = prediction_errors(ctrl, run, ahead)
        assert e.shape == (100 - 4 - ahead + 1, 1)
        assert np.abs(e).max() < 1e-6


def test_an_error_of_the_data_model_shows_as_a_bias_ahead():
    sys, u, y = _lti()
    ctrl = DeePC(u[:200], y[:200], 4, 5, Q=1.0, R=0.1)
    run = Trajectory(u=u[200:], y=y[200:] + 0.5, dt=1.0)  # the plant moved: its outputs 0.5 above the data's
    e = prediction_errors(ctrl, run, 5)
    assert e.mean() > 0.1  # measured above predicted


def test_bad_calls_are_named(tmp_path):
    sys, u, y = _lti()
    ctrl = DeePC(u[:200], y[:200], 4, 5, Q=1.0, R=0.1)
    run = Trajectory(u=u[200:], y=y[200:], dt=1.0)
    for ahead in (0, 6, 1.0, True):
        with pytest.raises(ValueError, match="ahead must be an integer from 1 to the horizon 5"):
            prediction_errors(ctrl, run, ahead)
    with pytest.raises(ValueError, match=r"too short for one window of T_ini \+ ahead"):
        prediction_errors(ctrl, Trajectory(u=u[:4], y=y[:4], dt=1.0))
    with pytest.raises(ValueError, match="the predictor takes"):
        prediction_errors(ctrl, Trajectory(u=np.hstack([u, u]), y=y, dt=1.0))
    with pytest.raises(FileNotFoundError, match="is not a run folder: it has no results.json"):
        run_prediction_errors(tmp_path)


def test_a_run_folder_gives_the_errors_of_the_run_s_own_predictor(tmp_path):
    import json

    from identification.datasets import load_dataset
    from toolbox.lattice import LatticeSettings, run_lattice
    from toolbox.studies.pipeline import deepc_validation_error
    from toolbox.studies.predictions import deepc_predictor

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0)
    run_lattice(s, tmp_path / "run", ("congested",), ("deepc", "none"))
    res = run_prediction_errors(tmp_path / "run", ahead=2)
    assert res["regions"] == ["inner", "outer"] and res["ahead"] == 2
    assert set(res["runs"]) == {("congested", "deepc"), ("congested", "no_control")}
    for figures in res["runs"].values():
        assert len(figures["bias"]) == 2 and np.all(np.isfinite(figures["rms"])) and min(figures["rms"]) > 0
    # the predictor rebuilt from the folder is the run's: the same held-out error as results.json
    summary = json.loads((tmp_path / "run" / "results.json").read_text())
    data = list(load_dataset(tmp_path / "run" / "data.h5").trajectories)
    rebuilt = deepc_predictor(LatticeSettings(**summary["settings"]), data, 2)
    assert_allclose(deepc_validation_error(rebuilt, data[-1], s.horizon), summary["info"]["deepc_validation_nrmse"],
                    rtol=1e-9)
