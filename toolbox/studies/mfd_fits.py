"""Step 2 of the pipeline: each region's MFD fitted to the data runs' road sensors.

The regions are the plant's outputs (:func:`region_names`); the fit is
:func:`identification.mfd_fit.fit_regions` per region, binned or polynomial
(:func:`fit_lattice_mfd`).
"""
from __future__ import annotations

import functools
import logging
import warnings

import numpy as np

from identification.mfd_fit import fit_regions
from models.aggregates import AGGREGATES

from .report import region_columns

__all__ = ["region_names", "fit_lattice_mfd"]

log = logging.getLogger(__name__)


def region_names(plant):
    """Region names of a plant, in the order of its outputs (``density_inner`` -> ``inner``)."""
    return [n.replace("density_", "").replace("rho_", "") for n in plant.output_names]


def fit_lattice_mfd(road, region_names, degree: int = 2, method: str = "polynomial", plateau_share: float = 0.95,
                    plateau: str = "adjacent", aggregate: str = "mean", quiet=()):
    """Fit the MFD of each region from the data runs' road data; returns ``{region: MFDFit}``.

    ``method`` ``"polynomial"`` (of degree ``degree`` through the origin) or ``"binned"``
    (plateau of the binned MFD, ``plateau_share`` and ``plateau`` as in
    :func:`identification.mfd_fit.fit_mfd`), fitted to the region means of the columns
    of each region (:func:`identification.mfd_fit.fit_mfd`). A region whose data fill too few
    density bins (short data runs) gets the polynomial fit, with a warning (its ``method``
    says which: ``results.json`` ``info.mfd_methods``). ``aggregate`` is how the region means are
    made, as the plant makes its outputs (:attr:`~toolbox.studies.settings.LatticeSettings.density_aggregate`):
    ``"mean"`` or ``"length_weighted"`` (by ``road["lane_km"]``, each column's lane-km).
    ``quiet`` names regions whose critical density nothing uses (:func:`~toolbox.studies.controllers.unused_references`):
    that it is not measured, or comes from the polynomial fit, is logged at INFO level for them.
    """
    if aggregate not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {sorted(AGGREGATES)}, got {aggregate!r}")
    weights = None
    if aggregate == "length_weighted":
        if road.get("lane_km") is None:
            raise ValueError("a length-weighted MFD needs each road's lane-km (road['lane_km']): data from a "
                             "cache made before they were kept; run the data again")
        weights = np.asarray(road["lane_km"], float)
    cols = region_columns(road["regions"], region_names)
    for region, c in cols.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
            if not np.nanmax(np.asarray(road["density"], float)[:, c], initial=0.0) > 0:
                raise ValueError(f"the data runs carry no traffic in region {region}: nothing to fit its MFD to "
                                 "(lengthen data_duration to cover the demand, or raise it)")
    fits = {}
    for region, c in cols.items():
        one = functools.partial(fit_regions, road["density"], road["flow"], {region: c}, weights,
                                warn_unmeasured=region not in quiet)
        if method != "binned":
            fits.update(one(degree=degree))
            continue
        try:
            fits.update(one(method="binned", plateau_share=plateau_share, plateau=plateau))
        except ValueError as exc:  # short data of a network never seen: too few filled density bins
            log.log(logging.INFO if region in quiet else logging.WARNING,
                    "MFD of region %s: %s; the polynomial fit (degree %d) gives its critical density instead",
                    region, exc, degree)
            fits.update(one(degree=degree))
    return fits
