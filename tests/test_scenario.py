"""A SUMO scenario as its user has it (models.scenario, the scenario SumoPlant, models.city.scenario_network).

Every network here is small and built in tmp_path: a 4 x 4 netgenerate grid with traffic lights,
randomTrips routes, light programs from additional files.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from models.base import PlantError
from models.city import BAD_HERSFELD_NET, read_inner, scenario_network, scenario_plant
from models.city_plots import plot_regions, region_map_lights
from models.citygen import grid_scenario
from models.demand import RouteDemand
from models.networks import Network, run_tool, sumo_home
from models.scenario import ScenarioError, SumoScenario
from models.sumo import SumoPlant
from models.sumo_metrics import parse_tripinfo
from models.sumo_run import scenario_command

B1_USER = """    <tlLogic id="B1" type="static" programID="user" offset="5">
        <phase duration="30" state="GGggrrrrGGggrrrr"/>
        <phase duration="4"  state="yyyyrrrryyyyrrrr"/>
        <phase duration="25" state="rrrrGGggrrrrGGgg"/>
        <phase duration="4"  state="rrrryyyyrrrryyyy"/>
    </tlLogic>
"""
C2_TWO = """    <tlLogic id="C2" type="static" programID="morning" offset="0">
        <phase duration="50" state="GGggrrrrGGggrrrr"/>
        <phase duration="3"  state="yyyyrrrryyyyrrrr"/>
        <phase duration="20" state="rrrrGGggrrrrGGgg"/>
        <phase duration="3"  state="rrrryyyyrrrryyyy"/>
    </tlLogic>
    <tlLogic id="C2" type="static" programID="evening" offset="0">
        <phase duration="25" state="GGggrrrrGGggrrrr"/>
        <phase duration="3"  state="yyyyrrrryyyyrrrr"/>
        <phase duration="35" state="rrrrGGggrrrrGGgg"/>
        <phase duration="3"  state="rrrryyyyrrrryyyy"/>
    </tlLogic>
"""
WAUT = """    <WAUT startProg="evening" refTime="0" id="w1">
        <wautSwitch to="morning" time="300"/>
    </WAUT>
    <wautJunction wautID="w1" junctionID="C2"/>
"""
CFG = """<configuration>
    <input>
        <net-file value="grid.net.xml"/>
        <route-files value="routes.rou.xml"/>
        <additional-files value="{adds}"/>
    </input>
    <time>
        <begin value="0"/>
        <end value="900"/>
    </time>
</configuration>
"""


def _tool(*args, cwd):
    run_tool(args, f"{Path(str(args[0])).name} in the test folder", cwd=cwd)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Grid net, routes, light programs and configurations."""
    d = tmp_path_factory.mktemp("scenario")
    home = sumo_home()
    # grid.net.xml and routes.rou.xml: a 4 x 4 grid of lights, 300 random routes over 600 s
    grid_scenario(d, n=4, block=200.0, trips=300, depart_end=600.0, end=900.0, fringe_factor=1.0, seed=1)
    _tool(home / "bin" / "netgenerate", "--grid", "--grid.number", "3", "--grid.length", "200",
          "--default-junction-type", "priority", "-o", "nolights.net.xml", "--no-warnings", cwd=d)
    (d / "tls.add.xml").write_text(f"<additional>\n{B1_USER}</additional>\n")
    (d / "two.add.xml").write_text(f"<additional>\n{C2_TWO}</additional>\n")
    (d / "waut.add.xml").write_text(f"<additional>\n{WAUT}</additional>\n")
    (d / "city.sumocfg").write_text(CFG.format(adds="tls.add.xml, two.add.xml"))
    (d / "waut.sumocfg").write_text(CFG.format(adds="tls.add.xml two.add.xml,waut.add.xml"))
    (d / "missing.sumocfg").write_text(CFG.format(adds="tls.add.xml,nowhere.add.xml"))
    (d / "broken.sumocfg").write_text("<configuration><input>")
    (d / "nolights.sumocfg").write_text(CFG.replace("grid.net.xml", "nolights.net.xml")
                                        .replace('<route-files value="routes.rou.xml"/>', "")
                                        .format(adds=""))
    return d


@pytest.fixture(scope="module")
def scenario(folder):
    return SumoScenario.from_sumocfg(folder / "city.sumocfg")


@pytest.fixture(scope="module")
def network(scenario):
    return scenario_network(scenario, probe=600.0)


def test_config_is_read_as_written(folder, scenario):
    assert scenario.net_file == folder / "grid.net.xml"
    assert scenario.route_files == (folder / "routes.rou.xml",)
    assert scenario.additional_files == (folder / "tls.add.xml", folder / "two.add.xml")
    assert (scenario.begin, scenario.end, scenario.step_length) == (0.0, 900.0, None)
    waut = SumoScenario.from_sumocfg(folder / "waut.sumocfg")  # space and comma separated
    assert [p.name for p in waut.additional_files] == ["tls.add.xml", "two.add.xml", "waut.add.xml"]
    progs = scenario.light_programs()
    assert progs["B1"]["loaded"] == "user" and progs["C2"]["loaded"] == "evening"
    assert progs["C2"]["programs"]["morning"]["durations"] == [50.0, 3.0, 20.0, 3.0]
    assert waut.light_programs()["waut"] == {"C2"}
    deps = scenario.departures()
    assert len(deps) == 300 and all(len(r) >= 1 for _, _, r in deps)


def test_bad_input_is_named_before_any_run(folder, scenario, network):
    with pytest.raises(FileNotFoundError, match=r"additional-files.*nowhere\.add\.xml"):
        SumoScenario.from_sumocfg(folder / "missing.sumocfg")
    with pytest.raises(FileNotFoundError, match="not found"):
        SumoScenario.from_sumocfg(folder / "absent.sumocfg")
    with pytest.raises(ScenarioError, match="broken.sumocfg"):
        SumoScenario.from_sumocfg(folder / "broken.sumocfg")
    with pytest.raises(ScenarioError, match="no traffic lights"):
        scenario_network(folder / "nolights.sumocfg")
    for scale in (0.0, -1.0):
        with pytest.raises(ScenarioError, match="scale"):
            SumoPlant(network, scenario=scenario, demand_scale=scale)
    with pytest.raises(ValueError, match="either"):
        SumoPlant(network, demand=RouteDemand([], {}, ["inner", "outer"], {}), scenario=scenario)
    # an inner region of one road entering the grid from its fringe: no controlled light leads onto it
    fringe = folder / "fringe.txt"
    fringe.write_text("# the road from the fringe node left0 to A0\nleft0A0\n")
    with pytest.raises(ValueError, match="no gates"):
        scenario_network(scenario, inner=fringe)
    bad = folder / "bad.txt"
    bad.write_text("B1C1\nghost\n")
    with pytest.raises(ValueError, match="ghost"):
        scenario_network(scenario, inner=bad)


def test_automatic_region_has_gates_and_keeps_trip_ends(folder, scenario, network, tmp_path):
    inner, outer = network.regions["inner"], network.regions["outer"]
    assert inner and outer and network.meta["inner_region"] == "density"
    assert network.meta["gates"] and set(network.meta["gates"]) <= set(network.controlled_lights)
    ends = {e for _, _, r in scenario.departures() for e in (r[0], r[-1])}
    assert ends <= set(inner) | set(outer)          # every trip starts and ends in a region
    assert 0.3 < network.meta["inner_vehicle_km"] / network.meta["vehicle_km"] < 0.8
    png = plot_regions(network, tmp_path / "regions.png")
    assert png.read_bytes()[:4] == b"\x89PNG" and not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("inner", [None, "corner"])
def test_region_map_draws_every_light_once(folder, scenario, network, inner):
    """The map's gates and interior lights are the controlled ones; the lights left out are drawn too."""
    if inner is not None:  # four roads of the grid's corner: most lights touch no inner road
        edges = folder / "corner.txt"
        edges.write_text("B1C1\nC1B1\nB1B2\nB2B1\n")
        network = scenario_network(scenario, inner=edges)
        assert len(network.controlled_lights) < len(network.net.getTrafficLights())
    lights = region_map_lights(network)
    every = {t.getID() for t in network.net.getTrafficLights()}
    controlled = set(network.controlled_lights)
    assert len(lights["gates"]) == len(network.meta["gates"])
    assert len(lights["gates"]) + len(lights.get("interior lights", ())) == len(controlled)
    assert len(lights.get("other lights", ())) == len(every - controlled)
    assert sum(len(xy) for xy in lights.values()) == len(every)
    assert all(xy.shape[1] == 2 and np.isfinite(xy).all() for xy in lights.values())


def test_inner_override_from_edges_and_polygon(folder, scenario, network):
    edges = folder / "inner.txt"
    edges.write_text("B1C1\nC1B1\nB2C2\nC2B2\nB1B2\nB2B1\nC1C2\nC2C1\n")
    net = scenario_network(scenario, inner=edges)
    assert sorted(net.regions["inner"]) == sorted(edges.read_text().split())
    assert net.meta["inner_region"] == "edges" and net.meta["gates"]
    poly = folder / "centre.txt"
    poly.write_text("150,150\n450,150\n450,450\n150,450\n")
    pnet = scenario_network(scenario, inner=poly)
    assert pnet.meta["inner_region"] == "polygon" and pnet.meta["gates"]
    roads, _ = read_inner(np.loadtxt(poly, delimiter=","), pnet.net, pnet.edges)
    assert sorted(roads) == sorted(pnet.regions["inner"])


def _plain_sumo(scenario, out, seed=0, meso=False):
    """SUMO itself on the configuration as it is (or with the meso options the plant's ``"meso"`` adds)."""
    model = ["--mesosim", "true", "--meso-junction-control", "true"] if meso else []
    cmd = [sumo_home() / "bin" / "sumo", "-c", scenario.config_file, *model, "--seed", str(seed),
           "--tripinfo-output", out, "--no-step-log", "true", "--no-warnings", "true"]
    _tool(*cmd, cwd=out.parent)
    return parse_tripinfo(out)


def _plan_run(network, scenario):
    with SumoPlant(network, scenario=scenario, seed=0) as plant:
        plant.reset(0)
        while not plant.done():
            plant.step(plant.u_nominal)
        return plant.finish()


def test_a_twin_is_plain_sumo_at_another_seed_on_the_same_routes(scenario, network, tmp_path):
    """sim_seed_offset reaches SUMO's --seed only: the same routes, another draw of SUMO's randomness."""
    with SumoPlant(network, scenario=scenario, seed=0, sim_seed_offset=7) as plant:
        plant.reset(0)
        while not plant.done():
            plant.step(plant.u_nominal)
        m = plant.finish()
    ref = _plain_sumo(scenario, tmp_path / "plain7.xml", seed=7)
    assert m["vehicles"] == ref["vehicles"] == 300
    assert m["travel_time_min"] == pytest.approx(ref["travel_time_min"], rel=1e-9)
    own = _plain_sumo(scenario, tmp_path / "plain0.xml", seed=0)
    assert abs(m["travel_time_min"] - own["travel_time_min"]) > 1e-6  # another draw of the speed factors
    with pytest.raises(ValueError, match="sim_seed_offset"):
        SumoPlant(network, scenario=scenario, sim_seed_offset=-1)


def test_a_configuration_asking_for_a_random_seed_still_runs_at_the_runs_seed(folder, network, tmp_path, caplog):
    """random=true in a .sumocfg draws SUMO's seed from the clock: the plant overrides it, and says so."""
    text = CFG.format(adds="tls.add.xml, two.add.xml").replace(
        "</configuration>", '    <random_number>\n        <random value="true"/>\n    </random_number>\n</configuration>')
    (folder / "random.sumocfg").write_text(text)
    with caplog.at_level("WARNING", logger="models.scenario"):
        sc = SumoScenario.from_sumocfg(folder / "random.sumocfg")
    assert "sets random=true" in caplog.text
    cmd, _ = scenario_command(sc, tmp_path, period=90.0, seed=5, step_length=1.0, time_to_teleport=300.0)
    assert cmd[cmd.index("--random") + 1] == "false" and cmd[cmd.index("--seed") + 1] == "5"
    runs = [_plan_run(network, sc)["travel_time_min"] for _ in range(2)]
    assert runs[0] == runs[1]  # the run repeats: it is plain SUMO at seed 0 on the same files without random
    plain = SumoScenario.from_sumocfg(folder / "city.sumocfg")
    assert runs[0] == pytest.approx(_plain_sumo(plain, tmp_path / "plain.xml")["travel_time_min"], rel=1e-9)


def test_a_window_that_ends_mid_sample_ends_the_run_where_plain_sumo_ends(folder, network, tmp_path):
    """500 s is not a whole number of the plant's 90 s samples: the last sample is cut at 500 s."""
    (folder / "short.sumocfg").write_text(CFG.format(adds="tls.add.xml, two.add.xml").replace('"900"', '"500"'))
    short = SumoScenario.from_sumocfg(folder / "short.sumocfg")
    with SumoPlant(network, scenario=short, seed=0) as plant:
        plant.reset(0)
        while not plant.done():
            plant.step(plant.u_nominal)
        times = plant.history()["time"]
        m = plant.finish()
    assert times.tolist() == [90.0, 180.0, 270.0, 360.0, 450.0, 500.0] and m["end_time_s"] == 500.0
    ref = _plain_sumo(short, tmp_path / "plain.xml")
    assert m["vehicles"] == ref["vehicles"] and 0 < ref["vehicles"] < 300  # trips still running at 500 s
    assert m["travel_time_min"] == pytest.approx(ref["travel_time_min"], rel=1e-9)


def test_no_control_is_plain_sumo_in_the_meso_model_too(scenario, network, tmp_path):
    """The configuration's own model (microscopic here) is the default (the next test pins it);
    the meso option is SUMO's meso with junction control."""
    import dataclasses

    assert not scenario.mesoscopic
    sc = dataclasses.replace(scenario, traffic_model="meso")
    assert sc.mesoscopic
    m = _plan_run(network, sc)
    ref = _plain_sumo(sc, tmp_path / "plain.xml", meso=True)
    assert m["vehicles"] == ref["vehicles"] == 300
    assert m["travel_time_min"] == pytest.approx(ref["travel_time_min"], rel=1e-9)
    assert m["time_loss_min"] == pytest.approx(ref["time_loss_min"], rel=1e-9)
    meso = dict(scenario.options, mesosim="true")  # a configuration that asks for meso gets junction control
    asks = dataclasses.replace(scenario, options=meso)
    assert asks.mesoscopic
    cmd, _ = scenario_command(asks, tmp_path, period=90.0, seed=0, step_length=1.0, time_to_teleport=300.0)
    assert cmd[cmd.index("--meso-junction-control") + 1] == "true"
    cmd, _ = scenario_command(scenario, tmp_path, period=90.0, seed=0, step_length=1.0, time_to_teleport=300.0)
    assert cmd[cmd.index("--mesosim") + 1] == "false" and "--meso-junction-control" not in cmd
    with pytest.raises(ScenarioError, match="traffic_model"):
        dataclasses.replace(scenario, traffic_model="cellular")


def test_fixed_plan_is_plain_sumo_and_lights_are_retimed_as_they_run(scenario, network, tmp_path):
    import libsumo

    plant = SumoPlant(network, scenario=scenario, seed=0)
    assert plant.exogenous_names == ("d_into_inner", "d_into_outer")
    assert plant.dt == 90.0 and plant.hold == 1 and plant.cycles["B1"] == 63.0 and plant.cycles["C2"] == 66.0
    try:
        plant.reset(0)
        assert plant.uncontrolled_lights == {}
        while not plant.done():
            plant.step(plant.u_nominal)
        m = plant.finish()
        h = plant.history()
    finally:
        plant.close()
    ref = _plain_sumo(scenario, tmp_path / "plain.xml")
    assert m["vehicles"] == ref["vehicles"] == 300
    assert m["travel_time_min"] == pytest.approx(ref["travel_time_min"], rel=1e-9)
    assert m["time_loss_min"] == pytest.approx(ref["time_loss_min"], rel=1e-9)
    # the measured inflow adds up to the entries counted, and follows the route schedule
    assert np.sum(h["d_measured"], axis=0) * plant.dt / 3600.0 == pytest.approx(m["entered"])
    assert m["entered"][0] == pytest.approx(plant.demand.entries_until(1e9)[0], rel=0.15)

    # the running program (B1 "user", C2 "evening", loaded from the additional files) is re-timed
    lights = list(plant.input_names)
    u = plant.u_nominal.copy()
    for lid in ("B1", "C2"):
        u[lights.index(lid)] += 0.2
    try:
        plant.reset(0)
        for _ in range(3):
            plant.step(u)
        tl = libsumo.trafficlight
        for lid in ("B1", "C2"):
            running = tl.getProgram(lid)
            assert running == {"B1": "user", "C2": "evening"}[lid]
            logic = [lg for lg in tl.getAllProgramLogics(lid) if lg.programID == running][0]
            durs = np.array([ph.duration for ph in logic.phases])
            want = plant.phase_durations(lid, u[lights.index(lid)])
            assert np.allclose(durs, want) and durs.sum() == pytest.approx({"B1": 63.0, "C2": 66.0}[lid])
            assert not np.allclose(durs, plant._plans[lid]["durs"])
        other = [lg for lg in tl.getAllProgramLogics("C2") if lg.programID == "morning"][0]
        assert [ph.duration for ph in other.phases] == [50.0, 3.0, 20.0, 3.0]  # not running: untouched
        assert np.allclose(plant.history()["u"][-1, [lights.index("B1"), lights.index("C2")]],
                           u[[lights.index("B1"), lights.index("C2")]])
    finally:
        plant.close()


def test_retiming_keeps_each_light_on_its_cycle(scenario, network):
    """Re-timed every cycle by a hair, each light switches when no control has it switch.

    (Before, the plant re-timed a light one simulation step after it entered phase 0 and
    restarted that phase in full: every re-timed cycle grew by a step, and on a 7 x 7 grid a
    ratio wiggling by 0.001 cost 1.9% of travel time.)
    """
    import libsumo

    def switches(amp):
        with SumoPlant(network, scenario=scenario, seed=0) as plant:
            plant.reset(0)
            for k in range(8):
                plant.step(np.clip(plant.u_nominal + (amp if k % 2 else -amp), plant.u_min, plant.u_max))
            tl = libsumo.trafficlight
            return {lid: (tl.getPhase(lid), tl.getNextSwitch(lid)) for lid in plant.input_names
                    if lid not in plant.uncontrolled_lights}

    base, wiggled = switches(0.0), switches(0.001)
    assert base.keys() == wiggled.keys() and len(base) >= 4
    for lid, (phase, at) in base.items():
        # SUMO switches at whole steps (1 s here): a fractional duration moves a switch by up to one
        # step, once; it does not add up (the old fault put some lights a whole phase off)
        assert wiggled[lid][0] == phase and abs(wiggled[lid][1] - at) < 1.1, (lid, base[lid], wiggled[lid])


def test_scale_two_doubles_the_vehicles(scenario, network):
    counts = {}
    for scale in (1.0, 2.0):
        with SumoPlant(network, scenario=scenario, demand_scale=scale) as plant:
            plant.reset(0)
            for _ in range(4):
                plant.step(plant.u_nominal)
            counts[scale] = plant.finish(until_empty=False)["inserted"]
            assert plant.demand.total() == pytest.approx(300 * scale)
    assert 1.7 < counts[2.0] / counts[1.0] < 2.3, counts


def test_unsplittable_light_is_listed_and_program_switch_is_followed(folder, scenario, network, caplog):
    # a fringe light (one green stage) among the controlled ones: left uncontrolled, listed
    net = Network.from_files(network.net_file, network.regions, list(network.controlled_lights) + ["left0"],
                             name="grid+fringe")
    with SumoPlant(net, scenario=scenario) as plant, caplog.at_level(logging.WARNING, "models"):
        plant.reset(0)
        assert list(plant.uncontrolled_lights) == ["left0"] and "single green stage" in plant.uncontrolled_lights["left0"]
        assert any("left0" in r.message for r in caplog.records)
        with pytest.raises(PlantError, match="uncontrolled"):
            plant.phase_durations("left0", 0.5)
        plant.step(plant.u_max)
        assert plant.finish(until_empty=False)["uncontrolled_lights"] == ["left0"]
    # a WAUT switches C2 from "evening" to "morning" at t = 300 s: the plant follows it, loudly
    waut = SumoScenario.from_sumocfg(folder / "waut.sumocfg")
    wnet = scenario_network(waut, inner=network.regions["inner"])
    with SumoPlant(wnet, scenario=waut) as plant, caplog.at_level(logging.WARNING, "models"):
        plant.reset(0)
        i = list(plant.input_names).index("C2")
        u = plant.u_nominal.copy()
        u[i] = 0.7
        for _ in range(6):
            plant.step(u)
        assert [(lid, a, b) for _, lid, a, b in plant.program_switches] == [("C2", "evening", "morning")]
        assert any("switched" in r.message for r in caplog.records)
        assert plant._plans["C2"]["program"] == "morning"
        import libsumo

        logic = [lg for lg in libsumo.trafficlight.getAllProgramLogics("C2") if lg.programID == "morning"][0]
        assert np.allclose([ph.duration for ph in logic.phases], plant.phase_durations("C2", 0.7))


def test_forecast_from_the_routes(scenario, network):
    plant = SumoPlant(network, scenario=scenario, dt=60.0)
    assert plant.dt == 60.0 and plant.hold == 2
    f = plant.forecast(5)
    assert f.shape == (5, 2) and np.all(f >= 0) and f[:, 0].sum() > 0
    assert np.allclose(f[0], plant.exogenous())
    dem = plant.demand
    assert dem.total() == 300 and dem.mean_rate(0, 60)[0] == pytest.approx(dem.entries_between(0, 60)[0] * 60)


def test_bad_hersfeld_still_builds():
    sc = SumoScenario(BAD_HERSFELD_NET)
    lights = sc.check_lights()
    progs = sc.light_programs()
    assert len(lights) > 10 and set(lights) <= set(progs)


def test_departures_of_vehicles_trips_and_flows(folder):
    rou = folder / "mixed.rou.xml"
    rou.write_text("""<routes>
    <route id="r1" edges="A0A1 A1A2"/>
    <vehicle id="v" depart="10" route="r1"/>
    <trip id="t" depart="0:00:20" from="A0A1" to="B1C1"/>
    <flow id="f" begin="0" end="100" number="4" route="r1"/>
    <flow id="g" begin="0" end="60" vehsPerHour="120" from="A0A1" to="A1A2"/>
    <person id="p" depart="5"><walk edges="A0A1"/></person>
</routes>
""")
    sc = SumoScenario(folder / "grid.net.xml", route_files=[rou], end=600)
    deps = sc.departures()
    by_id = {v: (t, r) for v, t, r in deps}
    assert by_id["v"] == (10.0, ("A0A1", "A1A2"))
    assert by_id["t"][0] == 20.0 and by_id["t"][1][0] == "A0A1" and by_id["t"][1][-1] == "B1C1"
    assert [by_id[f"f.{k}"][0] for k in range(4)] == [0.0, 25.0, 50.0, 75.0]
    assert [by_id[f"g.{k}"][0] for k in range(2)] == [0.0, 30.0] and "p" not in by_id
    assert [t for _, t, _ in deps] == sorted(t for _, t, _ in deps)


def test_grid_scenario_writes_a_user_style_city(tmp_path):
    cfg = grid_scenario(tmp_path / "g", n=3, trips=40, depart_end=400.0, end=900.0, seed=3)
    sc = SumoScenario.from_sumocfg(cfg)
    assert sc.end == 900.0 and sc.net_file.name == "grid.net.xml"
    assert sc.route_files[0].read_text().count("<vehicle ") == 40
    assert sorted(p.name for p in (tmp_path / "g").iterdir()) == ["city.sumocfg", "grid.net.xml", "routes.rou.xml"]
    for kw, msg in ((dict(n=1), "n must be"), (dict(trips=0), "trips must be"), (dict(end=10.0), "end")):
        with pytest.raises(ValueError, match=msg):
            grid_scenario(tmp_path / "bad", **kw)
