"""Configuration objects of :class:`models.mfd.MFDRegionPlant`: regions, lights, settings, emissions.

They are re-exported by :mod:`models.mfd`.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .mfd_functions import MFD

__all__ = ["Region", "Light", "EmissionFactors", "MFDSettings", "POLLUTANTS"]

#: Pollutants reported by the metrics, in order (same names as SUMO's tripinfo).
POLLUTANTS = ("co", "co2", "hc", "pmx", "nox")


# ---------------------------------------------------------------------------
# Network description
# ---------------------------------------------------------------------------
@dataclasses.dataclass
class Region:
    """One MFD region.

    Attributes
    ----------
    name : str
        Region name (used in the signal names).
    lane_km : float
        Lane-kilometres; the output density is ``n_i / lane_km``.
    mfd : MFD
        Production function of the region under its fixed-time plan.
    trip_length_km : float
        Average distance (km) a vehicle drives in this region (``L_i``).
    receiving_capacity : float, optional
        Largest inflow (veh/h) the region accepts below its critical
        accumulation (transfers plus origin entries); falls linearly to 0 at
        ``n_jam``. Default: ``settings.receiving_factor * p_max / L_i``.
    """

    name: str
    lane_km: float
    mfd: MFD
    trip_length_km: float
    receiving_capacity: float | None = None


@dataclasses.dataclass
class Light:
    """A controlled traffic light.

    Attributes
    ----------
    name : str
        Light id (the input name).
    region : str
        Region the light belongs to; if ``to_region`` is None the light is
        internal and scales the region's production.
    to_region : str, optional
        If given, the light sits on the boundary ``region -> to_region`` and
        scales the transfer flow across it.
    """

    name: str
    region: str
    to_region: str | None = None


@dataclasses.dataclass
class EmissionFactors:
    """Average-speed emission factors ``e(v) = per_km + per_hour / v`` (g/km).

    Each field is ``(per_km, per_hour)`` in g/veh-km and g/veh-h. The defaults
    are a crude petrol-car proxy whose pollutant ratios follow the paper's
    Tables I-II; they are not COPERT/HBEFA values.

    Attributes
    ----------
    co, co2, hc, pmx, nox : tuple of float
        ``(g per vehicle-km, g per vehicle-hour)`` of each pollutant.
    """

    co: tuple = (4.0, 120.0)
    co2: tuple = (110.0, 1900.0)
    hc: tuple = (0.02, 0.65)
    pmx: tuple = (0.003, 0.05)
    nox: tuple = (0.05, 0.85)

    def matrix(self) -> np.ndarray:
        """Factors as a ``(5, 2)`` array in the order of ``POLLUTANTS``."""
        m = np.array([getattr(self, k) for k in POLLUTANTS], dtype=float)
        if m.shape != (len(POLLUTANTS), 2) or not np.all(np.isfinite(m)) or np.any(m < 0):
            raise ValueError("emission factors must be finite non-negative pairs")
        return m


@dataclasses.dataclass
class MFDSettings:
    """Settings of :class:`MFDRegionPlant`.

    Attributes
    ----------
    dt : float
        Sampling time (s).
    cycle : float
        Traffic-light cycle (s); ``hold = max(1, round(cycle / dt))``.
    max_substep : float
        Longest internal integration step (s); each sample is split into
        ``ceil(dt / max_substep)`` equal sub-steps.
    u_min, u_max, u_nominal : float or sequence of float
        Bounds and fixed-time value of the green ratios (scalar = all lights).
    internal_sensitivity : float
        Internal lights scale a region's production by
        ``max(0, 1 - internal_sensitivity * ((mean_lambda - mean_nominal) / 0.5)^2)``:
        1 at the fixed-time plan, lower when the plan is unbalanced.
    receiving_factor : float
        Default receiving capacity of a region as a multiple of its largest
        trip-exit flow ``p_max / L`` (must exceed 1 for the region to be able
        to congest).
    two_fluid_n : float
        Exponent of the two-fluid model used to split time loss into waiting
        (stopped) time.
    demand_noise : float
        Relative standard deviation of a per-sample multiplicative demand
        fluctuation (``rate * max(0, 1 + demand_noise * N(0, 1))``); 0 = none.
    measurement_noise : float
        Relative standard deviation of multiplicative output noise; 0 = none.
    measurement_noise_abs : float
        Standard deviation (veh/km) of additive output noise; 0 = none.
        Noisy outputs are clipped at 0.
    forecast_bias : float or array_like
        Multiplicative bias of :meth:`MFDRegionPlant.forecast` (scalar or
        ``(p, p)``); 1 = the nominal demand exactly.
    empty_tol : float
        The network counts as empty (for :meth:`MFDRegionPlant.finish`) when
        fewer than this many vehicles remain in it and in the origin queues.
    emissions : EmissionFactors
        Emission factors.
    """

    dt: float = 30.0
    cycle: float = 90.0
    max_substep: float = 6.0
    u_min: float | Sequence[float] = 0.1
    u_max: float | Sequence[float] = 0.9
    u_nominal: float | Sequence[float] = 0.5
    internal_sensitivity: float = 0.3
    receiving_factor: float = 1.6
    two_fluid_n: float = 1.0
    demand_noise: float = 0.0
    measurement_noise: float = 0.0
    measurement_noise_abs: float = 0.0
    forecast_bias: float | np.ndarray = 1.0
    empty_tol: float = 0.5
    emissions: EmissionFactors = dataclasses.field(default_factory=EmissionFactors)
