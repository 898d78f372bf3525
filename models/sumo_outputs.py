"""What a SUMO plant's run gives out: the run-out, its metrics, road data and history.

:class:`RunOutputs` is the part of :class:`models.sumo.SumoPlant` that ends a run and reads it
(a mixin: the plant holds the simulation and its run folder, the recorded samples ``_times``,
``_u``, ``_u_run``, ``_d``, ``_dm``, ``_y``, ``_dens``, the roads ``edges``, ``_lane_km``,
``_region_idx``, ``_ok``, and the counts it keeps while it runs). :meth:`RunOutputs.finish` is the
signature every plant shares: on with the last inputs until the network is empty or the cap,
then SUMO's tripinfo and statistics are parsed (:mod:`models.sumo_metrics`) and its edgeData
read (:func:`models.sumo_run.read_edgedata`).
"""
from __future__ import annotations

import time

import numpy as np

from models.base import PlantError
from models.sumo_metrics import parse_statistics, parse_tripinfo
from models.sumo_run import read_edgedata

__all__ = ["RunOutputs"]


class RunOutputs:
    """Run-out, metrics, road data and history of a :class:`models.sumo.SumoPlant` (a mixin)."""

    def finish(self, cap: float | None = None, *, until_empty: bool = True) -> dict:
        """End the run: simulate on with the last inputs, close SUMO, parse metrics.

        The signature every plant shares (:meth:`models.mfd.MFDRegionPlant.finish`,
        :class:`models.wrappers.GroupedPlant`): on until empty or the cap; a ``cap`` at
        or before the present time ends the run where it is.

        Parameters
        ----------
        cap : float, optional
            Simulation time (s) at which to stop at the latest; default the
            plant's :attr:`cap`.
        until_empty : bool
            If True, keep stepping (holding the last inputs) until every
            vehicle of the demand has arrived or the cap is reached; if False,
            stop now (the same as a ``cap`` already passed).

        Returns
        -------
        dict
            :meth:`metrics`.

        Raises
        ------
        PlantError
            If the run was closed by something else, SUMO fails or its output
            cannot be parsed.
        """
        self._check_alive()
        if not self._running:
            return dict(self._metrics)
        u = np.clip(self._last_u, self.u_min, self.u_max)
        limit = self.cap if cap is None else float(cap)
        if until_empty:
            while self._t + self.dt <= limit + 1e-9:
                if self.done():
                    break
                self.step(u)
        end = self._t
        sim = self._detach()
        self._finished = True
        try:
            sim.close()
        except Exception as exc:  # noqa: BLE001
            raise PlantError(f"SUMO failed while closing at t={end:g} s: {exc}") from exc
        wall = time.perf_counter() - self._wall
        try:
            m = parse_tripinfo(self._run_dir / "tripinfo.xml")
        except (OSError, ValueError) as exc:
            raise PlantError(f"cannot read SUMO's trip output: {exc}") from exc
        stats = parse_statistics(self._run_dir / "statistics.xml")
        m["teleports"] = int(stats.get("teleports", 0))
        if self.scenario is None:
            due = int(np.sum(self._departs <= end))
            m.update(demand=len(self._trips), demand_due=due, inserted=int(self._inserted.sum()))
        else:  # SUMO's --scale draws the vehicles: count what its tripinfo lists
            m.update(demand=int(round(self.demand.total())), demand_due=m["vehicles"] + m["unfinished"],
                     inserted=int(self._n_departed), entered=self._inserted.tolist())
        m.update(end_time_s=end, wall_s=wall, seed=self._seed, failed_sensors=len(self.failed_sensors),
                 regions_without_sensors=self.regions_without_sensors,
                 uncontrolled_lights=sorted(self._uncontrolled), program_switches=len(self._switches))
        self._metrics = m
        self._edge_flow = self._read_edgedata()
        return dict(m)

    def metrics(self) -> dict:
        """Run metrics; finishes the run first if it is still open.

        Returns
        -------
        dict
            Keys documented in :mod:`models.sumo_metrics` (``travel_time_min``,
            ``waiting_time_min``, ``time_loss_min``, ``depart_delay_min``,
            ``co_kg`` ... ``nox_kg``, ``co_total_kg`` ... ``nox_total_kg``,
            ``vehicles``, ``running``, ``never_inserted``, ``unfinished``,
            ``teleports``) plus ``demand``, ``demand_due``, ``end_time_s``,
            ``wall_s``, ``seed``, ``failed_sensors`` (count), ``inserted``
            (vehicles SUMO inserted, counted by the plant) and
            ``regions_without_sensors`` (list of region names that had no
            working sensor), ``uncontrolled_lights`` (ids of controlled lights left
            uncontrolled) and ``program_switches`` (programs SUMO switched during the
            run). A scenario plant's ``demand`` is the route files' vehicles times the
            scale, ``demand_due`` the vehicles SUMO's tripinfo lists (completed and
            unfinished), ``entered`` the measured entries into each region. Empty
            before any run.

        Raises
        ------
        PlantError
            If the run was closed by something else (its metrics are lost).
        """
        self._check_alive()
        if self._running:
            return self.finish()
        return dict(self._metrics)

    def _read_edgedata(self):
        return read_edgedata(getattr(self, "_edgedata_file", None), self.edges, self._lane_km)

    def road_data(self) -> dict:
        """Per-road density and flow of the run, time-major.

        Returns
        -------
        dict
            ``time`` (T,) end of each sample (s); ``edges`` (n,) road ids;
            ``region`` (n,) region name of each road; ``density`` (T, n)
            sensor density (veh/km per lane, NaN for failed sensors);
            ``flow`` (T, n) Edie flow (distance travelled / (lane length x
            sample time), veh/h per lane), ``outflow`` (T, n) vehicles
            leaving the road and ``inflow`` (T, n) vehicles entering it from
            another road (veh/h; departures and arrivals not counted), all
            from SUMO's edgeData output, so
            available after :meth:`finish` (NaN before, and NaN for failed
            sensors); ``lane_km`` (n,).
        """
        T, n = len(self._times), len(self.edges)
        flow = np.full((T, n), np.nan)
        outflow = np.full((T, n), np.nan)
        inflow = np.full((T, n), np.nan)
        if self._edge_flow:
            ends = {round(t, 6): rest for t, *rest in self._edge_flow}
            for k, t in enumerate(self._times):
                if round(t, 6) in ends:
                    flow[k], outflow[k], inflow[k] = ends[round(t, 6)]
        for a in (flow, outflow, inflow):
            a[:, ~self._ok] = np.nan
        names = self.network.region_names
        return {"time": np.array(self._times), "edges": list(self.edges),
                "region": [names[r] for r in self._region_idx],
                "density": np.array(self._dens).reshape(T, n), "flow": flow,
                "outflow": outflow, "inflow": inflow, "lane_km": self._lane_km.copy()}

    def history(self) -> dict:
        """Sampled signals of the run, time-major.

        Returns
        -------
        dict
            ``time`` (T,), ``u`` (T, n_inputs) ratios in force at the end of
            each sample, as requested (NaN for a light left uncontrolled), ``u_run``
            (T, n_inputs) the ratios the lights' installed durations run then, rounded to
            whole steps of green (:meth:`~models.sumo.SumoPlant.ratios_running`),
            ``d`` (T, n_exogenous) scheduled demand, ``d_measured``
            (T, n_exogenous) :meth:`~models.sumo.SumoPlant.measured_exogenous` after each sample,
            ``y`` (T, n_outputs) densities.
        """
        T = len(self._times)
        return {"time": np.array(self._times),
                "u": np.array(self._u).reshape(T, self.n_inputs),
                "u_run": np.array(self._u_run).reshape(T, self.n_inputs),
                "d": np.array(self._d).reshape(T, self.n_exogenous),
                "d_measured": np.array(self._dm).reshape(T, self.n_exogenous),
                "y": np.array(self._y).reshape(T, self.n_outputs)}
