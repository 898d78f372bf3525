"""The static rule (the plan shifted by the density's excess) and its distillation from recorded runs."""
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import load_example
from models.lti import LTIPlant
from toolbox import ExcessFeedback, closed_loop
from toolbox.rule import fit_gains


def test_the_rule_shifts_the_reference_by_the_excess():
    ctrl = ExcessFeedback(2, [0.1, 0.1], [0.9, 0.9], [0.02, -0.01], output_index=1, horizon=3)
    u_ini = np.array([[0.3, 0.3, 100.0]])  # two chosen inputs and a demand column
    res = ctrl.solve(u_ini, [[0.0, 40.0]], y_ref=[0.0, 30.0], u_ref=[0.5, 0.4], d=np.full((3, 1), 130.0))
    assert res.success and res.u.shape == (3, 3)
    assert_allclose(res.u[0], [0.5 + 0.2, 0.4 - 0.1, 130.0])
    assert_allclose(res.u[2], res.u[0])
    # at or below the reference: the reference itself, whatever came before
    assert_allclose(ctrl.solve(u_ini, [[0.0, 29.0]], [0.0, 30.0], u_ref=[0.5, 0.4]).u[0], [0.5, 0.4])
    # far above: clipped to the bounds
    assert_allclose(ctrl.solve(u_ini, [[0.0, 300.0]], [0.0, 30.0], u_ref=[0.5, 0.4]).u[0], [0.9, 0.1])
    old = ctrl.set_input_bounds(0.45, 0.55)
    assert_allclose(old[0], [0.1, 0.1]) and assert_allclose(old[1], [0.9, 0.9])
    assert_allclose(ctrl.solve(u_ini, [[0.0, 40.0]], [0.0, 30.0], u_ref=[0.5, 0.4]).u[0], [0.55, 0.45])


def test_the_rule_in_the_loop_reads_the_last_output():
    # y(k+1) = 0.5 y(k) + u(k) + 1
    plant = LTIPlant((np.array([[0.5]]), np.array([[1.0, 1.0]]), np.array([[1.0]]), np.zeros((1, 2))),
                     n_exogenous=1, exogenous_signal=lambda k: np.ones(1), u_nominal=0.2, u_min=-5.0, u_max=5.0)
    ctrl = ExcessFeedback(1, -5.0, 5.0, [-0.3], horizon=2)
    rec = closed_loop(plant, ctrl, 30, y_ref=np.array([1.0]), u_ref=[0.2], progress=False)
    k = np.arange(1, 30)
    assert_allclose(rec.u[k, 0], 0.2 - 0.3 * np.maximum(0.0, rec.y[k - 1, 0] - 1.0))
    assert rec.failures == 0


def test_fit_gains_recovers_the_rule():
    rng = np.random.default_rng(0)
    e = np.maximum(0.0, rng.normal(1.0, 2.0, 200))
    gains = np.array([0.02, -0.005])
    assert_allclose(fit_gains(e, np.outer(e, gains)), gains, rtol=1e-12)
    noisy = np.outer(e, gains) + rng.normal(0, 1e-3, (200, 2))
    assert_allclose(fit_gains(e, noisy), gains, atol=5e-4)
    assert_allclose(fit_gains(e, e * 0.3), [0.3])  # one input as a vector


@pytest.mark.parametrize("args, msg", [
    (([0.0, 0.0], [[1.0], [2.0]]), "no sample has the output above"),
    (([1.0, -1.0], [[1.0], [2.0]]), "non-negative"),
    (([1.0, np.nan], [[1.0], [2.0]]), "excess"),
    (([1.0, 2.0], [[1.0], [2.0], [3.0]]), "du must have shape"),
    (([1.0, 2.0], [[1.0], [np.inf]]), "du"),
])
def test_fit_gains_names_bad_input(args, msg):
    with pytest.raises(ValueError, match=msg):
        fit_gains(*args)


@pytest.mark.parametrize("kw, msg", [
    (dict(gains=[0.1]), "gains must be 2 finite"), (dict(gains=[0.1, np.nan]), "gains must be 2 finite"),
    (dict(gains=[[0.1, 0.1]]), "gains must be 2 finite"), (dict(horizon=0), "horizon"),
    (dict(u_min=[0.9, 0.9], u_max=[0.1, 0.1]), "u_min above u_max"),
])
def test_bad_rule_is_named(kw, msg):
    args = dict(n_inputs=2, u_min=[0.1, 0.1], u_max=[0.9, 0.9], gains=[0.01, 0.01]) | kw
    with pytest.raises(ValueError, match=msg):
        ExcessFeedback(**args)


def test_bad_solve_input_and_unknown_keywords_are_named():
    ctrl = ExcessFeedback(2, 0.1, 0.9, [0.01, 0.01])
    with pytest.raises(ValueError, match="give u_ref"):
        ctrl.solve(np.zeros((1, 2)), [[10.0]], [5.0])
    with pytest.raises(ValueError, match="y_ini"):
        ctrl.solve(np.zeros((1, 2)), [[np.nan]], [5.0], u_ref=[0.5, 0.5])
    with pytest.raises(ValueError, match="y_ref"):
        ctrl.solve(np.zeros((1, 2)), [[1.0]], [np.nan], u_ref=[0.5, 0.5])
    with pytest.raises(ValueError, match="u_ref must give 2"):
        ctrl.solve(np.zeros((1, 2)), [[1.0]], [0.0], u_ref=[0.5])
    with pytest.raises(TypeError, match="unknown option.*gian; valid options: dt"):
        ExcessFeedback(2, 0.1, 0.9, [0.01, 0.01], gian=1.0)


def test_the_study_runs_the_rule_and_distils_it_back(tmp_path):
    from toolbox.lattice import LatticeSettings, run_lattice
    from toolbox.studies.distil import distil_gains
    from toolbox.studies.pipeline import check_run

    base = dict(plant="mfd", data_runs=4, progress=False, duration=3600.0, data_cache=str(tmp_path / "cache"))
    # zero gains: the plan itself, as no control runs it
    zero = run_lattice(LatticeSettings(rule_gains=(0.0, 0.0), **base), tmp_path / "zero", scenarios=("congested",),
                       controllers=("rule", "none"))["scenarios"]["congested"]
    for key in ("travel_time_min", "time_in_system_min", "vehicles"):
        assert_allclose(zero["rule"][key], zero["no_control"][key], rtol=1e-12)
    gains = (0.002, -0.001)  # small enough that the MFD plant's congested run never clips them
    res = run_lattice(LatticeSettings(rule_gains=gains, **base), tmp_path / "run", scenarios=("congested",),
                      controllers=("rule",))
    assert res["info"]["rule_gains"] == {"boundary": 0.002, "interior": -0.001}
    assert res["scenarios"]["congested"]["rule"]["travel_time_min"] != zero["rule"]["travel_time_min"]
    # what the rule applied, fitted back: its own gains
    assert_allclose(distil_gains([tmp_path / "run"], "rule"), gains, rtol=1e-9)
    with pytest.raises(ValueError, match="no run of controller 'deepc'"):
        distil_gains([tmp_path / "run"], "deepc")
    # the example: the gains, the option to run them, a plot
    got = load_example("distil_rule").main([str(tmp_path / "run"), "--controller", "rule", "--where",
                                            "data_runs=4", "--plot", str(tmp_path / "rule.png")])
    assert_allclose(got, gains, rtol=1e-9) and (tmp_path / "rule.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        load_example("distil_rule").main([str(tmp_path / "run"), "--controller", "rule", "--where", "data_runs=5"])
    # no gains, or not one per chosen input: refused before any run
    with pytest.raises(ValueError, match="the rule needs rule_gains"):
        check_run(LatticeSettings(**base), tmp_path / "x", controllers=("rule",))
    with pytest.raises(ValueError, match="rule_gains has 1 gains; the plant has 2 chosen inputs"):
        check_run(LatticeSettings(rule_gains=(0.1,), **base), tmp_path / "x", controllers=("rule",))
    with pytest.raises(ValueError, match="rule_gains must be None or a tuple of finite"):
        LatticeSettings(rule_gains=(0.1, float("nan")), **base)
    summary = json.loads((tmp_path / "run" / "results.json").read_text())
    assert summary["settings"]["rule_gains"] == list(gains)
