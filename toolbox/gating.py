"""Feedback gating: the classical perimeter-control baseline (a PI regulator on one region's density).

Keyvan-Ekbatani, Kouvelas, Papamichail & Papageorgiou (2012), "Exploiting the
fundamental diagram of urban networks for feedback-based gating", Transportation
Research Part B 46(10), regulate the vehicles in a protected region at the critical
value of its MFD with a PI controller in velocity form. Here the regulated output is
a region's density ``rho`` and the actuated input a green ratio ``lambda`` (e.g. the
share of green given to the flows entering the region)::

    lambda(k) = lambda(k-1) - K_P (rho(k) - rho(k-1)) + K_I (rho_ref - rho(k))

clipped to ``[u_min, u_max]`` (the clipping is the anti-windup of the velocity form).
It needs no model and no data, only the measured density and the reference: a
feedback baseline against which the predictive controllers' use of data and forecasts
can be judged. The other chosen inputs are held at their reference (the nominal plan).

The class implements the :class:`~toolbox.controller.Controller` protocol of
:func:`toolbox.closed_loop`.
"""
from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike

from .controller import ControlResult, held_plan, keyword_options
from .validation import as_array, as_bounds, check_bound_order, check_int, check_sampling_time, input_bounds

__all__ = ["FeedbackGating", "OutputFeedback"]


class OutputFeedback:
    """The common part of the model-free baselines: feedback on one output, inputs clipped.

    Holds the chosen inputs' bounds (changed with :meth:`set_input_bounds`), the index of the
    output read, the horizon of the plans (every row the same input) and ``dt``. Subclasses
    call :meth:`_init_feedback` and build their plans with :meth:`_result`.
    """

    m = None
    p = None

    def _init_feedback(self, n_inputs: int, u_min: ArrayLike, u_max: ArrayLike, output_index: int, horizon: int,
                       dt: float | None) -> None:
        self.m_c = m = check_int(n_inputs, "n_inputs")
        self.u_min = as_bounds(u_min, m, m, range(m), "u_min")
        self.u_max = as_bounds(u_max, m, m, range(m), "u_max")
        check_bound_order(self.u_min, self.u_max, "u")
        self.output_index = check_int(output_index, "output_index", 0)
        self.horizon = check_int(horizon, "horizon")
        self.dt = check_sampling_time(dt)

    def set_input_bounds(self, u_min: ArrayLike, u_max: ArrayLike) -> tuple:
        """Change the clipping bounds (scalars or ``(n_inputs,)``) for the steps to come and return
        the ones replaced, as :meth:`toolbox.predictive.PredictiveController.set_input_bounds`."""
        lo, hi = input_bounds(u_min, u_max, self.m_c, self.m_c, range(self.m_c))
        old = (self.u_min.copy(), self.u_max.copy())
        self.u_min, self.u_max = lo, hi
        return old

    def _output_reference(self, y_ref: ArrayLike) -> float:
        """The reference of the output read: the first row of ``y_ref`` (ValueError if missing or NaN)."""
        ref = np.asarray(y_ref, dtype=float)
        ref = ref.reshape(-1, ref.shape[-1])[0] if ref.ndim else np.array([float(ref)])
        if ref.size <= self.output_index or not np.isfinite(ref[self.output_index]):
            raise ValueError(f"y_ref must give a finite reference for output {self.output_index}, got {y_ref!r}")
        return float(ref[self.output_index])

    def _input_reference(self, u_ref: ArrayLike) -> np.ndarray:
        """The first row of an input reference (a scalar: every chosen input), up to ``n_inputs``."""
        ur = np.asarray(u_ref, dtype=float)
        ur = ur.reshape(-1, ur.shape[-1])[0] if ur.ndim else np.full(self.m_c, float(ur))
        return ur[: self.m_c].copy()

    def _result(self, u: np.ndarray, d: ArrayLike | None, status: str) -> ControlResult:
        """``u`` clipped to the bounds, held over the horizon, the forecast ``d`` appended."""
        plan = held_plan(np.clip(u, self.u_min, self.u_max), self.horizon, d)
        return ControlResult(u=plan, success=True, status=status, solve_time=0.0)


class FeedbackGating(OutputFeedback):
    """PI feedback gating of one chosen input on one output.

    Parameters
    ----------
    n_inputs : int
        Number of chosen inputs (the columns of ``u_ini`` before the exogenous ones).
    u_min, u_max : array_like
        Bounds of the chosen inputs, ``(n_inputs,)``.
    K_P : float
        Proportional gain (input units per output unit), ``>= 0``.
    K_I : float
        Integral gain (input units per output unit and sample), ``> 0``.
    output_index : int
        Index of the regulated output (e.g. the protected region's density).
    input_index : int
        Index of the actuated chosen input (e.g. the boundary green ratio).
    horizon : int
        Length of the returned plans (the loop applies the first row).
    dt : float, optional
        Sampling time (s) the gains were tuned for; None (default): unitless.
    output : int, optional
        Deprecated name of ``output_index`` (DeprecationWarning).
    input : int, optional
        Deprecated name of ``input_index`` (DeprecationWarning).

    Attributes
    ----------
    T_ini : int
        2: the last two outputs and the last applied input are used.
    m, p : None
        The controller does not know the numbers of inputs (the exogenous ones are only
        passed through) and of outputs (it reads one).
    dt : float or None
        As given.

    Raises
    ------
    ValueError
        On a bad gain, bound, index or horizon.
    TypeError
        On an unknown keyword, or an index given under both its old and its new name.
    """

    T_ini = 2

    @keyword_options
    def __init__(self, n_inputs: int, u_min: ArrayLike, u_max: ArrayLike, K_P: float, K_I: float,
                 output_index: int = 0, input_index: int = 0, horizon: int = 1, *, dt: float | None = None,
                 output: int | None = None, input: int | None = None):
        output_index = _renamed(output, "output", output_index, "output_index")
        input_index = _renamed(input, "input", input_index, "input_index")
        self._init_feedback(n_inputs, u_min, u_max, output_index, horizon, dt)
        for name, val, positive in (("K_P", K_P, False), ("K_I", K_I, True)):
            if isinstance(val, bool) or not np.isfinite(val) or val < 0 or (positive and val == 0):
                raise ValueError(f"{name} must be a finite number {'> 0' if positive else '>= 0'}, got {val!r}")
        self.K_P, self.K_I = float(K_P), float(K_I)
        if not (0 <= int(input_index) < self.m_c):
            raise ValueError(f"input_index must index one of the {self.m_c} chosen inputs, got {input_index!r}")
        self.input_index = int(input_index)

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None) -> ControlResult:
        """One PI step from the last two outputs and the last applied input.

        Parameters
        ----------
        u_ini : array_like
            Last inputs ``(T, m)`` with ``T >= 1``, chosen inputs first.
        y_ini : array_like
            Last outputs ``(T, p)`` with ``T >= 2``.
        y_ref : array_like
            Output reference ``(p,)`` or ``(horizon, p)`` (its first row is used).
        u_ref : array_like, optional
            Values of the other chosen inputs (``(n_inputs,)`` or ``(horizon, n_inputs)``;
            exogenous columns ignored); by default they keep their last values.
        d : array_like, optional
            Forecast of the exogenous inputs, appended to the plan as the other controllers do.

        Returns
        -------
        ControlResult
            The plan ``u`` ``(horizon, n_inputs + n_exogenous)``; nothing is predicted (``y`` and
            ``cost`` None).
        """
        ui, yi = np.asarray(u_ini, dtype=float), np.asarray(y_ini, dtype=float)
        if ui.ndim != 2 or ui.shape[0] < 1 or ui.shape[1] < self.m_c:
            raise ValueError(f"u_ini must have shape (T, >= {self.m_c}), got {np.shape(u_ini)}")
        if yi.ndim != 2 or yi.shape[0] < 2 or yi.shape[1] <= self.output_index:
            raise ValueError(f"y_ini must have shape (T >= 2, > {self.output_index}), got {np.shape(y_ini)}")
        ui = as_array(ui, ui.shape, "u_ini")
        yi = as_array(yi, yi.shape, "y_ini")
        ref = self._output_reference(y_ref)
        u = ui[-1, : self.m_c].copy()
        if u_ref is not None:
            u = self._input_reference(u_ref)
        rho, rho_prev = yi[-1, self.output_index], yi[-2, self.output_index]
        i = self.input_index
        u[i] = ui[-1, i] - self.K_P * (rho - rho_prev) + self.K_I * (ref - rho)
        return self._result(u, d, "gating")


def _renamed(old: int | None, old_name: str, new: int, new_name: str) -> int:
    """The value of a renamed parameter: the old name still works, with a DeprecationWarning."""
    if old is None:
        return new
    if new != 0:
        raise TypeError(f"FeedbackGating got both {old_name}= and {new_name}=; give {new_name} only")
    warnings.warn(f"FeedbackGating({old_name}=...) is deprecated: use {new_name}=", DeprecationWarning, stacklevel=4)
    return old
