"""The controllers' inputs in a run: their reference, their bounds, the inputs held at the plan.

The pipeline gives every controller but no control the input reference of
:func:`input_reference` (the plan, or the gates at ``gate_reference``) and the bounds of
:func:`input_bounds` (the plant's box, within ``plan_band`` of the plan, a floor at the plan for
``plan_floor``'s inputs, the plan itself for ``plan_hold``'s), read from the plant after its reset. :func:`hold_unsigned_inputs`
adds to ``plan_hold`` the inputs whose lever the data runs do not sign (``hold_unsigned``).
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from .data import unsigned_inputs

__all__ = ["input_reference", "input_bounds", "hold_unsigned_inputs"]

log = logging.getLogger(__name__)


def input_reference(settings):
    """The input reference of a run (``closed_loop``'s ``u_ref``): the plan, or with
    ``settings.gate_reference`` the plan with the gates (the ``boundary`` group) at that ratio.

    Parameters
    ----------
    settings : LatticeSettings
        The settings.

    Returns
    -------
    str or callable
        ``"nominal"``, or a function of the (reset) plant returning its reference ``(m_c,)``.
    """
    g = settings.gate_reference
    if g is None:
        return "nominal"

    def gates_at(plant):
        names = list(plant.input_names)
        if "boundary" not in names:
            raise ValueError(f"gate_reference needs an input named 'boundary' (the gates); the plant's inputs "
                             f"are {names}")
        u = np.asarray(plant.u_nominal, dtype=float).copy()
        i = names.index("boundary")
        if not plant.u_min[i] <= g <= plant.u_max[i]:
            raise ValueError(f"gate_reference {g:g} is outside the gates' bounds [{plant.u_min[i]:g}, "
                             f"{plant.u_max[i]:g}]")
        u[i] = g
        return u
    return gates_at


def _input_indices(settings, plant, field: str = "plan_floor") -> list:
    """Indices of the inputs named by ``settings.plan_floor`` (or another field, ``plan_hold``)
    among the plant's (ValueError naming an unknown one)."""
    names = list(plant.input_names)
    wanted = getattr(settings, field)
    unknown = [g for g in wanted if g not in names]
    if unknown:
        raise ValueError(f"{field}: {', '.join(unknown)} not among the controllers' inputs {names}"
                         + (" (gates_only leaves the interior lights at their plan)" if settings.gates_only else ""))
    return [names.index(g) for g in wanted]


def input_bounds(settings):
    """The controllers' input bounds of a run (``closed_loop``'s ``u_bounds``): None (the plant's
    box), or the box narrowed to ``settings.plan_band`` either side of the plan, with the lower
    bounds of ``settings.plan_floor``'s inputs at the plan and both bounds of
    ``settings.plan_hold``'s at the plan.

    Parameters
    ----------
    settings : LatticeSettings
        The settings.

    Returns
    -------
    None or callable
        None, or a function of the (reset) plant returning ``(u_min, u_max)``, each ``(m_c,)``.
    """
    if not settings.plan_floor and not settings.plan_hold and settings.plan_band is None:
        return None

    def at_plan(plant):
        lo, hi = np.asarray(plant.u_min, dtype=float).copy(), np.asarray(plant.u_max, dtype=float).copy()
        plan = np.clip(np.asarray(plant.u_nominal, dtype=float), lo, hi)
        if settings.plan_band is not None:
            lo, hi = np.maximum(lo, plan - settings.plan_band), np.minimum(hi, plan + settings.plan_band)
        for i in _input_indices(settings, plant):
            lo[i] = plan[i]
        for i in _input_indices(settings, plant, "plan_hold"):
            lo[i] = hi[i] = plan[i]
        return lo, hi
    return at_plan


def hold_unsigned_inputs(settings, gains, region: str):
    """``settings`` with ``plan_hold`` extended, under ``settings.hold_unsigned``, by the inputs
    whose effect on ``region``'s density ``gains`` (:func:`~toolbox.studies.data.data_gains`)
    leave unsigned; unchanged otherwise (also when the gains could not be fitted: then no input
    is held, and the run's warning says why)."""
    if not settings.hold_unsigned or not isinstance(gains, dict):
        return settings
    held = tuple(dict.fromkeys(settings.plan_hold + tuple(unsigned_inputs(gains, region))))
    log.info("hold_unsigned: the controllers hold %s at the plan", ", ".join(held) if held else "no input")
    return dataclasses.replace(settings, plan_hold=held)
