"""The evaluation protocol: control until the network is empty, measured exogenous input, a loop
that survives any controller fault, the plateau critical density, checks before any simulation,
output folders written as a unit."""
import dataclasses
import json
import os
import signal

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import data_of, random_system
from identification.mfd_fit import fit_mfd
from models import LTIPlant
from toolbox import ConstantController, closed_loop
from toolbox.cli import main
from toolbox.lattice import LatticeSettings, check_run, make_plant, run_folder
from toolbox.predictive import PredictiveResult


def _mfd_plant(scenario="congested", **kw):
    return make_plant(LatticeSettings(plant="mfd", **kw), scenario, seed=3)


# -- control until empty -------------------------------------------------------------------
def test_until_done_keeps_the_controller_in_the_loop_to_the_empty_network():
    plant = _mfd_plant("uncongested")
    cap_steps = int(7200 / plant.dt)
    rec = closed_loop(plant, ConstantController(None, horizon=2, T_ini=2), cap_steps, [30.0, 30.0],
                      u_ref="nominal", apply=1, progress=False, until_done=True)
    assert plant.done()
    assert len(rec.t) < cap_steps  # it stopped when the network emptied, before the cap
    assert rec.controlled[2:].all()  # the controller's input acted to the very end
    assert len(rec.y) == len(rec.u) == len(rec.d) == len(rec.t)
    # without until_done it runs every step it is given
    rec2 = closed_loop(plant, ConstantController(None, horizon=2, T_ini=2), 20, [30.0, 30.0], u_ref="nominal",
                       apply=1, progress=False)
    assert len(rec2.t) == 20


def test_until_done_needs_a_plant_that_can_end():
    class NoDone:
        dt, n_outputs, n_inputs, n_exogenous, hold = 1.0, 1, 1, 0, 1
        u_nominal, u_min, u_max = np.zeros(1), -np.ones(1), np.ones(1)
        done = None

    with pytest.raises(ValueError, match="done"):
        closed_loop(NoDone(), ConstantController([0.0]), 5, [0.0], until_done=True, progress=False)


def test_window_holds_the_measured_inflow_not_the_schedule():
    """The loop records the flow that entered the network, not the schedule."""
    plant = _mfd_plant("congested")
    rec = closed_loop(plant, ConstantController(None, horizon=2, T_ini=2), 60, [30.0, 30.0], u_ref="nominal",
                      apply=1, progress=False)
    entered = rec.d[:, 0].sum() * plant.dt / 3600.0
    assert_allclose(entered, plant.plant.entered, rtol=1e-9)
    sched = plant.plant.history()["d"][:, 2]  # the schedule of d_outer_inner (row-major p x p, inner first)
    # at the peak the origin queue holds vehicles back, then lets them in after the schedule's peak
    assert np.max(np.abs(rec.d[:, 0] - sched)) > 0.05 * sched.max()
    assert_allclose(rec.d[:, 0].sum(), sched.sum(), rtol=0.02)  # the same vehicles, entered later


# -- the loop survives any controller fault --------------------------------------------------
class Faulty:
    """Raises ValueError every third solve, returns NaN with success=True every third, else zeros."""

    T_ini, horizon, dt = 2, 3, None

    def __init__(self):
        self.calls = 0

    def solve(self, u_ini, y_ini, y_ref, u_ref=None, d=None):
        self.calls += 1
        if self.calls % 3 == 1:
            raise ValueError("injected fault")
        u = np.full((3, 1), np.nan if self.calls % 3 == 2 else 0.25)
        return PredictiveResult(u=u, y=np.zeros((3, 1)), cost=0.0, success=True, status="ok", solve_time=0.0)


def test_loop_survives_exceptions_and_non_finite_answers():
    plant = LTIPlant(random_system(2, 1, 1, seed=2), u_min=-1, u_max=1)
    rec = closed_loop(plant, Faulty(), 20, [0.0], apply=1, progress=False)
    assert rec.failures == 12  # 18 solves, two of every three faulty
    assert any("ValueError: injected fault" in s for s in rec.statuses)
    assert any("non-finite" in s for s in rec.statuses)
    assert np.all(np.isfinite(rec.u)) and np.all(np.abs(rec.u) <= 1)
    # the fallback is the previous input: after a good solve (0.25) the faults keep 0.25
    good = [k for k, s in enumerate(rec.statuses) if s == "ok"]
    assert good and np.all(rec.u[2 + good[0]:][:, 0] == pytest.approx(0.25))


def test_controller_dt_must_match_the_plant():
    plant = LTIPlant(random_system(2, 1, 1, seed=2), dt=2.0)
    ctrl = ConstantController([0.0], horizon=2, T_ini=1)
    ctrl.dt = 5.0
    with pytest.raises(ValueError, match="dt = 5 s but the plant samples every 2 s"):
        closed_loop(plant, ctrl, 5, [0.0], progress=False)


# -- the plateau critical density ------------------------------------------------------------
def test_binned_mfd_takes_the_middle_of_the_plateau():
    rng = np.random.default_rng(0)
    rho = rng.uniform(0, 80, 4000)
    flow = np.minimum(np.minimum(20 * rho, 400.0), 400.0 - 10 * np.clip(rho - 45, 0, None))
    fit = fit_mfd(rho, flow + rng.normal(0, 5, rho.size), method="binned", bin_width=2.0)
    # the flat top runs from 20 to 45 veh/km: its middle, not its low edge
    assert fit.params["critical_density_low"] == pytest.approx(20, abs=2.5)
    assert fit.params["critical_density_high"] == pytest.approx(46, abs=2.5)
    assert fit.critical_density == pytest.approx(33, abs=2.5)
    assert fit.capacity == pytest.approx(400, rel=0.02)
    # a parabola's argmax on the same data is elsewhere
    assert abs(fit_mfd(rho, flow, degree=2).critical_density - fit.critical_density) > 3
    assert fit(10.0) == pytest.approx(200, rel=0.05)
    with pytest.raises(ValueError, match="too few density bins"):
        fit_mfd(rho[:40], flow[:40], method="binned", bin_width=40.0, min_bin=5, min_points=1)


def test_a_dip_of_noise_in_the_plateau_splits_it_unless_it_spans():
    # the flat top from 20 to 45 veh/km with one bin (30-32) of few points dipping below 95 %
    rng = np.random.default_rng(1)
    rho = rng.uniform(0, 80, 4000)
    flow = np.minimum(np.minimum(20 * rho, 400.0), 400.0 - 10 * np.clip(rho - 45, 0, None))
    flow = flow + rng.normal(0, 2, rho.size)
    keep = ~((rho >= 30) & (rho < 32)) | (np.arange(rho.size) % 10 == 0)
    rho, flow = rho[keep], np.where((rho[keep] >= 30) & (rho[keep] < 32), 340.0, flow[keep])
    flow[np.argmin(np.abs(rho - 41))] += 400.0  # one bin past the dip comes out best
    adjacent = fit_mfd(rho, flow, method="binned", bin_width=2.0)
    span = fit_mfd(rho, flow, method="binned", bin_width=2.0, plateau="span")
    assert adjacent.params["critical_density_low"] == pytest.approx(32, abs=0.1)  # the island past the dip
    assert span.params["critical_density_low"] == pytest.approx(20, abs=2.5)
    assert span.params["critical_density_high"] == pytest.approx(46, abs=2.5)
    assert span.critical_density == pytest.approx(33, abs=2.5) and span.params["plateau"] == "span"
    assert span.capacity == adjacent.capacity
    with pytest.raises(ValueError, match="plateau must be 'adjacent' or 'span'"):
        fit_mfd(rho, flow, method="binned", plateau="middle")


# -- checks before any simulation --------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["--seed", "-1"], "seed must be a non-negative integer"),
    (["--duration", "100"], "must exceed the warm-up"),
    (["--duration", "9000"], "longer than the cap"),
    (["--set", "T_ini=500"], "must exceed T_ini + horizon"),
    (["--set", "horizon=300"], "must exceed T_ini + horizon"),
    (["--set", "mfd_plateau=middle"], "mfd_plateau must be 'adjacent' or 'span'"),
    (["--set", "density_aggregate=median"], "density_aggregate must be 'mean' or 'length_weighted'"),
    (["--plant", "mfd", "--set", "density_aggregate=length_weighted"], "the MFD plant's densities are its regions'"),
    (["--set", "data_duration=100"], "data_duration"),
    (["--set", "sumo_options=--meso-jam-threshold 0.6"], "not plant='mfd'"),
    (["--set", "data_duration=1350", "--data-runs", "2"], "too little data"),
])
def test_cli_user_errors_stop_before_any_simulation(args, message, capsys, tmp_path):
    rc = main(["lattice", "--plant", "mfd", "--out", str(tmp_path / "o"), "--quiet"] + args)
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_output_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        check_run(LatticeSettings(plant="mfd"), f)
    with pytest.raises(ValueError, match="not writable"):
        check_run(LatticeSettings(plant="mfd"), f / "below")


# -- output folders as a unit ------------------------------------------------------------------
def test_run_folder_replaces_the_output_whole_or_not_at_all(tmp_path):
    out = tmp_path / "run"
    with run_folder(out) as work:
        (work / "results.json").write_text(json.dumps({"seed": 1}))
        (work / "data.h5").write_bytes(b"one")
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == {"results.json", "data.h5"}
    first = manifest["run_id"]
    # an interrupted second run leaves the first as it was, and no partial folder
    with pytest.raises(KeyboardInterrupt):
        with run_folder(out) as work:
            (work / "data.h5").write_bytes(b"two")
            raise KeyboardInterrupt
    assert (out / "data.h5").read_bytes() == b"one"
    assert json.loads((out / "manifest.json").read_text())["run_id"] == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    # a complete second run replaces every file: nothing of the first is left
    with run_folder(out) as work:
        (work / "results.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "results.json"]


# -- stronger baselines and the bound, on the MFD plant ------------------------------------------
def test_mfd_plant_comparison_with_model_based_baselines_and_the_oracle(tmp_path):
    from toolbox.lattice import run_lattice

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False)
    res = run_lattice(s, tmp_path / "run", scenarios=("congested",),
                      controllers=("deepc", "mpc_mfd", "nmpc", "oracle", "none"))
    c = res["scenarios"]["congested"]
    base = c["no_control"]["travel_time_with_delay_min"]
    for k in ("deepc", "mpc_mfd", "nmpc", "oracle"):
        assert c[k]["unfinished"] <= c["no_control"]["unfinished"] + 1.0, k  # no vehicles held out
    # the oracle (the plant's own equations, the exact demand) is the best
    assert c["oracle"]["travel_time_with_delay_min"] == min(v["travel_time_with_delay_min"] for v in c.values())
    assert c["oracle"]["travel_time_with_delay_min"] < 0.6 * base
    assert c["oracle"]["solver_failures"] == 0
    info = res["info"]
    assert info["regions"][0] == "inner" and len(info["q_max"]) == len(info["rho_cr"]) == 2
    # the data's own account of each green ratio's effect on each region (one model per pair)
    gains = info["data_gains"]
    assert list(gains) == ["boundary", "interior"] and all(list(v) == ["inner", "outer"] for v in gains.values())
    assert {g["samples"] for v in gains.values() for g in v.values()} == {sum(len(t.y) - 1 for t in data_of(tmp_path))}
    assert all(g["one_step_sign"] in (-1, 0, 1) and g["one_step_se_veh_km"] > 0 for v in gains.values()
               for g in v.values())
    assert 0 < info["rho_cr"][0] < info["rho_max"][0]
    for k in c:  # the regime figures of every controller
        assert c[k]["inner_density_peak_veh_km"] > 0 and np.isfinite(c[k]["inner_flow_at_peak_veh_h"])


def test_every_run_goes_in_a_process_of_its_own_no_control_first(monkeypatch):
    from toolbox.studies import pipeline
    from toolbox.studies import runs as study_runs

    order = pipeline.run_order(("uncongested", "congested"), {"deepc": 1, "mpc": 2, "none": 3})
    assert [tuple(r) for r in order] == [("uncongested", "none"), ("congested", "none"), ("uncongested", "deepc"),
                                         ("congested", "deepc"), ("uncongested", "mpc"), ("congested", "mpc")]
    assert repr(order[1]) == "'congested' / none"
    seen = []

    def fake(settings, scenario, ctrls, rho_cr, out=None):
        seen.append((scenario, tuple(ctrls)))
        return {pipeline.CONTROLLER_KEYS[n]: (os.getpid(), scenario) for n in ctrls}

    monkeypatch.setattr(study_runs, "run_scenario", fake)
    ctrls = {"deepc": None, "mpc": None, "none": None}
    got = pipeline.run_scenarios(LatticeSettings(plant="mfd", jobs=2, progress=False), ("uncongested", "congested"),
                                 ctrls, np.zeros(2))
    assert list(got) == ["uncongested", "congested"]
    for scen, runs in got.items():
        assert list(runs) == ["deepc", "mpc", "no_control"]  # the table's order, whatever ran first
        assert {v[1] for v in runs.values()} == {scen}
        assert len({v[0] for v in runs.values()}) == 3 and os.getpid() not in {v[0] for v in runs.values()}
    serial = pipeline.run_scenarios(LatticeSettings(plant="mfd", jobs=1, progress=False), ("uncongested", "congested"),
                                    ctrls, np.zeros(2))
    assert seen[0] == ("uncongested", ("none",)) and len(seen) == 6  # one controller a call, in run_order
    assert {s: list(r) for s, r in serial.items()} == {s: list(r) for s, r in got.items()}


def test_oracle_on_a_sumo_plant_is_refused_before_any_simulation(tmp_path):
    with pytest.raises(ValueError, match="oracle .* needs plant='mfd'"):
        check_run(LatticeSettings(plant="sumo"), tmp_path / "o", controllers=("oracle", "none"))


def test_scenarios_in_parallel_processes_give_the_serial_results():
    from toolbox.lattice import build_controllers, collect_data, fit_lattice_mfd, region_names, run_scenarios

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False)
    data, road = collect_data(s)
    probe = make_plant(s, "uncongested", 0)
    fits = fit_lattice_mfd(road, region_names(probe), method="binned")
    ctrls, rho_cr, _ = build_controllers(s, data, fits, probe, ("deepc", "none"))
    par = run_scenarios(LatticeSettings(plant="mfd", jobs=2, progress=False), ("uncongested", "congested"), ctrls,
                        rho_cr)
    ser = run_scenarios(LatticeSettings(plant="mfd", jobs=1, progress=False), ("uncongested", "congested"), ctrls,
                        rho_cr)
    for scen in ser:
        for k in ser[scen]:
            assert_allclose(par[scen][k][1].y, ser[scen][k][1].y)
            assert par[scen][k][0]["travel_time_min"] == ser[scen][k][0]["travel_time_min"]


def test_the_reference_is_the_share_of_the_critical_density_every_controller_steers_to():
    from toolbox.lattice import build_controllers, collect_data, fit_lattice_mfd, region_names, run_scenario

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False)
    data, road = collect_data(s)
    probe = make_plant(s, "congested", 0)
    fits = fit_lattice_mfd(road, region_names(probe), method="binned")
    _, ref1, info1 = build_controllers(s, data, fits, probe, ("gating",))
    low = dataclasses.replace(s, reference_share=0.8)
    ctrls, ref08, info08 = build_controllers(low, data, fits, probe, ("gating",))
    assert_allclose(ref1, info1["rho_cr"])
    assert_allclose(ref08, 0.8 * np.asarray(info08["rho_cr"]))
    assert_allclose(info08["rho_ref"], ref08)
    run = run_scenario(low, "congested", ctrls, ref08)["gating"][1]
    assert_allclose(run.y_ref[:, 0], ref08[0])  # what the loop steered to
    with pytest.raises(ValueError, match="reference_share must be in"):
        LatticeSettings(plant="mfd", reference_share=0.0)


def test_tracking_below_reaches_every_tracker():
    from toolbox.lattice import build_controllers, collect_data, fit_lattice_mfd, region_names

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, tracking="upper", tracking_below=0.25)
    data, road = collect_data(s)
    probe = make_plant(s, "congested", 0)
    fits = fit_lattice_mfd(road, region_names(probe), method="binned")
    ctrls, _, _ = build_controllers(s, data, fits, probe, ("deepc", "mpc", "mpc_mfd"), road=road)
    assert {k: c.options.below_weight for k, c in ctrls.items()} == {"deepc": 0.25, "mpc": 0.25, "mpc_mfd": 0.25}


def test_tts_weight_is_the_lane_weighted_mean_density_in_every_tracker():
    from toolbox.lattice import build_controllers, collect_data, fit_lattice_mfd, region_names

    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, tts_weight=2.0)
    data, road = collect_data(s)
    probe = make_plant(s, "congested", 0)
    names = region_names(probe)
    fits = fit_lattice_mfd(road, names, method="binned")
    ctrls, _, _ = build_controllers(s, data, fits, probe, ("deepc", "mpc", "mpc_mfd"), road=road)
    lane = np.array([road["region_lane_km"][r] for r in names])
    for k, c in ctrls.items():
        assert_allclose(c.y_linear, 2.0 * lane / lane.sum(), err_msg=k)
    assert lane[0] != lane[1]  # the regions' shares differ: the weights are not a plain mean
    plain, _, _ = build_controllers(LatticeSettings(plant="mfd", data_runs=4, progress=False), data, fits, probe,
                                    ("deepc",), road=road)
    assert not np.any(plain["deepc"].y_linear)
    with pytest.raises(ValueError, match="tts_weight needs the data runs' road data"):
        build_controllers(s, data, fits, probe, ("deepc",))
    build_controllers(s, data, fits, probe, ("gating", "none"))  # no controller takes it: no road data needed
    for bad in (-1.0, np.inf, "x"):
        with pytest.raises(ValueError, match="tts_weight must be"):
            LatticeSettings(plant="mfd", tts_weight=bad)


def test_gates_only_leaves_the_interior_lights_at_their_plan(tmp_path):
    s = LatticeSettings(plant="mfd", gates_only=True, progress=False)
    plant = make_plant(s, "congested", 0)
    assert plant.input_names == ("boundary",)
    assert make_plant(LatticeSettings(plant="mfd"), "congested", 0).input_names == ("boundary", "interior")
    plant.reset(0)
    plant.step([0.2])
    inner = plant.plant  # the wrapped MFD plant: every interior light kept its nominal ratio
    u = inner.history()["u"][-1]
    names = list(inner.input_names)
    from toolbox.studies.lattice import INTERIOR
    for lid in INTERIOR:
        assert u[names.index(lid)] == pytest.approx(inner.u_nominal[names.index(lid)])
    with pytest.raises(ValueError, match="with gates_only=True only deepc"):
        check_run(s, tmp_path / "o", controllers=("deepc", "nmpc", "none"))
    check_run(s, tmp_path / "o", controllers=("deepc", "mpc", "gating", "none"))


def test_deepc_regimes_builds_one_predictor_per_side_of_the_split():
    from toolbox.lattice import build_controllers, collect_data, fit_lattice_mfd, region_names
    from toolbox.regime import RegimeDeePC
    from toolbox.studies.data import data_key

    s = LatticeSettings(plant="mfd", deepc_regimes=0.8, progress=False)
    assert data_key(s) == data_key(LatticeSettings(plant="mfd", progress=False))  # the same data runs
    data, road = collect_data(s)
    probe = make_plant(s, "congested", 0)
    fits = fit_lattice_mfd(road, region_names(probe), method="binned")
    with pytest.warns(RuntimeWarning, match=r"regime 1 \(y\[0\] >= .*data windows\): inputs not persistently"):
        ctrls, rho_ref, info = build_controllers(s, data, fits, probe, ("deepc", "none"))  # the few windows above
    ctrl = ctrls["deepc"]
    assert isinstance(ctrl, RegimeDeePC) and len(ctrl.regimes) == 2
    assert info["deepc_regimes"]["inputs_exciting"] == [True, False]
    assert list(info["pe"]) == [ctrl.describe(0), ctrl.describe(1)]
    # it runs in the loop, its solves named by regime
    from toolbox.studies.pipeline import run_scenario
    runs = run_scenario(dataclasses.replace(s, duration=3000.0), "congested", {"deepc": ctrl}, rho_ref)
    statuses = set(runs["deepc"][1].statuses)
    assert any(st.startswith("regime 0") for st in statuses) and any(st.startswith("regime 1") for st in statuses)
    assert_allclose(info["deepc_regimes"]["edges"], [0.8 * info["rho_cr"][0]])
    assert sum(info["deepc_regimes"]["columns"]) == sum(len(t.y) - s.T_ini - s.horizon + 1 for t in data[:-1])
    assert len(info["pe"]) == 2
    with pytest.raises(ValueError, match="deepc_regimes and deepc_online cannot be combined"):
        LatticeSettings(plant="mfd", deepc_regimes=1.0, deepc_online=5)
    with pytest.raises(ValueError, match="deepc_regimes must be None or a positive share"):
        LatticeSettings(plant="mfd", deepc_regimes=0.0)


def test_a_controlled_period_that_ends_before_the_demand_is_refused(tmp_path):
    # the lattice's trips depart from 1,400 s to 2,200 s: a period of 900 s would only freeze an input
    with pytest.raises(ValueError, match="ends before the last departures"):
        check_run(LatticeSettings(plant="sumo", duration=900.0), tmp_path / "o")
    check_run(LatticeSettings(plant="sumo", duration=3600.0), tmp_path / "o")  # the earlier protocol, allowed


def test_options_a_plant_cannot_honour_are_refused():
    with pytest.raises(ValueError, match="samples_per_cycle applies to the SUMO plants"):
        LatticeSettings(plant="mfd", samples_per_cycle=2, horizon=6)


# -- fault injection ------------------------------------------------------------------------------
def test_fault_injection_controller_exceptions_and_half_the_sensors_failed(tmp_path, monkeypatch):
    """Exceptions at random solves and 50% failed sensors: the run finishes and counts the failures."""
    from toolbox import DeePC
    from toolbox.lattice import run_lattice

    rng = np.random.default_rng(5)
    real = DeePC.solve

    def flaky(self, *a, **k):
        if rng.random() < 0.3:
            raise RuntimeError("injected solver crash") if rng.random() < 0.5 else ValueError("injected bad value")
        return real(self, *a, **k)

    monkeypatch.setattr(DeePC, "solve", flaky)
    s = LatticeSettings(plant="mfd", data_runs=4, sensor_failure=0.5, progress=False, jobs=1)
    res = run_lattice(s, tmp_path / "run", scenarios=("congested",), controllers=("deepc", "none"))
    d = res["scenarios"]["congested"]["deepc"]
    assert d["solver_failures"] > 5 and np.isfinite(d["travel_time_min"])
    assert res["scenarios"]["congested"]["no_control"]["failed_sensors"] > 0
    assert (tmp_path / "run" / "manifest.json").exists()


def test_sigterm_in_the_middle_leaves_nothing_half_written(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json").write_text('{"earlier": true}')
    proc = subprocess.Popen([sys.executable, "-m", "toolbox.cli", "lattice", "--plant", "mfd", "--out", str(out),
                             "--controllers", "deepc,nmpc,none", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".run.partial-*")):
        time.sleep(0.05)
    assert list(tmp_path.glob(".run.partial-*")), "the run never started writing"
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    assert rc == 128 + signal.SIGTERM, proc.stderr.read().decode(errors="replace")[-3000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no partial folder left
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]  # the earlier output untouched
    assert json.loads((out / "results.json").read_text()) == {"earlier": True}


def test_tuned_values_round_trip_and_keep_other_entries(tmp_path):
    from toolbox.studies.casestudy import TUNED_FILE, tuned_values, write_tuned_values

    path = tmp_path / "tuned.json"
    path.write_text(TUNED_FILE.read_text())
    before = tuned_values("sumo", path)
    write_tuned_values("mfd", {"R": 7.0, "nmpc_horizon": 9.0}, ("deepc", "nmpc"), "a command", path=path)
    after = tuned_values("mfd", path)
    assert after["R"] == 7.0 and after["nmpc_horizon"] == 9 and isinstance(after["nmpc_horizon"], int)
    assert tuned_values("sumo", path) == before  # other entries untouched
    assert json.loads(path.read_text())["mfd"]["sources"]["nmpc"] == "a command"
    with pytest.raises(ValueError, match="not tuned fields: Q"):
        write_tuned_values("mfd", {"Q": 1.0}, ("deepc",), "x", path=path)


def test_a_sigterm_mangled_by_a_c_extension_still_exits_as_the_sigterm(tmp_path, monkeypatch):
    """A SIGTERM's SystemExit raised inside a CasADi call can come out as SWIG's NotImplementedError
    (seen in CI while nmpc's region model was being fitted): the CLI exits 128 + SIGTERM all the same."""
    import signal

    from toolbox.studies import pipeline
    from toolbox.studies.cli import main

    def interrupted(*args, **kwargs):
        pipeline.STOP["requested"] = True  # what the SIGTERM handler sets before raising
        raise NotImplementedError("Wrong number or type of arguments for function 'Function_call'.")

    monkeypatch.setattr(pipeline, "run_study", interrupted)
    monkeypatch.setitem(pipeline.STOP, "requested", False)
    with pytest.raises(SystemExit) as exc:
        main(["lattice", "--plant", "mfd", "--out", str(tmp_path / "run"), "--quiet"])
    assert exc.value.code == 128 + signal.SIGTERM
    # without a stop request the error is the error
    monkeypatch.setitem(pipeline.STOP, "requested", False)
    monkeypatch.setattr(pipeline, "run_study", lambda *a, **k: (_ for _ in ()).throw(NotImplementedError("bug")))
    with pytest.raises(NotImplementedError, match="bug"):
        main(["lattice", "--plant", "mfd", "--out", str(tmp_path / "run"), "--quiet"])


def test_a_stop_request_mangled_inside_a_controller_still_ends_the_run(tmp_path, monkeypatch):
    """A SIGTERM whose SystemExit comes out of a CasADi call as another exception (SWIG's
    NotImplementedError) is a failed solve for ``closed_loop``: the run must still end at the
    next sample, not after the whole scenario (a scenario worker stopped by its pool did)."""
    from toolbox.deepc import DeePC
    from toolbox.lattice import run_lattice
    from toolbox.studies import pipeline

    monkeypatch.setitem(pipeline.STOP, "requested", False)
    calls = []

    def stopped_inside(self, *a, **k):
        calls.append(1)
        pipeline.STOP["requested"] = True  # what the CLI's handler sets before raising
        raise NotImplementedError("Wrong number or type of arguments for overloaded function")

    monkeypatch.setattr(DeePC, "solve", stopped_inside)
    s = LatticeSettings(plant="mfd", data_runs=4, progress=False, jobs=1)
    with pytest.raises(SystemExit) as err:
        run_lattice(s, tmp_path / "run", scenarios=("congested",), controllers=("deepc", "none"))
    assert err.value.code == 128 + signal.SIGTERM and len(calls) == 1
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run.partial-*"))



def test_a_stop_swallowed_before_the_scenario_workers_fork_ends_the_run(tmp_path, monkeypatch):
    """A stop request whose SystemExit was swallowed in the parent before the scenarios fork (STOP
    set, the run going on): the workers inherit it and end at their first sample, so the parent
    must end the run too, not wait for the pool's lost tasks for ever (as a wait without timeout
    did, once the workers checked for stops; the alarm turns such a hang into a failure)."""
    from toolbox.lattice import run_lattice
    from toolbox.studies import pipeline

    monkeypatch.setitem(pipeline.STOP, "requested", False)
    real = pipeline.build_controllers

    def swallowed(*a, **k):
        out = real(*a, **k)
        pipeline.STOP["requested"] = True  # the handler ran; its SystemExit did not come out
        return out

    def too_long(signum, frame):
        raise TimeoutError("the stopped run did not end within 60 s")

    monkeypatch.setattr(pipeline, "build_controllers", swallowed)
    old = signal.signal(signal.SIGALRM, too_long)
    signal.alarm(60)
    try:
        with pytest.raises(SystemExit) as err:
            run_lattice(LatticeSettings(plant="mfd", data_runs=4, progress=False, jobs=2), tmp_path / "run",
                        controllers=("deepc", "none"))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert err.value.code == 128 + signal.SIGTERM
    assert not (tmp_path / "run").exists() and not list(tmp_path.glob(".run.partial-*"))


def test_a_scenario_worker_killed_on_its_own_is_an_error_not_a_hang(monkeypatch):
    """multiprocessing's pool replaces a worker that dies and never ends its task: the parent
    must notice the lost worker and say so, not wait for ever."""
    import os
    import time

    from toolbox.studies import pipeline
    from toolbox.studies import runs as study_runs

    def fake_run_scenario(settings, scenario, ctrls, rho_cr, out=None):
        if scenario == "congested":
            os.kill(os.getpid(), signal.SIGKILL)  # the out-of-memory killer, say
        return {"no_control": scenario}

    monkeypatch.setattr(study_runs, "run_scenario", fake_run_scenario)
    old = signal.signal(signal.SIGALRM, lambda *a: pytest.fail("run_scenarios hung on a killed worker"))
    signal.alarm(60)
    t0 = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match=r"run 'congested' ended \(killed by signal 9\) without its result"):
            pipeline.run_scenarios(LatticeSettings(plant="mfd", jobs=2, progress=False),
                                   ("uncongested", "congested"), {}, np.zeros(2))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert time.monotonic() - t0 < 30
    # the same fake without the kill runs through the same pool; the parent waits without spinning
    def slow(st, sc, c, r, out=None):
        time.sleep(1.5 if sc == "congested" else 0.0)
        return {"no_control": sc}
    monkeypatch.setattr(study_runs, "run_scenario", slow)
    cpu = time.process_time()
    got = pipeline.run_scenarios(LatticeSettings(plant="mfd", jobs=2, progress=False), ("uncongested", "congested"),
                                 {}, np.zeros(2))
    assert got == {"uncongested": {"no_control": "uncongested"}, "congested": {"no_control": "congested"}}
    assert time.process_time() - cpu < 0.5  # 1.5 s of waiting, not 1.5 s of a core


def test_a_failing_or_stopped_scenario_ends_the_others_at_once(monkeypatch):
    """A scenario's error (or a stop in its process, or a SIGTERM to the parent) ends the run
    now: the other scenario processes are killed, none is left behind."""
    import multiprocessing
    import os
    import threading
    import time

    from toolbox.studies import pipeline
    from toolbox.studies import runs as study_runs

    def fake(kind):
        def run(settings, scenario, ctrls, rho_cr, out=None):
            if scenario == "uncongested":
                if kind == "error":
                    raise ValueError("a bad scenario")
                if kind == "stop":
                    raise SystemExit(143)
            time.sleep(30)
            return {}
        return run

    settings = LatticeSettings(plant="mfd", jobs=2, progress=False)
    for kind, expected in (("error", ValueError), ("stop", SystemExit)):
        monkeypatch.setattr(study_runs, "run_scenario", fake(kind))
        t0 = time.monotonic()
        with pytest.raises(expected) as err:
            pipeline.run_scenarios(settings, ("uncongested", "congested"), {}, np.zeros(2))
        assert time.monotonic() - t0 < 10, kind  # not after the 30 s sibling
        assert not multiprocessing.active_children(), kind
        if kind == "stop":
            assert err.value.code == 143
        else:
            assert "a bad scenario" in str(err.value) and "in the process of run 'uncongested'" in str(
                err.value.__cause__)
    # a SIGTERM to the parent while it waits
    monkeypatch.setattr(study_runs, "run_scenario", fake("sleep"))
    old = signal.signal(signal.SIGTERM, lambda *a: (_ for _ in ()).throw(SystemExit(143)))
    timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM))
    t0 = time.monotonic()
    try:
        timer.start()
        with pytest.raises(SystemExit):
            pipeline.run_scenarios(settings, ("uncongested", "congested"), {}, np.zeros(2))
    finally:
        timer.cancel()
        signal.signal(signal.SIGTERM, old)
    assert time.monotonic() - t0 < 10
    assert not multiprocessing.active_children()


def test_a_scenario_worker_ended_while_drawing_its_bar_leaves_the_parents_bars_free():
    """A scenario worker that ends holding its progress-bar lock (terminated mid-draw) must not
    block the parent: tqdm's default lock is shared with forked children, and a CI run hung in a
    later test's first bar after a worker had died holding it."""
    import io
    import multiprocessing
    import os
    import threading

    from tqdm.auto import tqdm

    from toolbox.studies.processes import worker_init

    tqdm.get_lock()  # the parent's lock exists before the fork, as after any bar

    def worker():
        worker_init()
        tqdm.get_lock().acquire()  # ended mid-draw: never released
        os._exit(0)

    proc = multiprocessing.get_context("fork").Process(target=worker)
    proc.start()
    proc.join(30)
    assert proc.exitcode == 0
    bar = threading.Thread(target=lambda: tqdm(total=1, file=io.StringIO()).close(), daemon=True)
    bar.start()
    bar.join(10)
    assert not bar.is_alive(), "the parent's progress bar waits for a lock its dead worker held"


def test_only_the_regions_a_controller_steers_by_have_a_reference_that_counts(caplog):
    from toolbox.studies.pipeline import fit_lattice_mfd, unused_references
    from toolbox.studies.settings import LatticeSettings

    regions = ["inner", "outer"]
    s = LatticeSettings(plant="mfd")
    assert unused_references(s, regions, ("deepc", "mpc", "gating", "none")) == {"outer"}
    assert unused_references(LatticeSettings(plant="mfd", Q_outer=0.5), regions, ("deepc",)) == set()
    assert unused_references(s, regions, ("deepc", "nmpc")) == set()  # the region model uses every MFD
    # the fit itself is the same either way: only how loudly an unmeasured critical density is said
    rng = np.random.default_rng(0)
    d = np.column_stack([np.linspace(1.0, 40.0, 200), np.linspace(1.0, 20.0, 200)]) + rng.uniform(0, 0.1, (200, 2))
    road = {"density": d, "flow": 30.0 * d * (1.0 - d / 120.0), "regions": regions}
    with caplog.at_level("INFO"):
        loud = fit_lattice_mfd(road, regions, method="binned")
    warned = {r.getMessage().split()[2].rstrip(":") for r in caplog.records if r.levelname == "WARNING" and "not measured" in r.getMessage()}
    assert warned == {"inner", "outer"}  # both data sets end on the rising branch
    caplog.clear()
    with caplog.at_level("INFO"):
        quiet = fit_lattice_mfd(road, regions, method="binned", quiet={"outer"})
    said = {(r.getMessage().split()[2].rstrip(":"), r.levelname) for r in caplog.records if "not measured" in r.getMessage()}
    assert said == {("inner", "WARNING"), ("outer", "INFO")}
    for r in regions:
        assert quiet[r].critical_density == loud[r].critical_density and quiet[r].method == loud[r].method
