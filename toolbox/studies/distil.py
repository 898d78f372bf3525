"""A static rule distilled from a controller's closed-loop runs: what it did as a function of the density.

A predictive controller's inputs in the loop can be summarised by the rule of
:class:`toolbox.rule.ExcessFeedback`: the plan shifted by a gain per input times the inner
region's density above its reference. :func:`distil_gains` fits those gains to the runs of one
controller in study run folders (``results.json`` and ``trajectories.h5``), least squares
through the origin (:func:`toolbox.rule.fit_gains`), so that the rule can run as a controller of
its own (``--controllers rule --set rule_gains=...``) on other seeds: whether the controller
does more than a fixed response to the density. Fit it on tuning seeds, compare on others.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from identification.datasets import load_dataset

from ..rule import fit_gains
from .predictions import chosen_inputs

__all__ = ["distil_gains", "distil_samples", "rule_samples"]


def rule_samples(folder, controller: str = "deepc", scenario: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The excess and input moves of one controller's runs in a run folder, sample by sample.

    The move at sample ``k`` is the applied chosen inputs minus the plan (the run's first sample,
    a warm-up on the plan); the excess is the inner density at ``k - 1`` above its reference
    (``info.rho_ref``), zero below it: what :class:`toolbox.rule.ExcessFeedback` reads at ``k``.
    Only the controlled samples count (after the warm-up of ``T_ini`` samples).

    Parameters
    ----------
    folder : str or os.PathLike
        A study run folder.
    controller : str
        The controller's key in the run (``"deepc"``, ``"mpc"``...).
    scenario : str, optional
        Only that scenario's run; None: every scenario of the folder.

    Returns
    -------
    excess : numpy.ndarray
        ``(T,)``.
    moves : numpy.ndarray
        ``(T, m_c)``.

    Raises
    ------
    FileNotFoundError
        When the folder lacks ``results.json``, ``data.h5`` or ``trajectories.h5``.
    ValueError
        When the folder has no run of that controller (and scenario).
    """
    folder = Path(folder)
    for name in ("results.json", "data.h5", "trajectories.h5"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder} is not a run folder: it has no {name}")
    summary = json.loads((folder / "results.json").read_text())
    inner = list(summary["info"]["regions"]).index("inner")
    ref = float(summary["info"]["rho_ref"][inner])
    T_ini = int(summary["settings"]["T_ini"])
    m_c = chosen_inputs(next(iter(load_dataset(folder / "data.h5").trajectories)))
    excess, moves = [], []
    for traj in load_dataset(folder / "trajectories.h5").trajectories:
        if traj.metadata.get("controller") != controller or scenario not in (None, traj.metadata.get("scenario")):
            continue
        u, y = np.asarray(traj.u, float)[:, :m_c], np.asarray(traj.y, float)[:, inner]
        start = max(T_ini, 1)
        excess.append(np.maximum(0.0, y[start - 1:-1] - ref))
        moves.append(u[start:] - u[0])
    if not excess:
        raise ValueError(f"{folder} has no run of controller {controller!r}"
                         + (f" in scenario {scenario!r}" if scenario else ""))
    return np.concatenate(excess), np.vstack(moves)


def distil_samples(folders, controller: str = "deepc", scenario: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rule_samples` of several run folders, one after the other: ``(excess, moves)``.

    Raises
    ------
    ValueError
        No folder, folders with different numbers of chosen inputs, or what :func:`rule_samples`
        raises.
    """
    folders = list(folders)
    if not folders:
        raise ValueError("no run folder given: distilling needs at least one")
    pairs = [rule_samples(f, controller, scenario) for f in folders]
    widths = {mv.shape[1] for _, mv in pairs}
    if len(widths) != 1:
        raise ValueError(f"the run folders have different numbers of chosen inputs: {sorted(widths)}")
    return np.concatenate([e for e, _ in pairs]), np.vstack([mv for _, mv in pairs])


def distil_gains(folders, controller: str = "deepc", scenario: str | None = None) -> np.ndarray:
    """The gains of :class:`toolbox.rule.ExcessFeedback` that best reproduce a controller's runs.

    Parameters
    ----------
    folders : sequence of str or os.PathLike
        Study run folders (e.g. a sweep's ``runs/*``), all of the same case study.
    controller, scenario
        As :func:`rule_samples`.

    Returns
    -------
    numpy.ndarray
        ``(m_c,)``: one gain per chosen input, in the plant's order.

    Raises
    ------
    ValueError
        What :func:`distil_samples` and :func:`toolbox.rule.fit_gains` raise.
    """
    return fit_gains(*distil_samples(folders, controller, scenario))
