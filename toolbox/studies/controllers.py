"""Step 3 of the pipeline: the controllers to compare, built from the data runs and the MFD fits.

:func:`build_controllers` gives every controller the same cost, constraints and horizon (the
trackers: DeePC, the ARX MPC, the MFD-model MPC), or its own law (the gating, the static rule,
no control); :data:`CONTROLLERS` names them, :data:`CONTROLLER_KEYS` their keys in the results.
"""
from __future__ import annotations

import functools

import numpy as np

from identification.sysid import arx, prediction_error

from ..deepc import DeePC
from ..gating import FeedbackGating
from ..loop import ConstantController
from ..monitor import PredictionMonitor
from ..mpc import LinearMPC
from ..nmpc import region_nmpc
from ..regime import RegimeDeePC
from ..rule import ExcessFeedback
from .data import data_settings
from .mfd_fits import fit_lattice_mfd, region_names
from .predictions import deepc_data_sets, deepc_options, held_out_rms, pooled, study_deepc

__all__ = ["CONTROLLERS", "CONTROLLER_KEYS", "JAM_DENSITY", "MFD_MODEL_CONTROLLERS", "TRACKERS", "build_controllers",
           "unused_references", "monitor_outputs", "PLAN_RUNS", "TWIN_SEED_OFFSET", "watched", "rule_gains", "deepc_validation_error"]

JAM_DENSITY = 1000.0 / 7.5  # veh/km per lane
CONTROLLER_KEYS = {"none": "no_control", "mpc": "mpc", "deepc": "deepc", "gating": "gating", "mpc_mfd": "mpc_mfd",
                   "nmpc": "nmpc", "oracle": "oracle", "rule": "rule", "twin": "no_control_twin"}
CONTROLLERS = ("deepc", "mpc", "none", "gating", "mpc_mfd", "nmpc", "oracle", "rule", "twin")
PLAN_RUNS = ("none", "twin")
"""The controllers that run the network's own plan: no control, and its twin."""
TWIN_SEED_OFFSET = 100_000
"""What the twin (``"twin"``) adds to ``settings.sim_seed_offset``: no control on the same trips
with another draw of the simulator's own randomness. Its difference from no control is what the
simulator's chaos alone gives, the floor under any controller's paired difference. (A scenario
run at a demand scale that is not a whole number lets SUMO's ``--seed`` choose which of its
vehicles run: there the twin's vehicles differ too. Each run records its ``sim_seed``.)"""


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

    ``road`` (the data runs' road data of :func:`~toolbox.studies.data.collect_data`) is needed by the controllers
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
        ctrls["rule"] = ExcessFeedback(plant.n_inputs, plant.u_min, plant.u_max, rule_gains(settings, plant),
                                       output_index=names.index("inner"), horizon=settings.horizon)
        info["rule_gains"] = dict(zip(plant.input_names[:plant.n_inputs], map(float, settings.rule_gains)))
    for name in (n for n in PLAN_RUNS if n in which):
        # the network's own fixed-time plan: the loop reads it from the plant after the reset
        ctrls[name] = ConstantController(None, horizon=settings.horizon, T_ini=settings.T_ini)
    # the reference every tracker and the gating steer to: the critical density, or a share of it
    rho_ref = settings.reference_share * rho_cr
    info["rho_ref"] = rho_ref.tolist()
    return ctrls, rho_ref, info


def rule_gains(settings, plant) -> tuple:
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
