"""What an MFD plant's run gives out: the run-out, its metrics, road data and history.

:class:`MFDOutputs` is the part of :class:`models.mfd.MFDRegionPlant` that ends a run and reads it
(a mixin: the plant holds the state ``n``, ``w``, the time ``t``, the cap, the recorded samples
``_hist_u``, ``_hist_d``, ``_hist_dm``, ``_hist_y``, ``_hist_rho``, ``_hist_phi``, the cumulative
curves and accumulators :func:`models.mfd_metrics.run_metrics` reads, and ``step``). Its
:meth:`MFDOutputs.finish` has the signature every plant shares
(:meth:`models.sumo_outputs.RunOutputs.finish`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .mfd_metrics import run_metrics

__all__ = ["MFDOutputs"]


class MFDOutputs:
    """Run-out, metrics, road data and history of :class:`models.mfd.MFDRegionPlant` (a mixin)."""

    def finish(self, cap: float | None = None, u: Sequence[float] | None = None) -> dict:
        """Simulate on (with the last inputs) until the network is empty or ``t >= cap``.

        The demand keeps being evaluated (it is normally zero by then), so
        every controller is judged on the same vehicles. The signature every
        plant shares (:class:`models.sumo.SumoPlant`, :class:`models.wrappers.GroupedPlant`):
        a ``cap`` at or before the present time ends the run where it is.

        Parameters
        ----------
        cap : float, optional
            Simulation time (s) at which to stop at the latest; default :attr:`cap`.
        u : array_like, optional
            Inputs to hold; default the last applied inputs (the nominal plan
            if none were applied).

        Returns
        -------
        dict
            :meth:`metrics` at the end.
        """
        u = self._u_last if u is None else self.check_input(u)
        cap = self.cap if cap is None else float(cap)
        while self.t < cap - 1e-9:
            if self.t >= 0 and self._empty() and float(np.sum(self._rate(self.t))) == 0.0:
                break
            self.step(u)
        return self.metrics()

    def road_data(self) -> dict:
        """Per-sample region density and flow for MFD fitting (time-major).

        Returns
        -------
        dict
            ``"time"`` (T,) end time of each sample (s); ``"density"`` (T, p)
            mean density over the sample (veh/km per lane, noise-free);
            ``"flow"`` (T, p) mean flow over the sample (production / lane-km,
            veh/h per lane); ``"region"`` the region of each column (one column
            per region; ``"regions"`` the same list, the earlier name); ``"lane_km"``
            (p,) lane-kilometres of each column. The keys every plant's road
            data share (:meth:`models.sumo.SumoPlant.road_data` has a column per road).
        """
        T = len(self._hist_rho)
        return {
            "time": self.dt * np.arange(1, T + 1),
            "density": np.array(self._hist_rho).reshape(T, self.p),
            "flow": np.array(self._hist_phi).reshape(T, self.p),
            "region": list(self.region_names),
            "regions": self.region_names,
            "lane_km": self.lane_km.copy(),
        }

    def history(self) -> dict:
        """Applied inputs, demand and outputs of the run, time-major.

        Returns
        -------
        dict
            ``"u"`` (T, n_inputs), ``"d"`` (T, n_exogenous) demand,
            ``"d_measured"`` (T, n_exogenous) :meth:`measured_exogenous` after
            each sample, ``"y"`` (T, p).
        """
        T = len(self._hist_y)
        return {"u": np.array(self._hist_u).reshape(T, self.n_inputs),
                "d": np.array(self._hist_d).reshape(T, self.n_exogenous),
                "d_measured": np.array(self._hist_dm).reshape(T, self.n_exogenous),
                "y": np.array(self._hist_y).reshape(T, self.p)}

    def conservation_error(self) -> float:
        """``generated - completed - in network - in queues`` (vehicles)."""
        return float(self.generated.sum() - self.completed.sum() - self.n.sum() - self.w.sum())

    def metrics(self) -> dict:
        """Run metrics (see :mod:`models.mfd_metrics` for the definitions).

        Returns
        -------
        dict
            ``travel_time_min``, ``depart_delay_min``, ``waiting_time_min``,
            ``time_loss_min`` (per completed vehicle); ``co_kg``, ``co2_kg``,
            ``hc_kg``, ``pmx_kg``, ``nox_kg`` (per completed vehicle) and
            ``*_total_kg`` (whole run); ``vehicles`` (completed), ``running``
            (in the network), ``never_inserted`` (in origin queues),
            ``unfinished`` (= running + never_inserted), ``teleports`` (0),
            ``generated``, ``vehicle_hours``, ``vehicle_km``,
            ``queue_vehicle_hours``, ``mean_speed_kmh``, ``free_flow_time_min``,
            ``time_s``, ``conservation_error``, ``failed_sensors`` (count of
            failed virtual sensors), ``regions_without_sensors`` (region names
            that had no working sensor). Vehicle counts are fluid (fractional).
        """
        out = run_metrics(
            cum_generated=np.concatenate(self._cG + [[self._G_run]]),
            cum_entered=np.concatenate(self._cA + [[self._A_run]]),
            cum_completed=np.concatenate(self._cD + [[self._D_run]]),
            substep=self._h, vehicle_hours=float(self._vht.sum()),
            vehicle_km=float(self._vkt.sum()), stopped_hours=self._stop, loss_hours=self._loss,
            running=float(self.n.sum()), queued=float(self.w.sum()), emission_factors=self._ef,
            generated=self.generated, free_flow_time=self._tff, v_free=self.v_free,
            time_s=self.t, conservation_error=self.conservation_error())
        out.update(failed_sensors=len(self.failed_sensors),
                   regions_without_sensors=self.regions_without_sensors)
        return out
