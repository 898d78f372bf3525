"""The comparison pipeline, for any case study: data, MFD, DeePC vs MPC vs no control, outputs.

Pipeline (:func:`run_study`; the case study is :func:`~toolbox.studies.settings.case_study` of
the settings, :class:`~toolbox.studies.casestudy.CaseStudy`):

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
import functools
import hashlib
import logging
import os
import shutil
import signal
import time
import uuid
import warnings
from pathlib import Path

import numpy as np

from identification.datasets import Dataset, Trajectory, save_dataset
from identification.mfd_fit import fit_regions, save_mfd_plot
from identification.sysid import arx, prediction_error
from models.aggregates import AGGREGATES

from ..gating import FeedbackGating
from ..loop import ConstantController, closed_loop
from ..monitor import PredictionMonitor
from ..mpc import LinearMPC
from ..nmpc import region_nmpc
from ..regime import RegimeDeePC
from ..rule import ExcessFeedback
from .casestudy import CaseStudy
from .data import (SHORT_ROAD_KM, collect_data, data_gains, data_settings, data_steps, ensemble_data,
                   region_lane_km, short_road_share)
from .gates import apply_gate_check, require_gates
from .inputs import _input_indices, hold_unsigned_inputs, input_bounds, input_reference
from .predictions import ENSEMBLE_FILE, deepc_data_sets, deepc_options, held_out_rms, pooled, study_deepc
from .processes import fork_jobs, fork_map
from .report import (TABLE_ORDER, check_out_folder, format_table, input_bound_share, json_value, plot_fig3,
                     regime_figures, region_columns, save_json, unfinished_excess)
from .settings import LatticeSettings, case_study, check_timing

__all__ = ["run_lattice", "check_run", "make_plant", "collect_data", "fit_lattice_mfd",
           "build_controllers", "run_scenario", "run_scenarios", "regime_figures", "format_table", "run_folder",
           "save_json", "region_names", "deepc_validation_error", "unfinished_excess", "plot_fig3",
           "run_study", "input_reference", "input_bounds", "unused_references", "data_steps", "region_lane_km",
           "region_columns", "keep_run_files", "hold_unsigned_inputs",
           "METRIC_KEYS", "CONTROLLER_KEYS", "CONTROLLERS", "TABLE_ORDER", "JAM_DENSITY", "KEPT_SUMO_FILES"]

log = logging.getLogger(__name__)

METRIC_KEYS = ("travel_time_min", "time_in_system_min", "waiting_time_min", "time_loss_min", "depart_delay_min", "co_kg", "co2_kg",
               "hc_kg", "pmx_kg", "nox_kg", "vehicles", "unfinished")
JAM_DENSITY = 1000.0 / 7.5  # veh/km per lane
CONTROLLER_KEYS = {"none": "no_control", "mpc": "mpc", "deepc": "deepc", "gating": "gating", "mpc_mfd": "mpc_mfd",
                   "nmpc": "nmpc", "oracle": "oracle", "rule": "rule"}
CONTROLLERS = ("deepc", "mpc", "none", "gating", "mpc_mfd", "nmpc", "oracle", "rule")
KEPT_SUMO_FILES = ("tripinfo.xml", "statistics.xml", "sumo.log")
"""The files of a SUMO evaluation run kept under ``sumo/<scenario>/<controller>/``."""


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


def region_names(plant):
    """Region names of a plant, in the order of its outputs (``density_inner`` -> ``inner``)."""
    return [n.replace("density_", "").replace("rho_", "") for n in plant.output_names]


# -- 2. MFD ----------------------------------------------------------------------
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
    ``quiet`` names regions whose critical density nothing uses (:func:`unused_references`):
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


MFD_MODEL_CONTROLLERS = ("mpc_mfd", "nmpc")
"""The controllers built on every region's fitted MFD (the region model), not on its critical density alone."""


def unused_references(settings, region_names, controllers) -> set:
    """The regions whose critical density none of ``controllers`` uses.

    Each tracker weights the inner region by ``Q`` and the others by ``Q_outer``; the gating
    steers the inner region alone; the controllers of :data:`MFD_MODEL_CONTROLLERS` use every
    region's MFD. So with ``Q_outer = 0`` and none of those, only the inner region's counts.
    """
    if settings.Q_outer > 0 or set(MFD_MODEL_CONTROLLERS) & set(controllers):
        return set()
    return {r for r in region_names if r != "inner"}


# -- 3. controllers ---------------------------------------------------------------
TRACKERS = ("deepc", "mpc", "mpc_mfd")
"""The controllers with the shared predictive cost (:class:`~toolbox.predictive.PredictiveOptions`)."""


def _tts_weights(settings, road, names, which) -> np.ndarray:
    """The economic output weights of ``settings.tts_weight``: each region's share of the
    lane-kilometres times the weight, so that ``c' y`` is the network's mean density (zeros when
    the weight is 0 or no controller in ``which`` takes it)."""
    if not settings.tts_weight or not set(TRACKERS) & set(which):
        return np.zeros(len(names))
    if road is None:
        raise ValueError("tts_weight needs the data runs' road data (the regions' lane-km): "
                         "build_controllers(..., road=road)")
    lane = np.array([road["region_lane_km"][r] for r in names], dtype=float)
    if not (np.all(np.isfinite(lane)) and lane.sum() > 0):
        raise ValueError(f"tts_weight needs the regions' lane-km, and they are {dict(zip(names, lane.tolist()))}")
    return settings.tts_weight * lane / lane.sum()


def build_controllers(settings, data, fits, plant, which, road=None, ensemble=None):
    """The controllers to compare, all with the same cost, constraints and horizon.

    ``road`` (the data runs' road data of :func:`collect_data`) is needed by the controllers
    built on the MFD region model (``mpc_mfd``, ``nmpc``), ``ensemble`` (the data sets of
    :func:`~toolbox.studies.data.ensemble_data`) by DeePC with ``settings.deepc_ensemble``. Returns
    ``(controllers, reference, info)``: the reference is ``settings.reference_share`` times each
    region's critical density.
    """
    us, ys = [t.u for t in data[:-1]], [t.y for t in data[:-1]]
    names = region_names(plant)
    rho_cr = np.array([fits[r].critical_density for r in names])
    # gridlock density: the fit's zero-flow density when the data reach it, else the physical jam
    # density of single-lane roads of SUMO's default car (5 m long, 2.5 m minimum gap)
    rho_max = np.array([fits[r].jam_density if (np.isfinite(fits[r].jam_density) and not fits[r].extrapolated)
                        else JAM_DENSITY for r in names])
    modes = tuple(settings.tracking if (r == "inner" or settings.tracking_outer is None) else settings.tracking_outer
                  for r in names)
    common = dict(u_min=plant.u_min, u_max=plant.u_max, y_min=0.0, y_max=rho_max, tracking=modes,
                  below_weight=settings.tracking_below, exogenous=plant.exogenous_indices, hold=plant.hold, y_soft=settings.y_soft,
                  R_delta=settings.R_delta, y_linear=_tts_weights(settings, road, names, which))
    info = {"regions": names, "rho_cr": rho_cr.tolist(), "q_max": [float(fits[r].capacity) for r in names],
            "rho_max": rho_max.tolist(), "mfd_method": settings.mfd_method,
            "mfd_methods": {r: fits[r].method for r in names},
            "mfd_capacity_observed": {r: bool(getattr(fits[r], "capacity_observed", True)) for r in names}}
    Q = np.array([settings.Q if r == "inner" else settings.Q_outer for r in names])
    ctrls = {}
    if "deepc" in which:
        kw = dict(Q=Q, R=settings.R, pe_check="warn", **common)
        if settings.deepc_regimes is not None:
            # data chosen near the operating region: one predictor per side of the inner density's split
            edge = settings.deepc_regimes * rho_cr[names.index("inner")]
            ctrls["deepc"] = RegimeDeePC(us, ys, settings.T_ini, settings.horizon, output_index=names.index("inner"),
                                         edges=[edge], **deepc_options(settings), **kw)
            regimes = ctrls["deepc"]
            info["pe"] = {regimes.describe(k): r.pe_report.summary() for k, r in enumerate(regimes.regimes)}
            info["deepc_regimes"] = {"edges": [float(edge)], "columns": regimes.columns,
                                     "inputs_exciting": [bool(r.pe_report.inputs_exciting) for r in regimes.regimes]}
        elif settings.deepc_ensemble:
            # one input sequence for the predictors of several data sets (or the sets pooled)
            if ensemble is None:
                raise ValueError(f"deepc_ensemble {list(settings.deepc_ensemble)} needs one data set per seed: "
                                 "build_controllers(..., ensemble=ensemble_data(settings))")
            ctrls["deepc"] = study_deepc(settings, deepc_data_sets(data, ensemble), **kw)
            info["deepc_ensemble"] = {"data_seeds": [data_settings(settings).seed, *settings.deepc_ensemble],
                                      "pooled": settings.deepc_pool}
            if settings.deepc_pool:
                info["pe"] = ctrls["deepc"].pe_report.summary()
            else:
                info["pe"] = ctrls["deepc"].members[0].pe_report.summary()
                info["deepc_ensemble"].update(risk=settings.deepc_risk,
                                              pe=[mem.pe_report.summary() for mem in ctrls["deepc"].members])
        else:  # the run's own data set (grown in the loop with deepc_online)
            ctrls["deepc"] = study_deepc(settings, deepc_data_sets(data), **kw)
            info["pe"] = ctrls["deepc"].pe_report.summary()
        if settings.monitor:
            ctrls["deepc"], info["monitor"] = watched(settings, ctrls["deepc"], data[-1], names)
    if "mpc" in which:
        if settings.mpc_pool:  # the same data as the ensemble's DeePC
            if ensemble is None:
                raise ValueError("mpc_pool needs the ensemble's data sets: build_controllers(..., "
                                 "ensemble=ensemble_data(settings))")
            sets = deepc_data_sets(data, ensemble)
            mu, my = pooled(sets)
            info["mpc_data_sets"] = len(sets)
        else:
            mu, my = us, ys
        model = arx(mu, my, settings.arx_order, settings.arx_order, dt=plant.dt, ridge=1e-6)
        sys = model.to_state_space(minimal=True)
        ctrls["mpc"] = LinearMPC(sys, settings.horizon, Q=Q, R=settings.R_mpc,
                                 T_ini=max(settings.T_ini, sys.nstates // plant.n_outputs + 1), **common)
        val = data[-1]
        try:
            pe = prediction_error(sys, val.u, val.y, settings.horizon)
            info["mpc_validation_nrmse"] = np.asarray(pe.nrmse).tolist()
        except ValueError as exc:
            info["mpc_validation_nrmse"] = str(exc)
    if {"mpc_mfd", "nmpc"} & set(which):
        if road is None:
            raise ValueError("mpc_mfd and nmpc need the data runs' road data: build_controllers(..., road=road)")
        model = _region_model(settings, data, road, plant, names)
        info["region_model_trip_length_km"] = np.asarray(model.trip_length).tolist()
        if "mpc_mfd" in which:
            # the paper's MPC: the MFD region model linearised at (a multiple of) the critical density
            x0 = model.state_from_output(settings.mpc_mfd_density * rho_cr)
            d0 = np.mean(np.vstack([t.u[:, plant.n_inputs:] for t in data[:-1]]), axis=0)
            lin = model.linearize(x0, np.asarray(plant.u_nominal, float), d0)
            ctrls["mpc_mfd"] = LinearMPC(lin, settings.horizon, Q=Q, R=settings.R_mpc_mfd,
                                         T_ini=max(settings.T_ini, lin.nstates // plant.n_outputs + 1), **common)
        if "nmpc" in which:
            ctrls["nmpc"] = region_nmpc(model, settings.nmpc_horizon, Q=Q, R=settings.R_nmpc, objective="tts",
                                        u_min=plant.u_min, u_max=plant.u_max, hold=plant.hold,
                                        exogenous=plant.exogenous_indices, T_ini=settings.T_ini, dt=plant.dt)
    if "oracle" in which:
        # built per run: it reads the exact state and demand of the plant it controls
        ctrls["oracle"] = functools.partial(_oracle, settings=settings)
    if "gating" in which:
        # the classical perimeter-control baseline: PI on the inner density, acting on the boundary lights
        ctrls["gating"] = FeedbackGating(plant.n_inputs, plant.u_min, plant.u_max, K_P=settings.gating_kp,
                                         K_I=settings.gating_ki, output_index=names.index("inner"),
                                         input_index=list(plant.input_names).index("boundary"), horizon=settings.horizon)
    if "rule" in which:
        # a static rule: the plan shifted in proportion to the inner density's excess over the reference
        ctrls["rule"] = ExcessFeedback(plant.n_inputs, plant.u_min, plant.u_max, _rule_gains(settings, plant),
                                       output_index=names.index("inner"), horizon=settings.horizon)
        info["rule_gains"] = dict(zip(plant.input_names[:plant.n_inputs], map(float, settings.rule_gains)))
    if "none" in which:
        # the network's own fixed-time plan: the loop reads it from the plant after the reset
        ctrls["none"] = ConstantController(None, horizon=settings.horizon, T_ini=settings.T_ini)
    # the reference every tracker and the gating steer to: the critical density, or a share of it
    rho_ref = settings.reference_share * rho_cr
    info["rho_ref"] = rho_ref.tolist()
    return ctrls, rho_ref, info


def _rule_gains(settings, plant) -> tuple:
    """``settings.rule_gains``, checked against the plant's chosen inputs (ValueError naming them)."""
    names = list(plant.input_names[:plant.n_inputs])
    if settings.rule_gains is None:
        raise ValueError(f"the rule needs rule_gains: one gain per chosen input ({', '.join(names)}), e.g. "
                         f"--set rule_gains={','.join(['0.01'] * len(names))}")
    if len(settings.rule_gains) != plant.n_inputs:
        raise ValueError(f"rule_gains has {len(settings.rule_gains)} gains; the plant has {plant.n_inputs} chosen "
                         f"inputs ({', '.join(names)})")
    return settings.rule_gains


def monitor_outputs(settings, names) -> list:
    """Indices of ``settings.monitor``'s regions among ``names`` (ValueError naming an unknown one)."""
    unknown = [r for r in settings.monitor if r not in names]
    if unknown:
        raise ValueError(f"monitor: {', '.join(unknown)} not among the regions {list(names)}")
    return [list(names).index(r) for r in settings.monitor]


def watched(settings, ctrl, held_out, names):
    """``ctrl`` under a :class:`~toolbox.monitor.PredictionMonitor` of ``settings.monitor``'s regions,
    their errors scaled by those on the held-out data run; returns ``(monitor, info)``."""
    outputs = monitor_outputs(settings, names)
    scale = held_out_rms(ctrl, held_out, settings.monitor_ahead)[outputs]
    if not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError(f"monitor: DeePC's errors on the held-out data run are {scale.tolist()} for "
                         f"{list(settings.monitor)}; the watch needs positive ones")
    monitor = PredictionMonitor(ctrl, outputs, scale, ahead=settings.monitor_ahead, drift=settings.monitor_drift,
                                threshold=settings.monitor_threshold, side="above",
                                names=[f"the {r} region's density" for r in settings.monitor])
    return monitor, {"regions": list(settings.monitor), "ahead": settings.monitor_ahead, "scale": scale.tolist(),
                     "drift": settings.monitor_drift, "threshold": settings.monitor_threshold}


def _region_model(settings, data, road, plant, names):
    """The MFD region model of the lattice fitted to the training runs (``mpc_mfd``, ``nmpc``).

    Its production uses a polynomial fit of each region's MFD (degree ``mfd_degree``), smooth
    for the solvers, whatever method gives the critical density.
    """
    from identification.mfd_model import fit_region_model, lattice_structure

    poly = fit_lattice_mfd(road, names, settings.mfd_degree, "polynomial", aggregate=settings.density_aggregate)
    mi = plant.n_inputs
    lane = [road["region_lane_km"][r] for r in names]
    return fit_region_model([t.u[:, :mi] for t in data[:-1]], [t.u[:, mi:] for t in data[:-1]],
                            [t.y for t in data[:-1]], [poly[r] for r in names], lane, plant.dt,
                            lattice_structure(), np.asarray(plant.u_nominal, float))


def _oracle(plant, settings):
    from .oracle import OracleController

    return OracleController(plant, settings.oracle_horizon, R=settings.oracle_R, objective="tts")


def deepc_validation_error(ctrl: DeePC, traj, horizon):
    """Multi-step (open-loop, ``horizon`` samples) prediction NRMSE of DeePC on a held-out run."""
    Ti = ctrl.T_ini
    errs, ys = [], []
    for k in range(Ti, len(traj.y) - horizon, horizon):
        # the data-driven predictor: minimise the regularised fit with u fixed to the recorded inputs
        uf = traj.u[k:k + horizon]
        res = ctrl.predict(traj.u[k - Ti:k], traj.y[k - Ti:k], uf)  # the regularised predictor
        if res is not None:
            errs.append(res - traj.y[k:k + horizon])
            ys.append(traj.y[k:k + horizon])
    if not errs:
        return None
    e, y = np.vstack(errs), np.vstack(ys)
    return (np.sqrt(np.mean(e ** 2, axis=0)) / np.maximum(np.std(y, axis=0), 1e-12)).tolist()


# -- 4. runs ----------------------------------------------------------------------
def run_scenario(settings, scenario, ctrls, rho_cr, out=None):
    """Run every controller on one scenario.

    Every controller is given the input reference of :func:`input_reference` (the plan, or the
    plan with the gates at ``settings.gate_reference``) and the input bounds of
    :func:`input_bounds` (the plant's box, or with ``settings.plan_floor`` a floor at the plan and
    with ``settings.plan_hold`` the plan itself);
    no control (``"none"``) always runs the plan itself.

    Parameters
    ----------
    settings : LatticeSettings
        The settings (they select the case study).
    scenario : str
        One of the study's scenarios.
    ctrls : dict
        Controller name (:data:`CONTROLLERS`) -> controller (or a factory taking the plant).
    rho_cr : array_like
        The output reference: each region's critical density times ``settings.reference_share``
        (the reference :func:`build_controllers` returns).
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
        plant = study.make_plant(settings, scenario, settings.seed, out_dir=keep)
        if not hasattr(ctrl, "solve"):  # a factory of a controller that needs its own plant (the oracle)
            ctrl = ctrl(plant)
        until_done = settings.duration is None
        steps = int(np.floor((settings.cap if until_done else settings.duration) / plant.dt + 1e-9))
        # an ensemble's disagreement on the inputs it chose, per solve (a watch forwards `spreads`)
        spread = {} if getattr(ctrl, "spreads", None) is not None else None
        t0 = time.perf_counter()
        try:
            # no control runs the plan whatever reference the controllers are given
            u_ref = "nominal" if name == "none" else input_reference(settings)
            rec = closed_loop(plant, ctrl, steps, rho_cr, u_ref=u_ref, apply=1, seed=settings.seed,
                              progress=settings.progress, until_done=until_done, on_step=_stop_point,
                              u_bounds=None if name == "none" else input_bounds(settings),
                              on_solve=None if spread is None else functools.partial(_record_spread, spread))
            metrics = plant.finish()  # on until empty or the plant's cap (the study sets it from settings.cap)
            road = plant.road_data()
        finally:
            plant.close()
            if keep is not None:
                keep_run_files(keep)
        metrics = dict(metrics)
        st = rec.solve_times * 1e3 if name != "none" else np.zeros(0)
        metrics["solve_time_median_ms"] = float(np.median(st)) if st.size else 0.0
        metrics["solve_time_max_ms"] = float(np.max(st)) if st.size else 0.0
        metrics["solver_failures"] = int(rec.failures)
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
    """The runs of :func:`run_scenarios` in the order they start: no control first, then each
    controller in turn, every scenario of one controller before the next controller.

    No control is the one run nothing meters: in a congested scenario it runs longest (the main
    job's congested no-control run takes about twice a controller's), so it starts first and the
    shorter runs fill the other processes around it. An empty ``controllers`` gives one run per
    scenario with none (``run_scenario`` then runs nothing).
    """
    names = sorted(controllers, key=lambda n: n != "none") or [None]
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
    # in the children too, which then end at their first sample (:func:`_stop_point`) and report it
    results = fork_map(one, runs, fork_jobs(settings.jobs, len(runs)), check=_stop_point, label="run",
                       hint="run with --set jobs=1 to keep every run in this process")
    got = {scen: {} for scen in scenarios}
    for (scen, _), res in zip(runs, results):
        got[scen].update(res)
    order = [CONTROLLER_KEYS[n] for n in ctrls]
    return {scen: {k: got[scen][k] for k in sorted(got[scen], key=lambda k: order.index(k) if k in order
                                                  else len(order))} for scen in scenarios}


STOP = {"requested": False}
"""Set by a signal handler (the CLI's SIGTERM handler) when the run must stop: :func:`run_folder`
then refuses to replace the output even if the ``SystemExit`` was swallowed on the way (Python
ignores exceptions raised in some callbacks, e.g. at-fork handlers and finalisers)."""


def _stop_point(k=None, plant=None) -> None:
    """``closed_loop``'s ``on_step`` (and a check between stages): end the run when a stop was requested.

    The SIGTERM's ``SystemExit`` can be raised inside a controller's CasADi call, which turns it
    into another exception (SWIG's ``NotImplementedError``), and ``closed_loop`` counts that as
    a failed solve and goes on. A scenario worker stopped by its pool then ran its whole
    scenario before exiting, and the stopped run waited for it (a CI run took over 60 s).
    """
    if STOP["requested"]:
        raise SystemExit(128 + signal.SIGTERM)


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
                         "gates_only=True only deepc, mpc, gating and none run")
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
        m, p = probe.n_inputs + probe.n_exogenous, probe.n_outputs
        demand = getattr(probe.plant, "demand", None)
        reference = input_reference(settings)
        if callable(reference):
            reference(probe)  # a gate reference outside the gates' bounds fails now
        _input_indices(settings, probe)  # a plan_floor input the controllers do not have fails now
        _input_indices(settings, probe, "plan_hold")
        monitor_outputs(settings, region_names(probe))  # a watched region the study lacks fails now
        if "rule" in controllers:
            _rule_gains(settings, probe)  # no gains, or not one per chosen input, fails now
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
    :class:`toolbox.rule.ExcessFeedback`, with ``settings.rule_gains``), ``"mpc_mfd"``, ``"nmpc"``
    and ``"oracle"`` (a study with the plant's own equations).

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
