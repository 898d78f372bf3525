"""Run metrics of :class:`models.mfd.MFDRegionPlant`, from its cumulative curves and accumulators.

Trip times are obtained from cumulative curves under a first-in-first-out
assumption (network-wide): with ``G(t)`` the vehicles generated, ``A(t)`` the
vehicles that entered the network and ``D(t)`` those that completed their
trip, and ``D_f = D(end)``, the ``D_f`` completed vehicles spent
``int (min(A, D_f) - D) dt`` in the network and
``int (min(G, D_f) - min(A, D_f)) dt`` in origin queues. ``travel_time_min``
and ``depart_delay_min`` are these totals divided by ``D_f`` (SUMO's tripinfo
``duration`` and ``departDelay``); ``time_in_system_min`` is ``int (G - D) dt``, the time
every generated vehicle spent in the network or its origin queue up to the end, divided by
``G(end)``. Time loss is SUMO's definition in aggregate
form, ``int (n_i - P_i / v_free,i) dt`` (time spent below the free-flow
speed); waiting time is the stopped part of it after the two-fluid model of
Herman & Prigogine (1979): the stopped fraction of the vehicles in a region is
``1 - (v / v_free) ** (1 / (1 + two_fluid_n))``. Both are network totals that
are attributed to completed vehicles in proportion to their share of the
vehicle-hours (exact once the network has emptied, e.g. after
:meth:`models.mfd.MFDRegionPlant.finish`). Emissions are a crude average-speed
proxy in the COPERT form ``e(v) = e_km + e_h / v`` (g/km), i.e.
``E = e_km * vehicle-km + e_h * vehicle-hours`` in the network; the default
factors are a petrol-car guess tuned so that the pollutant ratios match the
paper's tables (CO2 about 0.11 kg/km at speed plus 1.9 kg per hour).
Compare gains between controllers, not absolute values.
"""
from __future__ import annotations

import numpy as np

from .mfd_config import POLLUTANTS

__all__ = ["run_metrics"]


def run_metrics(*, cum_generated: np.ndarray, cum_entered: np.ndarray,
                cum_completed: np.ndarray, substep: float, vehicle_hours: float,
                vehicle_km: float, stopped_hours: float, loss_hours: float, running: float,
                queued: float, emission_factors: np.ndarray, generated: np.ndarray,
                free_flow_time: np.ndarray, v_free: np.ndarray, time_s: float,
                conservation_error: float) -> dict:
    """Metrics of a run (see the module docstring for the definitions).

    Parameters
    ----------
    cum_generated, cum_entered, cum_completed : numpy.ndarray
        Cumulative curves ``G``, ``A``, ``D`` (vehicles) at the start of
        every sub-step and at the end of the run, ``(n_substeps + 1,)``.
    substep : float
        Length of a sub-step (s).
    vehicle_hours, vehicle_km : float
        Vehicle-hours and vehicle-km travelled in the network.
    stopped_hours, loss_hours : float
        Network totals of the stopped time and of the time loss (veh h).
    running, queued : float
        Vehicles in the network and in origin queues at the end.
    emission_factors : numpy.ndarray
        ``(len(POLLUTANTS), 2)`` factors ``(e_km, e_h)`` (g/km, g/h), as
        :meth:`models.mfd_config.EmissionFactors.matrix` gives them.
    generated : numpy.ndarray
        Vehicles generated per origin-destination pair, ``(p, p)``.
    free_flow_time : numpy.ndarray
        Free-flow trip time per origin-destination pair (h), ``(p, p)``.
    v_free : numpy.ndarray
        Free-flow speed of each region (km/h), ``(p,)``: the mean speed
        reported when nothing has travelled.
    time_s : float
        Simulation time at the end (s).
    conservation_error : float
        Reported as is (vehicles).

    Returns
    -------
    dict
        The keys listed in :meth:`models.mfd.MFDRegionPlant.metrics`.
    """
    G, A, D = cum_generated, cum_entered, cum_completed
    H = np.full(G.size - 1, substep)
    Df = float(D[-1])
    vht = vehicle_hours
    vkt = vehicle_km
    if H.size:
        tt_tot = float(np.sum((np.minimum(A[:-1], Df) - D[:-1]) * H)) / 3600.0  # veh h
        dd_tot = float(np.sum((np.minimum(G[:-1], Df) - np.minimum(A[:-1], Df)) * H)) / 3600.0
        q_tot = float(np.sum((G[:-1] - A[:-1]) * H)) / 3600.0
    else:
        tt_tot = dd_tot = q_tot = 0.0
    share = tt_tot / vht if vht > 0 else 0.0
    em = emission_factors[:, 0] * vkt + emission_factors[:, 1] * vht  # g
    out = {}
    per = (lambda x: x / Df) if Df > 1e-9 else (lambda x: float("nan"))
    out["travel_time_min"] = per(tt_tot * 60.0)
    out["depart_delay_min"] = per(dd_tot * 60.0)
    gen_tot = float(G[-1])
    out["time_in_system_min"] = (vht + q_tot) * 60.0 / gen_tot if gen_tot > 1e-9 else float("nan")
    out["waiting_time_min"] = per(stopped_hours * share * 60.0)
    out["time_loss_min"] = per(loss_hours * share * 60.0)
    for k, e in zip(POLLUTANTS, em):
        out[f"{k}_kg"] = per(e * share / 1000.0)
    for k, e in zip(POLLUTANTS, em):
        out[f"{k}_total_kg"] = float(e) / 1000.0
    gen_od = generated.reshape(-1)
    tff = float(np.sum(gen_od * free_flow_time.reshape(-1)) / gen_od.sum()) if gen_od.sum() > 0 else 0.0
    out.update(
        vehicles=Df, running=running, never_inserted=queued, unfinished=running + queued,
        teleports=0, generated=float(generated.sum()), vehicle_hours=vht,
        vehicle_km=vkt, queue_vehicle_hours=q_tot,
        mean_speed_kmh=vkt / vht if vht > 0 else float(np.mean(v_free)),
        free_flow_time_min=tff * 60.0, time_s=time_s,
        conservation_error=conservation_error,
    )
    return out
