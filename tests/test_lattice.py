"""The lattice comparison pipeline and the CLI, on the fast MFD plant; closed loop on every backend."""
import json

import numpy as np
import pytest

from identification.datasets import load_dataset
from models import LTIPlant, MFDRegionPlant, SumoPlant
from models.wrappers import GroupedPlant
from toolbox import ConstantController, closed_loop
from toolbox.cli import main
from toolbox.lattice import METRIC_KEYS, LatticeSettings, run_lattice


@pytest.fixture(scope="module")
def mfd_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lat")
    s = LatticeSettings(plant="mfd", data_runs=4, progress=False)
    return out, run_lattice(s, out)


def test_results_json_layout(mfd_run):
    out, summary = mfd_run
    on_disk = json.loads((out / "results.json").read_text())
    assert set(on_disk["scenarios"]) == {"uncongested", "congested"}
    for scen in on_disk["scenarios"].values():
        assert set(scen) == {"deepc", "mpc", "no_control"}
        totals = set()
        for ctrl in scen.values():
            for key in METRIC_KEYS + ("solve_time_median_ms", "solve_time_max_ms", "solver_failures"):
                assert key in ctrl and np.isfinite(ctrl[key]), key
            totals.add(round(ctrl["vehicles"] + ctrl["unfinished"], 3))
        assert len(totals) == 1  # every controller judged on the same demand
    assert 0 < on_disk["info"]["rho_cr"][0] < on_disk["info"]["rho_max"][0]


def test_outputs_written(mfd_run):
    out, _ = mfd_run
    for name in ("fig3.png", "mfd.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "regions.png").exists()  # the lattice has no map of its own
    data = load_dataset(out / "data.h5")
    assert len(data) == 4 and data[0].u.shape[1] == 3
    runs = load_dataset(out / "trajectories.h5")
    assert {t.metadata["controller"] for t in runs} == {"deepc", "mpc", "no_control"}
    assert not list(out.glob("*.tmp"))


def test_cli_runs_and_prints_table(tmp_path, capsys):
    rc = main(["lattice", "--plant", "mfd", "--scenario", "uncongested", "--controllers", "none,deepc,gating",
               "--data-runs", "4", "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Travel time (min)" in text and "9.330" in text  # the paper's value beside the measured one
    assert "gating: travel time" in text  # the feedback baseline's gain line
    res = json.loads((tmp_path / "results.json").read_text())
    assert set(res["scenarios"]["uncongested"]) == {"deepc", "gating", "no_control"}
    gating = res["scenarios"]["uncongested"]["gating"]
    assert gating["solver_failures"] == 0 and np.isfinite(gating["travel_time_min"])


def test_cli_rejects_unknown_controller(capsys):
    assert main(["lattice", "--controllers", "pid"]) == 2
    assert "pid" in capsys.readouterr().err


def test_settings_overrides_are_typed_and_checked(capsys):
    from toolbox.lattice import parse_overrides

    assert parse_overrides(["horizon=6", "R=20", "y_soft=none", "tracking_outer=upper", "R_mpc=50"]) == {
        "horizon": 6, "R": 20.0, "y_soft": None, "tracking_outer": "upper", "R_mpc": 50.0}
    assert parse_overrides(None) == {}
    assert parse_overrides(["progress=false"]) == {"progress": False}
    for bad, msg in (("horizon", "FIELD=VALUE"), ("horizn=6", "horizn"), ("horizon=six", "integer"),
                     ("R=abc", "number"), ("horizon=none", "cannot be None"), ("progress=maybe", "true or false")):
        with pytest.raises(ValueError, match=msg):
            parse_overrides([bad])
    assert main(["lattice", "--set", "lambda=3"]) == 2
    assert "lambda" in capsys.readouterr().err
    # settings are checked before anything runs
    for bad, msg in ((dict(horizon=0), "horizon"), (dict(samples_per_cycle=5, horizon=3), "cover"),
                     (dict(tracking_outer="lower"), "tracking_outer"), (dict(y_soft=-1.0), "y_soft"),
                     (dict(plant="vissim"), "plant"), (dict(sensor_failure=1.0), "sensor_failure"),
                     (dict(R_delta=-1.0), "R_delta"), (dict(R=-1.0), "R must"), (dict(R_mpc=-5.0), "R_mpc"),
                     (dict(tracking_below=1.5), "tracking_below"), (dict(tracking_below="x"), "tracking_below"),
                     (dict(plant="mfd", tracking_below=0.1), "applies to densities tracked 'upper'"),
                     (dict(traffic_model="meso"), "traffic_model applies to a scenario city"),
                     (dict(traffic_model="cellular"), "traffic_model must be one of")):
        with pytest.raises(ValueError, match=msg):
            LatticeSettings(**bad)
    assert main(["lattice", "--set", "horizon=0"]) == 2
    assert "horizon" in capsys.readouterr().err


def _lti():
    return LTIPlant((np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]])), u_nominal=0.2)


@pytest.mark.parametrize("backend", ["lti", "mfd", "sumo"])
def test_closed_loop_runs_unchanged_on_every_backend(backend):
    if backend == "lti":
        plant = _lti()
    elif backend == "mfd":
        plant = MFDRegionPlant.lattice("uncongested", seed=0)
    else:
        plant = GroupedPlant(SumoPlant.lattice("uncongested", seed=0, cap=600.0),
                             {"all": list(range(12))}, exogenous=["d_outer_inner"])
    try:
        ctrl = ConstantController(np.full(plant.n_inputs, 0.5 if backend != "lti" else 0.1), horizon=3, T_ini=2)
        rec = closed_loop(plant, ctrl, 5, np.zeros(plant.n_outputs), apply=1, progress=False)
        assert rec.y.shape == (5, plant.n_outputs) and np.isfinite(rec.y).all()
        assert rec.u.shape == (5, plant.n_inputs) and rec.d.shape == (5, plant.n_exogenous)
        assert rec.failures == 0
    finally:
        plant.close()


def test_grouped_plant_nominal_is_every_members_nominal():
    base = MFDRegionPlant.lattice("uncongested", seed=0)
    base.u_nominal = np.linspace(0.4, 0.6, base.n_inputs)
    g = GroupedPlant(base, {"a": range(0, 6), "b": range(6, 12)}, exogenous=["d_outer_inner"])
    np.testing.assert_allclose(g.expand(g.u_nominal), base.u_nominal)
    full = g.expand([0.9, 0.1])  # offsets kept, clipped to the members' bounds
    assert full.max() <= base.u_max.max() and full.min() >= base.u_min.min()
    assert g.n_exogenous == 1 and g.forecast(3).shape == (3, 1)


def test_default_tracking_is_the_case_studys():
    assert LatticeSettings().tracking == "upper" and LatticeSettings(plant="mfd").tracking == "two_sided"
    assert LatticeSettings(tracking="two_sided").tracking == "two_sided"  # the paper's cost, on request
    assert LatticeSettings(plant="city").tracking == "upper"  # Bad Hersfeld
    assert LatticeSettings(plant="city", tracking="two_sided").tracking == "two_sided"
    with pytest.raises(ValueError, match="tracking"):
        LatticeSettings(tracking="lower")


def test_table_flags_gains_from_unfinished_vehicles():
    from toolbox.lattice import format_table

    def m(tt, unfinished):
        return {"travel_time_min": tt, "travel_time_with_delay_min": tt + 1.0, "vehicles": 1000 - unfinished,
                "unfinished": unfinished}

    res = {"scenarios": {"congested": {"deepc": m(9.0, 5), "mpc": m(5.0, 400), "no_control": m(10.0, 0)}}}
    text = format_table(res)
    lines = {ln.split(":")[0].strip(): ln for ln in text.splitlines() if "than no control" in ln}
    assert "10.0% lower" in lines["deepc"] and "NOT COMPARABLE" not in lines["deepc"]
    assert "50.0% lower" in lines["mpc"] and "NOT COMPARABLE on completed trips: 400 more vehicles" in lines["mpc"]
    assert "NOTE" not in text
    res["info"] = {"mfd_capacity_observed": {"inner": False, "outer": True}}
    assert "critical density (the reference) is not measured" in format_table(res).splitlines()[-1]
    assert "region(s) inner:" in format_table(res)
    # a region whose critical density no controller uses is left out of the note
    res["info"]["mfd_reference_used"] = {"inner": False, "outer": True}
    assert "NOTE" not in format_table(res)
    res["info"]["mfd_reference_used"] = {"inner": True, "outer": False}
    assert "region(s) inner:" in format_table(res)
    # the data's gains: a note names the inputs whose effect on the inner density they leave unsigned
    res["info"] = {"data_gains": {"boundary": {"inner": {"one_step_sign": 0}, "outer": {"one_step_sign": 1}},
                                  "interior": {"inner": {"one_step_sign": -1}, "outer": {"one_step_sign": 0}}}}
    assert "do not sign the effect of boundary on the inner density" in format_table(res)
    res["info"]["data_gains"]["boundary"]["inner"]["one_step_sign"] = 1
    assert "NOTE" not in format_table(res)
    res["info"]["data_gains"] = "12 regression pairs are too few for 5 regressors"  # too little data: no note
    assert "NOTE" not in format_table(res)
    res["scenarios"]["congested"]["deepc"]["input_at_bound_share"] = 0.72
    res["scenarios"]["congested"]["mpc"]["input_at_bound_share"] = 0.1
    lines = {ln.split(":")[0].strip(): ln for ln in format_table(res).splitlines() if "than no control" in ln}
    assert "sat at its bound for 72%" in lines["deepc"] and "bound" not in lines["mpc"]


def test_samples_per_cycle_sets_sampling_and_hold():
    from toolbox.lattice import make_plant

    plant = make_plant(LatticeSettings(samples_per_cycle=5), "uncongested", 0)
    try:
        assert plant.dt == pytest.approx(13.0) and plant.hold == 5
    finally:
        plant.close()
    with pytest.raises(ValueError, match="samples_per_cycle"):
        make_plant(LatticeSettings(samples_per_cycle=0), "uncongested", 0)


def test_data_runs_hold_each_plan_over_its_cycle():
    from toolbox.lattice import collect_data

    s = LatticeSettings(samples_per_cycle=5, data_runs=2, data_duration=260.0, progress=False)
    traj = collect_data(s)[0][0]
    u = traj.u[:, :2]  # the two green ratios (the demand column varies freely)
    assert u.shape[0] == 20
    blocks = u.reshape(4, 5, 2)
    assert np.all(blocks == blocks[:, :1])  # constant within each cycle
    assert np.any(np.diff(blocks[:, 0], axis=0) != 0)  # and new plans between cycles


def test_excitation_dwell_holds_plans_over_several_cycles():
    from toolbox.lattice import collect_data

    def plans(**kw):
        s = LatticeSettings(plant="mfd", data_runs=2, data_duration=90.0 * 60, progress=False, **kw)
        return collect_data(s)[0][0].u[:, :2]

    single, dwell = plans(), plans(excitation_cycles=4)
    repeats = lambda u: np.mean(np.all(np.diff(u, axis=0) == 0, axis=1))  # noqa: E731
    assert repeats(single) == 0.0  # a new plan every cycle
    assert 0.4 < repeats(dwell) < 0.9  # dwells of 1..4 cycles: 60% repeats expected
    runs = np.diff(np.flatnonzero(np.r_[True, np.any(np.diff(dwell, axis=0) != 0, axis=1), True]))
    assert runs.max() <= 4
    with pytest.raises(ValueError, match="excitation_cycles"):
        LatticeSettings(excitation_cycles=0)
