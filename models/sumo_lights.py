"""Light programs of a SUMO plant: read each controlled light's running plan, re-time it.

:class:`LightPrograms` is the part of :class:`models.sumo.SumoPlant` that touches the lights
(a mixin: the plant holds the simulation ``_sim``, ``network``, ``scenario``, ``input_names``,
``lambda_stage``, ``stages`` (stages chosen by hand), ``cycle``, ``step_length``, the time ``_t`` and the bookkeeping it sets at
:meth:`~models.sumo.SumoPlant.reset`: ``_plans``, ``_uncontrolled``, ``_installed``, ``_applied``,
``_pending``, ``_waiting``, ``_phase``, ``_program``, ``_switches``). Its warnings are logged
under ``models.sumo_lights``.

* Reading: each controlled light's running program (a scenario's: ``trafficlight.getProgram``;
  the generated lattice's: its one static program) is split into green stages and fixed phases
  (:func:`models.sumo_tls.read_plan`). A light that cannot be split, or of a type the plant does
  not re-time, is left uncontrolled (listed, with a warning).
* Re-timing: a ratio becomes phase durations whose switch times are whole SUMO steps
  (:func:`models.sumo_tls.step_durations`); a ratio that rounds to the light's own plan runs that
  plan as it is, and nothing is installed when the durations are the ones running.
  Generated-demand plants install at the plant's cycle boundary (:meth:`LightPrograms._retime`);
  scenario plants at each light's own next cycle boundary, read back after installing
  (:meth:`LightPrograms._queue_changes`, :meth:`LightPrograms._retime_light`,
  :func:`models.sumo_tls.check_program`).
* Program switches: a light SUMO switches to another program (a WAUT) is followed, loudly
  (:meth:`LightPrograms._check_programs`).
"""
from __future__ import annotations

import logging

import numpy as np

from models.base import PlantError
from models.sumo_tls import (ACTUATED_TYPES, STATIC_TYPE, apply_durations, check_program, durations_ratio,
                             plan_durations, read_plan, running_logic, step_durations)

__all__ = ["LightPrograms", "CYCLE_TOL"]

logger = logging.getLogger(__name__)

CYCLE_TOL = 1e-3
"""A light's program is on the plant's cycle when their lengths differ by at most this (s)."""


class LightPrograms:
    """Reading and re-timing of a :class:`models.sumo.SumoPlant`'s controlled lights (a mixin)."""

    def _build_plans(self):
        """Read every controlled light's running program and classify its phases.

        Once per net for the generated-demand plants (every run loads the same programs); at
        every reset for a scenario. A light that cannot be split is left uncontrolled (listed,
        with a warning).
        """
        tl = self._sim.trafficlight
        self._plans = {}
        self._uncontrolled = {}
        for lid in self.input_names:
            self._read_light(tl, lid)

    def _read_light(self, tl, lid: str) -> None:
        """Read one light's running program into ``_plans`` or list it as uncontrolled."""
        region_of = self.network.region_of()
        own = self.scenario is not None
        try:
            if own:
                logic = running_logic(tl, lid)
                if int(logic.type) not in (STATIC_TYPE,) + ACTUATED_TYPES:
                    raise PlantError(f"traffic light {lid} runs program {logic.programID!r} of type {logic.type} "
                                     "(rail signal or crossing, NEMA...): not re-timed")
            chosen = self.stages.get(lid)
            plan = read_plan(tl, lid, region_of, None, self.lambda_stage, into=own, primary_stage=chosen)
            if not own and abs(plan["cycle0"] - self.cycle) <= CYCLE_TOL:  # exactly the plant's cycle
                plan = read_plan(tl, lid, region_of, self.cycle, self.lambda_stage, primary_stage=chosen)
            elif not own:
                logger.info("light %s keeps its own %g s cycle (the plant's is %g s): re-timed in phase",
                            lid, plan["cycle0"], self.cycle)
            # the light's own plan rounded to the step: a ratio that rounds to it runs the plan itself
            plan["own_steps"] = step_durations(plan_durations(plan, plan["lambda0"]), plan["fixed"], self.step_length)
            self._plans[lid] = plan
            self._uncontrolled.pop(lid, None)
        except PlantError as exc:
            self._plans.pop(lid, None)
            self._uncontrolled[lid] = str(exc)
            logger.warning("light %s left uncontrolled (its input is ignored): %s", lid, exc)

    def phase_durations(self, light: str, lam: float) -> np.ndarray:
        """Phase durations (s) the re-timing gives ``light`` for ratio ``lam``.

        Parameters
        ----------
        light : str
            Controlled light id.
        lam : float
            Green ratio of the primary stage.

        Returns
        -------
        numpy.ndarray
            One duration per phase of the light's program; sums to ``cycle``. The switch
            times are whole simulation steps (:func:`models.sumo_tls.step_durations`): the
            ratio's resolution is one step of the light's green (1 s of 59 s on the lattice),
            and a ratio that rounds to the light's own plan gives that plan as it is.
        """
        if self._plans is None:
            raise PlantError("phase plans are read at reset(); call reset() first")
        if light in self._uncontrolled:
            raise PlantError(f"light {light} is uncontrolled: {self._uncontrolled[light]}")
        plan = self._plans[light]
        durs = step_durations(plan_durations(plan, lam), plan["fixed"], self.step_length)
        return plan["durs"].copy() if np.allclose(durs, plan["own_steps"], rtol=0.0, atol=1e-9) else durs

    def ratios_running(self) -> np.ndarray:
        """The green ratio each controlled light runs now (NaN for a light left uncontrolled).

        The ratio of the durations installed (:func:`models.sumo_tls.durations_ratio`): a requested
        ratio rounded to whole steps of green, and a light's own plan ratio until a change is
        installed (a scenario light installs at its own next cycle boundary).
        """
        out = np.full(len(self.input_names), np.nan)
        for i, lid in enumerate(self.input_names):
            if lid in self._plans:
                out[i] = durations_ratio(self._plans[lid], self._installed.get(lid, self._plans[lid]["durs"]))
        return out

    def _unchanged(self, lid: str, durs: np.ndarray) -> bool:
        """Whether ``durs`` are the durations the light runs already (nothing to install)."""
        now = self._installed.get(lid)
        return now is not None and now.shape == durs.shape and np.allclose(now, durs, rtol=0.0, atol=1e-9)

    def _retime(self, u: np.ndarray):
        tl = self._sim.trafficlight
        now = self._sim.simulation.getTime()
        for i, lid in enumerate(self.input_names):
            lam = float(u[i])
            if abs(lam - self._applied[i]) < 1e-12 or lid not in self._plans:
                continue
            plan = self._plans[lid]
            durs = self.phase_durations(lid, lam)
            if not self._unchanged(lid, durs):
                # a static program on the plant's cycle restarts at this boundary (the cycles stay in
                # step); an actuated one, or one on its own cycle, stays in its phase
                in_step = int(plan["logic"].type) not in ACTUATED_TYPES and plan["cycle"] == self.cycle
                apply_durations(tl, lid, plan, durs, restart=in_step, keep_actuation=True, now=now)
                self._installed[lid] = durs
            self._applied[i] = lam

    def _retime_light(self, tl, i: int, lid: str, lam: float) -> None:
        """Scenario plants: install ``lam`` at a light's cycle boundary and read it back."""
        durs = self.phase_durations(lid, lam)
        # the light entered phase 0 during the step just simulated: the time it has spent there counts
        apply_durations(tl, lid, self._plans[lid], durs, keep_actuation=True, elapsed=tl.getSpentDuration(lid))
        check_program(tl, lid, self._plans[lid], durs)
        self._installed[lid] = durs
        self._applied[i] = lam

    def _queue_changes(self, u: np.ndarray) -> None:
        """Scenario plants: lights whose ratio changes wait for their next cycle boundary."""
        tl = self._sim.trafficlight
        for i, lid in enumerate(self.input_names):
            if lid not in self._plans:
                continue
            if abs(float(u[i]) - self._applied[i]) < 1e-12:
                self._waiting.pop(lid, None)
            elif self._unchanged(lid, self.phase_durations(lid, float(u[i]))):
                self._waiting.pop(lid, None)  # the same plan to the step: nothing to install
                self._applied[i] = float(u[i])
            else:
                if lid not in self._waiting:
                    self._phase[lid] = tl.getPhase(lid)
                self._waiting[lid] = (i, float(u[i]))

    def _check_programs(self) -> None:
        """Scenario plants: follow (loudly) a light SUMO switched to another program."""
        tl = self._sim.trafficlight
        for i, lid in enumerate(self.input_names):
            old = self._plans[lid]["program"] if lid in self._plans else self._program.get(lid)
            new = tl.getProgram(lid)
            if old is None or new == old:
                continue
            self._switches.append((self._t, lid, old, new))
            logger.warning("light %s: SUMO switched from program %r to %r at t=%g s (a WAUT?); the plant "
                           "now re-times %r", lid, old, new, self._t, new)
            self._read_light(tl, lid)
            self._program[lid] = new
            self._waiting.pop(lid, None)
            self._installed.pop(lid, None)
            if lid in self._plans:
                self._installed[lid] = self._plans[lid]["durs"].copy()
                self._applied[i] = self._plans[lid]["lambda0"]
                if abs(self._pending[i] - self._applied[i]) > 1e-12:
                    self._phase[lid] = tl.getPhase(lid)
                    self._waiting[lid] = (i, float(self._pending[i]))
            else:
                self._applied[i] = np.nan
