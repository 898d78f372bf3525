"""What DeePC and linear MPC share: options, weights, bounds, input hold, exogenous inputs,
the tracking cost and the result object.

Both controllers optimise over the same decision variables::

    z = (v, y, extra)

where ``v`` holds one value per chosen input and hold block (the input-hold
constraint ``M u = 0`` of the paper is built into the parametrisation, so it
holds exactly), ``y`` the predicted outputs over the horizon, and ``extra``
whatever the predictor needs (slacks, ``g``). Exogenous inputs are not
variables: they are parameters fixed to the forecast ``d`` (``D u = d``).
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from .qp import ParametricQP
from .solvers import DEFAULT_SOLVER

__all__ = ["PredictiveOptions", "PredictiveResult", "PredictiveController", "as_weight"]

log = logging.getLogger(__name__)


@dataclass
class PredictiveOptions:
    """Options common to :class:`~toolbox.DeePC` and :class:`~toolbox.LinearMPC`."""

    u_min: object = -np.inf
    """Lower bounds of the chosen inputs: a scalar, or one value per chosen input
    (or per input, exogenous entries ignored). May be ``-inf``."""
    u_max: object = np.inf
    """Upper bounds of the chosen inputs, like ``u_min``."""
    y_min: object = -np.inf
    """Lower bounds of the outputs over the horizon: a scalar or one per output."""
    y_max: object = np.inf
    """Upper bounds of the outputs over the horizon: a scalar or one per output."""
    y_soft: float | None = None
    """None: the output bounds are hard constraints (a prediction that cannot meet them
    makes the QP infeasible). A positive weight ``w`` makes them soft: a violation
    ``e >= 0`` of ``y_min``/``y_max`` costs ``w * (sum(e) + ||e||^2)`` (the linear part
    makes the penalty exact: no violation while the bounds can be met at a marginal cost
    below ``w``)."""
    R_delta: object = 0.0
    """Weight of the input increments, ``sum_k ||u_k - u_{k-1}||_{R_delta}^2`` over the chosen
    inputs (``u_{-1}`` is the last applied input: the last row of ``u_ini``, or ``u_prev``):
    a scalar, vector or matrix like ``R``; 0 (the default) leaves it out. Unlike ``R``, which
    pulls the inputs towards ``u_ref``, it only smooths them (do-mpc's ``rterm``)."""
    hold: int = 1
    """Chosen inputs may change only every ``hold`` steps, in blocks aligned with the
    start of the horizon (the paper's ``M u = 0`` for a duty cycle of ``hold`` samples)."""
    exogenous: tuple = ()
    """Indices of the inputs that are measured, not chosen (e.g. the demand). Over the
    horizon they are fixed to the forecast ``d`` given to ``solve`` and carry no cost."""
    tracking: object = "two_sided"
    """``"two_sided"``: penalise ``||y - y_ref||_Q^2`` (the paper's cost). ``"upper"``: penalise
    only outputs above the reference, ``||max(y - y_ref, 0)||_Q^2`` (through slacks), e.g. to
    keep a region's density from exceeding its critical value without pushing it up to it.
    A sequence gives one mode per output. ``"upper"`` on any output needs a diagonal ``Q``."""
    solver: str | None = None
    """QP solver: a CasADi conic plugin or ``"daqp-native"``; see :data:`toolbox.solvers.SOLVERS`.
    None picks :data:`~toolbox.solvers.DEFAULT_SOLVER` (``"daqp-native"``) for the small dense QPs of
    linear MPC and reduced DeePC; for the full DeePC formulation, whose QP grows with the data,
    ``"ipm"`` (the toolbox's interior point) with the l1 regulariser and ``"osqp"`` (sparse,
    tight tolerances) otherwise."""
    solver_options: dict = field(default_factory=dict)
    """Plugin options, merged over the plugin's defaults."""

    @classmethod
    def from_kwargs(cls, kwargs: dict):
        """Build options from keywords, rejecting unknown ones with a clear error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise TypeError(f"unknown option(s) {', '.join(unknown)}; valid options: {', '.join(sorted(names))}")
        return cls(**kwargs)


@dataclass
class PredictiveResult:
    """Solution of one predictive-control problem.

    When the solve failed (``success`` False: infeasible, iteration limit, an error inside the
    solver), ``u``, ``y``, ``g``, ``sigma_y`` and ``cost`` are all NaN: a failed solve's iterate
    is never returned as if it were usable (it may lie outside the bounds). ``status`` says why.

    Attributes
    ----------
    u : numpy.ndarray
        Optimal inputs over the horizon, ``(horizon, m)``; exogenous columns equal ``d``.
        NaN when ``success`` is False.
    y : numpy.ndarray
        Predicted outputs, ``(horizon, p)`` (NaN when ``success`` is False).
    cost : float
        Optimal objective value (tracking cost plus regularisers); NaN when ``success`` is False.
    success : bool
        True when the solver reported an optimal solution.
    status : str
        The solver's return status.
    solve_time : float
        Wall time of the solve in seconds.
    sigma_y : numpy.ndarray or None
        Slack on ``y_ini`` (``(T_ini, p)``), for DeePC with ``lambda_y > 0``.
    iterations : int or None
        Solver iterations, when reported.
    """

    u: np.ndarray
    y: np.ndarray
    cost: float
    success: bool
    status: str
    solve_time: float
    sigma_y: np.ndarray | None = None
    iterations: int | None = None
    _g: Callable | np.ndarray | None = field(default=None, repr=False)

    @property
    def g(self) -> np.ndarray | None:
        """DeePC's combination of data columns (None for model-based controllers).

        For the reduced formulation this is the minimum-norm ``g`` reproducing the
        optimal trajectory; it is computed on first access.
        """
        if callable(self._g):
            self._g = self._g()
        return self._g


def as_weight(W, n: int, name: str) -> np.ndarray:
    """A symmetric positive semi-definite ``(n, n)`` weight from a scalar, vector or matrix."""
    arr = np.asarray(W, dtype=float)
    if np.isnan(arr).any() or not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.ndim == 1:
        if arr.size != n:
            raise ValueError(f"{name} as a vector must have {n} entries, got {arr.size}")
        arr = np.diag(arr)
    elif arr.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, a vector of {n} or a ({n}, {n}) matrix, got shape {arr.shape}")
    if not np.allclose(arr, arr.T, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"{name} must be symmetric")
    if n and np.linalg.eigvalsh(arr).min() < -1e-10 * max(1.0, np.abs(arr).max()):
        raise ValueError(f"{name} must be positive semi-definite")
    return arr


def _bound(val, n: int, m_full: int, keep: list, name: str) -> np.ndarray:
    arr = np.asarray(val, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    arr = arr.reshape(-1)
    if arr.size == m_full and m_full != n:
        arr = arr[keep]
    if arr.size != n:
        raise ValueError(f"{name} must be a scalar or have {n} entries, got {arr.size}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    return arr


def _check_int(val, name: str, minimum: int = 1) -> int:
    if isinstance(val, bool) or not float(val).is_integer() or int(val) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {val!r}")
    return int(val)


def _array(val, shape: tuple, name: str, allow_broadcast: bool = False) -> np.ndarray:
    arr = np.asarray(val, dtype=float)
    if allow_broadcast and arr.ndim == 1 and arr.shape == (shape[1],):
        arr = np.tile(arr, (shape[0], 1))
    if arr.ndim == 1 and shape[1] == 1 and arr.shape == (shape[0],):
        arr = arr[:, None]
    if arr.shape != shape:
        extra = f" or ({shape[1]},)" if allow_broadcast else ""
        raise ValueError(f"{name} must have shape {shape}{extra}, got {np.shape(val)}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains inf")
    return arr


def _sqrt_psd(W: np.ndarray):
    """A factor ``M`` with ``M'M = W`` (None for the identity)."""
    if W.shape[0] and np.allclose(W, np.eye(W.shape[0]), rtol=0, atol=0):
        return None
    ev, V = np.linalg.eigh(0.5 * (W + W.T))
    keep = ev > 1e-14 * max(ev.max(), 1e-300)
    return (V[:, keep] * np.sqrt(ev[keep])).T


class PredictiveController:
    """Base class: validates dimensions and options, builds the shared part of the QP.

    Subclasses call :meth:`_init_common` in ``__init__``, implement
    :meth:`_predictor` (parameters of the head, extra variables, constraints and
    cost of the predictor) and :meth:`_head` (the head parameter values for a
    solve); :meth:`setup` builds the QP once.
    """

    T_ini: int = 0
    _lazy_outputs: bool = False  # impose the output bounds lazily (see toolbox.qp.ParametricQP)

    def _init_common(self, m: int, p: int, horizon: int, Q, R, opts: PredictiveOptions):
        self.m, self.p = int(m), int(p)
        self.horizon = N = _check_int(horizon, "horizon")
        exo = tuple(int(i) for i in np.atleast_1d(np.asarray(opts.exogenous, dtype=int))) if len(opts.exogenous) else ()
        if len(set(exo)) != len(exo) or any(i < 0 or i >= m for i in exo):
            raise ValueError(f"exogenous must list distinct input indices in [0, {m}), got {opts.exogenous!r}")
        if len(exo) == m:
            raise ValueError("every input is exogenous: nothing to control")
        self.exogenous = tuple(sorted(exo))
        self.chosen = [i for i in range(m) if i not in exo]
        self.m_c, self.n_exo = len(self.chosen), len(exo)
        self.Q = as_weight(Q, p, "Q")
        Rm = self._chosen_weight(R, m)
        self.R = as_weight(Rm, self.m_c, "R")
        self.R_delta = as_weight(self._chosen_weight(opts.R_delta, m), self.m_c, "R_delta")
        self._use_delta = bool(np.any(self.R_delta))
        self.u_min = _bound(opts.u_min, self.m_c, m, self.chosen, "u_min")
        self.u_max = _bound(opts.u_max, self.m_c, m, self.chosen, "u_max")
        self.y_min = _bound(opts.y_min, p, p, list(range(p)), "y_min")
        self.y_max = _bound(opts.y_max, p, p, list(range(p)), "y_max")
        for lo, hi, nm in ((self.u_min, self.u_max, "u"), (self.y_min, self.y_max, "y")):
            bad = np.nonzero(lo > hi)[0]
            if bad.size:
                raise ValueError(f"inconsistent bounds: {nm}_min above {nm}_max for signal(s) {bad.tolist()}")
        if opts.y_soft is not None and (isinstance(opts.y_soft, bool) or not isinstance(opts.y_soft, (int, float, np.number))
                                        or not (np.isfinite(opts.y_soft) and opts.y_soft > 0)):
            raise ValueError(f"y_soft must be None or a positive weight, got {opts.y_soft!r}")
        self.hold = _check_int(opts.hold, "hold")
        if isinstance(opts.tracking, str):
            modes = [opts.tracking] * p
        elif isinstance(opts.tracking, (list, tuple, np.ndarray)):
            modes = list(opts.tracking)
        else:
            modes = []
        if len(modes) != p or any(md not in ("two_sided", "upper") for md in modes):
            raise ValueError(f"tracking must be 'two_sided', 'upper' or one of them per output ({p}), "
                             f"got {opts.tracking!r}")
        if "upper" in modes and np.count_nonzero(self.Q - np.diag(np.diag(self.Q))):
            # with off-diagonal weights the slacks s >= max(y - y_ref, 0) could grow to lower s'Qs
            raise ValueError("upper tracking (on any output) needs a diagonal Q")
        self._upper = np.array([md == "upper" for md in modes])
        self.n_blocks = -(-N // self.hold)
        self.options = opts
        self.solver = opts.solver or DEFAULT_SOLVER
        # u (stacked time-major, N*m) = Su v + Sd d
        nv = self.m_c * self.n_blocks
        Su = np.zeros((N * m, nv))
        Sd = np.zeros((N * m, N * self.n_exo))
        for k in range(N):
            blk = k // self.hold
            for j, c in enumerate(self.chosen):
                Su[k * m + c, blk * self.m_c + j] = 1.0
            for j, e in enumerate(self.exogenous):
                Sd[k * m + e, k * self.n_exo + j] = 1.0
        self._Su, self._Sd, self.nv = Su, Sd, nv
        self._qp = None

    def _chosen_weight(self, W, m: int) -> np.ndarray:
        """A weight given for all ``m`` inputs, restricted to the chosen ones (else as given)."""
        Wm = np.asarray(W, dtype=float)
        if Wm.ndim == 2 and Wm.shape == (m, m) and m != self.m_c:
            return Wm[np.ix_(self.chosen, self.chosen)]
        if Wm.ndim == 1 and Wm.size == m and m != self.m_c:
            return Wm[self.chosen]
        return Wm

    # -- to be provided by subclasses ------------------------------------
    def _predictor(self, u, y, head):
        """Return ``(extra_vars, g, lbg, ubg, squares, linear, lbx_extra, ubx_extra)`` for the model.

        ``g`` is None, an MX or a list of MX and :class:`~toolbox.qp.LinearTerm` (stacked in order).

        ``squares`` and ``linear`` are cost terms in the form of :class:`~toolbox.qp.ParametricQP`.
        """
        raise NotImplementedError

    def _head_size(self) -> int:
        raise NotImplementedError

    # -- building ----------------------------------------------------------
    def setup(self):
        """Build the QP (once). Called by the first :meth:`solve` if not called before."""
        if self._qp is not None:
            return self
        N, p, m_c = self.horizon, self.p, self.m_c
        v = ca.MX.sym("v", self.nv)
        y = ca.MX.sym("y", N * p)
        head = ca.MX.sym("head", self._head_size())
        yref = ca.MX.sym("yref", N * p)
        uref = ca.MX.sym("uref", N * m_c)
        d = ca.MX.sym("d", N * self.n_exo)
        u = ca.mtimes(ca.DM(self._Su), v) + (ca.mtimes(ca.DM(self._Sd), d) if self.n_exo else 0)
        # Tracking cost: sum_k ||y_k - yref_k||_Q^2 + ||u_c,k - uref_k||_R^2, as least-squares terms.
        uc = ca.mtimes(ca.DM(self._Su[np.concatenate([k * self.m + np.array(self.chosen) for k in range(N)])]), v)
        QN = _sqrt_psd(np.kron(np.eye(N), self.Q))
        squares = [(1.0, _sqrt_psd(np.kron(np.eye(N), self.R)), uc - uref)]
        uprev = ca.MX.sym("uprev", m_c if self._use_delta else 0)
        if self._use_delta:
            # the chosen inputs change only between hold blocks: sum_b ||v_b - v_{b-1}||^2, v_{-1} = uprev
            nb = self.n_blocks
            Dv = np.eye(nb * m_c) - np.eye(nb * m_c, k=-m_c)
            E0 = np.zeros((nb * m_c, m_c))
            E0[:m_c] = np.eye(m_c)
            squares.append((1.0, _sqrt_psd(np.kron(np.eye(nb), self.R_delta)),
                            ca.mtimes(ca.DM(Dv), v) - ca.mtimes(ca.DM(E0), uprev)))
        extra, g, lbg, ubg, psq, plin, lbe, ube = self._predictor(u, y, head)
        g = [] if g is None else (list(g) if isinstance(g, (list, tuple)) else [g])  # pieces, see ParametricQP
        soft = self.options.y_soft
        y_lo, y_hi = np.tile(self.y_min, N), np.tile(self.y_max, N)
        parts, lbx, ubx = [v, y], [np.tile(self.u_min, self.n_blocks), np.full(N * p, -np.inf) if soft else y_lo], \
            [np.tile(self.u_max, self.n_blocks), np.full(N * p, np.inf) if soft else y_hi]
        if extra is not None:
            parts.append(extra)
            lbx.append(lbe)
            ubx.append(ube)
        if soft:
            # y_min - e <= y <= y_max + e, e >= 0, cost w (sum e + ||e||^2); only bounded outputs get an e
            rows = np.flatnonzero(np.isfinite(y_lo) | np.isfinite(y_hi))
            if rows.size:
                e = ca.MX.sym("e_y", rows.size)
                parts.append(e)
                lbx.append(np.zeros(rows.size))
                ubx.append(np.full(rows.size, np.inf))
                squares.append((float(soft), None, e))
                plin = list(plin) + [(np.full(rows.size, float(soft)), e)]
                ysel = y[rows.tolist()]
                gs = ca.vertcat(ysel - e, ysel + e)
                g.append(gs)
                lbg = np.concatenate([lbg if lbg is not None else np.zeros(0), np.full(rows.size, -np.inf), y_lo[rows]])
                ubg = np.concatenate([ubg if ubg is not None else np.zeros(0), y_hi[rows], np.full(rows.size, np.inf)])
        up = np.tile(self._upper, N)  # tracking mode of each stacked output
        if up.any():
            # upper rows: s >= y - yref, s >= 0, cost ||s||_Q^2; two-sided rows: ||y - yref||_Q^2
            ru, r2 = np.flatnonzero(up), np.flatnonzero(~up)
            if up.all():
                Wu, err_u = QN, y - yref
            else:  # Q is diagonal here (checked in the constructor)
                qd = np.sqrt(np.tile(np.diag(self.Q), N))
                Wu, err_u = np.diag(qd[ru]), y[ru.tolist()] - yref[ru.tolist()]
                squares.append((1.0, np.diag(qd[r2]), y[r2.tolist()] - yref[r2.tolist()]))
            s_up = ca.MX.sym("s_up", ru.size)
            parts.append(s_up)
            lbx.append(np.zeros(ru.size))
            ubx.append(np.full(ru.size, np.inf))
            squares.append((1.0, Wu, s_up))
            g.append(err_u - s_up)
            lbg = np.concatenate([lbg if lbg is not None else np.zeros(0), np.full(ru.size, -np.inf)])
            ubg = np.concatenate([ubg if ubg is not None else np.zeros(0), np.zeros(ru.size)])
        else:
            squares.append((1.0, QN, y - yref))
        x = ca.vertcat(*parts)
        lbx, ubx = np.concatenate(lbx), np.concatenate(ubx)
        lazy = np.zeros(x.shape[0], dtype=bool)
        if self._lazy_outputs:
            lazy[self.nv: self.nv + N * p] = True  # see ParametricQP: exact, often a smaller QP
        params = ca.vertcat(head, yref, uref, d, uprev)
        self._qp = ParametricQP(x, params, squares + psq, plin, g, lbg, ubg, lbx, ubx,
                                solver=self.solver, solver_options=self.options.solver_options, lazy=lazy)
        return self

    # -- solving -----------------------------------------------------------
    def _prepare_refs(self, y_ref, u_ref, d):
        N = self.horizon
        yref = _array(y_ref, (N, self.p), "y_ref", allow_broadcast=True)
        if u_ref is None:
            uref = np.zeros((N, self.m_c))
        else:
            ur = np.asarray(u_ref, dtype=float)
            if ur.shape in ((self.m,), (N, self.m)) and self.m != self.m_c:
                ur = ur[..., self.chosen]
            uref = _array(ur, (N, self.m_c), "u_ref", allow_broadcast=True)
        if self.n_exo:
            if d is None:
                raise ValueError(f"d (forecast of the {self.n_exo} exogenous input(s) over the horizon) is required")
            dd = _array(d, (N, self.n_exo), "d")
        else:
            if d is not None and np.size(d):
                raise ValueError("d was given but the controller has no exogenous inputs")
            dd = np.zeros((N, 0))
        return yref, uref, dd

    def _previous_input(self, u_prev, u_ini) -> np.ndarray:
        """The last applied chosen input for the increment cost (empty when ``R_delta`` is 0)."""
        if not self._use_delta:
            return np.zeros(0)
        if u_prev is not None:
            up = np.asarray(u_prev, dtype=float).reshape(-1)
            if up.size == self.m and self.m != self.m_c:
                up = up[self.chosen]
            if up.size != self.m_c:
                raise ValueError(f"u_prev must have {self.m_c} entries (the chosen inputs) or {self.m}, got {up.size}")
            if not np.isfinite(up).all():
                raise ValueError("u_prev contains NaN or inf")
            return up
        if u_ini is None or len(u_ini) == 0:
            raise ValueError("R_delta > 0 needs the last applied input: give u_ini or u_prev")
        return np.asarray(u_ini, dtype=float)[-1, self.chosen]

    def _solve_qp(self, head: np.ndarray, yref, uref, dd, uprev=None):
        self.setup()
        uprev = np.zeros(0) if uprev is None else uprev
        params = np.concatenate([head, yref.reshape(-1), uref.reshape(-1), dd.reshape(-1), uprev])
        sol = self._qp.solve(params)
        N = self.horizon
        v = sol.x[: self.nv]
        u = (self._Su @ v + self._Sd @ dd.reshape(-1)).reshape(N, self.m)
        y = sol.x[self.nv: self.nv + N * self.p].reshape(N, self.p)
        if sol.success:
            # a "successful" point far outside the input bounds is a solver failure (see SOLVERS' exact flag)
            uc = v.reshape(self.n_blocks, self.m_c)
            tol = 1e-6 * (1.0 + np.abs(np.where(np.isfinite(self.u_min), self.u_min, 0.0))
                          + np.abs(np.where(np.isfinite(self.u_max), self.u_max, 0.0)))
            excess = float(np.max(np.maximum(self.u_min - uc, uc - self.u_max) - tol, initial=-np.inf))
            if excess > 0:
                sol.success = False
                sol.status = f"{sol.status}, but the inputs violate their bounds by {excess:.3g}"
        if not sol.success:
            # never hand out a failed solve's iterate as if usable (see PredictiveResult)
            log.debug("QP solve failed: %s", sol.status)
            sol.x = np.full_like(sol.x, np.nan)
            sol.cost = np.nan
            u, y = np.full_like(u, np.nan), np.full_like(y, np.nan)
        return sol, u, y

    def reset(self):
        """Forget the warm start (e.g. before a new closed-loop run)."""
        if self._qp is not None:
            self._qp.reset_warm_start()
