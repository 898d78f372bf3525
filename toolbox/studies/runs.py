"""Step 4 of the pipeline: every controller in closed loop on every scenario, a process per run.

:func:`run_scenario` runs the controllers of one scenario on fresh plants and measures them;
:func:`run_scenarios` runs each (scenario, controller) in a forked process of its own, no control
first (:func:`run_order`); :func:`keep_run_files` keeps a SUMO run's own outputs.
"""
from __future__ import annotations

import dataclasses
import functools
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ..loop import closed_loop
from ..monitor import PredictionMonitor
from .controllers import CONTROLLER_KEYS, PLAN_RUNS, TWIN_SEED_OFFSET
from .inputs import input_bounds, input_reference
from .mfd_fits import region_names
from .processes import fork_jobs, fork_map
from .report import input_bound_share, regime_figures
from .settings import case_study
from .stop import stop_point

__all__ = ["METRIC_KEYS", "KEPT_SUMO_FILES", "run_scenario", "run_scenarios", "run_order", "keep_run_files"]

log = logging.getLogger(__name__)

METRIC_KEYS = ("travel_time_min", "time_in_system_min", "waiting_time_min", "time_loss_min", "depart_delay_min", "co_kg", "co2_kg",
               "hc_kg", "pmx_kg", "nox_kg", "vehicles", "unfinished")
KEPT_SUMO_FILES = ("tripinfo.xml", "statistics.xml", "sumo.log")
"""The files of a SUMO evaluation run kept under ``sumo/<scenario>/<controller>/``."""


def run_scenario(settings, scenario, ctrls, rho_cr, out=None):
    """Run every controller on one scenario.

    Every controller is given the input reference of :func:`~toolbox.studies.inputs.input_reference` (the plan, or the
    plan with the gates at ``settings.gate_reference``) and the input bounds of
    :func:`~toolbox.studies.inputs.input_bounds` (the plant's box, or with ``settings.plan_floor`` a floor at the plan and
    with ``settings.plan_hold`` the plan itself);
    no control (``"none"``) always runs the plan itself, and so does its twin (``"twin"``), on a
    plant whose simulator draws its own randomness from another seed
    (:data:`~toolbox.studies.controllers.TWIN_SEED_OFFSET`): the same trips, another day of the
    same demand's chaos.

    Parameters
    ----------
    settings : LatticeSettings
        The settings (they select the case study).
    scenario : str
        One of the study's scenarios.
    ctrls : dict
        Controller name (:data:`~toolbox.studies.controllers.CONTROLLERS`) -> controller (or a factory taking the plant).
    rho_cr : array_like
        The output reference: each region's critical density times ``settings.reference_share``
        (the reference :func:`~toolbox.studies.controllers.build_controllers` returns).
    out : pathlib.Path, optional
        The run's output folder: a SUMO plant's own outputs of each run are kept in
        ``out/sumo/<scenario>/<controller key>/`` (:data:`KEPT_SUMO_FILES`).

    Returns
    -------
    dict
        ``{controller key: (metrics, record, road)}``.
    """
    study = case_study(settings)
    results = {}
    for name, ctrl in ctrls.items():
        key = CONTROLLER_KEYS[name]
        keep = None if out is None else Path(out) / "sumo" / scenario / key
        # the twin: the plan on the same trips, the simulator's own randomness drawn from another seed
        own = (dataclasses.replace(settings, sim_seed_offset=settings.sim_seed_offset + TWIN_SEED_OFFSET)
               if name == "twin" and study.draws else settings)
        plant = study.make_plant(own, scenario, settings.seed, out_dir=keep)
        if not hasattr(ctrl, "solve"):  # a factory of a controller that needs its own plant (the oracle)
            ctrl = ctrl(plant)
        until_done = settings.duration is None
        steps = int(np.floor((settings.cap if until_done else settings.duration) / plant.dt + 1e-9))
        # an ensemble's disagreement on the inputs it chose, per solve (a watch forwards `spreads`)
        spread = {} if getattr(ctrl, "spreads", None) is not None else None
        t0 = time.perf_counter()
        try:
            # no control runs the plan whatever reference the controllers are given
            u_ref = "nominal" if name in PLAN_RUNS else input_reference(settings)
            rec = closed_loop(plant, ctrl, steps, rho_cr, u_ref=u_ref, apply=1, seed=settings.seed,
                              progress=settings.progress, until_done=until_done, on_step=stop_point,
                              u_bounds=None if name in PLAN_RUNS else input_bounds(settings),
                              on_solve=None if spread is None else functools.partial(_record_spread, spread))
            metrics = plant.finish()  # on until empty or the plant's cap (the study sets it from settings.cap)
            road = plant.road_data()
        finally:
            plant.close()
            if keep is not None:
                keep_run_files(keep)
        metrics = dict(metrics)
        st = rec.solve_times * 1e3 if name not in PLAN_RUNS else np.zeros(0)
        metrics["solve_time_median_ms"] = float(np.median(st)) if st.size else 0.0
        metrics["solve_time_max_ms"] = float(np.max(st)) if st.size else 0.0
        metrics["solver_failures"] = int(rec.failures)
        metrics["sim_seed"] = int(settings.seed + own.sim_seed_offset)  # the simulator's own seed (SUMO's --seed)
        if isinstance(ctrl, PredictionMonitor):  # when the watch handed over to the plan, if it did
            metrics["monitor_switched_min"] = None if ctrl.switched_at is None else ctrl.switched_at * plant.dt / 60
        if spread is not None:
            per_sample = np.full(np.shape(rec.y), np.nan)
            for k, value in spread.items():
                if k < len(per_sample):
                    per_sample[k] = value
            rec.extra["ensemble_spread"] = per_sample  # kept in trajectories.h5
            seen = np.all(np.isfinite(per_sample), axis=1)
            metrics["ensemble_spread_mean"] = per_sample[seen].mean(axis=0).tolist() if seen.any() else None
            metrics["ensemble_spread_max"] = per_sample[seen].max(axis=0).tolist() if seen.any() else None
        metrics["wall_s"] = time.perf_counter() - t0
        metrics["travel_time_with_delay_min"] = metrics.get("travel_time_min", np.nan) + metrics.get(
            "depart_delay_min", 0.0)
        metrics.update(regime_figures(rec, road, region_names(plant), aggregate=settings.density_aggregate))
        metrics["input_at_bound_share"] = input_bound_share(np.asarray(rec.u)[np.asarray(rec.controlled, bool)],
                                                            plant.u_min, plant.u_max)  # past the warm-up
        metrics["controlled_until_s"] = float(len(rec.t) * plant.dt)
        log.info("%s / %s: travel time %.2f min, %d vehicles, %d unfinished", scenario, name,
                 metrics.get("travel_time_min", np.nan), metrics.get("vehicles", -1), metrics.get("unfinished", -1))
        results[key] = (metrics, rec, road)
    return results


def _record_spread(spread: dict, k: int, result) -> None:
    """``closed_loop``'s ``on_solve`` for an ensemble: the members' standard deviation about the mean
    prediction, averaged over the horizon, ``(p,)``, of the solve at sample ``k`` into ``spread``
    (NaN where the solve failed or another controller answered, e.g. a watch's fallback)."""
    value = getattr(result, "spread", None)
    spread[k] = np.nan if value is None else np.mean(value, axis=0)


def keep_run_files(folder: Path) -> None:
    """Keep :data:`KEPT_SUMO_FILES` of the one run a plant wrote into ``folder``, directly in it.

    A SUMO plant given ``out_dir`` writes each run into ``out_dir/run-<seed>-<random>/``; the
    evaluation runs make one run per folder, whose files worth checking are moved up, the rest
    (trips, edgeData) removed. A plant that writes no files leaves nothing to keep.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return
    for run in sorted(folder.glob("run-*")):
        for name in KEPT_SUMO_FILES:
            if (run / name).is_file():
                os.replace(run / name, folder / name)
        shutil.rmtree(run, ignore_errors=True)


class _Run(tuple):
    """One closed-loop run of :func:`run_scenarios`, ``(scenario, controller name or None)``,
    named as the messages of :func:`~toolbox.studies.processes.fork_map` show it."""

    def __repr__(self):
        return repr(self[0]) if self[1] is None else f"{self[0]!r} / {self[1]}"


def run_order(scenarios, controllers) -> list:
    """The runs of :func:`run_scenarios` in the order they start: no control (and its twin) first,
    then each controller in turn, every scenario of one controller before the next controller.

    No control is the one run nothing meters: in a congested scenario it runs longest (the main
    job's congested no-control run takes about twice a controller's), so it starts first and the
    shorter runs fill the other processes around it. An empty ``controllers`` gives one run per
    scenario with none (``run_scenario`` then runs nothing).
    """
    names = sorted(controllers, key=lambda n: n not in PLAN_RUNS) or [None]
    return [_Run((scen, name)) for name in names for scen in scenarios]


def run_scenarios(settings, scenarios, ctrls, rho_cr, out=None) -> dict:
    """Run every controller on every scenario, each closed-loop run in a process of its own.

    ``settings.jobs`` processes (0: one per run, at most the CPU count) at a time, each forked
    after the controllers are built, so it inherits them, and running one simulation (libsumo:
    one simulation per process): :func:`~toolbox.studies.processes.fork_map`, in the order of
    :func:`run_order`. A run's process that dies (a signal, the out-of-memory killer) is an error
    at once, as is a run that fails or stops: the others are then killed. Where ``fork`` is not
    available, or with one job, everything runs in this process.

    ``out`` is the run's output folder, as for :func:`run_scenario`.

    Returns
    -------
    dict
        ``{scenario: {key: (metrics, record, road)}}`` as :func:`run_scenario` gives them, the
        controllers in the order of ``ctrls``.

    Raises
    ------
    RuntimeError
        When a run's process ended without its result (killed by a signal or out of memory); the
        error names the scenario, the controller and how it ended.
    Exception
        A run's own error, re-raised in this process (its traceback in the message's cause).
    """
    runs = run_order(scenarios, ctrls)

    def one(run):
        scen, name = run
        return run_scenario(settings, scen, {} if name is None else {name: ctrls[name]}, rho_cr, out)
    # a SIGTERM whose SystemExit was swallowed (inside a C call, before the fork) leaves STOP set
    # in the children too, which then end at their first sample (:func:`~toolbox.studies.stop.stop_point`) and report it
    results = fork_map(one, runs, fork_jobs(settings.jobs, len(runs)), check=stop_point, label="run",
                       hint="run with --set jobs=1 to keep every run in this process")
    got = {scen: {} for scen in scenarios}
    for (scen, _), res in zip(runs, results):
        got[scen].update(res)
    order = [CONTROLLER_KEYS[n] for n in ctrls]
    return {scen: {k: got[scen][k] for k in sorted(got[scen], key=lambda k: order.index(k) if k in order
                                                  else len(order))} for scen in scenarios}
