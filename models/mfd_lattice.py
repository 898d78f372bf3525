"""The lattice preset of :class:`models.mfd.MFDRegionPlant` and its demand helpers.

:func:`lattice_preset` builds the regions, lights, demand and settings that
:meth:`models.mfd.MFDRegionPlant.lattice` passes to the plant (the preset's
figures are documented there). :func:`triangular_profile` is re-exported by
:mod:`models.mfd`.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from .demand import triangle
from .mfd_config import Light, MFDSettings, Region
from .mfd_functions import CubicMFD

__all__ = ["triangular_profile", "lattice_preset"]

def triangular_profile(peak: float, peak_time: float = 1800.0, base: float = 800.0):
    """Scalar triangular profile ``t -> rate`` (veh/h), zero outside the base.

    Parameters
    ----------
    peak : float
        Rate at ``peak_time`` (veh/h).
    peak_time : float
        Time of the peak (s).
    base : float
        Width of the base (s).

    Returns
    -------
    callable
        ``f(t) -> float``.
    """
    def f(t):
        return float(peak) * float(triangle(t, peak_time, base))

    return f


class _ODProfile:
    """``rate(t)`` of a single origin-destination pair with a scalar profile."""

    def __init__(self, p: int, origin: int, destination: int, profile: Callable):
        self.p, self.o, self.d, self.profile = p, origin, destination, profile

    def rate(self, t: float) -> np.ndarray:
        r = np.zeros((self.p, self.p))
        r[self.o, self.d] = self.profile(t)
        return r


def lattice_preset(scenario: str = "uncongested", **overrides) -> dict:
    """Constructor arguments of the two-region lattice plant.

    The regions, lights, demand and settings described in
    :meth:`models.mfd.MFDRegionPlant.lattice`, which calls this function.

    Parameters
    ----------
    scenario : {"uncongested", "congested"}
        Sets the default peak demand (network-wide, veh/h): 6000 and 22000.
    **overrides
        Any :class:`~models.mfd_config.MFDSettings` field, or a preset
        parameter (listed in :meth:`models.mfd.MFDRegionPlant.lattice`).

    Returns
    -------
    dict
        Keyword arguments ``regions``, ``lights``, ``demand``, ``settings``
        and ``name`` of :class:`models.mfd.MFDRegionPlant`.

    Raises
    ------
    ValueError
        On an unknown scenario.
    TypeError
        On an unknown override.
    """
    peaks = {"uncongested": 6000.0, "congested": 22000.0}
    if scenario not in peaks:
        raise ValueError(f"scenario must be one of {sorted(peaks)}, got {scenario!r}")
    preset = dict(peak=peaks[scenario], peak_time=1800.0, base=800.0, demand=None,
                  v_free=18.0, rho_jam=1000.0 / 7.5, rho_critical=0.4 * 1000.0 / 7.5,
                  trip_length_inner=0.3, trip_length_outer=0.6,
                  receiving_inner=None, receiving_outer=None)
    fields = {f.name for f in dataclasses.fields(MFDSettings)}
    settings_kw = {}
    for k, v in overrides.items():
        if k in preset:
            preset[k] = v
        elif k in fields:
            settings_kw[k] = v
        else:
            raise TypeError(f"unknown override {k!r}")
    lane_in, lane_out = 4.8, 16.0

    def mfd(lane_km):
        return CubicMFD.from_shape(preset["v_free"], preset["rho_critical"] * lane_km,
                                   preset["rho_jam"] * lane_km)

    regions = [
        Region("inner", lane_in, mfd(lane_in), preset["trip_length_inner"],
               preset["receiving_inner"]),
        Region("outer", lane_out, mfd(lane_out), preset["trip_length_outer"],
               preset["receiving_outer"]),
    ]
    internal = ("n3_3", "n4_3", "n3_4", "n4_4")
    boundary = ("n2_3", "n2_4", "n5_3", "n5_4", "n3_2", "n4_2", "n3_5", "n4_5")
    lights = [Light(nm, "inner") for nm in internal] + \
             [Light(nm, "outer", "inner") for nm in boundary]
    demand = preset["demand"]
    if demand is None:
        demand = _ODProfile(2, 1, 0, triangular_profile(preset["peak"], preset["peak_time"],
                                                        preset["base"]))
    return dict(regions=regions, lights=lights, demand=demand,
                settings=MFDSettings(**settings_kw), name=f"mfd-lattice-{scenario}")
