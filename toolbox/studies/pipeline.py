"""The comparison pipeline, for any case study: data, MFD, DeePC vs MPC vs no control, outputs.

Pipeline (:func:`run_study`; the case study is :func:`~toolbox.studies.settings.case_study` of
the settings, :class:`~toolbox.studies.casestudy.CaseStudy`). This module checks a run before
anything is simulated (:func:`check_run`), chains the steps and writes the outputs atomically
(:func:`run_folder`); each step lives in its own module: 1. :mod:`toolbox.studies.data`, 2.
:mod:`toolbox.studies.mfd_fits`, 3. :mod:`toolbox.studies.controllers`, 4.
:mod:`toolbox.studies.runs` (a requested stop: :mod:`toolbox.studies.stop`). Their public names
are re-exported here.

1. **Data.** Excitation runs of the plant with random green ratios (uniform in
   ``[lambda_min, lambda_max]``, a new value every duty cycle) at the study's demand levels
   (:attr:`CaseStudy.data_levels`) and seeds; ``u = (lambda, d)``, ``y`` = mean region
   densities, one sample per cycle. Kept as HDF5 (``data.h5``); the last run is held out for
   validation. DeePC's persistency-of-excitation report is kept in ``results.json`` (``info.pe``;
   with ``deepc_regimes`` one report per regime, keyed by its range).
2. **MFD.** Each region's MFD fitted to the region means of the road sensors of the data runs
   (``Plant.road_data()``: a column per road, or per region for the MFD plant). By default
   (``mfd_method="binned"``) the mean flow in density bins: the capacity ``q_max`` is the
   best bin, the plateau the adjacent bins within ``mfd_plateau_share`` of it (``mfd_plateau``), and the
   critical density ``rho_cr`` (the reference) the middle of the plateau; ``"polynomial"``
   takes the argmax of a polynomial through the origin (``mfd_degree``). The gridlock density
   ``rho_max`` (the output bound) is the physical jam density unless the data reach gridlock.
3. **Controllers.** The same cost, constraints and horizon for both:
   ``Q`` on the density error, ``R`` on the deviation of the green ratios from the
   nominal plan, ``lambda`` in its box, ``y in [0, rho_max]``, the demand fixed to
   its forecast. DeePC uses the data directly (projection regulariser, slack on
   ``y_ini``); MPC uses an ARX model identified by least squares from the same data
   and realised as state space (a linear model of the regional densities, like the
   linear MPC baseline of the paper). No control runs the fixed-time plan.
4. **Runs.** Each controller closes the loop (one input per cycle, ``j = 1`` cycle
   applied per solve) until the network is empty or the cap (``duration=None``, the
   default): it stays in the loop to the end, so every controller is judged on the
   same vehicles and no input is frozen for a run-out (``Plant.finish(cap)``). A number
   ``duration`` gives the earlier protocol (control for that long, then the last input held
   to the end). The exogenous input in the controllers' window is what the plant measured
   (``exogenous="inflow"``: the flow that actually entered the network); over the
   horizon, the schedule (while vehicles wait to enter, at least the last inflow).
5. **Outputs.** ``results.json``, ``trajectories.h5``, ``data.h5``, ``fig3.png``, ``mfd.png``
   (and the study's own figures, :meth:`CaseStudy.write_figures`: a city's ``regions.png``;
   ``info.figures`` lists them all) and, for SUMO plants, each evaluation run's own SUMO outputs (``tripinfo.xml``,
   ``statistics.xml``, ``sumo.log``) in ``sumo/<scenario>/<controller>/``, all written into a
   folder that replaces the output folder whole at the end (:func:`run_folder`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import shutil
import signal
import time
import uuid
from pathlib import Path

import numpy as np

from identification.datasets import Dataset, Trajectory, save_dataset
from identification.mfd_fit import save_mfd_plot

from .controllers import (CONTROLLER_KEYS, CONTROLLERS, JAM_DENSITY, build_controllers, deepc_validation_error,
                          monitor_outputs, rule_gains, unused_references)
from .data import SHORT_ROAD_KM, collect_data, data_gains, data_steps, ensemble_data, region_lane_km, short_road_share
from .gates import apply_gate_check, require_gates
from .inputs import _input_indices, hold_unsigned_inputs, input_bounds, input_reference
from .mfd_fits import fit_lattice_mfd, region_names
from .predictions import ENSEMBLE_FILE
from .report import (TABLE_ORDER, check_out_folder, format_table, json_value, plot_fig3, regime_figures,
                     region_columns, save_json, unfinished_excess)
from .runs import KEPT_SUMO_FILES, METRIC_KEYS, keep_run_files, run_order, run_scenario, run_scenarios
from .settings import LatticeSettings, case_study, check_timing
from .stop import STOP

__all__ = ["run_lattice", "check_run", "make_plant", "collect_data", "fit_lattice_mfd",
           "build_controllers", "run_scenario", "run_scenarios", "regime_figures", "format_table", "run_folder",
           "save_json", "region_names", "deepc_validation_error", "unfinished_excess", "plot_fig3",
           "run_study", "input_reference", "input_bounds", "unused_references", "data_steps", "region_lane_km",
           "region_columns", "keep_run_files", "hold_unsigned_inputs", "run_order", "STOP",
           "METRIC_KEYS", "CONTROLLER_KEYS", "CONTROLLERS", "TABLE_ORDER", "JAM_DENSITY", "KEPT_SUMO_FILES"]

log = logging.getLogger(__name__)


def make_plant(settings: LatticeSettings, scenario: str, seed: int, scale: float = 1.0, sensors: bool = True,
               out_dir=None):
    """The plant of the settings' case study for one run (:meth:`CaseStudy.make_plant`).

    Parameters
    ----------
    settings : LatticeSettings
        The settings (they select the case study).
    scenario : str
        One of the study's scenarios.
    seed : int
        Seed of the run (trips, noise, failed sensors).
    scale : float
        Extra demand multiplier (data runs use several levels).
    sensors : bool
        Apply ``settings.sensor_failure`` (False for the data runs).
    out_dir : str or os.PathLike, optional
        Where a SUMO plant keeps its run's files.

    Returns
    -------
    models.wrappers.GroupedPlant
    """
    return case_study(settings).make_plant(settings, scenario, seed, scale=scale, sensors=sensors, out_dir=out_dir)


def check_run(settings: LatticeSettings, out, scenarios=None, controllers=("deepc", "mpc", "none")) -> None:
    """Check a run before any simulation: what would only fail after the data collection.

    The case study's network is built here (a city's: its regions and gates, after a short
    no-control run for an automatic inner region), so that a bad scenario fails now.

    Parameters
    ----------
    settings : LatticeSettings
        The settings (validated on construction already).
    out : str or os.PathLike
        Output folder: it must be a folder (or not exist yet) under a writable parent.
    scenarios : sequence of str, optional
        Scenarios to run; default every scenario of the case study.
    controllers : sequence of str
        Controllers to run.

    Raises
    ------
    ValueError
        Naming the problem: an unknown scenario or controller, an empty list, an output path
        that is a file or not writable, data too short for the controllers' window, or a
        city that cannot be run (:class:`models.scenario.ScenarioError`: no lights, no gates...).
    FileNotFoundError
        If a file of a city (its configuration, a file the configuration names) is missing.
    """
    study = case_study(settings)
    scenarios = tuple(study.scenarios) if scenarios is None else tuple(scenarios)
    if not scenarios or any(s not in study.scenarios for s in scenarios):
        raise ValueError(f"scenarios must be taken from {', '.join(study.scenarios)}, got {list(scenarios)}")
    if not controllers or any(c not in CONTROLLERS for c in controllers):
        raise ValueError(f"controllers must be taken from {', '.join(CONTROLLERS)}, got {list(controllers)}")
    region = sorted({"mpc_mfd", "nmpc", "oracle"} & set(controllers))
    if settings.gates_only and region:
        raise ValueError(f"{', '.join(region)} control both light groups of the region model; with "
                         "gates_only=True only deepc, mpc, gating, rule, none and twin run")
    if "oracle" in controllers and not study.oracle:
        raise ValueError(f"the oracle uses the plant's own equations, which {study.name} does not give: it needs "
                         f"plant='mfd', not {settings.plant!r}")
    check_out_folder(out)
    study.check(settings)
    check_timing(settings, study.dt(settings))
    probe = study.make_plant(settings, scenarios[0], settings.seed)
    try:
        if settings.gate_check != "off":
            require_gates(probe, study)
        m = probe.n_inputs + probe.n_exogenous
        demand = getattr(probe.plant, "demand", None)
        reference = input_reference(settings)
        if callable(reference):
            reference(probe)  # a gate reference outside the gates' bounds fails now
        _input_indices(settings, probe)  # a plan_floor input the controllers do not have fails now
        _input_indices(settings, probe, "plan_hold")
        monitor_outputs(settings, region_names(probe))  # a watched region the study lacks fails now
        if "rule" in controllers:
            rule_gains(settings, probe)  # no gains, or not one per chosen input, fails now
    finally:
        probe.close()
    L = settings.T_ini + settings.horizon
    steps = data_steps(settings, study)
    if hasattr(demand, "peak_time") and hasattr(demand, "base"):
        first, last = float(demand.peak_time - demand.base / 2), float(demand.peak_time + demand.base / 2)
        if steps * study.dt(settings) <= first:
            raise ValueError(f"the data runs ({steps * study.dt(settings):g} s) end before the first departures of the "
                             f"demand ({first:g} s): lengthen data_duration")
    if settings.duration is not None and hasattr(demand, "peak_time") and hasattr(demand, "base"):
        if settings.duration < last:
            raise ValueError(f"the controlled period (duration {settings.duration:g} s) ends before the last departures "
                             f"of the demand ({demand.peak_time - demand.base / 2:g}-{last:g} s): the input frozen then "
                             "would decide the result; leave duration unset to control until the network is empty")
    columns = (settings.data_runs - 1) * (steps - L + 1)
    need = m * L + 1
    if {"deepc", "mpc", "mpc_mfd", "nmpc"} & set(controllers) and columns < need:
        raise ValueError(f"too little data: {settings.data_runs - 1} training runs of {steps} samples give {columns} "
                         f"data-matrix columns for a window of T_ini + horizon = {L}, and {m} inputs need at least "
                         f"{need}; lengthen data_duration or add data_runs")


def run_study(settings: LatticeSettings, out, scenarios=None, controllers=("deepc", "mpc", "none")) -> dict:
    """Run the whole comparison on the settings' case study and write its outputs into ``out``.

    ``controllers`` are taken from :data:`CONTROLLERS`: ``"deepc"``, ``"mpc"``, ``"none"`` (the
    fixed-time plan), ``"gating"`` (PI feedback gating of the boundary lights on the inner
    density, :class:`toolbox.gating.FeedbackGating`, the classical perimeter-control baseline),
    ``"rule"`` (the plan shifted in proportion to the inner density's excess over its reference,
    :class:`toolbox.rule.ExcessFeedback`, with ``settings.rule_gains``), ``"mpc_mfd"``, ``"nmpc"``,
    ``"oracle"`` (a study with the plant's own equations) and ``"twin"`` (the plan again on the
    same trips, the simulator's own randomness drawn from another seed: how far no control lands
    from itself, the floor under every controller's difference; key ``no_control_twin``).

    Everything is checked first (:func:`check_run`), then written into a temporary folder
    beside ``out`` that replaces ``out`` only when the run is complete, with a
    ``manifest.json`` (run id, files, SHA-256) written last: an interrupted run leaves the
    earlier ``out`` as it was, and a folder never mixes two runs. ``out`` holds
    ``results.json``, ``trajectories.h5``, ``data.h5``, ``fig3.png``, ``mfd.png``, the study's own
    figures (a city's region map ``regions.png``) and, for a SUMO plant,
    ``sumo/<scenario>/<controller>/`` (:data:`KEPT_SUMO_FILES`).

    Parameters
    ----------
    settings : LatticeSettings
        The settings (they select the case study).
    out : str or os.PathLike
        The output folder.
    scenarios : sequence of str, optional
        Default every scenario of the case study.
    controllers : sequence of str
        The controllers.

    Returns
    -------
    dict
        The content of ``results.json``.
    """
    scenarios = tuple(case_study(settings).scenarios) if scenarios is None else tuple(scenarios)
    check_run(settings, out, scenarios, controllers)
    with run_folder(Path(out)) as work:
        summary = _run_study(settings, work, scenarios, controllers)
    return summary


run_lattice = run_study
"""The earlier name of :func:`run_study` (the lattice was its first case study)."""


SHORT_ROAD_WARNING = 0.5
"""A run warns when roads shorter than :data:`~toolbox.studies.data.SHORT_ROAD_KM` make this share
of a region's plain-mean density in the data runs (``density_aggregate="mean"``)."""


def _warn_short_roads(shares, settings) -> None:
    """Warn of the regions whose plain-mean density is mostly that of junction connectors."""
    if shares is None or settings.density_aggregate != "mean":
        return
    for region, share in shares.items():
        if share >= SHORT_ROAD_WARNING:
            log.warning("region %s: roads of less than %.0f m of lane carry %.0f%% of its density in the data runs (the plain "
                        "mean of its roads reads mostly junction queues); --set density_aggregate=length_weighted "
                        "makes it the vehicles per lane-km (docs/city.rst)", region, 1000 * SHORT_ROAD_KM,
                        100 * share)


def _run_study(settings, out, scenarios, controllers):
    t0 = time.perf_counter()
    study = case_study(settings)
    settings, gate_verdict = apply_gate_check(settings, out)  # "apply": the recommended stages and gates
    t1 = time.perf_counter()
    data, road = collect_data(settings)
    users = {"deepc", "mpc"} if settings.mpc_pool else {"deepc"}
    ensemble = ensemble_data(settings) if settings.deepc_ensemble and users & set(controllers) else None
    t_data = time.perf_counter() - t1
    save_dataset(out / "data.h5", Dataset(data, metadata={"settings": dataclasses.asdict(settings)}))
    if ensemble is not None:  # the run folder holds every data set its DeePC learnt from
        save_dataset(out / ENSEMBLE_FILE, Dataset([t for d in ensemble for t in d],
                                                  metadata={"data_seeds": list(settings.deepc_ensemble),
                                                            "runs": [len(d) for d in ensemble]}))
    probe = study.make_plant(settings, scenarios[0], settings.seed)
    regions = region_names(probe)
    quiet = unused_references(settings, regions, controllers)
    fits = fit_lattice_mfd(road, regions, settings.mfd_degree, settings.mfd_method, settings.mfd_plateau_share,
                           settings.mfd_plateau, settings.density_aggregate, quiet=quiet)
    save_mfd_plot([fits[r] for r in regions], out / "mfd.png")
    ctrls, rho_cr, info = build_controllers(settings, data, fits, probe, controllers, road=road, ensemble=ensemble)
    info["mfd_reference_used"] = {r: r not in quiet for r in regions}
    info["data_gains"] = data_gains(data, probe.n_inputs, regions)
    probe.close()
    settings = hold_unsigned_inputs(settings, info["data_gains"], regions[0])
    if "deepc" in ctrls:
        info["deepc_validation_nrmse"] = deepc_validation_error(ctrls["deepc"], data[-1], settings.horizon)
    info["case_study"] = study.describe()
    info["short_road_share"] = short_road_share(road)
    _warn_short_roads(info["short_road_share"], settings)
    info["figures"] = ["fig3.png", "mfd.png", *study.write_figures(out)]
    if gate_verdict is not None:
        info["gate_check"] = gate_verdict
        info["figures"].append("gates.png")
    log.info("MFD: rho_cr %s, rho_max %s (veh/km)", info["rho_cr"], info["rho_max"])
    summary = {"scenarios": {}, "settings": dataclasses.asdict(settings), "info": info, "paper": study.paper}
    trajs = []
    t_runs = time.perf_counter()
    results = run_scenarios(settings, scenarios, ctrls, rho_cr, out)
    t_runs = time.perf_counter() - t_runs
    for scen in scenarios:
        summary["scenarios"][scen] = {k: {kk: json_value(vv) if isinstance(vv, (np.generic, np.ndarray)) else vv
                                          for kk, vv in m.items()} for k, (m, _, _) in results[scen].items()}
        for k, (m, rec, rd) in results[scen].items():
            T = len(rec.y)  # road data past the controlled part (the run-out to empty) is left out here
            rd = {"density": np.asarray(rd["density"], float)[:T], "flow": np.asarray(rd["flow"], float)[:T]}
            trajs.append(Trajectory(u=rec.u_full, y=rec.y, dt=float(rec.t[1] - rec.t[0]) if len(rec.t) > 1 else 1.0,
                                    extra={"y_ref": rec.y_ref, "road_density": np.asarray(rd["density"], float),
                                           "road_flow": np.asarray(rd["flow"], float), **rec.extra},
                                    metadata={"scenario": scen, "controller": k, "failures": rec.failures}))
    save_dataset(out / "trajectories.h5", Dataset(trajs, metadata={"what": "closed-loop runs"}))
    plot_fig3(results, {s: rho_cr for s in results}, out / "fig3.png", settings.density_aggregate)
    summary["wall_s"] = time.perf_counter() - t0
    summary["wall_data_s"] = t_data
    summary["wall_runs_s"] = t_runs
    save_json(summary, out / "results.json")
    return summary


@contextlib.contextmanager
def run_folder(out: Path):
    """Yield a fresh temporary folder beside ``out``; on success it replaces ``out`` whole.

    A ``manifest.json`` (run id, time, every file with its size and SHA-256) is written
    into it last. On any exception (SIGINT, SIGTERM turned into ``SystemExit`` by the CLI)
    the temporary folder is removed and ``out`` is left as it was.
    """
    out = Path(out).absolute()
    out.parent.mkdir(parents=True, exist_ok=True)
    STOP["requested"] = False  # a stop request counts for the run it interrupts
    run_id = uuid.uuid4().hex[:12]
    work = out.parent / f".{out.name}.partial-{run_id}"
    work.mkdir()
    try:
        yield work
        if STOP["requested"]:
            raise SystemExit(128 + signal.SIGTERM)
        files = sorted(q for q in work.rglob("*") if q.is_file())
        manifest = {"run_id": run_id, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    "files": {str(q.relative_to(work)): {"bytes": q.stat().st_size, "sha256": _sha256(q)}
                              for q in files}}
        save_json(manifest, work / "manifest.json")
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{run_id}"
            os.replace(out, old)
        os.replace(work, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
