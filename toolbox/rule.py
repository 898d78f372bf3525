"""A static rule: the input reference shifted in proportion to one output's excess over its reference.

::

    u(k) = u_ref + K max(0, y_o(k-1) - y_ref_o)

clipped to ``[u_min, u_max]``, with one gain per chosen input (any sign: a negative gain on
the boundary lights closes the gates as the protected region fills, the classical perimeter
rule; a positive one opens them). It needs no model, no data and no memory, only the last
measured output and the reference: a baseline for what a predictive controller does beyond a
fixed response to the density. :func:`fit_gains` finds the gains that best reproduce a
recorded controller's inputs (least squares through the origin), so that a rule can be
distilled from, e.g., DeePC's closed-loop runs on tuning seeds and compared with it on others.

:class:`ExcessFeedback` implements the :class:`~toolbox.controller.Controller` protocol of
:func:`toolbox.closed_loop`.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .controller import ControlResult, keyword_options
from .gating import OutputFeedback
from .validation import as_array

__all__ = ["ExcessFeedback", "fit_gains"]


class ExcessFeedback(OutputFeedback):
    """Shift the input reference by ``gains`` times one output's excess over its reference.

    Parameters
    ----------
    n_inputs : int
        Number of chosen inputs (the columns of ``u_ini`` before the exogenous ones).
    u_min, u_max : array_like
        Bounds of the chosen inputs, ``(n_inputs,)``.
    gains : array_like
        ``(n_inputs,)`` finite gains, input units per output unit above the reference (any
        sign; zero leaves an input at its reference).
    output_index : int
        Index of the output whose excess is read (e.g. the protected region's density).
    horizon : int
        Length of the returned plans (the loop applies the first row).
    dt : float, optional
        Sampling time (s) the gains were found for; None (default): unitless.

    Attributes
    ----------
    gains : numpy.ndarray
    T_ini : int
        1: the last output is read.
    m, p : None
        The controller reads one output and passes the exogenous inputs through.
    dt : float or None

    Raises
    ------
    ValueError
        On gains of the wrong length or not finite, a bad bound, index or horizon.
    TypeError
        On an unknown keyword.
    """

    T_ini = 1

    @keyword_options
    def __init__(self, n_inputs: int, u_min: ArrayLike, u_max: ArrayLike, gains: ArrayLike, output_index: int = 0,
                 horizon: int = 1, *, dt: float | None = None):
        self._init_feedback(n_inputs, u_min, u_max, output_index, horizon, dt)
        k = np.asarray(gains, dtype=float).reshape(-1) if np.ndim(gains) <= 1 else None
        if k is None or k.size != self.m_c or not np.all(np.isfinite(k)):
            raise ValueError(f"gains must be {self.m_c} finite numbers (one per chosen input), got {gains!r}")
        self.gains = k

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None) -> ControlResult:
        """The reference shifted by the last output's excess.

        Parameters
        ----------
        u_ini : array_like
            Last inputs ``(T, m)`` (unused but for its shape: the rule has no memory).
        y_ini : array_like
            Last outputs ``(T, p)`` with ``T >= 1``; the last row is read.
        y_ref : array_like
            Output reference ``(p,)`` or ``(horizon, p)`` (its first row is used).
        u_ref : array_like
            The input reference the rule shifts (``(n_inputs,)`` or ``(horizon, n_inputs)``; the
            first row is used, exogenous columns ignored), e.g. the fixed-time plan.
        d : array_like, optional
            Forecast of the exogenous inputs, appended to the plan as the other controllers do.

        Returns
        -------
        ControlResult
            The plan ``u`` ``(horizon, n_inputs + n_exogenous)``; nothing is predicted.

        Raises
        ------
        ValueError
            On windows of the wrong shape, NaN, a reference missing for the output, or no ``u_ref``.
        """
        ui, yi = np.asarray(u_ini, dtype=float), np.asarray(y_ini, dtype=float)
        if ui.ndim != 2 or ui.shape[0] < 1 or ui.shape[1] < self.m_c:
            raise ValueError(f"u_ini must have shape (T, >= {self.m_c}), got {np.shape(u_ini)}")
        if yi.ndim != 2 or yi.shape[0] < 1 or yi.shape[1] <= self.output_index:
            raise ValueError(f"y_ini must have shape (T >= 1, > {self.output_index}), got {np.shape(y_ini)}")
        yi = as_array(yi, yi.shape, "y_ini")
        ref = self._output_reference(y_ref)
        if u_ref is None:
            raise ValueError("ExcessFeedback shifts an input reference: give u_ref (e.g. the fixed-time plan)")
        ur = self._input_reference(u_ref)
        if ur.size < self.m_c or not np.all(np.isfinite(ur)):
            raise ValueError(f"u_ref must give {self.m_c} finite chosen inputs, got {u_ref!r}")
        excess = max(0.0, float(yi[-1, self.output_index]) - ref)
        return self._result(ur + self.gains * excess, d, "rule")


def fit_gains(excess: ArrayLike, du: ArrayLike) -> np.ndarray:
    """The gains of :class:`ExcessFeedback` that best reproduce recorded input moves.

    Least squares through the origin, per input: ``gains_j = sum(e du_j) / sum(e^2)``.

    Parameters
    ----------
    excess : array_like
        ``(T,)`` the output's excess over its reference that each move answered
        (``max(0, y(k-1) - y_ref)``; samples below the reference count as zero excess).
    du : array_like
        ``(T, m)`` the recorded inputs minus their reference, at the same samples.

    Returns
    -------
    numpy.ndarray
        ``(m,)``.

    Raises
    ------
    ValueError
        On shapes that do not match, NaN, a negative excess, or no sample above the reference.
    """
    e = np.asarray(excess, dtype=float).reshape(-1)
    e = as_array(e, (e.size, 1), "excess")[:, 0]
    du = np.asarray(du, dtype=float)
    du = du.reshape(-1, 1) if du.ndim == 1 else du
    if du.ndim != 2 or du.shape[0] != e.size:
        raise ValueError(f"du must have shape ({e.size}, m), one row per excess sample, got {du.shape}")
    du = as_array(du, du.shape, "du")
    if np.any(e < 0):
        raise ValueError("excess must be non-negative (max(0, y - y_ref))")
    if not np.any(e > 0):
        raise ValueError("no sample has the output above its reference: the moves say nothing of a gain")
    return (e @ du) / float(e @ e)
