"""How well DeePC's data model predicted a run: its errors on recorded trajectories.

:func:`prediction_errors` runs DeePC's predictor (:meth:`toolbox.deepc.DeePC.predict`, the
regularised fit with the future inputs fixed; the mean of the data sets' for an ensemble) along a recorded trajectory and returns, for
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
from ..ensemble import EnsembleDeePC
from ..monitor import causal_prediction
from ..online import OnlineDeePC
from .settings import LatticeSettings

__all__ = ["deepc_options", "deepc_data_sets", "pooled", "study_deepc", "deepc_predictor", "prediction_errors", "held_out_rms",
           "chosen_inputs", "run_prediction_errors", "ENSEMBLE_FILE", "load_ensemble"]

ENSEMBLE_FILE = "data_ensemble.h5"
"""A run folder's file of the further data sets of :attr:`~LatticeSettings.deepc_ensemble` (their
runs in order, ``runs`` per set in its metadata), beside ``data.h5``."""


def deepc_options(settings: LatticeSettings) -> dict:
    """The options of the study's DeePC that its predictions depend on (its regulariser and slack)."""
    return dict(lambda_g=settings.lambda_g, g_norm="projection", lambda_y=settings.lambda_y)


def deepc_data_sets(data, ensemble=None) -> list:
    """DeePC's data sets of a run: ``[(u_data, y_data)]`` of the training runs (all but the last,
    held out) of ``data``, then of each data set of ``ensemble``
    (:func:`~toolbox.studies.data.ensemble_data`), in order."""
    sets = [list(data)] + [list(d) for d in (ensemble or [])]
    for k, runs in enumerate(sets):
        if len(runs) < 2:
            raise ValueError(f"a run's data sets hold at least two runs each (one is held out); set {k} has "
                             f"{len(runs)}")
    return [([t.u for t in runs[:-1]], [t.y for t in runs[:-1]]) for runs in sets]


def pooled(sets: list) -> tuple[list, list]:
    """``sets`` (:func:`deepc_data_sets`) as one data set: every set's trajectories, in order."""
    return [u for s in sets for u in s[0]], [y for s in sets for y in s[1]]


def study_deepc(settings: LatticeSettings, sets: list, **kw):
    """The study's DeePC on ``sets`` (:func:`deepc_data_sets`): :class:`~toolbox.DeePC` on the first
    (an :class:`~toolbox.OnlineDeePC` with :attr:`~LatticeSettings.deepc_online`), an
    :class:`~toolbox.EnsembleDeePC` on all of them with :attr:`~LatticeSettings.deepc_ensemble`,
    or one DeePC on them pooled with :attr:`~LatticeSettings.deepc_pool`. ``kw``: the costs, bounds
    and other options (:func:`deepc_options` added here)."""
    kw = dict(kw, **deepc_options(settings))
    if settings.deepc_ensemble and len(sets) != len(settings.deepc_ensemble) + 1:
        raise ValueError(f"deepc_ensemble {list(settings.deepc_ensemble)} needs one data set per seed besides the "
                         f"run's own, got {len(sets) - 1}")
    if settings.deepc_ensemble and not settings.deepc_pool:
        return EnsembleDeePC(sets, settings.T_ini, settings.horizon, risk=settings.deepc_risk, **kw)
    if settings.deepc_ensemble:  # the same data in one mosaic Hankel matrix
        return DeePC(*pooled(sets), settings.T_ini, settings.horizon, **kw)
    if settings.deepc_online:  # its data grow in the loop; it starts as the DeePC of the first set
        return OnlineDeePC(sets[0][0], sets[0][1], settings.T_ini, settings.horizon, every=settings.deepc_online, **kw)
    return DeePC(sets[0][0], sets[0][1], settings.T_ini, settings.horizon, **kw)


def deepc_predictor(settings: LatticeSettings, data, n_inputs: int, ensemble=None):
    """A DeePC with the predictor of a run's: built on the training runs (all but the last) of
    ``data`` (and of ``ensemble``'s data sets, for a run with
    :attr:`~LatticeSettings.deepc_ensemble`) with ``settings``' ``T_ini``, horizon, regulariser and
    slack (:func:`study_deepc`); the inputs past the first ``n_inputs`` are exogenous. Its costs
    are placeholders (they do not enter :meth:`~toolbox.deepc.DeePC.predict`)."""
    data = list(data)
    sets = deepc_data_sets(data, ensemble)
    m, p = data[0].u.shape[1], data[0].y.shape[1]
    if not 0 < n_inputs <= m:
        raise ValueError(f"n_inputs must be between 1 and the data's {m} inputs, got {n_inputs}")
    return study_deepc(settings, sets, Q=np.ones(p), R=1.0, exogenous=list(range(n_inputs, m)), pe_check="off")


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
        When the folder lacks ``results.json``, ``data.h5`` or ``trajectories.h5`` (or, for a run
        with ``deepc_ensemble``, :data:`ENSEMBLE_FILE`).
    """
    folder = Path(folder)
    for name in ("results.json", "data.h5", "trajectories.h5"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder} is not a run folder: it has no {name}")
    summary = json.loads((folder / "results.json").read_text())
    known = set(LatticeSettings.__dataclass_fields__)
    settings = LatticeSettings(**{k: v for k, v in summary["settings"].items() if k in known})
    data = list(load_dataset(folder / "data.h5").trajectories)
    ensemble = load_ensemble(folder) if settings.deepc_ensemble else None
    ctrl = deepc_predictor(settings, data, chosen_inputs(data[0]), ensemble)
    scale = held_out_rms(ctrl, data[-1], ahead)
    scale = np.where(scale > 0, scale, np.nan)
    runs = {}
    for traj in load_dataset(folder / "trajectories.h5").trajectories:
        e = prediction_errors(ctrl, traj, ahead) / scale
        runs[(traj.metadata.get("scenario"), traj.metadata.get("controller"))] = {
            "bias": e.mean(axis=0).tolist(), "rms": np.sqrt(np.mean(e ** 2, axis=0)).tolist(), "errors": e}
    return {"regions": list(summary["info"].get("regions", [])), "ahead": ahead, "validation_rms": scale.tolist(),
            "T_ini": settings.T_ini, "runs": runs}


def load_ensemble(folder) -> list:
    """The further data sets of a run folder with ``deepc_ensemble`` (:data:`ENSEMBLE_FILE`): one
    list of trajectories per set, in the order of the run's ``deepc_ensemble``."""
    path = Path(folder) / ENSEMBLE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{folder} is a run with deepc_ensemble but has no {ENSEMBLE_FILE} (its other data "
                                "sets)")
    ds = load_dataset(path)
    trajs, sizes = list(ds.trajectories), [int(n) for n in ds.metadata["runs"]]
    if sum(sizes) != len(trajs):
        raise ValueError(f"{path}: its metadata count {sum(sizes)} runs, the file holds {len(trajs)}")
    edges = np.cumsum([0, *sizes])
    return [trajs[a:b] for a, b in zip(edges[:-1], edges[1:])]


def chosen_inputs(traj: Trajectory) -> int:
    """The number of chosen inputs of a data run: its leading inputs of unit ``-`` (green ratios);
    the exogenous ones after them carry their unit (``veh/h``).

    Parameters
    ----------
    traj : identification.datasets.Trajectory
        A data run, with its ``input_units``.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        When the run carries no input units, or its first input is not a green ratio.
    """
    units = list(traj.input_units or [])
    if len(units) != traj.u.shape[1]:
        raise ValueError("cannot tell the data runs' chosen inputs from their exogenous ones: they carry no "
                         "input units")
    n = next((i for i, unit in enumerate(units) if unit != "-"), len(units))
    if n == 0:
        raise ValueError(f"the data runs' first input has unit {units[0]!r}: no chosen input (green ratio, unit '-')")
    return n
