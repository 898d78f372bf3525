"""A city as a case study: ``deepc-traffic city --sumocfg ...`` end to end, bad input, the case-study API.

The network is the small one of tests/test_scenario.py (a 4 x 4 netgenerate grid of lights,
randomTrips routes, light programs in additional files, a 900 s window), built in tmp_path by
its ``folder`` fixture.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from test_scenario import folder  # noqa: F401  (the fixture: grid, routes, programs, configurations)

from models.mfd import MFDRegionPlant
from toolbox.lattice import LatticeSettings, case_study
from toolbox.studies.cli import main

SMALL = ["--set", "data_runs=3", "--set", "T_ini=2", "--set", "horizon=2", "--quiet"]
"""Three data runs of the 900 s window (10 samples of 90 s) fill a window of 2 + 2 samples."""
METRICS = ("time_in_system_min", "travel_time_min", "travel_time_with_delay_min", "unfinished", "vehicles",
           "solver_failures", "inner_density_peak_veh_km", "input_at_bound_share")


@pytest.fixture(scope="module")
def city_run(folder, tmp_path_factory):  # noqa: F811
    """``deepc-traffic city --sumocfg city.sumocfg --demand-scale 1 2 --controllers deepc,none``."""
    out = tmp_path_factory.mktemp("city") / "out"
    rc = main(["city", "--sumocfg", str(folder / "city.sumocfg"), "--demand-scale", "1", "2",
               "--controllers", "deepc,none", "--seed", "0", "--out", str(out), *SMALL])
    return rc, out


def test_city_cli_runs_every_scale_as_a_scenario(city_run):
    rc, out = city_run
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["scenarios"]) == ["scale_1", "scale_2"]
    assert res["info"]["short_road_share"] == {"inner": 0.0, "outer": 0.0}  # a grid of 200 m blocks
    for scen in res["scenarios"].values():
        assert set(scen) == {"deepc", "no_control"}
        for ctrl in scen.values():
            for key in METRICS:
                assert key in ctrl and np.isfinite(ctrl[key]), key
    for scen in res["scenarios"].values():  # the plan sits inside the ratios' bounds
        assert scen["no_control"]["input_at_bound_share"] == 0.0 and 0 <= scen["deepc"]["input_at_bound_share"] <= 1
    demand = {s: c["no_control"]["vehicles"] + c["no_control"]["unfinished"] for s, c in res["scenarios"].items()}
    assert 1.7 < demand["scale_2"] / demand["scale_1"] < 2.3, demand  # SUMO's --scale doubles the trips
    info = res["info"]
    assert info["regions"] == ["inner", "outer"] and info["case_study"]["gates"]
    assert info["case_study"]["scenarios"] == {"scale_1": 1.0, "scale_2": 2.0}
    assert isinstance(info["pe"], str) and "rank H_L(u)" in info["pe"]  # DeePC's persistency-of-excitation report
    assert res["paper"] == {}


def test_sumo_outputs_are_kept_beside_each_other(city_run):
    _, out = city_run
    for scen in ("scale_1", "scale_2"):
        for ctrl in ("no_control", "deepc"):
            run = out / "sumo" / scen / ctrl
            assert (run / "tripinfo.xml").read_text().lstrip().startswith("<")
            assert (run / "statistics.xml").is_file()
            assert not list(run.glob("run-*"))  # one run per folder, its files moved up
    manifest = json.loads((out / "manifest.json").read_text())
    assert "sumo/scale_2/no_control/tripinfo.xml" in manifest["files"]
    # the region map of the user's network beside the other figures, listed in results.json
    assert (out / "regions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "regions.png" in manifest["files"]
    assert json.loads((out / "results.json").read_text())["info"]["figures"] == ["fig3.png", "mfd.png", "regions.png"]
    assert not list(out.parent.glob(".out.partial-*"))


def test_traffic_model_is_the_configurations_unless_chosen(city_run, folder, tmp_path):  # noqa: F811
    _, out = city_run
    res = json.loads((out / "results.json").read_text())
    assert res["info"]["case_study"]["traffic_model"] == "micro"  # the test configuration sets no mesosim
    assert main(["city", "--sumocfg", str(folder / "city.sumocfg"), "--traffic-model", "meso", "--controllers",
                 "none", "--out", str(tmp_path / "meso"), *SMALL]) == 0
    meso = json.loads((tmp_path / "meso" / "results.json").read_text())
    assert meso["info"]["case_study"]["traffic_model"] == "meso" and meso["settings"]["traffic_model"] == "meso"
    a = res["scenarios"]["scale_1"]["no_control"]["travel_time_min"]
    b = meso["scenarios"]["scale_1"]["no_control"]["travel_time_min"]
    assert a != b  # two different traffic models on the same files


def test_a_scenario_reads_its_own_tuned_values_beside_its_configuration(folder):  # noqa: F811
    from toolbox.studies.casestudy import tuned_values, write_tuned_values

    cfg = str(folder / "city.sumocfg")
    study = case_study(LatticeSettings(plant="city", sumocfg=cfg))
    assert study.tuned_file == folder / "city.tuned.json" and not study.tuned_file.exists()
    city = tuned_values("city")
    assert LatticeSettings(plant="city", sumocfg=cfg).R == city["R"]  # none of its own: the "city" entry
    try:
        write_tuned_values("city", {"R": 7.0, "lambda_g": 11.0}, ["deepc"], "a test", path=study.tuned_file)
        s = LatticeSettings(plant="city", sumocfg=cfg)
        assert (s.R, s.lambda_g, s.R_mpc) == (7.0, 11.0, city["R_mpc"])  # its own over the city's, the rest kept
        assert LatticeSettings(plant="city", sumocfg=cfg, R=5.0).R == 5.0  # a setting given wins
        assert study.describe()["tuned_file"] == str(study.tuned_file)
        assert LatticeSettings(plant="city").R == city["R"]  # other cities untouched
    finally:
        study.tuned_file.unlink(missing_ok=True)


@pytest.mark.parametrize("case, message", [
    ("missing", "nowhere.add.xml"),
    ("absent", "not found"),
    ("nolights", "no traffic lights"),
    ("no_gates", "no gates"),
    ("scale_0", "scale"),
    ("scale_negative", "scale"),
    ("scale_with_net", "sumocfg"),
    ("net_data_before_demand", "first departures"),
])
def test_bad_input_is_one_line_and_exit_code_2(folder, tmp_path, capsys, case, message):  # noqa: F811
    (folder / "fringe.txt").write_text("# the road from the fringe node left0 to A0\nleft0A0\n")
    args = {"missing": ["--sumocfg", folder / "missing.sumocfg"],
            "absent": ["--sumocfg", folder / "absent.sumocfg"],
            "nolights": ["--sumocfg", folder / "nolights.sumocfg"],
            "no_gates": ["--sumocfg", folder / "city.sumocfg", "--inner", folder / "fringe.txt"],
            "scale_0": ["--sumocfg", folder / "city.sumocfg", "--demand-scale", "1", "0"],
            "scale_negative": ["--sumocfg", folder / "city.sumocfg", "--demand-scale", "-1"],
            "scale_with_net": ["--net", folder / "grid.net.xml", "--demand-scale", "2"],
            "net_data_before_demand": ["--net", folder / "grid.net.xml", "--set", "data_duration=900"]}[case]
    out = tmp_path / "out"
    assert main(["city", *map(str, args), "--out", str(out), *SMALL]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("deepc-traffic city: ") and message in err[0], err
    assert not out.exists()


def test_case_studies_share_one_plant_interface(folder):  # noqa: F811
    s = LatticeSettings(plant="city", sumocfg=str(folder / "city.sumocfg"), demand_scales=(1.0, 1.5), progress=False)
    study = case_study(s)
    assert study is case_study(s)  # built once per process
    assert dict(study.scenarios) == {"scale_1": 1.0, "scale_1.5": 1.5} and study.regions[0] == "inner"
    assert study.data_levels[:3] == (("scale_1", 1.0), ("scale_1.5", 1.0), ("scale_1", 0.5))
    assert study.dt(s) == 90.0 and study.window == 900.0
    with pytest.raises(ValueError, match="no scenario 'congested'"):
        study.make_plant(s, "congested", 0)
    plant = study.make_plant(s, "scale_1", 0)
    try:
        assert plant.input_names[0] == "boundary" and plant.exogenous_names == ("d_into_inner",)
        plant.reset(0)
        for _ in range(3):
            plant.step(plant.u_nominal)
        m = plant.finish(cap=0.0)  # a cap already passed ends the run where it is
        road = plant.road_data()
    finally:
        plant.close()
    assert m["end_time_s"] == 270.0
    mfd = MFDRegionPlant.lattice("uncongested", seed=0)
    mfd.reset(0)
    for _ in range(3):
        mfd.step(mfd.u_nominal)
    mfd.finish(cap=0.0)
    for rd in (road, mfd.road_data()):  # one layout: time-major columns, a region and lane-km per column
        n = rd["density"].shape[1]
        assert rd["density"].shape == rd["flow"].shape and len(rd["region"]) == len(rd["lane_km"]) == n
        assert {"inner", "outer"} <= set(rd["region"])
    net = case_study(LatticeSettings(plant="city", net_file=str(folder / "grid.net.xml")))
    assert net.name == "grid" and set(net.scenarios) == {"uncongested", "congested"} and net.dt(s) == 90.0
    assert case_study(LatticeSettings(plant="mfd")).oracle and not study.oracle


def test_density_aggregate_weighs_the_roads_by_lane_length_in_the_outputs_and_the_mfd(folder):  # noqa: F811
    """``density_aggregate``: the plant's region densities and the MFD fit's aggregate agree."""
    from toolbox.studies.pipeline import fit_lattice_mfd

    dens = {}
    for agg in ("mean", "length_weighted"):
        s = LatticeSettings(plant="city", sumocfg=str(folder / "city.sumocfg"), demand_scales=(2.0,), progress=False,
                            density_aggregate=agg)
        plant = case_study(s).make_plant(s, "scale_2", 0)
        try:
            plant.reset(0)
            ys = np.array([plant.step(plant.u_nominal) for _ in range(6)])
            plant.finish(cap=0.0)
            road = plant.road_data()
        finally:
            plant.close()
        d, km = np.asarray(road["density"], float)[:6], np.asarray(road["lane_km"], float)
        for j, region in enumerate(("inner", "outer")):
            cols = [i for i, r in enumerate(road["region"]) if r == region]
            w = km[cols] if agg == "length_weighted" else np.ones(len(cols))
            np.testing.assert_allclose(ys[:, j], d[:, cols] @ w / w.sum(), rtol=1e-9)
        dens[agg] = ys
        data = {"density": d, "flow": np.asarray(road["flow"], float)[:6], "regions": road["region"],
                "lane_km": km}
        fit = fit_lattice_mfd(data, ["inner", "outer"], aggregate=agg)["inner"]
        np.testing.assert_allclose(np.sort(fit.density), np.sort(ys[np.isfinite(ys[:, 0]), 0]), rtol=1e-9)
    assert not np.allclose(dens["mean"], dens["length_weighted"])  # the grid's roads differ in length
    with pytest.raises(ValueError, match="lane-km"):
        fit_lattice_mfd({k: v for k, v in data.items() if k != "lane_km"}, ["inner"], aggregate="length_weighted")


def test_a_sumocfg_city_is_swept_over_its_own_scenarios(folder, tmp_path, capsys):  # noqa: F811
    """``deepc-traffic sweep --plant city --set sumocfg=...`` runs the city's scale_<S> scenarios (the
    tuning procedure's sweep); a scenario the city does not have is refused before anything runs."""
    from toolbox.studies.sweep import read_table

    city = ["--plant", "city", "--set", f"sumocfg={folder / 'city.sumocfg'}", "--set", "demand_scales=1,2"]
    out = tmp_path / "sweep"
    rc = main(["sweep", *city, "--seeds", "0", "--controllers", "deepc,none", "--grid", "R=20,300",
               "--workers", "1", "--out", str(out), *SMALL])
    assert rc == 0
    rows = read_table(out / "sweep.csv")
    assert {(r["R"], r["scenario"], r["controller"]) for r in rows} == {
        (R, s, c) for R in ("20", "300") for s in ("scale_1", "scale_2") for c in ("deepc", "no_control")}
    assert all(r["status"] == "ok" for r in rows)
    assert len(list((out / "data").glob("data-*.h5"))) == 1  # the grid points share their data runs
    capsys.readouterr()
    rc = main(["sweep", *city, "--scenario", "congested", "--seeds", "0", "--controllers", "none",
               "--out", str(tmp_path / "bad"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "congested" in err and "scale_1" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_raising_the_gates_ratio_lets_more_into_the_inner_region_at_every_gate(folder):  # noqa: F811
    settings = LatticeSettings(plant="city", sumocfg=str(folder / "city.sumocfg"), progress=False)
    study = case_study(settings)
    plant = study.make_plant(settings, "scale_1", 0)
    plant.reset(0)
    try:
        moved, gates = _gates_metering(plant, study.network.meta["gates"])
    finally:
        plant.close()
    assert gates
    assert moved >= len(gates) // 2  # most gates meter their inflow (grid corners cannot)


def _gates_metering(plant, gates):
    """Gates whose net green into the inner region grows with the ratio (asserting none shrinks)."""
    from models.sumo_tls import classify_phases, plan_durations

    sumo = plant.plant
    region_of = sumo.network.region_of()
    tl = sumo._sim.trafficlight
    moved = 0
    for lid in gates:
        plan = sumo._plans[lid]
        links = tl.getControlledLinks(lid)
        road = {j: (l[0][0].rsplit("_", 1)[0], l[0][1].rsplit("_", 1)[0]) for j, l in enumerate(links) if l}
        sign = {j: (region_of.get(b) == "inner") - (region_of.get(a) == "inner") for j, (a, b) in road.items()}
        fixed, _ = classify_phases(plan["states"])

        def net_in(lam):  # green seconds into the inner region less those out of it
            durs = plan_durations(plan, lam)
            return sum(d * sum(sign.get(j, 0) for j, c in enumerate(s) if c in "Gg")
                       for d, s, f in zip(durs, plan["states"], fixed) if not f)
        assert net_in(0.9) >= net_in(0.1) - 1e-9, lid
        moved += net_in(0.9) > net_in(0.1) + 1e-9
    return moved, gates
