"""A watch on a data-driven controller's predictions, with a fallback when they go wrong.

:class:`PredictionMonitor` wraps a controller that can predict (``predict(u_ini, y_ini, u)``,
as :meth:`toolbox.deepc.DeePC.predict`). At each solve it compares, for the outputs it watches,
the output measured ``ahead`` samples after an earlier window with what the predictor said the
inputs applied since would give (:func:`causal_prediction`: the inputs after the predicted
sample, not yet known then, held at its input). It scales each error by ``scale`` (e.g. the
predictor's RMS error on held-out data) and sums them in a one-sided CUSUM,
``S = max(0, S + z - drift)``. When ``S`` passes ``threshold`` the data model is taken to have
stopped describing the plant: the monitor logs a warning and answers with the ``fallback``
controller (by default the input reference, e.g. the network's own plan) from then on, or for
``hold`` samples, after which the CUSUM starts again from zero. :meth:`PredictionMonitor.reset`
(called by :func:`toolbox.closed_loop` before each run) clears it.

The monitor needs no help from the loop: it rebuilds the recorded samples from the overlap of
the windows it is given (:func:`window_shift`). So the windows must overlap: fewer inputs
applied per solve than ``T_ini`` (``closed_loop(..., apply=j)`` with ``j < T_ini``). A window
that shares no sample with the one before starts the record again, and the monitor warns: it
cannot compare a prediction across the gap.
"""
from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .loop import ConstantController
from .validation import check_int

__all__ = ["PredictionMonitor", "causal_prediction", "cusum", "window_shift"]

log = logging.getLogger(__name__)

SIDES = ("above", "below", "both")


def window_shift(prev_u: np.ndarray, prev_y: np.ndarray, u: np.ndarray, y: np.ndarray) -> int:
    """Samples between two initial windows of the same length: the smallest ``s`` with the last
    ``n - s`` rows of the previous window equal to the first ``n - s`` of this one (``n``, the
    window's length, when they share none)."""
    n = len(u)
    for s in range(n + 1):
        if s == n or (np.array_equal(prev_u[s:], u[:n - s]) and np.array_equal(prev_y[s:], y[:n - s])):
            return s
    return n


def cusum(z: ArrayLike, drift: float, start: ArrayLike = 0.0) -> np.ndarray:
    """The one-sided CUSUM of a series of scaled errors: ``S_k = max(0, S_{k-1} + z_k - drift)``
    from ``S_{-1} = start``, per column.

    Parameters
    ----------
    z : array_like
        Scaled errors, ``(T,)`` or ``(T, n)``, time-major (negate them for the lower side).
    drift : float
        The allowance per sample.
    start : float or array_like
        The statistic before the first error.

    Returns
    -------
    numpy.ndarray
        The statistic after each error, shaped as ``z``.
    """
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    S = np.broadcast_to(np.asarray(start, dtype=float), z.shape[1:]).copy()
    for k in range(len(z)):
        S = np.maximum(0.0, S + z[k] - drift)
        out[k] = S
    return out


def causal_prediction(predict, T_ini: int, horizon: int, u: np.ndarray, y: np.ndarray, k: int,
                      ahead: int) -> np.ndarray:
    """The prediction of ``y[k + ahead - 1]`` from the ``T_ini`` samples before ``k`` and the
    inputs ``u[k:k + ahead]``, the horizon's later inputs held at ``u[k + ahead - 1]`` (they are
    not known when that sample is measured).

    Parameters
    ----------
    predict : callable
        ``predict(u_ini, y_ini, u_future)`` returning ``(horizon, p)``, e.g.
        :meth:`toolbox.deepc.DeePC.predict`.
    T_ini, horizon : int
        The predictor's window and horizon.
    u, y : numpy.ndarray
        Recorded inputs (exogenous columns included) and outputs, time-major.
    k : int
        The window's start (``T_ini <= k`` and ``k + ahead <= len(u)``).
    ahead : int
        Samples ahead, 1 to ``horizon``.

    Returns
    -------
    numpy.ndarray
        The predicted outputs of sample ``k + ahead - 1``, ``(p,)``.
    """
    known = u[k:k + ahead]
    future = np.vstack([known, np.tile(known[-1], (horizon - ahead, 1))])
    return np.asarray(predict(u[k - T_ini:k], y[k - T_ini:k], future), dtype=float)[ahead - 1]


class PredictionMonitor:
    """A controller whose predictions are watched, with a fallback (see the module docstring).

    Parameters
    ----------
    controller : Controller
        The controller watched; it must have ``predict(u_ini, y_ini, u)`` (e.g.
        :class:`~toolbox.deepc.DeePC`).
    outputs : sequence of int
        The outputs watched (indices).
    scale : array_like
        One positive error scale per watched output (in the output's unit), e.g. the
        predictor's RMS error ``ahead`` samples on over held-out data.
    ahead : int
        Samples ahead of the predictions compared (1 to the controller's horizon).
    drift : float
        The CUSUM's allowance per sample, in units of ``scale`` (non-negative).
    threshold : float
        The CUSUM value that switches to the fallback (positive).
    side : {"above", "below", "both"}
        Which errors count: measured above the prediction, below it, or either (one CUSUM per
        direction).
    fallback : Controller, optional
        What answers after the switch; default a :class:`~toolbox.loop.ConstantController`
        applying the loop's input reference ``u_ref``.
    hold : int, optional
        Samples on the fallback before the watched controller answers again (with the CUSUM
        from zero); None: until :meth:`reset`.
    names : sequence of str, optional
        The watched outputs' names, for the log (default ``output <index>``).

    Attributes
    ----------
    statistic : float
        The CUSUM now (the larger of the two with ``side="both"``).
    switched_at : int or None
        The sample (counted from the first window's start) at which the monitor last switched
        to the fallback; None if it has not.
    switches : int
        Switches since the last :meth:`reset`.
    """

    def __init__(self, controller, outputs: Sequence[int], scale: ArrayLike, *, ahead: int = 1, drift: float = 0.5,
                 threshold: float = 5.0, side: str = "above", fallback=None, hold: int | None = None,
                 names: Sequence[str] | None = None):
        predict = getattr(controller, "predict", None)
        if not callable(predict):
            raise TypeError(f"PredictionMonitor needs a controller with predict(u_ini, y_ini, u); "
                            f"{type(controller).__name__} has none")
        for a in ("solve", "T_ini", "horizon"):
            if not hasattr(controller, a):
                raise TypeError(f"{type(controller).__name__} is not a controller: it has no {a}")
        self.controller = controller
        self.T_ini, self.horizon = int(controller.T_ini), int(controller.horizon)
        self.dt, self.m, self.p = getattr(controller, "dt", None), getattr(controller, "m", None), \
            getattr(controller, "p", None)
        self.outputs = [int(i) for i in np.atleast_1d(outputs)]
        if not self.outputs or (self.p is not None and any(not 0 <= i < self.p for i in self.outputs)):
            raise ValueError(f"outputs must be indices of the controller's {self.p} outputs, got {list(outputs)}")
        self.scale = np.asarray(scale, dtype=float).reshape(-1)
        if self.scale.shape != (len(self.outputs),) or not np.all(np.isfinite(self.scale)) or np.any(self.scale <= 0):
            raise ValueError(f"scale must be one positive finite value per watched output ({len(self.outputs)}), "
                             f"got {np.asarray(scale).tolist()}")
        self.ahead = check_int(ahead, "ahead", 1)
        if self.ahead > self.horizon:
            raise ValueError(f"ahead must be at most the horizon {self.horizon}, got {ahead}")
        self.names = [f"output {i}" for i in self.outputs] if names is None else [str(n) for n in names]
        if len(self.names) != len(self.outputs):
            raise ValueError(f"names must name the {len(self.outputs)} watched outputs, got {list(names)}")
        self.drift, self.threshold = float(drift), float(threshold)
        if not (np.isfinite(self.drift) and self.drift >= 0):
            raise ValueError(f"drift must be a non-negative number, got {drift!r}")
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(f"threshold must be a positive number, got {threshold!r}")
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        self.side = side
        self.hold = None if hold is None else check_int(hold, "hold", 1)
        self.fallback = fallback if fallback is not None else ConstantController(None, horizon=self.horizon,
                                                                               T_ini=self.T_ini, dt=self.dt)
        self.reset()

    def __getattr__(self, name):  # the watched controller's other attributes (pe_report, predict, ...)
        if name.startswith("_") or name == "controller":
            raise AttributeError(name)
        return getattr(self.controller, name)

    # -- the controller protocol ------------------------------------------------------------
    def setup(self):
        """Build the watched controller's solver."""
        if hasattr(self.controller, "setup"):
            self.controller.setup()
        return self

    def set_input_bounds(self, u_min, u_max) -> tuple:
        """The watched controller's :meth:`set_input_bounds` (the fallback's inputs are clipped by the loop)."""
        return self.controller.set_input_bounds(u_min, u_max)

    def reset(self):
        """Forget the run: the recorded samples, the CUSUM, the switch; and the controllers' warm starts."""
        for c in (self.controller, self.fallback):
            if hasattr(c, "reset"):
                c.reset()
        self._u = self._y = None  # the samples seen (rebuilt from the windows)
        self._last = None
        self._checked = 0  # window starts whose prediction was compared
        self._cusum = np.zeros((2, len(self.outputs)))  # rows: above, below
        self._until = None  # sample count up to which the fallback answers (inf: latched)
        self._gap_warned = False
        self.statistic = 0.0
        self.switched_at = None
        self.switches = 0

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None):
        """Record the window, update the CUSUM, then answer with the watched controller or the fallback."""
        self._record(np.asarray(u_ini, dtype=float), np.asarray(y_ini, dtype=float))
        seen = 0 if self._y is None else len(self._y)
        if self._until is not None and seen >= self._until:
            self._until = None  # the hold is over: watch again from zero
            self._cusum[:] = 0.0
            self._checked = seen - self.ahead - self.T_ini + 1
        if self._until is None:
            self._update(seen)
        if self._until is not None:
            res = self.fallback.solve(u_ini, y_ini, y_ref, u_ref=u_ref, d=d)
            res.status = f"monitor fallback since sample {self.switched_at} ({res.status})"
            return res
        return self.controller.solve(u_ini, y_ini, y_ref, u_ref=u_ref, d=d)

    # -- watching ----------------------------------------------------------------------------
    def _record(self, u: np.ndarray, y: np.ndarray) -> None:
        if u.ndim != 2 or y.ndim != 2 or len(u) != len(y) or not (np.isfinite(u).all() and np.isfinite(y).all()):
            return  # a malformed window is the watched controller's to refuse
        if self._last is None:
            self._u, self._y = u.copy(), y.copy()
        else:
            s = window_shift(*self._last, u, y)
            if s == len(u):  # no overlap: too many inputs applied per solve, or a run we were not reset for
                if not self._gap_warned:
                    log.warning("prediction monitor: a window shares no sample with the one before (apply at least "
                                "T_ini = %d?); the watch starts its record again and compares nothing across the gap",
                                self.T_ini)
                    self._gap_warned = True
                self._u, self._y, self._checked = u.copy(), y.copy(), 0
                self._cusum[:] = 0.0
            elif s:
                self._u, self._y = np.vstack([self._u, u[len(u) - s:]]), np.vstack([self._y, y[len(y) - s:]])
        self._last = (u.copy(), y.copy())

    def _update(self, seen: int) -> None:
        """Compare every window start whose predicted sample has been measured since the last call."""
        first = self.T_ini + self._checked  # next window start
        while self._y is not None and first + self.ahead <= seen:
            yhat = causal_prediction(self.controller.predict, self.T_ini, self.horizon, self._u, self._y, first,
                                     self.ahead)
            z = (self._y[first + self.ahead - 1, self.outputs] - yhat[self.outputs]) / self.scale
            self._cusum = cusum(np.stack([z, -z])[None], self.drift, self._cusum)[0]  # rows: above, below
            self._checked += 1
            first += 1
            rows = {"above": [0], "below": [1], "both": [0, 1]}[self.side]
            self.statistic = float(self._cusum[rows].max())
            if self.statistic > self.threshold:
                row = rows[int(np.argmax(self._cusum[rows].max(axis=1)))]
                worst = int(np.argmax(self._cusum[row]))
                direction = ("above", "below")[row]
                self.switched_at = seen
                self.switches += 1
                self._until = np.inf if self.hold is None else seen + self.hold
                log.warning("prediction monitor: %s measured %s %s's predictions %d samples ahead (CUSUM "
                            "%.1f > %.1f) at sample %d; the fallback (%s) answers %s", self.names[worst], direction,
                            type(self.controller).__name__, self.ahead, self.statistic, self.threshold, seen,
                            type(self.fallback).__name__,
                            "from now on" if self.hold is None else f"for {self.hold} samples")
                return
