"""The one controller interface: :class:`Controller` (a typed protocol) and :class:`ControlResult`.

Every controller of the toolbox (:class:`~toolbox.DeePC`, :class:`~toolbox.LinearMPC`,
:class:`~toolbox.NonlinearMPC`, :class:`~toolbox.FeedbackGating`, :class:`~toolbox.ExcessFeedback`,
:class:`~toolbox.ConstantController`) satisfies :class:`Controller`, and so may any
user-written one: :func:`toolbox.closed_loop` needs nothing else. The check is
structural (``isinstance(c, Controller)`` tests that the attributes and ``solve``
exist; their types are for the reader and the type checker)::

    class Controller(Protocol):
        dt: float | None      # sampling time (s); None: unitless (no check against the plant)
        m: int | None         # inputs, chosen and exogenous (None: not known to the controller)
        p: int | None         # outputs (None: not known to the controller)
        T_ini: int            # samples of the past window solve() needs
        horizon: int          # rows of the plan solve() returns

        def solve(self, u_ini, y_ini, y_ref, u_ref=None, d=None) -> ControlResult: ...

A controller may take more keyword arguments in ``solve`` after these five (e.g.
``x0`` and ``u_prev`` of the model-based ones) and return a subclass of
:class:`ControlResult` (:class:`~toolbox.predictive.PredictiveResult` adds the
slack and DeePC's ``g``).

Two methods are optional: ``reset()`` (forget the warm start; :func:`toolbox.closed_loop` calls
it after the plant's reset) and ``set_input_bounds(u_min, u_max)``, which changes the chosen
inputs' bounds for the solves to come and returns the ones it replaced
(:meth:`toolbox.predictive.PredictiveController.set_input_bounds`): ``closed_loop(...,
u_bounds=...)`` needs it, e.g. for a floor at a plan known only once the plant has started. Every
controller of the toolbox but :class:`~toolbox.ConstantController` has it.
"""
from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass
from typing import Callable, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["Controller", "ControlResult", "CONTROLLER_ATTRIBUTES", "keyword_options"]

CONTROLLER_ATTRIBUTES = ("dt", "m", "p", "T_ini", "horizon")
"""The attributes of :class:`Controller`, besides ``solve``."""


@dataclass
class ControlResult:
    """What a controller's ``solve`` returns.

    Attributes
    ----------
    u : numpy.ndarray
        The plan, ``(horizon, m)``: chosen inputs and the exogenous columns (equal to the
        forecast ``d``) in the controller's input order. Only its first rows are applied.
    success : bool
        True when ``u`` is usable; a failed solve is never to be applied.
    status : str
        Why (the solver's return status, or the controller's own word).
    solve_time : float
        Wall time of the solve in seconds.
    y : numpy.ndarray or None
        Predicted outputs ``(horizon, p)``; None for controllers that predict nothing.
    cost : float or None
        Optimal objective value; None for controllers that optimise nothing.
    iterations : int or None
        Solver iterations, when reported.
    """

    u: np.ndarray
    success: bool
    status: str
    solve_time: float
    y: np.ndarray | None = None
    cost: float | None = None
    iterations: int | None = None


@runtime_checkable
class Controller(Protocol):
    """The controller protocol of :func:`toolbox.closed_loop` (see the module docstring).

    Attributes
    ----------
    dt : float or None
        Sampling time in seconds the controller was designed for; None when unitless
        (the closed loop then does not compare it with the plant's).
    m : int or None
        Number of inputs ``solve`` expects in ``u_ini`` (chosen and exogenous); None when
        the controller does not know it (e.g. :class:`~toolbox.ConstantController`).
    p : int or None
        Number of outputs; None when the controller does not know it.
    T_ini : int
        Length of the past window ``(u_ini, y_ini)`` that ``solve`` needs.
    horizon : int
        Number of rows of the plan ``solve`` returns.
    """

    dt: float | None
    m: int | None
    p: int | None
    T_ini: int
    horizon: int

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None) -> ControlResult:
        """Plan the inputs over the horizon from the past window.

        Parameters
        ----------
        u_ini : array_like
            Last ``T_ini`` inputs ``(T_ini, m)`` (exogenous columns as measured).
        y_ini : array_like
            Last ``T_ini`` outputs ``(T_ini, p)``.
        y_ref : array_like
            Output reference ``(horizon, p)`` or ``(p,)``.
        u_ref : array_like, optional
            Input reference.
        d : array_like, optional
            Forecast of the exogenous inputs ``(horizon, n_exogenous)``.

        Returns
        -------
        ControlResult
        """


F = TypeVar("F", bound=Callable)


def keyword_options(init: F) -> F:
    """Decorate a constructor so that an unknown keyword names the valid options.

    Python's own error (``got an unexpected keyword argument``) does not say what the valid
    keywords are; this raises a TypeError that does. The signature is unchanged
    (``inspect.signature`` follows the wrapper to ``init``).

    Parameters
    ----------
    init : callable
        An ``__init__`` without ``**kwargs``.

    Returns
    -------
    callable
        The checked constructor.
    """
    params = inspect.signature(init).parameters
    names = set(params) - {"self"}
    options = [n for n, prm in params.items() if prm.kind is inspect.Parameter.KEYWORD_ONLY]
    owner = init.__qualname__.rsplit(".", 1)[0]

    @functools.wraps(init)
    def checked(self, *args, **kwargs):
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise TypeError(f"{owner}: unknown option(s) {', '.join(unknown)}; valid options: {', '.join(options)}")
        return init(self, *args, **kwargs)

    return checked  # type: ignore[return-value]


def held_plan(u: ArrayLike, horizon: int, d: ArrayLike | None = None) -> np.ndarray:
    """The chosen inputs ``u`` ``(m_c,)`` held over ``horizon`` rows, with the exogenous forecast
    ``d`` (``(horizon, n_exogenous)``, or None) appended as columns: the plan of a controller that
    predicts nothing."""
    plan = np.tile(np.asarray(u, dtype=float), (horizon, 1))
    if d is not None and np.size(d):
        plan = np.hstack([plan, np.asarray(d, dtype=float).reshape(horizon, -1)])
    return plan
