"""DeePC with online data updates (toolbox.online.OnlineDeePC) on LTI plants."""
import logging

import numpy as np
import pytest
from numpy.testing import assert_allclose

import toolbox.online as online
from conftest import random_system
from models import LTIPlant
from toolbox import Controller, DeePC, closed_loop
from toolbox.online import OnlineDeePC

OPTIONS = dict(Q=10, R=0.01, u_min=-2, u_max=2, lambda_g=1.0, g_norm="projection", lambda_y=1e4)


def collect(plant, T, amplitude=1.0, seed=0):
    rng = np.random.default_rng(seed)
    plant.reset(seed)
    u = rng.uniform(-amplitude, amplitude, (T, plant.n_inputs))
    y = np.array([plant.step(uk) for uk in u])
    return u, y


@pytest.fixture()
def case():
    sys = random_system(3, 2, 2, seed=3)
    plant = LTIPlant(sys, measurement_noise=0.01, u_min=-2, u_max=2, seed=0)
    u, y = collect(plant, 200, seed=1)
    A, B, C, D = sys
    ref = (C @ np.linalg.solve(np.eye(3) - A, B) + D) @ np.array([0.5, -0.3])
    return plant, u, y, ref


def test_without_a_rebuild_it_is_the_offline_deepc(case):
    plant, u, y, ref = case
    base = closed_loop(plant, DeePC(u, y, 4, 10, **OPTIONS), 40, ref, apply=1, seed=7, progress=False)
    ctrl = OnlineDeePC(u, y, 4, 10, every=10 ** 6, **OPTIONS)
    assert isinstance(ctrl, Controller)
    res = closed_loop(plant, ctrl, 40, ref, apply=1, seed=7, progress=False)
    assert ctrl.rebuilds == 0
    assert_allclose(res.u, base.u, atol=1e-9)
    assert_allclose(res.y, base.y, atol=1e-9)


def test_the_loop_samples_join_the_data_and_it_still_tracks(case):
    plant, u, y, ref = case
    ctrl = OnlineDeePC(u, y, 4, 10, every=5, **OPTIONS)
    res = closed_loop(plant, ctrl, 80, ref, apply=1, seed=7, progress=False)
    assert res.failures == 0 and ctrl.rebuilds >= 10 and ctrl.rebuild_failures == 0
    # the recorded segment is the loop's own trajectory, sample for sample (the warm-up included)
    seg_u, seg_y = ctrl._segments[0]
    assert len(ctrl._segments) == 1 and len(seg_u) == 79  # the last sample is measured after the last solve
    assert_allclose(seg_u, res.u_full[:79])
    assert_allclose(seg_y, res.y[:79])
    # the data in use hold the offline columns and the loop's
    assert ctrl.controller.H.shape[1] > DeePC(u, y, 4, 10, **OPTIONS).H.shape[1]
    err = np.abs(res.y[-20:] - ref).mean(axis=0)
    assert (err < 0.05 * np.abs(ref).max() + 0.02).all(), err


def test_apply_more_than_one_sample_per_solve(case):
    plant, u, y, ref = case
    ctrl = OnlineDeePC(u, y, 4, 10, every=3, **OPTIONS)
    res = closed_loop(plant, ctrl, 60, ref, apply=3, seed=7, progress=False)
    seg_u, seg_y = ctrl._segments[0]
    assert len(ctrl._segments) == 1
    assert_allclose(seg_u, res.u_full[:len(seg_u)])
    assert_allclose(seg_y, res.y[:len(seg_y)])


def test_keep_bounds_the_loop_data_and_reset_forgets_them(case):
    plant, u, y, ref = case
    ctrl = OnlineDeePC(u, y, 4, 10, every=5, keep=30, **OPTIONS)
    closed_loop(plant, ctrl, 70, ref, apply=1, seed=7, progress=False)
    assert sum(len(s[0]) for s in ctrl._segments) == 30
    ctrl.reset()
    assert ctrl.controller is ctrl._offline and not ctrl._segments and ctrl.rebuilds == 0


def test_a_failed_rebuild_keeps_the_controller(case, monkeypatch, caplog):
    plant, u, y, ref = case
    ctrl = OnlineDeePC(u, y, 4, 10, every=5, **OPTIONS)
    first = ctrl.controller

    def refuse(*args, **kwargs):
        raise ValueError("data not persistently exciting (a test)")

    monkeypatch.setattr(online, "DeePC", refuse)
    with caplog.at_level(logging.WARNING, logger="toolbox.online"):
        res = closed_loop(plant, ctrl, 40, ref, apply=1, seed=7, progress=False)
    assert res.failures == 0 and ctrl.rebuilds == 0 and ctrl.rebuild_failures > 0
    assert ctrl.controller is first
    assert "keeping the previous data" in caplog.text


def test_bad_options_are_refused(case):
    _, u, y, _ = case
    with pytest.raises(ValueError, match="every"):
        OnlineDeePC(u, y, 4, 10, every=0)
    with pytest.raises(TypeError, match="unknown"):
        OnlineDeePC(u, y, 4, 10, lambda_x=1.0)


def test_the_pipeline_setting(tmp_path):
    from toolbox.studies.pipeline import run_lattice
    from toolbox.studies.settings import LatticeSettings

    with pytest.raises(ValueError, match="deepc_online"):
        LatticeSettings(plant="mfd", deepc_online=-1)
    s = LatticeSettings(plant="mfd", deepc_online=4, data_runs=3, progress=False, jobs=1)
    res = run_lattice(s, tmp_path / "out", ("congested",), ("deepc", "none"))
    m = res["scenarios"]["congested"]
    assert m["deepc"]["solver_failures"] == 0
    assert m["deepc"]["time_in_system_min"] < m["no_control"]["time_in_system_min"]
