"""Ensemble DeePC: one input sequence judged by the predictors of several data sets at once.

A DeePC built from one set of recorded runs predicts with that set's noise: two data sets of
the same network, recorded on other days, can predict opposite answers to the same move of the
lights. :class:`EnsembleDeePC` keeps one DeePC predictor per data set, each with its own ``g``
(and its own slack on ``y_ini``), and chooses one input sequence for all of them::

    min_{u, y_1..y_K}  J(u, ybar) + (risk / K) sum_k ||y_k - ybar||_Q^2
                       + (1 / K) sum_k [lambda_g psi_k(g_k) + lambda_y ||sigma_k||]
    s.t.  [Up_k; Yp_k; Uf_k; Yf_k] g_k = [u_ini; y_ini + sigma_k; u; y_k]   (each k)
          ybar = (1 / K) sum_k y_k,  u in U,  ybar in Y

where ``J`` is the cost of :class:`~toolbox.deepc.DeePC` (tracking, input weight, increments,
the linear output term) on the mean prediction ``ybar``, and the output bounds apply to
``ybar``. The second term is the spread of the predictions: a move that the data sets disagree
on costs more than one they agree on, so the controller moves where all its predictors point
the same way (a mean-variance, risk-aware cost). With two-sided tracking and ``risk = 1``,
tracking plus spread is exactly the mean of the members' tracking costs,
``(1 / K) sum_k ||y_k - y_ref||_Q^2``; ``risk = 0`` tracks the mean prediction alone. With one
data set it is :class:`~toolbox.deepc.DeePC`.

Each member is built by :class:`~toolbox.deepc.DeePC` (its persistency-of-excitation check, its
reduced or full formulation); the ensemble's QP stacks their constraints and is built once.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .deepc import DeePC
from .predictive import PredictiveController, PredictiveResult, Weight, _sqrt_psd
from .validation import as_array

__all__ = ["EnsembleDeePC", "EnsembleResult"]


@dataclass
class EnsembleResult(PredictiveResult):
    """A :class:`~toolbox.predictive.PredictiveResult` of :class:`EnsembleDeePC`: ``y`` is the mean
    prediction.

    Attributes
    ----------
    members : numpy.ndarray or None
        Each data set's prediction for the chosen inputs, ``(K, horizon, p)`` (NaN when the solve
        failed).
    """

    members: np.ndarray | None = None

    def __post_init__(self):
        super().__post_init__()
        if not self.success and self.members is not None:
            self.members = np.full(np.shape(self.members), np.nan)

    @property
    def spread(self) -> np.ndarray | None:
        """The members' standard deviation about the mean prediction, ``(horizon, p)``."""
        return None if self.members is None else np.std(self.members, axis=0)


class EnsembleDeePC(PredictiveController):
    """DeePC over several data sets: one ``g`` per set, one input sequence, a risk-aware cost.

    Parameters
    ----------
    data_sets : sequence of (u_data, y_data)
        At least one data set; each pair is the ``u_data`` and ``y_data`` of
        :class:`~toolbox.deepc.DeePC` (one trajectory or a list of them, ``(T, m)`` and
        ``(T, p)``). All sets have the same ``m`` and ``p``.
    T_ini, horizon : int
        Initial window and prediction horizon (samples).
    Q, R : float or array_like
        Output and input weights, as for :class:`~toolbox.deepc.DeePC`.
    risk : float
        Weight of the members' spread about the mean prediction (finite, non-negative; see the
        module docstring). 1 (the default): with two-sided tracking, the mean of the members'
        costs.
    **deepc_options
        Every keyword of :class:`~toolbox.deepc.DeePC` (``dt``, bounds, ``tracking``, ``hold``,
        ``exogenous``, ``lambda_g``, ``g_norm``, ``lambda_y``, ``formulation``, ``pe_check``,
        ``solver``...): the members share them, and the ensemble's QP takes the costs, bounds and
        solver. An unknown keyword raises a TypeError that lists the valid ones.

    Attributes
    ----------
    members : list of DeePC
        One predictor per data set, in order (their own QPs are never built).
    spreads : list of numpy.ndarray
        Per successful solve since the last :meth:`reset`, the members' standard deviation about
        the mean prediction averaged over the horizon, ``(p,)``: how much the data sets disagreed
        on the inputs chosen (zero with one data set).
    risk : float
    T_ini, horizon, dt, m, p, options

    Raises
    ------
    ValueError
        No data set, a pair that is not ``(u_data, y_data)``, data sets of different sizes, a bad
        ``risk``, or what :class:`~toolbox.deepc.DeePC` refuses for a member (too little data,
        data not persistently exciting with ``pe_check="error"``...; the message names the set).
    """

    def __init__(self, data_sets: Sequence[tuple[ArrayLike, ArrayLike]], T_ini: int, horizon: int, Q: Weight,
                 R: Weight, *, risk: float = 1.0, **deepc_options: Any):
        sets = list(data_sets) if isinstance(data_sets, (list, tuple)) else None
        if not sets:
            raise ValueError("data_sets must be a non-empty list of (u_data, y_data) pairs")
        risk = float(risk) if isinstance(risk, (int, float, np.number)) and not isinstance(risk, bool) else np.nan
        if not np.isfinite(risk) or risk < 0:
            raise ValueError(f"risk must be a finite non-negative number, got {risk!r}")
        self.risk = risk
        members = []
        for k, pair in enumerate(sets):
            if not (isinstance(pair, (list, tuple)) and len(pair) == 2):
                raise ValueError(f"data set {k} must be a (u_data, y_data) pair")
            try:
                members.append(DeePC(pair[0], pair[1], T_ini, horizon, Q, R, **deepc_options))
            except ValueError as exc:
                raise ValueError(f"data set {k}: {exc}") from exc
        first = members[0]
        for k, mem in enumerate(members[1:], start=1):
            if (mem.m, mem.p) != (first.m, first.p):
                raise ValueError(f"data set {k} has {mem.m} inputs and {mem.p} outputs, data set 0 has "
                                 f"{first.m} and {first.p}")
        self.members = members
        self.T_ini = first.T_ini
        self._init_common(first.m, first.p, horizon, Q, R, first.options, first.dt)
        if first.options.solver is None and first.formulation == "full":
            self.solver = first.solver  # the plain DeePC's choice for the full formulation's QP
        self._lazy_outputs = all(mem.formulation == "reduced" for mem in members)
        self.spreads = []

    @property
    def pe_reports(self) -> list:
        """The members' persistency-of-excitation reports, in order."""
        return [mem.pe_report for mem in self.members]

    # -- QP pieces ---------------------------------------------------------------
    def _head_size(self):
        return self.members[0]._head_size()

    def _predictor(self, u, y, head):
        K, N, p = len(self.members), self.horizon, self.p
        if K == 1:
            return self.members[0]._predictor(u, y, head)  # one data set: DeePC's own problem
        ys = [ca.MX.sym(f"y_{k}", N * p) for k in range(K)]
        extras, cons, lbg, ubg, squares, linear, lbe, ube = list(ys), [], [], [], [], [], [], []
        lbe.append(np.full(K * N * p, -np.inf))
        ube.append(np.full(K * N * p, np.inf))
        for mem, yk in zip(self.members, ys):
            ex, g, lb, ub, sq, lin, lbx, ubx = mem._predictor(u, yk, head)
            if ex is not None:
                extras.append(ex)
                lbe.append(lbx)
                ube.append(ubx)
            g = [] if g is None else (list(g) if isinstance(g, (list, tuple)) else [g])
            cons.extend(g)
            if lb is not None:
                lbg.append(lb)
                ubg.append(ub)
            squares.extend((w / K, M, z) for w, M, z in sq)  # the members' regularisers, averaged
            linear.extend((np.asarray(a) / K, z) for a, z in lin)
        # the mean prediction is the controller's y; the spread about it is the risk
        cons.append(y - sum(ys[1:], ys[0]) / K)
        lbg.append(np.zeros(N * p))
        ubg.append(np.zeros(N * p))
        if self.risk > 0 and K > 1:
            QN = _sqrt_psd(np.kron(np.eye(N), self.Q))
            squares.extend((self.risk / K, QN, yk - y) for yk in ys)
        return (ca.vertcat(*extras), cons, np.concatenate(lbg), np.concatenate(ubg), squares, linear,
                np.concatenate(lbe), np.concatenate(ube))

    # -- solving -----------------------------------------------------------------
    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None) -> EnsembleResult:
        """Solve the ensemble problem for the current initial window.

        Parameters
        ----------
        u_ini, y_ini, y_ref, u_ref, d : array_like
            As for :meth:`toolbox.deepc.DeePC.solve`: the last ``T_ini`` inputs and outputs, the
            output reference, the input reference (zero by default) and the exogenous forecast.

        Returns
        -------
        EnsembleResult
            ``u``, ``y`` (the mean prediction), ``members`` (each set's prediction), ``cost``,
            ``success``, ``status``, ``solve_time``.
        """
        t0 = time.perf_counter()
        ui = as_array(u_ini, (self.T_ini, self.m), "u_ini")
        yi = as_array(y_ini, (self.T_ini, self.p), "y_ini")
        yref, uref, dd = self._prepare_refs(y_ref, u_ref, d)
        head = np.concatenate([ui.reshape(-1), yi.reshape(-1)])
        sol, u, y = self._solve_qp(head, yref, uref, dd, self._previous_input(None, ui))
        K, Np = len(self.members), self.horizon * self.p
        start = self.nv + (Np if K > 1 else 0)  # one data set: its prediction is y itself
        members = sol.x[start: start + K * Np].reshape(K, self.horizon, self.p)
        if sol.success:
            self.spreads.append(np.std(members, axis=0).mean(axis=0))
        return EnsembleResult(u=u, y=y, cost=sol.cost, success=sol.success, status=sol.status,
                              solve_time=time.perf_counter() - t0, iterations=sol.iterations, members=members)

    def reset(self) -> None:
        """Forget the warm start and the recorded :attr:`spreads` (e.g. before a new closed-loop run)."""
        super().reset()
        self.spreads = []

    def predict_members(self, u_ini: ArrayLike, y_ini: ArrayLike, u: ArrayLike) -> np.ndarray:
        """Each data set's prediction for given future inputs, ``(K, horizon, p)``
        (:meth:`toolbox.deepc.DeePC.predict` of each member)."""
        return np.stack([mem.predict(u_ini, y_ini, u) for mem in self.members])

    def predict(self, u_ini: ArrayLike, y_ini: ArrayLike, u: ArrayLike) -> np.ndarray:
        """The mean of the members' predictions for given future inputs, ``(horizon, p)``.

        Parameters
        ----------
        u_ini, y_ini, u : array_like
            As for :meth:`toolbox.deepc.DeePC.predict`.

        Returns
        -------
        numpy.ndarray
            ``(horizon, p)``.
        """
        return self.predict_members(u_ini, y_ini, u).mean(axis=0)
