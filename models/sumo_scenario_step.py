"""One sample of a user's scenario in SUMO: its lights re-timed on their own cycles, the inflow measured.

:class:`ScenarioSteps` is the part of :class:`models.sumo.SumoPlant` that steps a plant built on a
:class:`~models.scenario.SumoScenario` (a mixin: the plant holds the simulation ``_sim``, the
scenario, the roads read ``_read_edges``, the sub-steps per sample ``_n_sub`` and the sensors'
interval ``_sample_every``, the lights waiting for their cycle boundary ``_waiting``, the
counters of the run, and ``_record_sample``). The inflow into each region counts the vehicles
inserted on its roads and those crossing onto its entry roads from another region (through
traffic included); the last sample of a window that is not a whole number of samples stops where
the configuration ends, as plain SUMO does.
"""
from __future__ import annotations

import numpy as np

from models.base import PlantError

__all__ = ["ScenarioSteps"]


class ScenarioSteps:
    """Entry roads of the regions and the scenario plant's sample (a mixin of :class:`models.sumo.SumoPlant`)."""

    def _index_entries(self):
        """Region of every road and the entry roads of each region (scenario inflow measurement)."""
        names = list(self.region_names)
        region_of = self.network.region_of()
        self._edge_region = {e: names.index(r) for e, r in region_of.items()}
        net = self.network.net
        entries = []
        for e, r in self._edge_region.items():
            preds = net.getEdge(e).getIncoming()
            if not preds or any(self._edge_region.get(q.getID(), -1) != r for q in preds):
                entries.append(e)
        self._entry_edges = entries
        self._entry_region = np.array([self._edge_region[e] for e in entries], dtype=int)

    def _step_scenario(self, u: np.ndarray) -> np.ndarray:
        """One sample of a scenario plant: own-cycle re-timing and the measured region inflow."""
        try:
            self._queue_changes(u)
        except Exception as exc:  # noqa: BLE001
            self._fail(exc, "reading the lights")
        d = self.exogenous()
        sim = self._sim
        direct = self._direct
        edge_num = direct("edge", "getLastStepVehicleNumber")
        edge_ids = direct("edge", "getLastStepVehicleIDs")
        departed = direct("simulation", "getDepartedIDList")
        road_of = direct("vehicle", "getRoadID")
        route_of = direct("vehicle", "getRoute")
        index_of = direct("vehicle", "getRouteIndex")
        get_phase = direct("trafficlight", "getPhase")
        tl = sim.trafficlight
        region = self._edge_region
        read = self._read_edges
        acc = np.zeros(len(read))
        n_samples = 0
        into = np.zeros(self.n_exogenous)
        on_entry = self._on_entry
        n_sub = self._n_sub
        end = self.scenario.end
        if end is not None:  # the last sample stops where the configuration ends, as plain SUMO does
            n_sub = max(1, min(n_sub, int(round((end - self._t) / self.step_length))))
        try:
            for s in range(1, n_sub + 1):
                sim.simulationStep()
                new = set(departed())
                self._n_departed += len(new)
                for v in new:
                    r = region.get(road_of(v), -1)
                    if r >= 0:
                        into[r] += 1
                for e, r in zip(self._entry_edges, self._entry_region):
                    ids = edge_ids(e)
                    before = on_entry.get(e, ())
                    for v in ids:
                        if v in before or v in new:
                            continue
                        k = index_of(v)
                        if k > 0 and region.get(route_of(v)[k - 1], -1) != r:
                            into[r] += 1
                    on_entry[e] = frozenset(ids) if ids else ()
                for lid, (i, lam) in list(self._waiting.items()):
                    ph = get_phase(lid)
                    if ph == 0 and self._phase.get(lid, 0) != 0:
                        self._retime_light(tl, i, lid, lam)
                        del self._waiting[lid]
                    self._phase[lid] = ph
                if s % self._sample_every == 0:
                    acc += [edge_num(e) for e in read]
                    n_samples += 1
            if n_samples == 0:  # a last sample shorter than the sensors' interval: read at its end
                acc += [edge_num(e) for e in read]
                n_samples = 1
            self._check_programs()
        except PlantError:
            self._abort()
            raise
        except Exception as exc:  # noqa: BLE001
            self._fail(exc, "simulating")
        self._inserted += into
        self._inflow = into * (3600.0 / (n_sub * self.step_length))
        self._record_exogenous(self._inflow if self.exogenous_mode == "inflow" else d)
        self._k += 1
        self._t = self._begin + self._k * self.dt
        if n_sub < self._n_sub:
            self._t = float(end)  # the run ends with the configuration, a part of a sample early
        return self._record_sample(u, d, acc, n_samples)
