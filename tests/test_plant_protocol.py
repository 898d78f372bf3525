"""The plant protocol shared by every backend: done(), measured exogenous input, backlog,
one libsumo run per process, clean-up on SIGTERM and missing sensors (models.base and backends)."""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.base import PlantError, inflow_forecast
from models.lti import LTIPlant, random_system
from models.mfd import MFDRegionPlant
from models.networks import lattice
from models.wrappers import GroupedPlant
from test_sumo import make as sumo  # short runs: a 6-minute demand, dt 30 s (300 veh/h queues)

ROOT = Path(__file__).resolve().parents[1]
OUTER_INNER = 2  # index of d_outer_inner in the row-major exogenous vector


@pytest.fixture(scope="module")
def net_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("net")
    lattice(out_dir=path, cycle=60.0)
    return path


@pytest.fixture(scope="module")
def net(net_dir):
    return lattice(out_dir=net_dir, cycle=60.0)


def grouped(plant):
    lights = list(plant.input_names)
    return GroupedPlant(plant, {"all": lights}, exogenous=["d_outer_inner"])


# -- done() and the measured inflow ---------------------------------------------------
@pytest.fixture(scope="module")
def sumo_run(net):
    """One short SUMO run to the end through a GroupedPlant, recording the protocol's signals."""
    plant = sumo(net)
    g = grouped(plant)
    g.reset(0)
    rec = {"done0": g.done(), "inflow": [], "raised": [], "sched": [], "backlog": []}
    while not g.done():
        sched = plant.demand.mean_rate(plant.time, plant.time + plant.dt).reshape(-1)
        rec["sched"].append(np.array_equal(g.exogenous(), sched[[OUTER_INNER]]))
        bl = g.backlog()
        rec["backlog"].append(bl[0])
        if bl[0] > 0:
            t, dt = plant.time, plant.dt
            sched3 = [plant.demand.mean_rate(t + k * dt, t + (k + 1) * dt)[1, 0] for k in range(3)]
            rec["raised"].append(g.forecast(3)[:, 0] - sched3)
        g.step(0.5)
        rec["inflow"].append(g.measured_exogenous()[0])
        assert np.array_equal(g.measured_exogenous(), plant.measured_exogenous()[[OUTER_INNER]])
    rec["t"] = plant.time
    rec["metrics"] = g.metrics()
    rec["done_after"] = g.done()
    rec["history"] = plant.history()
    g.close()
    return rec


def test_sumo_done_and_inflow(sumo_run):
    r = sumo_run
    m = r["metrics"]
    assert r["done0"] is False                      # nothing released yet at t = 0
    assert r["t"] >= 360.0 and r["done_after"] is True
    assert m["end_time_s"] == r["t"] and m["never_inserted"] == 0
    inserted = m["vehicles"] + m["running"]        # from SUMO's tripinfo
    assert inserted == m["demand"]
    assert np.sum(r["inflow"]) * 30.0 / 3600.0 == pytest.approx(inserted, abs=1e-6)
    assert m["inserted"] == inserted
    assert all(r["sched"])                          # exogenous() stays the schedule
    # the inflow is not the schedule, and a queue builds at the origins
    assert not np.allclose(r["history"]["d_measured"][:, OUTER_INNER], r["history"]["d"][:, OUTER_INNER])
    assert max(r["backlog"]) > 10


def test_sumo_forecast_raised_by_backlog(sumo_run):
    raised = np.concatenate(sumo_run["raised"])
    assert raised.min() >= -1e-9 and raised.max() > 0   # never below the schedule; above it with a queue


def test_mfd_done():
    plant = MFDRegionPlant.lattice("uncongested", seed=0)
    g = grouped(plant)
    assert g.done() is False  # empty at t = 0, but the demand has not come yet
    while not g.done():
        g.step(g.u_nominal)
        assert plant.t < 7200
    t_done = plant.t
    assert t_done >= 2200.0 and plant.metrics()["unfinished"] < plant.settings.empty_tol
    assert plant.finish()["time_s"] == t_done      # finish() agrees: nothing left to simulate
    lti = LTIPlant(random_system(2, 2, 1), n_exogenous=1)
    lti.step([0.0])
    assert lti.done() is False


def test_mfd_inflow_measurement_and_forecast():
    plant = MFDRegionPlant.lattice("congested", seed=0)
    plant.reset(0)
    inflow, raised = np.zeros(4), []
    differs = False
    while plant.t < 3600:
        d = plant.exogenous()
        if plant.backlog()[OUTER_INNER] > 1.0:
            plant.exogenous_mode = "schedule"
            sched = plant.forecast(4)
            plant.exogenous_mode = "inflow"
            raised.append(plant.forecast(4)[:, OUTER_INNER] - sched[:, OUTER_INNER])
        plant.step(plant.u_nominal)
        inflow += plant.measured_exogenous() * plant.dt / 3600.0
        differs |= not np.allclose(plant.measured_exogenous(), d)
        assert np.array_equal(plant.backlog(), plant.w.reshape(-1))
    assert inflow.sum() == pytest.approx(plant.entered, rel=1e-12)
    assert inflow[OUTER_INNER] == pytest.approx(plant.entered, rel=1e-12)
    assert differs and raised and np.concatenate(raised).max() > 100.0
    # schedule mode: what acted is the schedule; the forecast ignores the queue
    s = MFDRegionPlant.lattice("congested", seed=0, exogenous_mode="schedule")
    while s.backlog()[OUTER_INNER] <= 1.0:
        d = s.exogenous()
        s.step(s.u_nominal)
        assert np.array_equal(s.measured_exogenous(), d) and s.t < 3600
    assert np.allclose(s.forecast(1)[0], s.exogenous())
    with pytest.raises(ValueError, match="exogenous_mode"):
        MFDRegionPlant.lattice("congested", exogenous_mode="measured")


def test_inflow_forecast_helper_and_defaults():
    sched = np.array([[1.0, 5.0], [2.0, 5.0]])
    out = inflow_forecast(sched, backlog=[3.0, 0.0], inflow=[4.0, 9.0], bias=2.0)
    assert np.array_equal(out, [[8.0, 10.0], [8.0, 10.0]])
    lti = LTIPlant(random_system(2, 2, 1), n_exogenous=1, exogenous_signal=lambda k: [k + 1.0])
    assert np.array_equal(lti.measured_exogenous(), [0.0])  # zeros before any step
    lti.step([0.0])
    lti.step([0.0])
    assert np.array_equal(lti.measured_exogenous(), [2.0]) and np.array_equal(lti.backlog(), [0.0])


# -- one libsumo run per process ------------------------------------------------------
def test_two_sumo_plants_in_one_process(net):
    import libsumo

    p, q = sumo(net, peak=50.0), sumo(net, peak=50.0)
    p.reset(0)
    p.step(0.5)
    with pytest.raises(PlantError, match="one simulation per process.*still running"):
        q.reset(0)
    p.step(0.5)                      # p's run is untouched
    p.reset(1)                       # the same plant may restart
    m = p.metrics()
    assert m and m["demand"] > 0
    q.reset(0)                       # free once p's run is over
    q.step(0.5)
    libsumo.close()                  # behind q's back
    with pytest.raises(PlantError, match="closed by something else"):
        q.step(0.5)
    with pytest.raises(PlantError, match="closed by something else"):
        q.metrics()
    q.reset(0)                       # and it can start again
    assert np.isfinite(q.step(0.5)).all()
    q.close()


# -- SIGTERM ----------------------------------------------------------------------------
CHILD = """
import sys, time
from models.demand import TriangularDemand
from models.networks import lattice
from models.sumo import SumoPlant
net = lattice(out_dir=sys.argv[1], cycle=60.0)
p = SumoPlant(net, TriangularDemand(50.0, base=300.0, peak_time=150.0, duration=360.0), dt=30.0)
p.reset(0)
p.step(0.5)
print(p._run_dir, flush=True)
while True:  # keep simulating (the signal arrives inside libsumo calls), then wait
    p.step(0.5) if p.time < 3600 else time.sleep(0.05)
"""


def test_sigterm_removes_the_run_folder(net_dir, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp), PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(net_dir)], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        run_dir = Path(child.stdout.readline().strip())
        assert run_dir.parent == tmp and run_dir.is_dir(), child.stderr.read()
        child.send_signal(signal.SIGTERM)
        code = child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert code == 128 + signal.SIGTERM
    assert not run_dir.exists() and not list(tmp.iterdir())


# -- sensors ----------------------------------------------------------------------------
def mfd_outputs(**kw):
    plant = MFDRegionPlant.lattice("congested", seed=0, **kw)
    ys = np.array([plant.step(plant.u_nominal) for _ in range(60)])
    return plant, ys


def test_mfd_sensor_failures(caplog):
    _, base = mfd_outputs()
    _, zero = mfd_outputs(sensor_failures=0.0, sensor_seed=3)
    assert np.array_equal(base, zero)
    half, y = mfd_outputs(sensor_failures=0.5, sensor_seed=3)
    assert len(half.failed_sensors) == 104 and half.n_sensors.tolist() == [48, 160]
    assert not np.allclose(y, base) and np.isfinite(y).all()
    assert np.array_equal(mfd_outputs(sensor_failures=0.5, sensor_seed=3)[1], y)
    assert half.sensor_factors.mean() == pytest.approx(1.0)
    with caplog.at_level(logging.WARNING):
        dead, y = mfd_outputs(sensor_failures=0.99, sensor_seed=0)
    assert np.isfinite(y).all()
    assert dead.metrics()["regions_without_sensors"] == ["inner"]
    assert np.all(y[:, 0] == 0.0) and y[-1, 1] > 0
    warned = [r for r in caplog.records if "no working sensor" in r.getMessage()]
    assert len(warned) == 1 and "inner" in warned[0].getMessage()  # one run (the constructor's)
    with pytest.raises(ValueError, match="fraction"):
        MFDRegionPlant.lattice("congested", sensor_failures=1.0)


def test_sumo_without_working_sensors_never_nan(net):
    with sumo(net, peak=50.0, sensor_failures=0.99, sensor_seed=0) as p:
        dead = {p.network.region_of()[e] for e in p.edges} - \
            {p.network.region_of()[e] for e in p.edges if e not in p.failed_sensors}
        assert dead  # the draw leaves a region without a sensor
        p.reset(0)
        ys = np.array([p.step(0.5) for _ in range(6)])
        g = grouped(p)
        assert np.isfinite(ys).all()
        assert g.regions_without_sensors == sorted(dead) == p.finish(until_empty=False)["regions_without_sensors"]
