"""How a region's density (or flow) is made from its roads' readings: the built-in aggregates.

Each aggregate is ``f(values, lane_km) -> aggregate`` over the last axis of ``values``: one
road reading per column, NaN where a road has none, ``lane_km`` the roads' lane-km (length
times lanes). A row with no valid reading gives NaN. :class:`models.sumo.SumoPlant` calls one
per region and sample (``aggregate=``); :func:`aggregate_rows` applies one to every sample of
a run's road data, as the pipeline's MFD fit and metrics do, so the plant's outputs and what
is measured from its roads are made alike. Both are
:func:`identification.mfd_fit.weighted_mean`, the MFD fit's region mean too.
"""
from __future__ import annotations

import numpy as np

from identification.mfd_fit import weighted_mean

__all__ = ["AGGREGATES", "aggregate_rows"]


def _mean(values, lane_km) -> np.ndarray:
    """The plain mean of the roads' readings (the paper's average of loop detectors)."""
    return weighted_mean(values)


def _length_weighted(values, lane_km) -> np.ndarray:
    """The mean weighted by each road's lane-km: for densities, the region's vehicles per lane-km."""
    return weighted_mean(values, lane_km)


AGGREGATES = {"mean": _mean, "length_weighted": _length_weighted}
"""Built-in aggregates by name (``LatticeSettings.density_aggregate``, ``SumoPlant(aggregate=)``)."""


def aggregate_rows(values, lane_km, aggregate: str = "mean") -> np.ndarray:
    """Aggregate every sample (row) of a set of road readings.

    Parameters
    ----------
    values : array_like, shape (T, n)
        Readings of ``n`` roads over ``T`` samples (NaN: no reading).
    lane_km : array_like, shape (n,) or None
        The roads' lane-km; needed by ``"length_weighted"`` only.
    aggregate : {"mean", "length_weighted"}
        A name of :data:`AGGREGATES`.

    Returns
    -------
    numpy.ndarray, shape (T,)
        The aggregate per sample, NaN where a sample has no valid reading.

    Raises
    ------
    ValueError
        For an unknown aggregate, ``values`` not 2-D, or ``"length_weighted"`` without
        ``lane_km`` of ``n`` entries.
    """
    if aggregate not in AGGREGATES:
        raise ValueError(f"unknown aggregate {aggregate!r}; use one of {sorted(AGGREGATES)}")
    values = np.asarray(values, float)
    if values.ndim != 2:
        raise ValueError(f"values must be (T, n) road readings, got shape {values.shape}")
    if aggregate == "length_weighted":
        if lane_km is None:
            raise ValueError("a length-weighted aggregate needs each road's lane-km")
        lane_km = np.asarray(lane_km, float)
        if lane_km.shape != (values.shape[1],):
            raise ValueError(f"lane_km must have one entry per road ({values.shape[1]}), got shape {lane_km.shape}")
    return AGGREGATES[aggregate](values, lane_km)
