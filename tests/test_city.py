"""The real-city case study's network (Bad Hersfeld, read in place from ../shared) and plant."""
import numpy as np
import pytest
from scipy.spatial import ConvexHull, Delaunay

from models.city import BAD_HERSFELD_NET, bad_hersfeld, city_demand, city_network, city_plant, gate_lights
from models.city_plots import plot_regions


@pytest.fixture(scope="module")
def city():
    return bad_hersfeld()


def _mid(net, e):
    edge = net.getEdge(e)
    return 0.5 * (np.array(edge.getFromNode().getCoord()) + np.array(edge.getToNode().getCoord()))


def test_regions_and_lights(city):
    inner, outer = city.regions["inner"], city.regions["outer"]
    assert list(city.regions) == ["inner", "outer"] and len(inner) > 100 and len(outer) > len(inner)
    net = city.net
    # the default inner region is the area the controlled lights enclose
    tls = {t.getID(): t for t in net.getTrafficLights()}
    pts = np.array([np.mean([c[0].getEdge().getToNode().getCoord() for c in tls[t].getConnections()], axis=0)
                    for t in city.controlled_lights])
    hull = Delaunay(pts[ConvexHull(pts).vertices])
    assert (hull.find_simplex(np.array([_mid(net, e) for e in inner])) >= 0).all()
    assert (hull.find_simplex(np.array([_mid(net, e) for e in outer[::10]])) < 0).all()
    assert all(net.getEdge(e).allows("passenger") for e in inner[:50] + outer[:50])
    # every road can reach every other: a forward search from one inner road finds them all
    seen, todo = {inner[0]}, [inner[0]]
    allowed = set(inner) | set(outer)
    while todo:
        for nxt in net.getEdge(todo.pop()).getOutgoing():
            if nxt.getID() in allowed and nxt.getID() not in seen:
                seen.add(nxt.getID())
                todo.append(nxt.getID())
    assert seen == allowed
    assert 5 <= len(city.controlled_lights) <= 35


def test_bad_input(city, tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        city_network(tmp_path / "missing.net.xml")
    for kw, msg in ((dict(radius=0.0), "radius"), (dict(radius=1e6, inner_region="circle"), "outer region empty"),
                    (dict(cycle=-1.0), "cycle"), (dict(light_margin=np.nan), "light_margin"),
                    (dict(inner_region="square"), "inner_region"), (dict(radius=50.0), "enclose no area"),
                    (dict(radius=1.0, light_margin=0.0), "no traffic light within")):
        with pytest.raises(ValueError, match=msg):
            city_network(BAD_HERSFELD_NET, **kw)
    with pytest.raises(ValueError, match="peak_total"):
        city_demand(city, 0.0)
    with pytest.raises(ValueError, match="scenario"):
        city_plant("rush", network=city)


def test_plant_runs_and_counts_every_trip(city):
    plant = city_plant("uncongested", seed=1, network=city, cap=1800.0)
    try:
        plant.reset(1)
        assert plant.n_inputs == len(city.controlled_lights) and plant.dt == 90.0
        assert np.all((plant.u_nominal >= plant.u_min) & (plant.u_nominal <= plant.u_max))
        ys = np.array([plant.step(plant.u_nominal) for _ in range(18)])  # to 1,620 s: the peak is at 1,800 s
        assert ys.shape == (18, 2) and np.isfinite(ys).all() and (ys >= 0).all()
        assert ys[-1, 0] > 0  # vehicles have reached the centre
        m = plant.finish()
    finally:
        plant.close()
    assert m["vehicles"] > 0 and m["vehicles"] + m["unfinished"] == m["demand_due"]


def test_region_map_is_plotted(city, tmp_path):
    out = plot_regions(city, tmp_path / "regions.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10000
    assert not list(tmp_path.glob("*.tmp"))


def test_circle_regions(city):
    circ = bad_hersfeld(inner_region="circle")
    centre, radius = np.array(circ.meta["centre"]), circ.meta["radius"]
    assert all(np.linalg.norm(_mid(circ.net, e) - centre) <= radius for e in circ.regions["inner"])
    assert all(np.linalg.norm(_mid(circ.net, e) - centre) > radius for e in circ.regions["outer"][::10])
    assert circ.controlled_lights == city.controlled_lights


def test_gate_lights_partition_the_controlled_lights(city):
    gates, others = gate_lights(city)
    assert len(gates) >= 3  # the lights on the hull: approaches from inside and outside
    assert sorted(gates + others) == sorted(city.controlled_lights) and not set(gates) & set(others)
    region_of = city.region_of()
    tls = {t.getID(): t for t in city.net.getTrafficLights()}
    for lid in gates:  # a gate has approaches from both regions
        assert len({region_of.get(c[0].getEdge().getID()) for c in tls[lid].getConnections()} - {None}) == 2


def test_pipeline_plant_for_the_city():
    from toolbox.lattice import LatticeSettings, make_plant, region_names

    plant = make_plant(LatticeSettings(plant="city", progress=False), "congested", 0)
    try:
        assert plant.input_names == ("boundary", "interior") and plant.exogenous_names == ("d_outer_inner",)
        assert region_names(plant) == ["inner", "outer"] and plant.dt == 90.0
        assert np.all(plant.u_min < plant.u_nominal) and np.all(plant.u_nominal < plant.u_max)
    finally:
        plant.close()


def test_a_retimed_actuated_light_stays_actuated(city):
    """Bad Hersfeld's lights are actuated: a new ratio scales their phase bounds, it does not make them fixed-time.

    (Before, the generated-demand plant installed a fixed-time program as soon as a ratio left the
    program's own, and a shift of 0.01 in a group's ratio cost 11-17% of travel time against the
    actuated no-control plan; with the actuation kept it costs about 1%.)
    """
    from models.sumo_tls import ACTUATED_TYPES

    plant = city_plant("uncongested", seed=1, network=city, cap=900.0)
    try:
        plant.reset(1)
        u = np.clip(plant.u_nominal + 0.05, plant.u_min, plant.u_max)
        plant.step(u)
        tl = plant._sim.trafficlight
        checked = 0
        for i, lid in enumerate(plant.input_names):
            plan = plant._plans.get(lid)
            if plan is None or int(plan["logic"].type) not in ACTUATED_TYPES:
                continue
            logic = next(lg for lg in tl.getAllProgramLogics(lid) if lg.programID == tl.getProgram(lid))
            assert int(logic.type) == int(plan["logic"].type)
            want = plant.phase_durations(lid, u[i])
            assert np.allclose([ph.duration for ph in logic.phases], want, atol=1e-3)
            # the bounds scaled with the durations, not pinned to them (fixed-time: min = max = duration)
            f = np.divide(want, plan["durs"], out=np.ones(len(want)), where=plan["durs"] > 0)
            assert np.allclose([ph.minDur for ph in logic.phases], plan["min_durs"] * f, atol=1e-3)  # SUMO keeps ms
            assert np.allclose([ph.maxDur for ph in logic.phases], plan["max_durs"] * f, atol=1e-3)
            assert any(ph.minDur != ph.maxDur for ph in logic.phases)
            checked += 1
        assert checked >= 5
    finally:
        plant.close()


def _wiggled(amp, **kw):
    """Finish figures of an uncongested run (seed 0) whose ratios alternate between nominal -/+ ``amp``."""
    plant = city_plant("uncongested", seed=0, **kw)
    try:
        plant.reset(0)
        k = 0
        while not plant.done() and k < 200:
            plant.step(np.clip(plant.u_nominal + (amp if k % 2 else -amp), plant.u_min, plant.u_max))
            k += 1
        return plant.finish()
    finally:
        plant.close()


def test_retiming_every_cycle_does_not_perturb_actuated_lights(city):
    """A ratio that changes every cycle by a hair leaves the travel time where no control has it.

    (Before, the generated-demand plant restarted a re-timed light at phase 0 at each change: with
    actuated lights, whose cycle is not the plant's, that alone cost 9% of travel time here.)
    """
    base, wiggle = _wiggled(0.0, network=city), _wiggled(0.001, network=city)
    assert wiggle["vehicles"] == base["vehicles"]
    assert abs(wiggle["travel_time_min"] / base["travel_time_min"] - 1) < 0.02


@pytest.fixture(scope="module")
def mixed_cycles(tmp_path_factory):
    """A 4 x 4 grid of static lights on 90 s cycles, but one, whose program runs 60 s."""
    import subprocess
    import xml.etree.ElementTree as ET

    from models.networks import sumo_home

    d = tmp_path_factory.mktemp("cycles")
    res = subprocess.run([str(sumo_home() / "bin" / "netgenerate"), "--grid", "--grid.number", "4",
                          "--grid.length", "200", "--grid.attach-length", "100",
                          "--default-junction-type", "traffic_light", "--default.lanenumber", "1",
                          "--tls.cycle.time", "90", "-o", str(d / "grid.net.xml"), "--no-warnings"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    tree = ET.parse(d / "grid.net.xml")
    logics = sorted(tree.getroot().iter("tlLogic"), key=lambda e: e.get("id"))
    assert all(sum(float(p.get("duration")) for p in lg.iter("phase")) == 90.0 for lg in logics)
    short = next(lg for lg in logics if lg.get("id") == "B1")
    for ph in short.iter("phase"):
        ph.set("duration", f"{float(ph.get('duration')) * 2 / 3:g}")
    tree.write(d / "grid.net.xml")
    return city_network(d / "grid.net.xml", radius=250.0)


def test_a_light_on_another_cycle_keeps_it(mixed_cycles):
    """The generated-demand plant re-times a light on its own cycle, not the plant's.

    (Before, a light whose program ran another cycle than the plant's was stretched to the
    plant's cycle as soon as its ratio changed, while no control kept it on its own: a
    comparison of two different programs.)
    """
    import libsumo

    from models.sumo_tls import running_logic

    net = mixed_cycles
    assert "B1" in net.controlled_lights and len(net.controlled_lights) >= 4
    plant = city_plant("uncongested", seed=0, network=net, peak_total=1500.0, cap=900.0)
    try:
        assert plant.cycle == 90.0
        plant.reset(0)
        tl = libsumo.trafficlight  # the plant runs embedded
        u = np.clip(plant.u_nominal + 0.1, plant.u_min, plant.u_max)
        for _ in range(3):
            plant.step(u)
        for i, lid in enumerate(plant.input_names):
            own = 60.0 if lid == "B1" else 90.0
            assert plant.phase_durations(lid, u[i]).sum() == pytest.approx(own)
            running = [ph.duration for ph in running_logic(tl, lid).phases]
            assert sum(running) == pytest.approx(own, abs=1e-3)
            assert np.allclose(running, plant.phase_durations(lid, u[i]), atol=1e-3)
    finally:
        plant.close()


def test_retiming_a_light_on_its_own_cycle_does_no_harm(mixed_cycles):
    """A ratio wiggling by a hair every cycle leaves the light on its own cycle where no control has it."""
    kw = dict(network=mixed_cycles, peak_total=1500.0)
    base, wiggle = _wiggled(0.0, **kw), _wiggled(0.001, **kw)
    assert base["vehicles"] > 50 and wiggle["vehicles"] == base["vehicles"]
    assert abs(wiggle["travel_time_min"] / base["travel_time_min"] - 1) < 0.02


def test_the_old_path_of_the_region_map_still_works_and_says_where_it_went():
    import models.city
    from models import city_plots

    with pytest.warns(DeprecationWarning, match="models.city_plots.plot_regions"):
        assert models.city.plot_regions is city_plots.plot_regions
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        models.city.nothing
