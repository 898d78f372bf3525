"""How well DeePC's data model predicted a run: its errors on recorded trajectories.

:func:`prediction_errors` runs DeePC's predictor (:meth:`toolbox.deepc.DeePC.predict`, the
regularised fit with the future inputs fixed) along a recorded trajectory and returns, for
every window, the measured output minus the predicted one some samples ahead. Given the inputs
that were applied, this says whether the data model was right about what they did; it cannot
say what other inputs would have done.

:func:`run_prediction_errors` does this for a run folder of ``deepc-traffic lattice`` or
``city`` (its ``data.h5``, ``trajectories.h5`` and ``results.json``): it rebuilds the predictor
of the run's DeePC from the run's own data and settings (:func:`deepc_predictor`), and scales
each region's errors by those on the held-out data run. ``examples/closed_loop_predictions.py``
prints them.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from identification.datasets import Trajectory, load_dataset

from ..deepc import DeePC
from ..monitor import causal_prediction
from .settings import LatticeSettings

__all__ = ["deepc_options", "deepc_predictor", "prediction_errors", "held_out_rms", "run_prediction_errors"]


def deepc_options(settings: LatticeSettings) -> dict:
    """The options of the study's DeePC that its predictions depend on (its regulariser and slack)."""
    return dict(lambda_g=settings.lambda_g, g_norm="projection", lambda_y=settings.lambda_y)


def deepc_predictor(settings: LatticeSettings, data, n_inputs: int) -> DeePC:
    """A DeePC with the predictor of a run's: built on the training runs (all but the last) of
    ``data`` with ``settings``' ``T_ini``, horizon, regulariser and slack; the inputs past the
    first ``n_inputs`` are exogenous. Its costs are placeholders (they do not enter
    :meth:`~toolbox.deepc.DeePC.predict`)."""
    data = list(data)
    if len(data) < 2:
        raise ValueError(f"a run's data hold at least two runs (one is held out), got {len(data)}")
    m, p = data[0].u.shape[1], data[0].y.shape[1]
    if not 0 < n_inputs <= m:
        raise ValueError(f"n_inputs must be between 1 and the data's {m} inputs, got {n_inputs}")
    return DeePC([t.u for t in data[:-1]], [t.y for t in data[:-1]], settings.T_ini, settings.horizon,
                 Q=np.ones(p), R=1.0, exogenous=list(range(n_inputs, m)), pe_check="off",
                 **deepc_options(settings))


def prediction_errors(ctrl: DeePC, traj: Trajectory, ahead: int = 1) -> np.ndarray:
    """Measured minus predicted outputs ``ahead`` samples on, along a recorded trajectory.

    For every window start ``k`` (from ``ctrl.T_ini`` to ``len(y) - ahead``), the predictor is
    given the ``T_ini`` samples before ``k`` and the recorded inputs ``u[k:k + ahead]``, the
    horizon's later ones held (:func:`toolbox.monitor.causal_prediction`, what
    :class:`toolbox.monitor.PredictionMonitor` compares in the loop); the error is
    ``y[k + ahead - 1]`` minus its prediction.

    Parameters
    ----------
    ctrl : toolbox.deepc.DeePC
        The predictor (its :meth:`~toolbox.deepc.DeePC.predict`).
    traj : identification.datasets.Trajectory
        The recorded run (inputs with the exogenous columns, as the predictor's data).
    ahead : int
        Samples ahead, from 1 (the sample the first input acts on) to ``ctrl.horizon``.

    Returns
    -------
    numpy.ndarray
        ``(windows, p)``, time-major.

    Raises
    ------
    ValueError
        For ``ahead`` outside ``1..horizon``, a trajectory of the wrong width, or one too short
        for a single window.
    """
    T_ini, horizon = ctrl.T_ini, ctrl.horizon
    if isinstance(ahead, bool) or not isinstance(ahead, (int, np.integer)) or not 1 <= ahead <= horizon:
        raise ValueError(f"ahead must be an integer from 1 to the horizon {horizon}, got {ahead!r}")
    u, y = np.asarray(traj.u, dtype=float), np.asarray(traj.y, dtype=float)
    if u.ndim != 2 or u.shape[1] != ctrl.m or y.ndim != 2 or y.shape[1] != ctrl.p:
        raise ValueError(f"the trajectory has {u.shape} inputs and {y.shape} outputs; the predictor takes "
                         f"(T, {ctrl.m}) and (T, {ctrl.p})")
    starts = range(T_ini, len(y) - ahead + 1)
    if not len(starts):
        raise ValueError(f"a trajectory of {len(y)} samples is too short for one window of T_ini + ahead = "
                         f"{T_ini + ahead}")
    return np.array([y[k + ahead - 1] - causal_prediction(ctrl.predict, T_ini, horizon, u, y, k, ahead)
                     for k in starts])


def held_out_rms(ctrl: DeePC, traj: Trajectory, ahead: int = 1) -> np.ndarray:
    """The RMS of :func:`prediction_errors` along ``traj`` (e.g. the held-out data run), per
    output, ``(p,)``: the scale the errors of a closed-loop run are read in."""
    return np.sqrt(np.mean(prediction_errors(ctrl, traj, ahead) ** 2, axis=0))


def run_prediction_errors(folder, ahead: int = 1) -> dict:
    """DeePC's prediction errors on every closed-loop run of a run folder.

    Parameters
    ----------
    folder : str or os.PathLike
        A run folder of ``deepc-traffic lattice`` or ``city`` (or of a sweep's ``runs/``).
    ahead : int
        Samples ahead (1 to the run's horizon).

    Returns
    -------
    dict
        ``regions`` (the outputs' names), ``ahead``, ``validation_rms`` (per region, the RMS
        error on the held-out data run) and ``runs``: per ``(scenario, controller)`` the
        ``bias`` (mean error) and ``rms``, both per region and in units of ``validation_rms``,
        and ``errors``, the scaled errors themselves (``(windows, regions)``, the window starting
        at sample ``T_ini + i`` in row ``i``). A positive bias: the measured density above the
        prediction.

    Raises
    ------
    FileNotFoundError
        When the folder lacks ``results.json``, ``data.h5`` or ``trajectories.h5``.
    """
    folder = Path(folder)
    for name in ("results.json", "data.h5", "trajectories.h5"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder} is not a run folder: it has no {name}")
    summary = json.loads((folder / "results.json").read_text())
    known = set(LatticeSettings.__dataclass_fields__)
    settings = LatticeSettings(**{k: v for k, v in summary["settings"].items() if k in known})
    data = list(load_dataset(folder / "data.h5").trajectories)
    ctrl = deepc_predictor(settings, data, _chosen_inputs(data[0]))
    scale = held_out_rms(ctrl, data[-1], ahead)
    scale = np.where(scale > 0, scale, np.nan)
    runs = {}
    for traj in load_dataset(folder / "trajectories.h5").trajectories:
        e = prediction_errors(ctrl, traj, ahead) / scale
        runs[(traj.metadata.get("scenario"), traj.metadata.get("controller"))] = {
            "bias": e.mean(axis=0).tolist(), "rms": np.sqrt(np.mean(e ** 2, axis=0)).tolist(), "errors": e}
    return {"regions": list(summary["info"].get("regions", [])), "ahead": ahead, "validation_rms": scale.tolist(),
            "T_ini": settings.T_ini, "runs": runs}


def _chosen_inputs(traj: Trajectory) -> int:
    """The chosen inputs of a data run: its leading inputs of unit ``-`` (green ratios); the
    exogenous ones after them carry their unit (``veh/h``)."""
    units = list(traj.input_units or [])
    if len(units) != traj.u.shape[1]:
        raise ValueError("cannot tell the data runs' chosen inputs from their exogenous ones: they carry no "
                         "input units")
    n = next((i for i, unit in enumerate(units) if unit != "-"), len(units))
    if n == 0:
        raise ValueError(f"the data runs' first input has unit {units[0]!r}: no chosen input (green ratio, unit '-')")
    return n
