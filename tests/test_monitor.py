"""toolbox.monitor: a watch on DeePC's predictions in the loop, and its fallback to the plan; the
studies' ``--set monitor=...``."""
import dataclasses
import logging

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_system
from identification.datasets import Trajectory
from models import LTIPlant
from toolbox import DeePC, PredictionMonitor, closed_loop
from toolbox.lattice import LatticeSettings, check_run
from toolbox.monitor import window_shift
from toolbox.studies.predictions import prediction_errors
from toolbox.studies.report import format_table


def _data(sys, T=300, seed=1):
    plant = LTIPlant(sys, u_min=-2, u_max=2, seed=0)
    rng = np.random.default_rng(seed)
    plant.reset(seed)
    u = rng.uniform(-1, 1, (T, plant.n_inputs))
    return u, np.array([plant.step(uk) for uk in u])


def _deepc(sys):
    u, y = _data(sys)
    return DeePC(u, y, T_ini=4, horizon=8, Q=10.0, R=0.01, u_min=-2, u_max=2, lambda_g=1e-3, g_norm="projection",
                 lambda_y=1e4)


SYS = random_system(3, 1, 1, seed=5)
REF = np.array([0.5])


def test_a_plant_the_data_describe_is_never_handed_to_the_fallback():
    watched = PredictionMonitor(_deepc(SYS), [0], [0.01], ahead=3, drift=0.5, threshold=5.0, side="both")
    run = closed_loop(LTIPlant(SYS, u_min=-2, u_max=2), watched, 60, REF, u_ref=np.zeros(1), seed=2, progress=False)
    plain = closed_loop(LTIPlant(SYS, u_min=-2, u_max=2), _deepc(SYS), 60, REF, u_ref=np.zeros(1), seed=2,
                        progress=False)
    assert watched.switched_at is None and watched.switches == 0 and watched.statistic < 1.0
    assert_allclose(run.u, plain.u)
    assert not any("monitor" in s for s in run.statuses)


def test_a_plant_that_changed_switches_to_the_plan_and_says_so(caplog):
    A, B, C, D = SYS
    changed = (A, 3.0 * B, C, D)  # the plant's gain tripled since the data
    watched = PredictionMonitor(_deepc(SYS), [0], [0.01], ahead=3, drift=0.5, threshold=5.0, side="both")
    with caplog.at_level(logging.WARNING, logger="toolbox.monitor"):
        run = closed_loop(LTIPlant(changed, u_min=-2, u_max=2), watched, 60, REF, u_ref=np.full(1, 0.1), seed=2,
                          progress=False)
    k = watched.switched_at
    assert k is not None and 4 < k < 60 and watched.switches == 1
    assert_allclose(run.u[k:], 0.1)  # the plan from the switch on
    assert not np.allclose(run.u[4:k], 0.1)  # DeePC before it
    assert all("monitor fallback since sample" in s for s in run.statuses[k - 4:])
    assert "prediction monitor: output 0 measured" in caplog.text and f"at sample {k}" in caplog.text
    # the errors the monitor summed are prediction_errors' on the recorded run
    e = prediction_errors(watched.controller, Trajectory(u=run.u, y=run.y, dt=1.0), 3)[: k - 4 - 3 + 1, 0] / 0.01
    s_up = s_down = 0.0
    for z in e:
        s_up, s_down = max(0.0, s_up + z - 0.5), max(0.0, s_down - z - 0.5)
    assert max(s_up, s_down) > 5.0
    watched.reset()
    assert watched.switched_at is None and watched.statistic == 0.0


def test_after_its_hold_the_watched_controller_answers_again():
    A, B, C, D = SYS
    watched = PredictionMonitor(_deepc(SYS), [0], [0.01], ahead=2, threshold=5.0, side="both", hold=5)
    run = closed_loop(LTIPlant((A, 3.0 * B, C, D), u_min=-2, u_max=2), watched, 60, REF, u_ref=np.full(1, 0.1),
                      seed=2, progress=False)
    assert watched.switches >= 2  # switched, came back, switched again on the same wrong model
    fallback = np.array(["monitor" in s for s in run.statuses])
    assert fallback.any() and not fallback.all()


def test_the_window_shift_is_the_samples_between_two_windows():
    u, y = np.arange(10.0).reshape(-1, 1), np.arange(10.0).reshape(-1, 1) * 2
    assert window_shift(u[0:4], y[0:4], u[1:5], y[1:5]) == 1
    assert window_shift(u[0:4], y[0:4], u[3:7], y[3:7]) == 3
    assert window_shift(u[0:4], y[0:4], u[0:4], y[0:4]) == 0
    assert window_shift(u[0:4], y[0:4], u[5:9], y[5:9]) == 4  # no overlap


def test_bad_arguments_are_named():
    ctrl = _deepc(SYS)
    with pytest.raises(TypeError, match="needs a controller with predict"):
        PredictionMonitor(object(), [0], [1.0])
    with pytest.raises(ValueError, match="outputs must be indices of the controller's 1 outputs"):
        PredictionMonitor(ctrl, [1], [1.0])
    for scale in ([0.0], [1.0, 1.0], [np.nan]):
        with pytest.raises(ValueError, match="scale must be one positive finite value per watched output"):
            PredictionMonitor(ctrl, [0], scale)
    with pytest.raises(ValueError, match="ahead must be at most the horizon 8"):
        PredictionMonitor(ctrl, [0], [1.0], ahead=9)
    with pytest.raises(ValueError, match="side must be one of"):
        PredictionMonitor(ctrl, [0], [1.0], side="up")
    with pytest.raises(ValueError, match="threshold must be a positive number"):
        PredictionMonitor(ctrl, [0], [1.0], threshold=0.0)
    with pytest.raises(ValueError, match="drift must be a non-negative number"):
        PredictionMonitor(ctrl, [0], [1.0], drift=-1.0)
    with pytest.raises(TypeError, match="unexpected keyword argument 'thresold'"):
        PredictionMonitor(ctrl, [0], [1.0], thresold=3.0)


def test_the_monitor_is_a_controller_with_the_watched_one_s_attributes():
    from toolbox import Controller

    ctrl = _deepc(SYS)
    watched = PredictionMonitor(ctrl, [0], [0.01])
    assert isinstance(watched, Controller)
    assert (watched.T_ini, watched.horizon, watched.m, watched.p, watched.dt) == (ctrl.T_ini, ctrl.horizon, ctrl.m,
                                                                                ctrl.p, ctrl.dt)
    assert watched.pe_report is ctrl.pe_report  # the rest is the watched controller's
    old = watched.set_input_bounds(-1.0, 1.0)
    assert_allclose(old[0], -2.0) and assert_allclose(ctrl.u_max, 1.0)


def test_the_cusum_is_the_running_sum_above_the_drift_floored_at_zero():
    from toolbox.monitor import cusum

    assert_allclose(cusum([1.0, 2.0, -5.0, 3.0], 0.5), [0.5, 2.0, 0.0, 2.5])
    assert_allclose(cusum([[1.0, -1.0], [1.0, 3.0]], 0.0, start=[1.0, 0.0]), [[2.0, 0.0], [3.0, 3.0]])


def test_windows_that_do_not_overlap_are_named_not_watched_in_silence(caplog):
    A, B, C, D = SYS
    watched = PredictionMonitor(_deepc(SYS), [0], [0.01], ahead=2, threshold=5.0, side="both")
    with caplog.at_level(logging.WARNING, logger="toolbox.monitor"):
        closed_loop(LTIPlant((A, 3.0 * B, C, D), u_min=-2, u_max=2), watched, 60, REF, u_ref=np.full(1, 0.1),
                    apply=4, seed=2, progress=False)  # four inputs per solve: windows of T_ini = 4 only touch
    assert "shares no sample with the one before (apply at least T_ini = 4?)" in caplog.text
    assert caplog.text.count("shares no sample") == 1  # once per run
    assert watched.switched_at is None  # it could compare nothing


def test_the_monitor_hands_deepc_over_to_the_plan_and_the_run_says_when(tmp_path):
    from identification.datasets import load_dataset
    from toolbox.lattice import run_lattice
    from toolbox.studies.data import data_key
    from toolbox.studies.settings import parse_overrides

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0,
                        **parse_overrides(["monitor=outer,inner", "monitor_ahead=2", "monitor_threshold=3"]))
    assert s.monitor == ("outer", "inner") and data_key(s) == data_key(dataclasses.replace(s, monitor=()))
    res = run_lattice(s, tmp_path / "run", scenarios=("congested",), controllers=("deepc", "none"))
    deepc = res["scenarios"]["congested"]["deepc"]
    assert res["info"]["monitor"]["regions"] == ["outer", "inner"] and min(res["info"]["monitor"]["scale"]) > 0
    switched = deepc["monitor_switched_min"]
    assert switched is not None and 0 < switched < 60
    runs = {t.metadata["controller"]: t for t in load_dataset(tmp_path / "run" / "trajectories.h5").trajectories}
    traj, plan = runs["deepc"], runs["no_control"].u[0, :2]
    k = int(round(switched * 60 / traj.dt))  # the sample of the switch
    assert_allclose(traj.u[k:, :2], np.tile(plan, (len(traj.u) - k, 1)))  # the plan from the switch on
    off = run_lattice(dataclasses.replace(s, monitor_threshold=1e6), tmp_path / "off", scenarios=("congested",),
                      controllers=("deepc", "none"))
    assert off["scenarios"]["congested"]["deepc"]["monitor_switched_min"] is None
    assert f"the prediction monitor handed it over to the plan at {switched:.1f} min" in format_table(res)
    assert "deepc: travel time" in format_table(off) and "prediction monitor" not in format_table(off)
    assert "monitor_switched_min" not in res["scenarios"]["congested"]["no_control"]
    with pytest.raises(ValueError, match="monitor: ramp not among the regions"):
        check_run(dataclasses.replace(s, monitor=("ramp",)), tmp_path / "o")  # before any simulation
    assert LatticeSettings(plant="mfd", horizon=4).monitor_ahead == 5  # unchecked against the horizon while off
    for bad, match in ((dict(monitor_ahead=0), "monitor_ahead must be an integer from 1 to the horizon"),
                       (dict(monitor=("outer",), horizon=4), "monitor_ahead must be an integer from 1 to the horizon 4"),
                       (dict(monitor_threshold=0.0), "monitor_threshold must be a positive number"),
                       (dict(monitor_drift=-1.0), "monitor_drift must be a non-negative number"),
                       (dict(monitor=("",)), "monitor must be region names"),
                       (dict(monitor=("outer",), deepc_regimes=1.0), "monitor and deepc_regimes cannot be combined")):
        with pytest.raises(ValueError, match=match):
            LatticeSettings(plant="mfd", **bad)
