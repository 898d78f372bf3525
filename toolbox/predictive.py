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
from typing import Any, Callable, Mapping, Sequence, Union

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike
from scipy import sparse

from .controller import ControlResult
from .qp import ParametricQP
from .solvers import DEFAULT_SOLVER
from .validation import (as_bounds, as_vector, as_weight, check_bound_order, check_exogenous, check_fraction, check_int,
                         check_positive_weight, check_sampling_time, chosen_weight, input_bounds, previous_input,
                         references)

__all__ = ["PredictiveOptions", "PredictiveResult", "PredictiveController", "as_weight", "Bound", "Weight"]

Bound = Union[float, ArrayLike]
"""A bound: a scalar for every signal, or one value per signal (may be infinite)."""
Weight = Union[float, ArrayLike]
"""A weight: a scalar (times the identity), a vector (the diagonal) or a matrix."""

log = logging.getLogger(__name__)


@dataclass
class PredictiveOptions:
    """Options common to :class:`~toolbox.DeePC` and :class:`~toolbox.LinearMPC`.

    The store of the options a controller was built with (its ``options`` attribute). Each field
    is a typed keyword-only parameter of both constructors, in this order.
    """

    u_min: Bound = -np.inf
    """Lower bounds of the chosen inputs: a scalar, or one value per chosen input
    (or per input, exogenous entries ignored). May be ``-inf``."""
    u_max: Bound = np.inf
    """Upper bounds of the chosen inputs, like ``u_min``."""
    y_min: Bound = -np.inf
    """Lower bounds of the outputs over the horizon: a scalar or one per output."""
    y_max: Bound = np.inf
    """Upper bounds of the outputs over the horizon: a scalar or one per output."""
    y_soft: float | None = None
    """None: the output bounds are hard constraints (a prediction that cannot meet them
    makes the QP infeasible). A positive weight ``w`` makes them soft: a violation
    ``e >= 0`` of ``y_min``/``y_max`` costs ``w * (sum(e) + ||e||^2)`` (the linear part
    makes the penalty exact: no violation while the bounds can be met at a marginal cost
    below ``w``)."""
    R_delta: Weight = 0.0
    """Weight of the input increments, ``sum_k ||u_k - u_{k-1}||_{R_delta}^2`` over the chosen
    inputs (``u_{-1}`` is the last applied input: the last row of ``u_ini``, or ``u_prev``):
    a scalar, vector or matrix like ``R``; 0 (the default) leaves it out. Unlike ``R``, which
    pulls the inputs towards ``u_ref``, it only smooths them (do-mpc's ``rterm``)."""
    hold: int = 1
    """Chosen inputs may change only every ``hold`` steps, in blocks aligned with the
    start of the horizon (the paper's ``M u = 0`` for a duty cycle of ``hold`` samples)."""
    exogenous: Sequence[int] = ()
    """Indices of the inputs that are measured, not chosen (e.g. the demand). Over the
    horizon they are fixed to the forecast ``d`` given to ``solve`` and carry no cost."""
    tracking: str | Sequence[str] = "two_sided"
    """``"two_sided"``: penalise ``||y - y_ref||_Q^2`` (the paper's cost). ``"upper"``: penalise
    only outputs above the reference, ``||max(y - y_ref, 0)||_Q^2`` (through slacks), e.g. to
    keep a region's density from exceeding its critical value without pushing it up to it.
    A sequence gives one mode per output. ``"upper"`` on any output needs a diagonal ``Q``."""
    below_weight: float = 0.0
    """On ``"upper"`` outputs, the weight of a prediction below its reference relative to one
    above it: the cost is ``Q (y - y_ref)^2`` above and ``below_weight Q (y - y_ref)^2`` below.
    0 (the default) is the pure upper cost, 1 the two-sided one; in between, a region below its
    critical density is pulled up to it gently and one above it pushed down at full weight."""
    y_linear: Bound = 0.0
    """Linear weight ``c`` of the predicted outputs: the cost gains ``sum_k c' y_k`` over the
    horizon (a scalar for every output or one finite value per output; 0, the default, leaves it
    out). An economic term next to the tracking: with outputs that are densities and ``c`` each
    region's lane-kilometres, ``c' y`` counts the vehicles in the network, so the term is the total
    time spent over the horizon (up to the sampling time). A positive entry pushes its output down,
    a negative one up; the side it pushes towards must be held by a bound (``y_min`` for a positive
    entry, ``y_max`` for a negative one; with ``y_soft``, an entry above ``y_soft`` outweighs the
    soft bound's marginal cost and pushes predictions past it) or by the tracking cost on that side
    (a positive entry on an ``"upper"`` output needs ``below_weight > 0``), or the QP may be
    unbounded: such a weight is refused."""
    solver: str | None = None
    """QP solver: a CasADi conic plugin or ``"daqp-native"``; see :data:`toolbox.solvers.SOLVERS`.
    None picks :data:`~toolbox.solvers.DEFAULT_SOLVER` (``"daqp-native"``) for the small dense QPs of
    linear MPC and reduced DeePC; for the full DeePC formulation, whose QP grows with the data,
    ``"ipm"`` (the toolbox's interior point) with the l1 regulariser and ``"osqp"`` (sparse,
    tight tolerances) otherwise."""
    solver_options: Mapping[str, Any] | None = None
    """Plugin options, merged over the plugin's defaults (None: the defaults)."""

    @classmethod
    def select(cls, values: Mapping[str, Any]):
        """The options among ``values`` (e.g. a constructor's arguments): one entry per field.

        Parameters
        ----------
        values : mapping
            Must hold every field of the class; other entries are ignored.

        Returns
        -------
        PredictiveOptions
            An instance of ``cls``.
        """
        return cls(**{f.name: values[f.name] for f in dataclasses.fields(cls)})

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The option names, in the order of the constructors' keyword-only parameters."""
        return tuple(f.name for f in dataclasses.fields(cls))


@dataclass
class PredictiveResult(ControlResult):
    """Solution of one predictive-control problem (a :class:`~toolbox.controller.ControlResult`).

    When the solve failed (``success`` False: infeasible, iteration limit, an error inside the
    solver), ``u``, ``y``, ``sigma_y`` and ``cost`` are all NaN (set so on construction), and so
    is DeePC's ``g``: a failed solve's iterate is never returned as if it were usable (it may lie
    outside the bounds). ``status`` says why.

    Attributes
    ----------
    u : numpy.ndarray
        Optimal inputs over the horizon, ``(horizon, m)``; exogenous columns equal ``d``.
        NaN when ``success`` is False.
    success : bool
        True when the solver reported an optimal solution.
    status : str
        The solver's return status.
    solve_time : float
        Wall time of the solve in seconds.
    y : numpy.ndarray
        Predicted outputs, ``(horizon, p)`` (NaN when ``success`` is False).
    cost : float
        Optimal objective value (tracking cost plus regularisers); NaN when ``success`` is False.
    iterations : int or None
        Solver iterations, when reported.
    sigma_y : numpy.ndarray or None
        Slack on ``y_ini`` (``(T_ini, p)``), for DeePC with ``lambda_y > 0``.
    """

    sigma_y: np.ndarray | None = None
    _g: Callable | np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if not self.success:
            self.u = np.full(np.shape(self.u), np.nan)
            self.y = None if self.y is None else np.full(np.shape(self.y), np.nan)
            self.cost = np.nan
            self.sigma_y = None if self.sigma_y is None else np.full(np.shape(self.sigma_y), np.nan)

    @property
    def g(self) -> np.ndarray | None:
        """DeePC's combination of data columns (None for model-based controllers).

        For the reduced formulation this is the minimum-norm ``g`` reproducing the
        optimal trajectory; it is computed on first access.
        """
        if callable(self._g):
            self._g = self._g()
        return self._g


def _sparse_dm(S) -> ca.DM:
    """A CasADi matrix with the nonzeros of ``S`` only (a selection matrix stays sparse: the
    Jacobians of its products are cheap; their values are those of the dense matrix)."""
    S = sparse.csc_matrix(S)
    S.eliminate_zeros()
    S.sort_indices()
    return ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist()), S.data.tolist())


def _block_factor(W: np.ndarray, blocks: int):
    """A factor ``M`` with ``M'M = kron(I_blocks, W)``, sparse block-diagonal (None for the identity);
    a diagonal ``W`` gives a diagonal factor (each input then weighs on itself only)."""
    if np.count_nonzero(W - np.diag(np.diag(W))) == 0:
        dg = np.diag(W)
        if np.all(dg == 1.0):
            return None
        return sparse.diags(np.tile(np.sqrt(np.maximum(dg, 0.0)), blocks), format="csr")
    F = _sqrt_psd(W)
    return None if F is None else sparse.kron(sparse.eye(blocks), F, format="csr")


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
    _structured: bool = False  # weights as sparse block factors (large QPs: see toolbox.deepc.LARGE)
    _solver_fallback: str | None = None  # for a special-purpose solver that does not fit the QP

    def _init_common(self, m: int, p: int, horizon: int, Q: Weight, R: Weight, opts: PredictiveOptions,
                     dt: float | None) -> None:
        """Validate and store what both controllers share (see :class:`PredictiveOptions`)."""
        self.m, self.p = int(m), int(p)
        self.dt = check_sampling_time(dt)
        self.horizon = N = check_int(horizon, "horizon")
        self.exogenous = check_exogenous(opts.exogenous, m)
        self.chosen = [i for i in range(m) if i not in self.exogenous]
        self.m_c, self.n_exo = len(self.chosen), len(self.exogenous)
        self.Q = as_weight(Q, p, "Q")
        self.R = as_weight(chosen_weight(R, m, self.chosen), self.m_c, "R")
        self.R_delta = as_weight(chosen_weight(opts.R_delta, m, self.chosen), self.m_c, "R_delta")
        self._use_delta = bool(np.any(self.R_delta))
        self.u_min = as_bounds(opts.u_min, self.m_c, m, self.chosen, "u_min")
        self.u_max = as_bounds(opts.u_max, self.m_c, m, self.chosen, "u_max")
        self.y_min = as_bounds(opts.y_min, p, p, range(p), "y_min")
        self.y_max = as_bounds(opts.y_max, p, p, range(p), "y_max")
        check_bound_order(self.u_min, self.u_max, "u")
        check_bound_order(self.y_min, self.y_max, "y")
        check_positive_weight(opts.y_soft, "y_soft")
        self.hold = check_int(opts.hold, "hold")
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
        self._below = check_fraction(opts.below_weight, "below_weight")
        if self._below > 0 and not self._upper.any():
            raise ValueError(f"below_weight {opts.below_weight!r} applies to outputs tracked 'upper', and none is")
        if self._below == 1.0:
            self._upper[:] = False  # the full weight below too: the two-sided cost, without slacks
        self.y_linear = as_vector(opts.y_linear, p, "y_linear")
        if not np.all(np.isfinite(self.y_linear)):
            raise ValueError(f"y_linear must be finite, got {opts.y_linear!r}")
        # the side each entry pushes its output towards must be held (bound or quadratic cost there)
        q = np.diag(self.Q)
        held_below = np.isfinite(self.y_min) | ((q > 0) & (~self._upper | (self._below > 0)))
        held_above = np.isfinite(self.y_max) | (q > 0)
        loose = np.flatnonzero(((self.y_linear > 0) & ~held_below) | ((self.y_linear < 0) & ~held_above))
        if loose.size:
            raise ValueError(
                f"y_linear pushes output(s) {loose.tolist()} towards a side with no bound and no tracking cost: "
                "the QP may be unbounded (give y_min for a positive entry, y_max for a negative one, or a weight "
                "Q on that side, e.g. below_weight > 0 with 'upper' tracking)")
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

    # -- introspection -------------------------------------------------------
    @property
    def uses_increment_cost(self) -> bool:
        """True when ``R_delta`` is non-zero (``solve`` then needs the last applied input)."""
        return self._use_delta

    @property
    def qp(self) -> ParametricQP:
        """The parametric QP (built on first access), e.g. to inspect its matrices or objective."""
        self.setup()
        return self._qp

    @property
    def n_variables(self) -> int:
        """Number of decision variables of the QP (built on first access)."""
        return self.qp.nx

    @property
    def n_solver_variables(self) -> int:
        """Number of variables of the QP handed to the solver first: fewer than :attr:`n_variables`
        when free variables are condensed out (e.g. the reduced DeePC's outputs, whose bounds
        are then checked after the solve)."""
        return self.qp.n_solver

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
        # selection matrices as sparse DMs: the same values, cheap Jacobians at any size
        u = ca.mtimes(_sparse_dm(self._Su), v) + (ca.mtimes(_sparse_dm(self._Sd), d) if self.n_exo else 0)
        # Tracking cost: sum_k ||y_k - yref_k||_Q^2 + ||u_c,k - uref_k||_R^2, as least-squares terms.
        uc = ca.mtimes(_sparse_dm(self._Su[np.concatenate([k * self.m + np.array(self.chosen) for k in range(N)])]), v)
        if self._structured:
            QN, RN = _block_factor(self.Q, N), _block_factor(self.R, N)
        else:
            QN, RN = _sqrt_psd(np.kron(np.eye(N), self.Q)), _sqrt_psd(np.kron(np.eye(N), self.R))
        squares = [(1.0, RN, uc - uref)]
        uprev = ca.MX.sym("uprev", m_c if self._use_delta else 0)
        if self._use_delta:
            # the chosen inputs change only between hold blocks: sum_b ||v_b - v_{b-1}||^2, v_{-1} = uprev
            nb = self.n_blocks
            Dv = np.eye(nb * m_c) - np.eye(nb * m_c, k=-m_c)
            E0 = np.zeros((nb * m_c, m_c))
            E0[:m_c] = np.eye(m_c)
            RD = _block_factor(self.R_delta, nb) if self._structured else _sqrt_psd(np.kron(np.eye(nb), self.R_delta))
            squares.append((1.0, RD, ca.mtimes(ca.DM(Dv), v) - ca.mtimes(ca.DM(E0), uprev)))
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
                if sparse.issparse(QN):
                    QN = QN.toarray()
                qd = np.sqrt(np.tile(np.diag(self.Q), N))
                Wu, err_u = np.diag(qd[ru]), y[ru.tolist()] - yref[ru.tolist()]
                squares.append((1.0, np.diag(qd[r2]), y[r2.tolist()] - yref[r2.tolist()]))
            s_up = ca.MX.sym("s_up", ru.size)
            parts.append(s_up)
            lbx.append(np.zeros(ru.size))
            ubx.append(np.full(ru.size, np.inf))
            # w (y - yref)^2 + (1 - w) s^2 with s >= max(y - yref, 0): weight 1 above, w below
            if self._below > 0.0:
                squares.append((self._below, Wu, err_u))
            if self._below < 1.0:
                squares.append((1.0 - self._below, Wu, s_up))
            g.append(err_u - s_up)
            lbg = np.concatenate([lbg if lbg is not None else np.zeros(0), np.full(ru.size, -np.inf)])
            ubg = np.concatenate([ubg if ubg is not None else np.zeros(0), np.zeros(ru.size)])
        else:
            squares.append((1.0, QN, y - yref))
        if np.any(self.y_linear):
            plin = list(plin) + [(np.tile(self.y_linear, N), y)]  # the economic term sum_k c' y_k
        x = ca.vertcat(*parts)
        lbx, ubx = np.concatenate(lbx), np.concatenate(ubx)
        lazy = np.zeros(x.shape[0], dtype=bool)
        if self._lazy_outputs:
            lazy[self.nv: self.nv + N * p] = True  # see ParametricQP: exact, often a smaller QP
        params = ca.vertcat(head, yref, uref, d, uprev)
        self._qp = ParametricQP(x, params, squares + psq, plin, g, lbg, ubg, lbx, ubx,
                                solver=self.solver, solver_options=dict(self.options.solver_options or {}), lazy=lazy,
                                fallback=self._solver_fallback)
        self.solver = self._qp.solver_used
        return self

    # -- solving -----------------------------------------------------------
    def _prepare_refs(self, y_ref, u_ref, d):
        return references(y_ref, u_ref, d, self.horizon, self.p, self.m, self.chosen)

    def _previous_input(self, u_prev, u_ini) -> np.ndarray:
        """The last applied chosen input for the increment cost (empty when ``R_delta`` is 0)."""
        if not self._use_delta:
            return np.zeros(0)
        return previous_input(u_prev, u_ini, self.m, self.chosen)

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

    def set_input_bounds(self, u_min: Bound, u_max: Bound) -> tuple:
        """Change the chosen inputs' bounds for the solves to come (e.g. per closed-loop run).

        The QP is not built again when only the values of finite bounds change; a bound that
        turns finite or infinite builds it again on the next solve.

        Parameters
        ----------
        u_min, u_max : float or array_like
            New bounds, as :attr:`PredictiveOptions.u_min` (a scalar, ``(m_c,)`` or ``(m,)``).

        Returns
        -------
        tuple of numpy.ndarray
            The bounds before the change, ``(u_min, u_max)``, each ``(m_c,)``: give them back to
            restore them.

        Raises
        ------
        ValueError
            If a bound has the wrong shape, is NaN, or a lower bound is above its upper bound.
        """
        lo, hi = input_bounds(u_min, u_max, self.m_c, self.m, self.chosen)
        old = (self.u_min.copy(), self.u_max.copy())
        self.u_min, self.u_max = lo, hi
        if self._qp is not None:
            nb = self.n_blocks
            same = (np.array_equal(np.isfinite(lo), np.isfinite(old[0]))
                    and np.array_equal(np.isfinite(hi), np.isfinite(old[1])))
            if same:
                lbx, ubx = self._qp.lbx.copy(), self._qp.ubx.copy()
                lbx[: self.nv], ubx[: self.nv] = np.tile(lo, nb), np.tile(hi, nb)
                self._qp.set_bounds(lbx, ubx)
            else:
                self._qp = None  # which bounds are infinite is the QP's structure: built again
        return old

    def reset(self):
        """Forget the warm start (e.g. before a new closed-loop run)."""
        if self._qp is not None:
            self._qp.reset_warm_start()
