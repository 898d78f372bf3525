"""Tests of the SUMO plant (models.sumo) and its metrics parser (models.sumo_metrics)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from models.base import PlantError
from models.demand import TriangularDemand
from models.networks import lattice
from models.sumo import SumoPlant
from models.sumo_metrics import parse_tripinfo

METRIC_KEYS = ["travel_time_min", "waiting_time_min", "time_loss_min", "depart_delay_min",
               "co_kg", "co2_kg", "hc_kg", "pmx_kg", "nox_kg", "co_total_kg", "co2_total_kg",
               "hc_total_kg", "pmx_total_kg", "nox_total_kg", "vehicles", "running",
               "never_inserted", "unfinished", "teleports"]


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    return lattice(out_dir=tmp_path_factory.mktemp("net"), cycle=60.0)


def short_demand(peak=300.0):
    """A 6-minute triangle peaking at t = 150 s (about 12 trips per origin at 300 veh/h)."""
    return TriangularDemand(peak, base=300.0, peak_time=150.0, duration=360.0)


def make(net, peak=300.0, **kw):
    kw.setdefault("dt", 30.0)
    kw.setdefault("cap", 900.0)
    return SumoPlant(net, short_demand(peak), **kw)


def run(plant, u, until, seed=0):
    plant.reset(seed)
    ys = [plant.step(u) for _ in range(int(until / plant.dt))]
    return np.array(ys)


def test_signals(net):
    p = make(net)
    assert p.input_names == tuple(net.controlled_lights) and p.n_inputs == 12
    assert p.output_names == ("density_inner", "density_outer")
    assert p.exogenous_names == ("d_inner_inner", "d_inner_outer", "d_outer_inner", "d_outer_outer")
    assert p.hold == 2 and p.cycle == 60.0
    assert np.all(p.u_min == 0.1) and np.all(p.u_max == 0.9)
    assert p.exogenous()[2] == pytest.approx(p.demand.mean_rate(0, 30)[1, 0])
    f = p.forecast(4, bias=1.2)
    assert f.shape == (4, 4) and f[1, 2] == pytest.approx(1.2 * p.demand.mean_rate(30, 60)[1, 0])
    with pytest.raises(ValueError, match="divide"):
        make(net, dt=25.0)


def test_retiming_and_lambda_effect(net):
    with make(net) as p:
        y_lo = run(p, p.u_min, 360)
        # program of a boundary light: inflow stage (phase 2 at n2_3) gets lambda of the green
        d = p.phase_durations("n2_3", 0.1)
        assert d.sum() == pytest.approx(60.0)
        # 0.1 of the 54 s of green is 5.4 s, rounded to the 1 s step (switch times SUMO keeps)
        assert d[2] == pytest.approx(5.0) and d[0] == pytest.approx(49.0) and d[1] == d[3] == 3.0
        assert p._plans["n3_2"]["is_p"][0] and p._plans["n2_3"]["is_p"][2]
        logic = p._sim.trafficlight.getAllProgramLogics("n2_3")[0]
        assert sum(ph.duration for ph in logic.phases) == pytest.approx(60.0)
        assert min(ph.duration for ph in logic.phases if "y" not in ph.state) == pytest.approx(5.0)
        y_hi = run(p, p.u_max, 360)
    inner_lo, inner_hi = y_lo[:, 0].mean(), y_hi[:, 0].mean()
    # more green for the inflow lets more vehicles into the inner region
    assert inner_hi > 1.2 * inner_lo, (inner_lo, inner_hi)
    assert np.all(np.isfinite(y_lo)) and np.all(y_lo >= 0)


def test_bounds_and_hold(net):
    with make(net) as p:
        p.reset(0)
        with pytest.raises(ValueError, match="below its bound"):
            p.step(np.full(12, 0.05))
        with pytest.raises(ValueError, match="above its bound"):
            p.step(np.full(12, 0.95))
        with pytest.raises(ValueError):
            p.step(np.full(11, 0.5))
        p.step(0.3)            # cycle boundary: applied
        p.step(0.7)            # mid-cycle: not applied yet
        p.step(0.7)            # next boundary: applied
        u = p.history()["u"]
        assert np.allclose(u[:, 0], [0.3, 0.3, 0.7])
    with pytest.raises(PlantError, match="reset"):
        make(net).step(0.5)


def test_metrics_and_determinism(net):
    p = make(net, peak=150.0)
    out = []
    for _ in range(2):
        p.reset(5)
        while p.time < 360:
            p.step(p.u_nominal)
        out.append((p.history()["y"], p.metrics()))
    p.close()
    (y1, m1), (y2, m2) = out
    for k in METRIC_KEYS:
        assert k in m1
    assert np.array_equal(y1, y2)
    for k in METRIC_KEYS:
        assert m1[k] == m2[k] or (math.isnan(m1[k]) and math.isnan(m2[k])), k
    assert m1["demand"] == pytest.approx(short_demand(150.0).total(), abs=160)
    assert m1["vehicles"] + m1["unfinished"] == m1["demand_due"]
    assert m1["travel_time_min"] > 0.2 and m1["co2_kg"] > 0
    assert m1["co2_total_kg"] >= m1["co2_kg"] * m1["vehicles"] * 0.999
    assert m1["unfinished"] == m1["running"] + m1["never_inserted"]
    rd = p.road_data()
    T = len(rd["time"])
    assert rd["density"].shape == (T, 208) and rd["flow"].shape == (T, 208)
    assert np.isfinite(rd["flow"]).all() and rd["flow"].max() > 0
    # a different seed gives a different run
    p.reset(6)
    while p.time < 360:
        p.step(p.u_nominal)
    assert not np.array_equal(p.history()["y"], y1)
    p.close()


def test_sumo_error_midrun_then_next_run(net, monkeypatch):
    import libsumo

    p = make(net)
    p.reset(0)
    p.step(0.5)

    def boom():
        raise libsumo.TraCIException("simulated failure")

    with monkeypatch.context() as mp:
        mp.setattr(libsumo, "simulationStep", boom)
        with pytest.raises(PlantError, match="simulated failure"):
            p.step(0.5)
    assert not p.running
    assert not libsumo.simulation.isLoaded()
    y = run(p, 0.5, 120)
    assert y.shape == (4, 2) and np.isfinite(y).all()
    p.close()


def test_bad_start_raises_planterror(net):
    p = make(net, sumo_args=["--no-such-option", "1"])
    with pytest.raises(PlantError, match="starting"):
        p.reset(0)
    with make(net) as q:  # and libsumo still works
        assert run(q, 0.5, 60).shape == (2, 2)


def test_failed_sensors(net):
    failed = {"n2_3-n3_3", "n3_3-n4_3", "n0_0-n1_0"}
    with make(net, sensor_failures=failed) as p:
        assert p.failed_sensors == frozenset(failed)
        y = run(p, 0.5, 240)
        rd = p.road_data()
        idx = [rd["edges"].index(e) for e in failed]
        assert np.isnan(rd["density"][:, idx]).all()
        ok = [i for i in range(208) if i not in idx]
        assert np.isfinite(rd["density"][:, ok]).all()
        inner = [i for i, r in enumerate(rd["region"]) if r == "inner" and i not in idx]
        assert np.allclose(y[:, 0], rd["density"][:, inner].mean(axis=1))
    with pytest.raises(ValueError, match="ghost"):
        make(net, sensor_failures={"ghost"})
    q = make(net, sensor_failures=0.25, sensor_seed=1)
    assert len(q.failed_sensors) == 52
    assert make(net, sensor_failures=0.25, sensor_seed=1).failed_sensors == q.failed_sensors


def test_aggregates(net):
    lw = make(net, aggregate="length_weighted")
    cb = make(net, aggregate=lambda dens, km: float(np.max(dens)))
    y1 = run(lw, 0.5, 180)
    lw.close()
    y2 = run(cb, 0.5, 180)
    cb.close()
    assert np.all(y2 >= y1 - 1e-9)
    with pytest.raises(ValueError, match="aggregate"):
        make(net, aggregate="median")


def test_traci_mode(net):
    with make(net, mode="traci") as p:
        y = run(p, 0.7, 120)
        m = p.finish(until_empty=False)
    with make(net) as q:
        z = run(q, 0.7, 120)
    assert np.allclose(y, z)
    assert m["vehicles"] >= 0 and "teleports" in m


TRIPINFO = """<?xml version="1.0" encoding="UTF-8"?>
<tripinfos>
    <tripinfo id="a" depart="10.00" departDelay="2.00" arrival="130.00" duration="120.00"
              waitingTime="30.00" timeLoss="40.00" vaporized="">
        <emissions CO_abs="1000" CO2_abs="200000" HC_abs="10" PMx_abs="1" NOx_abs="50"/>
    </tripinfo>
    <tripinfo id="b" depart="20.00" departDelay="4.00" arrival="260.00" duration="240.00"
              waitingTime="90.00" timeLoss="100.00" vaporized="">
        <emissions CO_abs="3000" CO2_abs="400000" HC_abs="30" PMx_abs="3" NOx_abs="150"/>
    </tripinfo>
    <tripinfo id="c" depart="30.00" departDelay="6.00" arrival="-1.00" duration="300.00"
              waitingTime="200.00" timeLoss="250.00" vaporized="end">
        <emissions CO_abs="500" CO2_abs="100000" HC_abs="5" PMx_abs="0.5" NOx_abs="25"/>
    </tripinfo>
    <tripinfo id="d" depart="-1" departDelay="168.00" arrival="-1.00" duration="0.00"
              waitingTime="0.00" timeLoss="0.00" vaporized="end">
        <emissions CO_abs="0" CO2_abs="0" HC_abs="0" PMx_abs="0" NOx_abs="0"/>
    </tripinfo>
    <tripinfo id="e" depart="-1" departDelay="-20.00" arrival="-1.00" duration="0.00"
              waitingTime="0.00" timeLoss="0.00" vaporized="end"/>
</tripinfos>
"""


def test_parse_tripinfo(tmp_path):
    f = tmp_path / "tripinfo.xml"
    f.write_text(TRIPINFO)
    m = parse_tripinfo(f)
    assert m["vehicles"] == 2 and m["running"] == 1 and m["never_inserted"] == 1
    assert m["unfinished"] == 2
    assert m["travel_time_min"] == pytest.approx(3.0)
    assert m["waiting_time_min"] == pytest.approx(1.0)
    assert m["time_loss_min"] == pytest.approx(70.0 / 60.0)
    assert m["depart_delay_min"] == pytest.approx((2 + 4 + 6 + 168) / 4 / 60.0)
    assert m["travel_time_with_delay_min"] == pytest.approx(183.0 / 60.0)
    assert m["co2_kg"] == pytest.approx(0.3)
    assert m["co_kg"] == pytest.approx(0.002)
    assert m["nox_kg"] == pytest.approx(100e-6)
    assert m["co2_total_kg"] == pytest.approx(0.7)
    assert m["pmx_total_kg"] == pytest.approx(4.5e-6)
    with pytest.raises(FileNotFoundError):
        parse_tripinfo(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<tripinfos><tripinfo")
    with pytest.raises(ValueError, match="bad.xml"):
        parse_tripinfo(bad)


def test_outputs_under_a_relative_out_dir(net, tmp_path, monkeypatch):
    """SUMO resolves output paths against the additional file naming them: a relative out_dir
    (``deepc-traffic lattice --out out/lattice``) must not double the path."""
    monkeypatch.chdir(tmp_path)
    plant = make(net, out_dir="out/rel")
    try:
        run(plant, plant.u_nominal, 300.0)
        m = plant.finish()
    finally:
        plant.close()
    assert m["vehicles"] > 0
    assert list((tmp_path / "out" / "rel").rglob("edgedata.xml"))


def test_step_durations_round_the_switch_times_and_keep_the_cycle():
    from models.sumo_tls import step_durations

    fixed = np.array([False, True, False, True])
    d = step_durations(np.array([29.0059, 3.0, 29.9941, 3.0]), fixed, 1.0)
    assert_allclose(d, [29.0, 3.0, 30.0, 3.0])
    d = step_durations(np.array([26.4, 3.0, 32.6, 3.0]), fixed, 1.0)
    assert_allclose(d, [26.0, 3.0, 33.0, 3.0])
    d = step_durations(np.array([10.3, 10.3, 10.4, 3.0]), np.array([False, False, False, True]), 1.0)
    assert_allclose(d, [10.0, 11.0, 10.0, 3.0])  # cumulative: 10.3, 20.6, 31 -> 10, 21, 31
    assert d.sum() == pytest.approx(34.0)
    assert_allclose(step_durations(np.array([20.25, 3.0, 20.25, 3.0]), fixed, 0.5), [20.0, 3.0, 20.5, 3.0])
    # left as they are: a fixed phase or a total that is not whole steps, a phase rounded away
    odd = np.array([29.3, 2.5, 30.2, 3.0])
    assert_allclose(step_durations(odd, fixed, 1.0), odd)
    tiny = np.array([0.3, 3.0, 58.7, 3.0])
    assert_allclose(step_durations(tiny, fixed, 1.0), tiny)


def test_a_ratio_within_half_a_step_of_the_plan_runs_the_plan_itself(net):
    """A controller whose ratios sit a hair off the nominal plan must run the nominal plan: the
    fractional durations used to lengthen a green by a step and cut the next yellow at the
    restart (on the lattice that alone moved a congested run's time in system by +44% or -14%)."""
    with make(net) as p:
        p.reset(0)
        nominal = np.asarray(p.u_nominal, float)
        y0 = run(p, nominal, 600)
        m0 = p.metrics()
        for eps in (1e-4, -1e-4):
            y = run(p, nominal + eps, 600)
            assert_allclose(y, y0, rtol=0, atol=0)
            assert p.metrics()["travel_time_min"] == m0["travel_time_min"]
        # a whole step away is a different plan, and it is installed
        lid = p.input_names[0]
        green = p._plans[lid]["green"]
        u = nominal.copy()
        u[0] += 2.0 / green
        p.reset(0)
        p.step(u)
        logic = [lg for lg in p._sim.trafficlight.getAllProgramLogics(lid)
                 if lg.programID == p._plans[lid]["program"]][0]
        durs = np.array([ph.duration for ph in logic.phases])
        assert_allclose(durs, p.phase_durations(lid, u[0]))
        assert not np.allclose(durs, p._plans[lid]["durs"])
        assert_allclose(durs, np.round(durs))


def test_history_records_the_ratio_the_lights_run_beside_the_one_requested(net):
    from models.sumo_tls import durations_ratio, plan_durations

    with make(net) as p:
        p.reset(0)
        nominal = np.asarray(p.u_nominal, float)
        lid = p.input_names[0]
        plan = p._plans[lid]
        assert durations_ratio(plan, plan_durations(plan, 0.37)) == pytest.approx(0.37)
        assert durations_ratio(plan, plan["durs"]) == pytest.approx(plan["lambda0"])
        green = plan["green"]
        u = nominal.copy()
        u[0] += 0.3 / green  # a third of a step of green: the plan itself runs
        u[1] += 2.3 / green  # 2.3 s more green: 2 s of it run
        run(p, u, 300)
        h = p.history()
        assert_allclose(h["u"][-1], u)  # as requested
        assert h["u_run"][-1, 0] == pytest.approx(durations_ratio(plan, plan["durs"]))
        lam1 = durations_ratio(p._plans[p.input_names[1]], p._plans[p.input_names[1]]["durs"])
        assert h["u_run"][-1, 1] == pytest.approx(lam1 + 2.0 / p._plans[p.input_names[1]]["green"], abs=1e-9)
        assert np.all(np.abs(h["u_run"][-1] - u) <= 0.5 / green + 1e-9)  # within half a step of green


def test_road_data_before_any_run_is_empty_not_an_error():
    plant = SumoPlant.lattice("uncongested", seed=0)
    try:
        road = plant.road_data()
        assert road["density"].shape == (0, len(plant.edges)) and road["flow"].shape == (0, len(plant.edges))
    finally:
        plant.close()


class _Phase:
    def __init__(self, state, duration):
        self.state, self.duration, self.minDur, self.maxDur = state, duration, duration, duration


class _Logic:
    def __init__(self, phases):
        self.programID, self.type, self.phases = "0", 0, phases


class _Lights:
    """A ``trafficlight`` domain with one light: the fields :func:`read_plan` reads."""

    def __init__(self, links, phases):
        self._links, self._logic = links, _Logic(phases)

    def getProgram(self, light):
        return "0"

    def getAllProgramLogics(self, light):
        return [self._logic]

    def getControlledLinks(self, light):
        return [[(a + "_0", b + "_0", "")] for a, b in self._links]


def _primary(links, region_of, into=False):
    from models.sumo_tls import read_plan

    phases = [_Phase("GGGGrrrr", 40), _Phase("yyyyrrrr", 5), _Phase("rrrrGGGG", 40), _Phase("rrrryyyy", 5)]
    plan = read_plan(_Lights(links, phases), "J", region_of, None, "inflow", into=into)
    return 0 if plan["is_p"][0] else 1


def test_a_gates_ratio_is_the_green_of_the_stage_letting_the_most_into_the_inner_region():
    # a light just outside the centre: one approach from it (s_out), three from outside; the
    # north-south stage lets 1 link in and 3 out, the east-west stage 2 in and none out
    links = [("n_in", "s_in"), ("s_out", "n_out"), ("s_out", "e_out"), ("s_out", "w_out"),
             ("e_in", "w_out"), ("w_in", "e_out"), ("e_in", "s_in"), ("w_in", "s_in")]
    region_of = {e: "outer" for e in ("n_in", "n_out", "e_in", "e_out", "w_in", "w_out")}
    region_of.update(s_in="inner", s_out="inner")
    assert _primary(links, region_of) == 1  # the rule before picked 0, the minority approach's, letting traffic out
    assert _primary(links, region_of, into=True) == 1
    # the same light inside the centre: its approach from outside (s) is served by north-south
    flipped = {e: ("inner" if r == "outer" else "outer") for e, r in region_of.items()}
    assert _primary(links, flipped) == 0
    # a stage tie (as much in and out in both stages): the first stage
    tie = [("n_in", "s_in"), ("s_out", "n_out"), ("e_in", "w_out"), ("w_in", "e_out")] * 2
    assert _primary(tie, {**region_of, "w_out": "inner", "e_in": "inner"}) == 0
    # a light between two other regions keeps the stage of the approach from the region with fewer
    ring = {e: ("periphery" if e.startswith("s") else "outer") for e in region_of}
    assert _primary(links, ring) == 0
    # a light inside one region: the first stage
    assert _primary(links, {e: "outer" for e in region_of}) == 0


def test_a_stage_chosen_by_hand_overrides_the_rule_and_a_missing_one_is_refused():
    from models.base import PlantError
    from models.sumo_tls import read_plan

    links = [("n_in", "s_in"), ("s_out", "n_out"), ("s_out", "e_out"), ("s_out", "w_out"),
             ("e_in", "w_out"), ("w_in", "e_out"), ("e_in", "s_in"), ("w_in", "s_in")]
    region_of = {e: "outer" for e in ("n_in", "n_out", "e_in", "e_out", "w_in", "w_out")}
    region_of.update(s_in="inner", s_out="inner")
    # a leading fixed phase and three green stages: the stages are numbered in program order
    phases = [_Phase("rrrrrrrr", 2), _Phase("GGGGrrrr", 30), _Phase("yyyyrrrr", 5), _Phase("rrrrGGGG", 30),
              _Phase("rrrryyyy", 5), _Phase("GrGrGrGr", 20), _Phase("yryryryr", 5)]
    tl = _Lights(links, phases)
    rule = read_plan(tl, "J", region_of, None, "inflow")
    assert rule["n_stages"] == 3 and rule["primary_index"] == 1 and rule["is_p"][3]
    for k, phase in ((0, 1), (1, 3), (2, 5)):
        plan = read_plan(tl, "J", region_of, None, "inflow", primary_stage=k)
        assert plan["primary_index"] == k
        assert list(np.flatnonzero(plan["is_p"])) == [phase]
    with pytest.raises(PlantError, match="no green stage 3"):
        read_plan(tl, "J", region_of, None, "inflow", primary_stage=3)
