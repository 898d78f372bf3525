"""Tests for identification.mfd_fit."""
import os

import numpy as np
import pytest

from identification.mfd_fit import MFDFit, aggregate_region, fit_mfd, fit_regions, save_mfd_plot

# Synthetic cubic MFD through the origin with known critical and jam densities.
RHO_J = 120.0


def _cubic(rho):
    # f = 0.002 * rho * (RHO_J - rho) * (rho + 60): zero at 0 and RHO_J
    return 0.002 * rho * (RHO_J - rho) * (rho + 60.0)


def _cubic_critical():
    # f' = 0 -> -3 rho^2 + 2 (RHO_J - 60) rho + 60 RHO_J = 0
    a, b, c = -3.0, 2 * (RHO_J - 60.0), 60.0 * RHO_J
    return (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)


def _triangle(rho, v=40.0, rc=30.0, rj=150.0):
    q = v * rc
    return np.maximum(np.minimum(v * rho, q * (rj - rho) / (rj - rc)), 0.0)


def _sensor_data(fun, T=400, s=12, rmax=115.0, noise=0.05, seed=0):
    """Per-sensor data around a region trajectory that sweeps the whole range."""
    rng = np.random.default_rng(seed)
    region = np.linspace(2.0, rmax, T)
    dens = np.clip(region[:, None] * (1 + 0.15 * rng.standard_normal((T, s))), 0, None)
    # sensors scatter; the region aggregate follows the MFD plus small noise
    flow = fun(region)[:, None] * (1 + noise * rng.standard_normal((T, s)))
    dens = dens - dens.mean(axis=1, keepdims=True) + region[:, None]
    return dens, flow


def test_cubic_critical_density_recovered():
    dens, flow = _sensor_data(_cubic)
    fit = fit_mfd(dens, flow)
    rc = _cubic_critical()
    assert abs(fit.critical_density - rc) / rc < 0.03
    assert abs(fit.capacity - _cubic(rc)) / _cubic(rc) < 0.03
    assert abs(fit.jam_density - RHO_J) / RHO_J < 0.03
    assert fit.extrapolated  # data stop at 115 < 120
    assert fit(0.0) == 0.0
    assert np.all(fit(np.array([200.0, -5.0])) == 0.0)
    assert fit.rmse < 0.1 * fit.capacity
    assert len(fit.params["coefficients"]) == 4 and fit.params["coefficients"][0] == 0.0


def test_triangular_and_trapezoidal():
    dens, flow = _sensor_data(_triangle, rmax=140.0, seed=1)
    tri = fit_mfd(dens, flow, method="triangular")
    assert abs(tri.critical_density - 30.0) / 30.0 < 0.03
    assert abs(tri.capacity - 1200.0) / 1200.0 < 0.03
    assert abs(tri.jam_density - 150.0) / 150.0 < 0.03 and tri.extrapolated
    trap = fit_mfd(dens, flow, method="piecewise")
    assert trap.method == "trapezoidal"
    assert abs(trap.critical_density - 30.0) / 30.0 < 0.06
    assert abs(trap.params["free_flow_speed"] - 40.0) / 40.0 < 0.05
    # jam density inside the data -> not extrapolated
    d2, f2 = _sensor_data(_triangle, rmax=160.0, seed=2)
    assert not fit_mfd(d2, f2, method="triangular").extrapolated


def test_aggregated_pairs_and_pooled_fit():
    rng = np.random.default_rng(4)
    rho = rng.uniform(0, 110, 300)
    phi = _cubic(rho) + rng.normal(0, 20, rho.size)
    fit = fit_mfd(rho, phi, degree=3)
    assert abs(fit.critical_density - _cubic_critical()) / _cubic_critical() < 0.03
    dens, flow = _sensor_data(_cubic, seed=5)
    pooled = fit_mfd(dens, flow, aggregate=False)
    assert pooled.density.size == dens.size
    free = fit_mfd(rho, phi, through_origin=False, degree=4)
    assert abs(free.critical_density - _cubic_critical()) / _cubic_critical() < 0.05


def test_nan_sensors_ignored():
    dens, flow = _sensor_data(_cubic, seed=3)
    ref = fit_mfd(dens, flow)
    d2 = np.hstack([dens, np.full((len(dens), 2), np.nan)])
    f2 = np.hstack([flow, np.full((len(flow), 2), np.nan)])
    d2[::7, 0] = np.nan  # sporadic gaps: the sensor's flow is also ignored at those steps
    f2[::5, 1] = np.nan
    fit = fit_mfd(d2, f2)
    assert np.isfinite(fit.critical_density)
    assert abs(fit.critical_density - ref.critical_density) / ref.critical_density < 0.01
    assert fit.scatter_density.size == np.sum(np.isfinite(d2) & np.isfinite(f2))
    rho, phi = aggregate_region(d2, f2)
    assert np.all(np.isfinite(rho)) and np.all(np.isfinite(phi))
    # a time step with no valid sensor is dropped
    d2[10] = np.nan
    assert aggregate_region(d2, f2)[0].size == len(d2) - 1
    # weights
    r_w, _ = aggregate_region(np.array([[10.0, 20.0]]), np.array([[1.0, 1.0]]), weights=[3, 1])
    assert r_w[0] == pytest.approx(12.5)


def test_too_few_points_and_bad_input():
    with pytest.raises(ValueError, match="too few"):
        fit_mfd(np.array([1.0, 2.0, 3.0, np.nan]), np.array([1.0, 2.0, 1.0, 5.0]))
    with pytest.raises(ValueError, match="too few"):
        fit_mfd(np.arange(5.0), np.arange(5.0), method="triangular")
    with pytest.raises(ValueError, match="same shape"):
        fit_mfd(np.ones((5, 2)), np.ones((5, 3)))
    with pytest.raises(ValueError, match="unknown method"):
        fit_mfd(np.arange(10.0), np.arange(10.0), method="spline")
    with pytest.raises(ValueError, match="degree"):
        fit_mfd(np.arange(10.0), np.arange(10.0), degree=1)
    with pytest.raises(ValueError, match="weights"):
        aggregate_region(np.ones((3, 2)), np.ones((3, 2)), weights=[1.0])


def test_fit_regions_and_plot(tmp_path):
    d1, f1 = _sensor_data(_cubic, s=5, seed=6)
    d2, f2 = _sensor_data(_triangle, s=4, rmax=140.0, seed=7)
    fits = fit_regions(np.hstack([d1, d2]), np.hstack([f1, f2]),
                       {"centre": range(5), "north": [5, 6, 7, 8]}, method="polynomial")
    assert set(fits) == {"centre", "north"} and all(isinstance(f, MFDFit) for f in fits.values())
    assert fits["north"].name == "north"
    out = save_mfd_plot(fits, tmp_path / "mfd.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(tmp_path) == ["mfd.png"]
    ax = fits["centre"].plot()
    assert "density" in ax.get_xlabel() and "veh/km" in ax.get_xlabel()
    assert "veh/h" in ax.get_ylabel()
    assert len(ax.lines) == 3  # curve + rho_cr + rho_max
    save_mfd_plot(fits["centre"], tmp_path / "one.png")
    assert (tmp_path / "one.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="out of range"):
        fit_regions(d1, f1, {"bad": [0, 99]})


def test_fit_regions_weighs_each_region_by_its_own_sensors():
    """A 1 m connector with one queued car reads 1,000 veh/km: lane-km weights keep it from the region's density."""
    rng = np.random.default_rng(3)
    T = 80
    long_d = rng.uniform(5.0, 60.0, (T, 2))
    short_d = np.where(rng.random((T, 1)) < 0.3, 1000.0, 0.0)
    dens = np.hstack([long_d, short_d, rng.uniform(5.0, 60.0, (T, 1))])
    flow = 20.0 * dens * (1.0 - dens / 2000.0)
    km = np.array([0.4, 0.3, 0.001, 0.5])
    regions = {"centre": [0, 1, 2], "ring": [3]}
    weighted = fit_regions(dens, flow, regions, km, method="polynomial")
    plain = fit_regions(dens, flow, regions, method="polynomial")
    w = km[:3]
    np.testing.assert_allclose(weighted["centre"].density, dens[:, :3] @ w / w.sum(), rtol=1e-12)
    np.testing.assert_allclose(plain["centre"].density, dens[:, :3].mean(axis=1), rtol=1e-12)
    np.testing.assert_allclose(weighted["ring"].density, plain["ring"].density)  # one sensor: no weighing
    with pytest.raises(ValueError, match="one value per sensor"):
        fit_regions(dens, flow, regions, km[:3])


@pytest.mark.parametrize("method", ["binned", "polynomial"])
def test_data_that_end_before_the_capacity_are_flagged(method, caplog):
    # the whole MFD: its maximum is measured
    dens, flow = _sensor_data(_cubic)
    assert fit_mfd(dens, flow, method=method).capacity_observed
    # the data stop at 40 veh/km, on the rising branch (critical density about 58)
    dens, flow = _sensor_data(_cubic, rmax=40.0)
    with caplog.at_level("WARNING", logger="identification.mfd_fit"):
        fit = fit_mfd(dens, flow, method=method, name="rising")
    assert not fit.capacity_observed
    if method == "binned":  # where the data stop: below the real critical density
        assert fit.critical_density <= 40.0 * 1.05 < _cubic_critical()
    else:  # the curve's extrapolation, past the data
        assert fit.critical_density > 40.0
    assert "not measured" in caplog.text and "rising" in caplog.text
    if method == "binned":  # the message names where the bins end, which is where the plateau ends
        assert f"ends at {fit.params['critical_density_high']:.3g} veh/km" in caplog.text
    caplog.clear()  # a region whose critical density nothing uses: said at INFO level only
    with caplog.at_level("INFO", logger="identification.mfd_fit"):
        quiet = fit_mfd(dens, flow, method=method, name="unused", warn_unmeasured=False)
    assert not quiet.capacity_observed and quiet.critical_density == fit.critical_density
    said = [r for r in caplog.records if "not measured" in r.getMessage()]
    assert said and all(r.levelname == "INFO" for r in said)
