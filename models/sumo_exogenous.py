"""The exogenous input of a SUMO plant: the schedule, the backlog, what entered, the forecast.

:class:`ExogenousSignals` is the part of :class:`models.sumo.SumoPlant` that answers for the
demand (a mixin: the plant holds ``demand``, ``scenario``, ``dt``, ``exogenous_mode``,
``forecast_bias``, the time ``_t`` and the counts it keeps while it runs: ``_inserted``,
``_inflow``, ``_trip_pair``, ``_due_departs``). The schedule comes from the demand profile (the
lattice's OD pairs) or from the route files at free-flow travel times
(:class:`models.demand.RouteDemand`, a scenario's regions); the backlog is the scheduled entries
so far minus the measured ones; the forecast the schedule, raised to the last measured inflow
where vehicles wait (:func:`models.base.inflow_forecast`).
"""
from __future__ import annotations

import numpy as np

from models.base import inflow_forecast

__all__ = ["ExogenousSignals"]


class ExogenousSignals:
    """Schedule, backlog, measured inflow and forecast of a :class:`models.sumo.SumoPlant` (a mixin).

    It stands before :class:`models.base.Plant` in the plant's bases: :meth:`measured_exogenous`
    is the plant interface's own, documented for SUMO.
    """

    def exogenous(self) -> np.ndarray:
        """Scheduled demand (veh/h) over the coming sample, flattened row-major ``(p*p,)``.

        What is known in advance, in either ``exogenous_mode``; what entered is
        :meth:`measured_exogenous` after the step.

        Returns
        -------
        numpy.ndarray
            Mean of the demand profile over ``[t, t + dt]``; for a scenario the
            scheduled inflow into each region, ``(p,)`` (:class:`models.demand.RouteDemand`).
        """
        t = getattr(self, "_t", 0.0)
        return self.demand.mean_rate(t, t + self.dt).reshape(-1)

    def backlog(self) -> np.ndarray:
        """Vehicles due by the schedule but not yet inserted, per OD pair.

        Returns
        -------
        numpy.ndarray
            ``(p*p,)`` vehicles, row-major ``d_ij``: trips whose departure time
            is at most the current time minus those SUMO has inserted (0 before
            a run). For a scenario ``(p,)``: the entries into each region scheduled
            so far (free flow, times the scale) minus those measured.
        """
        if self.scenario is not None:  # scheduled entries into each region so far minus the measured ones
            return np.maximum(self.demand.entries_until(self._t + 1e-9) - self._inserted, 0.0)
        due = np.bincount(self._trip_pair[self._due_departs <= self._t + 1e-9],
                          minlength=self.n_exogenous).astype(float)
        return np.maximum(due - self._inserted, 0.0)

    def measured_exogenous(self) -> np.ndarray:
        """Exogenous input that acted over the last completed sample, ``(p*p,)`` veh/h.

        ``exogenous_mode="inflow"``: the vehicles SUMO inserted during the
        sample per OD pair, divided by ``dt`` in hours; ``"schedule"``: the
        scheduled demand of the sample (:meth:`exogenous` before it). Zeros
        before any step.

        Returns
        -------
        numpy.ndarray
        """
        return super().measured_exogenous()

    def forecast(self, horizon: int, bias: float | None = None) -> np.ndarray:
        """Forecast of the demand over the next ``horizon`` samples.

        The scheduled demand of each sample; with ``exogenous_mode="inflow"``,
        an OD pair with a :meth:`backlog` gets ``max(schedule, last measured
        inflow)`` in every sample instead (:func:`models.base.inflow_forecast`).
        Either way times ``bias``.

        Parameters
        ----------
        horizon : int
            Number of samples.
        bias : float, optional
            Multiplicative forecast error (1.1 = 10 % too high); default
            ``forecast_bias``.

        Returns
        -------
        numpy.ndarray
            Shape ``(horizon, p*p)``, veh/h, row-major ``d_ij`` per sample.
        """
        bias = self.forecast_bias if bias is None else float(bias)
        t = getattr(self, "_t", 0.0)
        rows = [self.demand.mean_rate(t + k * self.dt, t + (k + 1) * self.dt).reshape(-1)
                for k in range(int(horizon))]
        rows = np.array(rows).reshape(int(horizon), self.n_exogenous)
        if self.exogenous_mode == "inflow":
            return inflow_forecast(rows, self.backlog(), self._inflow, bias)
        return bias * rows
