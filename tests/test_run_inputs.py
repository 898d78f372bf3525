"""The pipeline's controller inputs per run, on the MFD plant: the gates' reference, the plan as a
floor (plan_floor), held (plan_hold, hold_unsigned) or as the middle of a band (plan_band)."""
import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import data_of
from toolbox import ConstantController, closed_loop
from toolbox.lattice import LatticeSettings, check_run, make_plant


def test_gate_reference_moves_the_gates_reference_alone(tmp_path):
    from toolbox.studies.pipeline import input_reference
    assert input_reference(LatticeSettings(plant="mfd")) == "nominal"
    s = LatticeSettings(plant="mfd", gate_reference=0.7, progress=False)
    plant = make_plant(s, "uncongested", 0)
    plant.reset(0)
    u = input_reference(s)(plant)
    names = list(plant.input_names)
    assert u[names.index("boundary")] == 0.7
    assert u[names.index("interior")] == pytest.approx(plant.u_nominal[names.index("interior")])
    # no control and a constant controller given the reference: the loop hands it on
    rec = closed_loop(plant, ConstantController(None, horizon=2, T_ini=2), 10, [30.0, 30.0],
                      u_ref=input_reference(s), apply=1, progress=False)
    assert_allclose(rec.u[2:, names.index("boundary")], 0.7)
    # but no control runs the plan: its table row is the same with or without the reference
    from toolbox.studies.pipeline import run_scenario
    short = dataclasses.replace(s, duration=1800.0)
    ctrls = {"none": ConstantController(None, horizon=s.horizon, T_ini=s.T_ini),
             "deepc": ConstantController(None, horizon=s.horizon, T_ini=s.T_ini)}  # a controller holding u_ref
    runs = run_scenario(short, "uncongested", ctrls, np.array([30.0, 30.0]))
    none, held = runs["no_control"][1], runs["deepc"][1]
    assert_allclose(none.u[:, names.index("boundary")], plant.u_nominal[names.index("boundary")])
    assert_allclose(held.u[s.T_ini:, names.index("boundary")], 0.7)  # the controllers are given the reference
    assert_allclose(held.u[:, names.index("interior")], plant.u_nominal[names.index("interior")])
    with pytest.raises(ValueError, match="gate_reference must be None"):
        LatticeSettings(plant="mfd", gate_reference=1.5)
    low = LatticeSettings(plant="mfd", gate_reference=0.01)  # a ratio, but below the gates' bounds
    with pytest.raises(ValueError, match="outside the gates' bounds"):
        input_reference(low)(plant)
    with pytest.raises(ValueError, match="outside the gates' bounds"):  # before any simulation
        check_run(low, tmp_path / "o")


def test_plan_floor_keeps_the_controllers_at_or_above_the_plan_and_leaves_no_control_alone(tmp_path):
    from toolbox import FeedbackGating
    from toolbox.studies.pipeline import run_scenario

    s = LatticeSettings(plant="mfd", progress=False, duration=1800.0, plan_floor=("interior",))
    plant = make_plant(s, "congested", 0)
    plant.reset(0)
    names = list(plant.input_names)
    i = names.index("interior")
    plan = plant.u_nominal[i]

    def closing():  # a PI on the interior lights that a density far above its reference closes
        return FeedbackGating(plant.n_inputs, plant.u_min, plant.u_max, K_P=0.0, K_I=1.0, input_index=i,
                              horizon=s.horizon)
    ref = np.zeros(2)  # any vehicle in the centre is too many: the PI only closes
    none = ConstantController(None, horizon=s.horizon, T_ini=s.T_ini)
    floored = run_scenario(s, "congested", {"deepc": closing(), "none": none}, ref)
    free = run_scenario(dataclasses.replace(s, plan_floor=()), "congested", {"deepc": closing()}, ref)
    held = floored["deepc"][1]
    assert held.u[held.controlled, i].min() >= plan - 1e-9
    assert_allclose(held.u[held.controlled, i], plan)  # held at the floor
    assert free["deepc"][1].u[free["deepc"][1].controlled, i].min() < plan - 0.1  # without: it closes
    assert_allclose(floored["no_control"][1].u[:, i], plan)  # no control runs the plan
    with pytest.raises(ValueError, match="plan_floor: ramp not among the controllers' inputs"):
        check_run(dataclasses.replace(s, plan_floor=("ramp",)), tmp_path / "o")  # before any simulation


def test_plan_hold_keeps_an_input_at_the_plan_both_ways(tmp_path):
    from toolbox import FeedbackGating
    from toolbox.studies.pipeline import run_scenario

    s = LatticeSettings(plant="mfd", progress=False, duration=1800.0, plan_hold=("boundary",))
    plant = make_plant(s, "congested", 0)
    plant.reset(0)
    names = list(plant.input_names)
    b, i = names.index("boundary"), names.index("interior")

    def pi(sign):  # a PI on both groups that a density far from its reference drives to a bound
        return FeedbackGating(plant.n_inputs, plant.u_min, plant.u_max, K_P=0.0, K_I=sign * 1.0, input_index=b,
                              horizon=s.horizon)
    for ref in (np.zeros(2), np.full(2, 1e3)):  # far above (it closes), far below (it opens)
        held = run_scenario(s, "congested", {"gating": pi(1)}, ref)["gating"][1]
        assert_allclose(held.u[held.controlled, b], plant.u_nominal[b])
    free = run_scenario(dataclasses.replace(s, plan_hold=()), "congested", {"gating": pi(1)}, np.zeros(2))
    assert abs(free["gating"][1].u[free["gating"][1].controlled, b] - plant.u_nominal[b]).max() > 0.1
    with pytest.raises(ValueError, match="plan_hold: ramp not among the controllers' inputs"):
        check_run(dataclasses.replace(s, plan_hold=("ramp",)), tmp_path / "o")
    assert LatticeSettings(plan_hold="interior").plan_hold == ("interior",)
    with pytest.raises(ValueError, match="plan_hold must be input names"):
        LatticeSettings(plan_hold=("",))


def test_plan_band_keeps_the_controllers_within_the_band_of_the_plan(tmp_path):
    from toolbox import FeedbackGating
    from toolbox.studies.data import data_key
    from toolbox.studies.pipeline import input_bounds, run_scenario
    from toolbox.studies.settings import parse_overrides

    s = LatticeSettings(plant="mfd", progress=False, duration=1800.0, **parse_overrides(["plan_band=0.05"]))
    assert s.plan_band == 0.05
    plant = make_plant(s, "congested", 0)
    plant.reset(0)
    b = list(plant.input_names).index("boundary")
    plan = np.asarray(plant.u_nominal, dtype=float)
    lo, hi = input_bounds(s)(plant)
    assert_allclose(lo, np.maximum(plant.u_min, plan - 0.05))
    assert_allclose(hi, np.minimum(plant.u_max, plan + 0.05))
    floored = input_bounds(dataclasses.replace(s, plan_floor=("boundary",)))(plant)  # the tighter bound holds
    assert floored[0][b] == pytest.approx(plan[b]) and floored[1][b] == pytest.approx(min(plant.u_max[b], plan[b] + 0.05))

    def pi(sign):  # a PI on the gates that a density far from its reference drives to a bound
        return FeedbackGating(plant.n_inputs, plant.u_min, plant.u_max, K_P=0.0, K_I=sign * 1.0, input_index=b,
                              horizon=s.horizon)
    for ref in (np.zeros(2), np.full(2, 1e3)):  # far above (it closes), far below (it opens)
        run = run_scenario(s, "congested", {"gating": pi(1)}, ref)["gating"][1]
        moved = run.u[run.controlled, b] - plan[b]
        assert np.abs(moved).max() <= 0.05 + 1e-9
        assert np.abs(moved).max() > 0.04  # it reached the band's edge
    free = run_scenario(dataclasses.replace(s, plan_band=None), "congested", {"gating": pi(1)}, np.zeros(2))
    assert np.abs(free["gating"][1].u[free["gating"][1].controlled, b] - plan[b]).max() > 0.1
    assert data_key(s) == data_key(LatticeSettings(plant="mfd", progress=False, duration=1800.0))
    for bad in (0.0, 1.0, float("nan"), True):
        with pytest.raises(ValueError, match="plan_band must be None"):
            LatticeSettings(plant="mfd", plan_band=bad)


def test_hold_unsigned_holds_the_inputs_the_data_do_not_sign():
    from toolbox.studies.data import data_key
    from toolbox.studies.pipeline import hold_unsigned_inputs

    gains = {"boundary": {"inner": {"one_step_sign": -1}, "outer": {"one_step_sign": 0}},
             "interior": {"inner": {"one_step_sign": 0}, "outer": {"one_step_sign": 1}}}
    on = LatticeSettings(plant="mfd", hold_unsigned=True)
    assert hold_unsigned_inputs(on, gains, "inner").plan_hold == ("interior",)
    assert hold_unsigned_inputs(dataclasses.replace(on, plan_hold=("interior",)), gains, "inner").plan_hold == \
        ("interior",)  # named once
    assert hold_unsigned_inputs(on, gains, "outer").plan_hold == ("boundary",)
    assert hold_unsigned_inputs(LatticeSettings(plant="mfd"), gains, "inner").plan_hold == ()  # off by default
    assert hold_unsigned_inputs(on, "12 regression pairs are too few", "inner") is on  # no gains: nothing held
    assert data_key(on) == data_key(LatticeSettings(plant="mfd"))  # the data runs do not change
    with pytest.raises(ValueError, match="hold_unsigned must be True or False"):
        LatticeSettings(hold_unsigned="yes")


def test_hold_unsigned_in_a_run_holds_what_its_data_leave_unsigned(tmp_path):
    from identification.datasets import load_dataset
    from toolbox.lattice import run_lattice

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=1800.0, hold_unsigned=True)
    res = run_lattice(s, tmp_path / "run", scenarios=("congested",), controllers=("deepc", "none"))
    unsigned = [i for i, per in res["info"]["data_gains"].items() if per["inner"]["one_step_sign"] == 0]
    # the run's settings say what it held (these data sign the gates' effect, not the interior lights')
    assert list(res["settings"]["plan_hold"]) == unsigned == ["interior"]
    traj = data_of(tmp_path)  # (data.h5: the data runs excite every input, held or not)
    assert all(np.ptp(t.u[:, :2], axis=0).min() > 0.1 for t in traj)
    runs = {t.metadata["controller"]: t for t in load_dataset(tmp_path / "run" / "trajectories.h5")}
    names = ["boundary", "interior"]
    for name in unsigned:
        assert_allclose(runs["deepc"].u[:, names.index(name)], runs["no_control"].u[:, names.index(name)])
