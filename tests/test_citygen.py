"""The generated city of the city-scale benchmark (models.citygen) and its three-region partition."""
from __future__ import annotations

import numpy as np
import pytest

from models.city import _green_stages, city_demand, city_network, city_plant, gate_lights
from models.citygen import synthetic_city, synthetic_city_network
from toolbox.studies.settings import PLANTS, LatticeSettings, case_study


@pytest.fixture(scope="module")
def small_city(tmp_path_factory):
    """A small city of the same generator: 300 junctions, 12 lights."""
    return synthetic_city(tmp_path_factory.mktemp("city"), junctions=300, lights=12)


def test_generated_city_has_the_lights_asked_for_and_is_cached(small_city):
    import sumolib

    net = sumolib.net.readNet(str(small_city), withPrograms=True)
    assert len(net.getNodes()) == 300
    lights = net.getTrafficLights()
    assert len(lights) == 12
    # every light has a program with at least two green stages: the plant can re-time it
    assert all(_green_stages(t) >= 2 for t in lights)
    mtime = small_city.stat().st_mtime_ns
    again = synthetic_city(small_city.parent, junctions=300, lights=12)
    assert again == small_city and again.stat().st_mtime_ns == mtime  # read from the cache, not rebuilt
    other = synthetic_city(small_city.parent, junctions=300, lights=10)
    assert other != small_city


@pytest.mark.parametrize("kw, word", [({"junctions": 10}, "junctions"), ({"lights": 0}, "lights"),
                                      ({"cycle": 10.0}, "cycle"), ({"junctions": 100, "lights": 500}, "lights")])
def test_bad_generator_settings_name_the_problem(tmp_path, kw, word):
    with pytest.raises(ValueError, match=word):
        synthetic_city(tmp_path, **kw)


def test_three_regions_partition_the_network(small_city):
    net = synthetic_city_network(small_city)
    assert list(net.regions) == ["inner", "outer", "periphery"]
    sets = [set(v) for v in net.regions.values()]
    assert all(sets) and sum(map(len, sets)) == len(set().union(*sets))  # non-empty, disjoint
    assert len(set().union(*sets)) == len(net.edges)
    assert len(net.controlled_lights) == 12
    centre = np.asarray(net.meta["centre"])
    # the ring is nearer the centre than the periphery
    mid = {e: 0.5 * (np.asarray(net.net.getEdge(e).getFromNode().getCoord())
                     + np.asarray(net.net.getEdge(e).getToNode().getCoord())) for e in net.edges}
    ring = max(np.linalg.norm(mid[e] - centre) for e in net.regions["outer"])
    far = min(np.linalg.norm(mid[e] - centre) for e in net.regions["periphery"])
    assert ring <= net.meta["outer_radius"] < far
    gates, others = gate_lights(net)
    assert gates and len(gates) + len(others) == 12


def test_outer_radius_is_checked(small_city):
    with pytest.raises(ValueError, match="outer_radius"):
        city_network(small_city, radius=500.0, outer_radius=-1.0)
    with pytest.raises(ValueError, match="periphery"):
        city_network(small_city, radius=500.0, outer_radius=1e7)


def test_demand_runs_from_the_ring_into_the_centre(small_city):
    net = synthetic_city_network(small_city)
    demand = city_demand(net, 3000.0, base=3000.0)
    d = demand.mean_rate(1500.0, 2100.0)
    assert d.shape == (3, 3)
    assert d[1, 0] > 0 and np.count_nonzero(d) == 1
    trips = demand.sample_trips(net, seed=0)
    inner, ring = set(net.regions["inner"]), set(net.regions["outer"])
    assert trips and all(o in ring and t in inner for _, o, t in trips)


def test_a_short_run_of_the_generated_city_reads_three_regions(small_city):
    net = synthetic_city_network(small_city)
    plant = city_plant(network=net, peak_total=3000.0, demand_base=3000.0, cap=900.0)
    try:
        plant.reset(0)
        ys = np.array([plant.step(plant.u_nominal) for _ in range(8)])
    finally:
        plant.close()
    assert ys.shape == (8, 3) and np.all(np.isfinite(ys))
    assert ys[-1, 0] > 0 and ys[-1, 1] > 0  # vehicles in the ring and in the centre


def test_city_scale_is_a_plant_of_the_settings():
    assert "city-scale" in PLANTS
    study = case_study(LatticeSettings(plant="city-scale"))
    assert study.regions == ("inner", "outer", "periphery") and set(study.scenarios) == {"uncongested", "congested"}
    with pytest.raises(ValueError, match="city-scale"):
        LatticeSettings(plant="zurich")


def test_random_scenario_is_a_users_city_the_pipeline_reads(tmp_path):
    """The irregular test city: own programs (several cycles, actuated, two programs), routes, vTypes."""
    from models.city import scenario_network
    from models.citygen import random_scenario
    from models.scenario import SumoScenario

    cfg = random_scenario(tmp_path / "rnd", junctions=120, trips=300, depart_end=600.0, end=900.0, seed=3)
    assert sorted(p.name for p in cfg.parent.iterdir()) == ["city.net.xml", "city.sumocfg", "routes.rou.xml",
                                                            "tls.add.xml", "vtypes.add.xml"]  # nothing else left
    scenario = SumoScenario.from_sumocfg(cfg)
    assert [p.name for p in scenario.additional_files] == ["vtypes.add.xml", "tls.add.xml"]
    progs = scenario.light_programs()
    lights = [k for k in progs if k != "waut"]
    assert lights and all(progs[k]["loaded"] == "city" for k in lights)  # the additional's program runs
    cycles = {sum(progs[k]["programs"]["city"]["durations"]) for k in lights}
    assert len(cycles) > 1  # not one cycle for every light
    assert any("night" in progs[k]["programs"] for k in lights)  # a light with two programs
    network = scenario_network(scenario, probe=600.0)
    assert network.meta["gates"] and len(network.controlled_lights) <= len(lights)
    with pytest.raises(ValueError, match="junctions"):
        random_scenario(tmp_path / "bad", junctions=5)
    with pytest.raises(ValueError, match="end"):
        random_scenario(tmp_path / "bad", depart_end=600.0, end=300.0)
