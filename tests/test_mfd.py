"""Tests of the synthetic multi-region MFD plant (models/mfd.py)."""
from __future__ import annotations

import numpy as np
import pytest

from models.base import Plant
from models.mfd import (
    CallableMFD,
    CubicMFD,
    Light,
    MFDRegionPlant,
    MFDSettings,
    Region,
    triangular_profile,
)

INNER, OUTER = 0, 1
BOUNDARY = slice(4, 12)  # the 8 outer -> inner lights of the lattice preset


class LocalTriangle:
    """Outer -> inner triangular demand: zero outside [1400 s, 2200 s], peak at 1800 s."""

    def __init__(self, peak: float):
        self.peak = float(peak)

    def rate(self, t: float) -> np.ndarray:
        r = np.zeros((2, 2))
        r[OUTER, INNER] = self.peak * max(0.0, 1.0 - abs(t - 1800.0) / 400.0)
        return r


def run(plant: MFDRegionPlant, u=None, steps: int = 120, seed: int | None = 0,
        check=None) -> np.ndarray:
    """Run ``steps`` samples with fixed inputs; returns outputs (T, p)."""
    plant.reset(seed)
    u = plant.u_nominal if u is None else u
    ys = []
    for _ in range(steps):
        ys.append(plant.step(u))
        if check is not None:
            check(plant)
    return np.array(ys)


def boundary_green(plant: MFDRegionPlant, lam: float) -> np.ndarray:
    u = plant.u_nominal.copy()
    u[BOUNDARY] = lam
    return u


# ---------------------------------------------------------------------------
def test_conservation_congested_hour():
    plant = MFDRegionPlant.lattice("congested", demand_noise=0.2)
    errors = []

    def check(pl):
        total = pl.generated.sum()
        errors.append(abs(pl.conservation_error()) / max(total, 1.0))

    run(plant, seed=3, check=check)
    assert plant.generated.sum() > 1000
    assert max(errors) < 1e-12
    m = plant.finish(cap=7200)
    assert abs(m["conservation_error"]) < 1e-9 * m["generated"]
    assert m["vehicles"] + m["unfinished"] == pytest.approx(m["generated"], rel=1e-12)


def test_nonnegative_under_random_inputs_and_heavy_demand():
    plant = MFDRegionPlant.lattice("congested", peak=60000.0, demand_noise=0.5)
    rng = np.random.default_rng(0)
    plant.reset(1)
    for _ in range(200):
        u = rng.uniform(plant.u_min, plant.u_max)
        y = plant.step(u)
        assert np.all(y >= 0)
        assert np.all(plant.n >= 0) and np.all(plant.w >= 0)
        assert np.all(plant.n.sum(1) <= plant.n_jam * (1 + 1e-12))


def test_more_boundary_green_more_inflow():
    def inflow_run(lam):
        plant = MFDRegionPlant.lattice("uncongested")
        cum = []  # cumulative vehicles that have reached the inner region
        y = run(plant, boundary_green(plant, lam),
                check=lambda pl: cum.append(pl.completed[INNER] + pl.n[INNER].sum()))
        return y, np.array(cum)

    lo, cum_lo = inflow_run(0.2)
    mid, cum_mid = inflow_run(0.5)
    hi, cum_hi = inflow_run(0.8)
    assert np.all(cum_mid >= cum_lo - 1e-9) and np.all(cum_hi >= cum_mid - 1e-9)
    assert cum_hi[60] > cum_mid[60] > cum_lo[60]  # strictly more at the peak (t = 1800 s)
    rising = slice(0, 60)
    assert np.all(hi[rising, INNER] >= mid[rising, INNER] - 1e-12)
    assert np.all(mid[rising, INNER] >= lo[rising, INNER] - 1e-12)
    assert hi[:, INNER].max() > mid[:, INNER].max() > lo[:, INNER].max()
    assert lo[:, OUTER].max() > hi[:, OUTER].max()  # metered vehicles wait in the outer region


def test_more_demand_higher_density():
    ys = [run(MFDRegionPlant.lattice("uncongested", peak=pk)) for pk in (2000.0, 4000.0, 8000.0)]
    for a, b in zip(ys, ys[1:]):
        assert np.all(b >= a - 1e-12)
        assert b.max() > a.max()


def test_gridlock_reachable_without_control():
    plant = MFDRegionPlant.lattice("congested", peak=30000.0)
    y = run(plant)
    assert y[:, INNER].max() > 0.95 * plant.rho_jam[INNER]
    m = plant.finish(cap=7200)
    # the jam does not dissolve: production has collapsed and vehicles remain
    assert plant.region_flow()[INNER] < 0.1 * plant.p_max[INNER] / plant.lane_km[INNER]
    assert m["unfinished"] > 100


def test_perimeter_metering_helps_in_congestion():
    def p_control(plant):
        y = plant.reset(0)
        u = plant.u_nominal.copy()
        for k in range(120):
            if k % plant.hold == 0:
                e = (0.9 * plant.rho_critical[INNER] - y[INNER]) / plant.rho_critical[INNER]
                u = boundary_green(plant, float(np.clip(0.5 + e, 0.1, 0.9)))
            y = plant.step(u)
        return plant.finish(cap=7200)

    plant = MFDRegionPlant.lattice("congested")
    run(plant)
    base = plant.finish(cap=7200)
    ctrl = p_control(plant)
    assert ctrl["travel_time_min"] + ctrl["depart_delay_min"] < \
        0.8 * (base["travel_time_min"] + base["depart_delay_min"])
    assert ctrl["co2_total_kg"] < base["co2_total_kg"]


KEYS = ("travel_time_min", "depart_delay_min", "waiting_time_min", "time_loss_min",
        "co_kg", "co2_kg", "hc_kg", "pmx_kg", "nox_kg", "co_total_kg", "co2_total_kg",
        "hc_total_kg", "pmx_total_kg", "nox_total_kg", "vehicles", "running",
        "never_inserted", "unfinished", "teleports")


@pytest.mark.parametrize("scenario", ["uncongested", "congested"])
def test_metrics_keys_and_sanity(scenario):
    plant = MFDRegionPlant.lattice(scenario)
    run(plant)
    mid = plant.metrics()
    assert set(KEYS) <= set(mid)
    m = plant.finish(cap=7200)
    assert set(KEYS) <= set(m)
    assert m["teleports"] == 0
    assert m["unfinished"] == pytest.approx(m["running"] + m["never_inserted"])
    assert m["unfinished"] < plant.settings.empty_tol
    assert m["time_s"] <= 7200
    assert 0 <= m["waiting_time_min"] <= m["time_loss_min"] <= m["travel_time_min"]
    assert m["travel_time_min"] >= 0.95 * m["free_flow_time_min"]
    assert m["depart_delay_min"] >= 0
    assert 0.05 < m["co2_kg"] < 5.0
    for k in ("co", "co2", "hc", "pmx", "nox"):
        assert m[f"{k}_kg"] > 0
        # once the network is empty, per-vehicle figures times vehicles give the totals
        assert m[f"{k}_kg"] * m["vehicles"] == pytest.approx(m[f"{k}_total_kg"], rel=1e-3)
    if scenario == "uncongested":
        assert 2.0 < m["travel_time_min"] < 8.0
        assert plant.road_data()["density"][:, INNER].max() < plant.rho_critical[INNER]


def test_congestion_is_slower_and_dirtier():
    ms = {}
    for sc in ("uncongested", "congested"):
        plant = MFDRegionPlant.lattice(sc)
        run(plant)
        ms[sc] = plant.finish(cap=7200)
    assert ms["congested"]["travel_time_min"] > 2 * ms["uncongested"]["travel_time_min"]
    assert ms["congested"]["co2_kg"] > ms["uncongested"]["co2_kg"]
    assert ms["congested"]["waiting_time_min"] > ms["uncongested"]["waiting_time_min"]


def test_interface_parity():
    plant = MFDRegionPlant.lattice("uncongested", demand=LocalTriangle(5000.0))
    assert isinstance(plant, Plant)
    assert plant.n_inputs == 12 and plant.n_exogenous == 4 and plant.n_outputs == 2
    assert plant.exogenous_indices == tuple(range(12, 16))
    assert plant.dt == 30.0 and plant.hold == 3
    assert "d_outer_inner" in plant.exogenous_names
    assert plant.exogenous_names.index("d_outer_inner") == 2  # row-major (origin, destination)
    for attr in ("u_min", "u_max", "u_nominal"):
        assert getattr(plant, attr).shape == (12,)
    assert len(plant.input_units) == 12 and len(plant.output_units) == 2
    y0 = plant.reset(seed=0)
    assert y0.shape == (2,) and np.all(y0 == 0)
    assert plant.exogenous().shape == (4,)
    for _ in range(50):
        y = plant.step(plant.u_nominal)
    assert y.shape == (2,)
    f = plant.forecast(7)
    assert f.shape == (7, 4)
    assert np.allclose(f[0], plant.exogenous())  # no noise, no bias
    assert plant.full_input(plant.u_nominal).shape == (16,)
    rd = plant.road_data()
    assert rd["density"].shape == (50, 2) and rd["flow"].shape == (50, 2)
    assert plant.region_flow().shape == (2,)
    h = plant.history()
    assert h["u"].shape == (50, 12) and h["d"].shape == (50, 4) and h["y"].shape == (50, 2)
    with plant:
        pass


def test_demand_as_callable_and_exogenous_is_the_sample_mean():
    tri = LocalTriangle(6000.0)
    plant = MFDRegionPlant.lattice("uncongested", demand=tri.rate)
    plant.reset(0)
    for _ in range(55):  # t = 1650 s: inside the ramp
        plant.step(plant.u_nominal)
    t0 = plant.t
    ts = t0 + (np.arange(1000) + 0.5) * plant.dt / 1000
    exact = np.mean([tri.rate(t)[OUTER, INNER] for t in ts])
    assert plant.exogenous()[2] == pytest.approx(exact, rel=1e-6)
    assert plant.exogenous()[[0, 1, 3]].sum() == 0


def test_forecast_bias():
    plant = MFDRegionPlant.lattice("congested", forecast_bias=1.25)
    plant.reset(0)
    for _ in range(50):
        plant.step(plant.u_nominal)
    f = plant.forecast(10)
    plant.forecast_bias = 1.0
    assert np.allclose(f, 1.25 * plant.forecast(10))
    assert plant.forecast(0).shape == (0, 4)


def test_determinism_with_seed():
    kw = dict(demand_noise=0.2, measurement_noise=0.05, measurement_noise_abs=0.5)
    a = run(MFDRegionPlant.lattice("congested", **kw), seed=7)
    b = run(MFDRegionPlant.lattice("congested", **kw), seed=7)
    c = run(MFDRegionPlant.lattice("congested", **kw), seed=8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # same plant, reset again with the same seed
    plant = MFDRegionPlant.lattice("congested", seed=7, **kw)
    d1 = run(plant, seed=None)
    d2 = run(plant, seed=None)
    assert np.array_equal(d1, d2) and np.array_equal(d1, a)
    # without noise the seed does not matter
    e = run(MFDRegionPlant.lattice("congested"), seed=1)
    f = run(MFDRegionPlant.lattice("congested"), seed=2)
    assert np.array_equal(e, f)


def test_bad_inputs_raise():
    plant = MFDRegionPlant.lattice("uncongested")
    plant.reset(0)
    u = plant.u_nominal.copy()
    with pytest.raises(ValueError):
        plant.step(np.where(np.arange(12) == 3, 0.95, u))  # above u_max
    with pytest.raises(ValueError):
        plant.step(np.where(np.arange(12) == 0, 0.05, u))  # below u_min
    bad = u.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError):
        plant.step(bad)
    with pytest.raises(ValueError):
        plant.step(u[:5])
    with pytest.raises(ValueError):
        plant.step(np.full(12, np.inf))
    with pytest.raises(ValueError):
        plant.forecast(-1)
    with pytest.raises(ValueError):
        MFDRegionPlant.lattice("rush-hour")
    with pytest.raises(TypeError):
        MFDRegionPlant.lattice("uncongested", no_such_option=1)
    with pytest.raises(ValueError):
        MFDRegionPlant.lattice("uncongested", dt=0.0)
    with pytest.raises(ValueError):
        MFDRegionPlant.lattice("uncongested", u_min=0.6)  # nominal 0.5 outside bounds
    with pytest.raises(ValueError):
        MFDRegionPlant.lattice("uncongested", forecast_bias=-1.0)
    with pytest.raises(ValueError):
        MFDRegionPlant.lattice("uncongested", demand=lambda t: np.zeros(3))


def test_bad_mfd_params_raise():
    with pytest.raises(ValueError):
        CubicMFD(1e-7, -1e-3, -5.0, n_jam=100.0)  # non-positive free-flow speed
    with pytest.raises(ValueError):
        CubicMFD(np.nan, -1e-3, 5.0, n_jam=100.0)
    with pytest.raises(ValueError):
        CubicMFD(1e-3, 1e-2, 5.0)  # no positive root and no n_jam
    with pytest.raises(ValueError):
        CubicMFD(0.0, -1.0, 5.0, n_jam=100.0)  # negative beyond its root at 5
    with pytest.raises(ValueError):
        CubicMFD(0.0, -1.0, 5.0, n_jam=-1.0)
    with pytest.raises(ValueError):
        CubicMFD.from_shape(20.0, 10.0, 100.0)  # critical/jam below 1/3
    with pytest.raises(ValueError):
        CubicMFD.from_shape(-20.0, 40.0, 100.0)
    with pytest.raises(ValueError):
        CallableMFD(lambda r: r * (50.0 - r), lane_km=1.0, rho_jam=100.0)  # negative flow
    with pytest.raises(ValueError):
        CallableMFD(lambda r: r, lane_km=0.0, rho_jam=100.0)
    with pytest.raises(ValueError):
        CubicMFD.yokohama(scale=0.0)


def test_mfd_shapes():
    m = CubicMFD.from_shape(18.0, 40.0, 100.0)
    assert m.n_critical == pytest.approx(40.0)
    assert m.n_jam == pytest.approx(100.0)
    assert m.v_free == pytest.approx(18.0)
    assert m.production(100.0) == pytest.approx(0.0, abs=1e-9)
    assert m.production(m.n_critical) == pytest.approx(m.p_max)
    assert np.all(m.production(np.linspace(0, 100, 101)) >= 0)
    # n_jam found as the smallest positive root
    r = CubicMFD(m.a, m.b, m.c)
    assert r.n_jam == pytest.approx(100.0)
    y = CubicMFD.yokohama()
    assert y.n_jam == 10000.0 and 3000 < y.n_critical < 3800
    assert y.production(y.n_jam) > 0  # a domain limit with residual production
    # a density -> flow callable (e.g. fitted to SUMO data): parabola q = 4 * qmax * x (1 - x)
    c = CallableMFD(lambda rho: 2000.0 * (rho / 120.0) * (1 - rho / 120.0), lane_km=5.0, rho_jam=120.0)
    assert c.n_critical == pytest.approx(300.0, rel=1e-3)
    assert c.p_max == pytest.approx(5.0 * 500.0, rel=1e-4)
    assert c.v_free == pytest.approx(2000.0 / 120.0, rel=1e-3)


def test_callable_mfd_plant_runs_and_conserves():
    regions = [
        Region("inner", 4.8, CallableMFD(lambda r: 1800.0 * (r / 133.0) * (1 - r / 133.0), 4.8, 133.0), 0.3),
        Region("outer", 16.0, CubicMFD.from_shape(18.0, 0.4 * 16 * 133.0, 16 * 133.0), 0.6),
    ]
    lights = [Light("b1", "outer", "inner"), Light("i1", "inner")]
    plant = MFDRegionPlant(regions, lights, LocalTriangle(15000.0))
    run(plant, steps=120)
    m = plant.finish(cap=7200)
    assert abs(m["conservation_error"]) < 1e-9 * m["generated"]
    assert m["vehicles"] > 0.99 * m["generated"]


def test_three_regions_route_through_the_middle():
    """A -- B -- C in a line: trips A -> C cross B; the A -> B lights meter them."""
    mk = lambda: CubicMFD.from_shape(20.0, 0.4 * 500.0, 500.0)  # noqa: E731
    regions = [Region(nm, 4.0, mk(), 0.4) for nm in ("A", "B", "C")]
    lights = [Light("ab", "A", "B"), Light("bc", "B", "C"), Light("c_in", "C")]

    def demand(t):
        d = np.zeros((3, 3))
        d[0, 2] = 3000.0 * (t < 1800.0)
        d[2, 2] = 500.0 * (t < 1800.0)
        return d

    plant = MFDRegionPlant(regions, lights, demand, neighbours=[("A", "B"), ("B", "C")],
                           settings=MFDSettings(dt=60.0, cycle=120.0))
    assert plant.hold == 2
    assert plant.n_exogenous == 9 and plant.exogenous_names[2] == "d_A_C"
    y = run(plant, steps=30)
    assert y[:, 1].max() > 0  # vehicles crossed B
    assert plant.n[:, 0].sum() == 0 and plant.n[:, 1].sum() == 0  # nobody is bound for A or B
    m = plant.finish(cap=7200)
    assert abs(m["conservation_error"]) < 1e-9 * m["generated"]
    assert plant.completed[2] == pytest.approx(m["vehicles"])
    # metering the A -> B boundary delays the A -> C trips
    slow = MFDRegionPlant(regions, lights, demand, neighbours=[("A", "B"), ("B", "C")],
                          settings=MFDSettings(dt=60.0, cycle=120.0))
    y_slow = run(slow, u=np.array([0.1, 0.5, 0.5]), steps=30)
    assert y_slow[-1, 0] > y[-1, 0]  # A holds the metered vehicles
    assert slow.finish(cap=7200)["travel_time_min"] > m["travel_time_min"]
    with pytest.raises(ValueError):  # disconnected graph
        MFDRegionPlant(regions, lights[:1], demand, neighbours=[("A", "B")])


def test_triangular_profile_helper():
    f = triangular_profile(1000.0)
    assert f(1800.0) == 1000.0 and f(1399.0) == 0.0 and f(2201.0) == 0.0
    assert f(1600.0) == pytest.approx(500.0)
