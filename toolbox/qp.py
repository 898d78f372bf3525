"""A parametric QP built once from CasADi symbols and solved many times.

The problem is written symbolically (MX) as::

    min_x  f(x, p) = sum_k w_k ||M_k z_k(x, p)||^2 + sum_l a_l' z_l(x, p)
    s.t.   lbg <= g(x, p) <= ubg,   lbx <= x <= ubx

with every ``z`` and ``g`` affine in ``(x, p)``. :class:`ParametricQP` takes the
Jacobians of those affine expressions with CasADi (checking that they are affine)
and assembles, numerically and once, the QP matrices ``H`` and ``A`` and the maps
from ``p`` to the linear term, the constant term and the constraint offset.
Variables that are free and strictly convex are condensed out exactly, and
bounds declared lazy are checked on a condensed first solve before the full QP
is used. Each solve is then a few small matrix-vector products and one (rarely
two) call of the ``conic`` plugin, warm-started from the previous solution.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy import linalg, sparse

from .native import DaqpWorkspace, InteriorPointWorkspace, LowRankBoxWorkspace
from .solvers import DEFAULT_SOLVER, merged_options, solver_info
from .validation import as_vector

__all__ = ["ParametricQP", "QPSolution", "LinearTerm"]

log = logging.getLogger(__name__)


@dataclass
class QPSolution:
    """Raw solution of one QP solve.

    Attributes
    ----------
    x : numpy.ndarray
        Primal solution (NaN when the solve failed without an iterate).
    cost : float
        Objective ``f(x, p)`` including its constant part.
    success : bool
        Solver-reported success, and a finite solution.
    status : str
        Solver return status.
    solve_time : float
        Wall time of the solve call in seconds (parameter evaluation included).
    iterations : int or None
        Iterations reported by the solver, when it reports them.
    """

    x: np.ndarray
    cost: float
    success: bool
    status: str
    solve_time: float
    iterations: int | None = None


@dataclass(frozen=True)
class LinearTerm:
    """The affine expression ``M @ v + rest`` with a large constant matrix ``M``, for :class:`ParametricQP`.

    Its Jacobian is taken from ``M`` directly: CasADi's AD of a large dense product is
    slow (about 12 s for a 324 x 4,000 matrix, the full DeePC constraints at 2,000 data
    columns), although the expression is linear.

    Attributes
    ----------
    M : numpy.ndarray
        Constant matrix, ``(k, n_v)``.
    v : casadi.MX
        Symbol (or vertical concatenation of symbols) that is part of the decision variable.
    rest : casadi.MX or None
        The remaining affine part, ``(k, 1)``, or None.
    """

    M: np.ndarray
    v: ca.MX
    rest: ca.MX | None = None

    @property
    def expr(self) -> ca.MX:
        """The expression as CasADi MX (for the symbolic objective and constraints)."""
        prod = ca.mtimes(ca.DM(self.M), self.v)
        return prod if self.rest is None else prod + self.rest

    @property
    def shape(self) -> tuple:
        """``(k, 1)``, like an MX column."""
        return (self.M.shape[0], 1)


class ParametricQP:
    """Parametric convex QP: built once, solved many times.

    The objective is given as a sum of weighted least-squares and linear terms
    of affine CasADi expressions (the form every predictive-control cost takes)::

        f(x, p) = sum_k w_k ||M_k z_k(x, p)||^2 + sum_l a_l' z_l(x, p)

    Only the Jacobians of the affine ``z`` with respect to ``x`` and ``p`` are
    taken with CasADi (cheap: the expressions are linear and sparse); the QP
    matrices are then assembled numerically, so building does not grow with the
    size of the dense weights, and the symbolic objective ``f`` stays available
    (:attr:`f`) for inspection and for cross-checking.

    Parameters
    ----------
    x : casadi.MX
        Decision variable (column vector symbol).
    p : casadi.MX
        Parameter (column vector symbol).
    squares : list of tuple
        ``(w, M, z)``: scalar weight, matrix (``None`` for the identity; dense or SciPy sparse)
        and affine MX expression. ``w * M' M`` must be positive semi-definite.
    linear : list of tuple, optional
        ``(a, z)``: coefficient vector and affine MX expression.
    g : casadi.MX or list of casadi.MX and LinearTerm, optional
        Constraint expressions, affine in ``x`` and ``p`` (a list is stacked in order).
    lbg, ubg : array_like, optional
        Constant bounds of ``g`` (may be infinite).
    lbx, ubx : array_like, optional
        Constant bounds of ``x`` (may be infinite).
    solver : str
        QP solver: a CasADi conic plugin or ``"daqp-native"`` (see :data:`toolbox.solvers.SOLVERS`).
    solver_options : dict, optional
        Solver options, merged over the solver's defaults.
    lazy : array_like of bool, optional
        Variables whose bounds may be checked after the solve instead of imposed in it:
        where dropping them lets those variables be condensed out, a smaller QP is solved
        first and its solution kept when it satisfies them; otherwise the full QP is solved.
        The result is the same either way.
    fallback : str, optional
        For the special-purpose ``solver="lowrank"`` (bounds only, Hessian diagonal plus low
        rank: each square term either adds to the diagonal or has few rows): the solver used
        for a stage that does not have that structure. None: such a QP raises ValueError.

    Raises
    ------
    ValueError
        If an expression is not affine, or the bounds are inconsistent.
    """

    def __init__(self, x, p, squares, linear=(), g=None, lbg=None, ubg=None, lbx=None, ubx=None,
                 solver=DEFAULT_SOLVER, solver_options=None, lazy=None, fallback=None):
        self.nx = nx = x.shape[0]
        self.np = npar = p.shape[0]
        pieces = [] if g is None else (list(g) if isinstance(g, (list, tuple)) else [g])
        g = ca.vertcat(*[z.expr if isinstance(z, LinearTerm) else z for z in pieces]) if pieces else ca.MX(0, 1)
        self.ng = g.shape[0]
        self._x, self._p = x, p
        affine = _AffineMaps(x, p)
        H = sparse.csc_matrix((nx, nx))
        Qxp = np.zeros((nx, npar))
        q0 = np.zeros(nx)
        Cpp = np.zeros((npar, npar))
        cp = np.zeros(npar)
        c0 = 0.0
        # the structure "lowrank" needs: H = diag(D) + U U' (see _Stage)
        lowrank = solver_info(solver).backend == "lowrank"
        Dvec, Ucols, why = np.zeros(nx), [], None
        for w, M, z in squares:
            Jx, Jp, z0 = affine(z)
            if M is not None:
                if sparse.issparse(M):
                    M = sparse.csr_matrix(M, dtype=float)
                    Jx, Jp, z0 = sparse.csc_matrix(M @ Jx), np.asarray(M @ Jp), np.asarray(M @ z0).reshape(-1)
                else:
                    M = np.asarray(M, dtype=float)
                    Jx, Jp, z0 = sparse.csc_matrix(Jx.T @ M.T).T, M @ Jp, M @ z0
            JtJ = Jx.T @ Jx
            H = H + 2 * w * JtJ
            Qxp += 2 * w * (Jx.T @ Jp)
            q0 += 2 * w * (Jx.T @ z0)
            Cpp += w * (Jp.T @ Jp)
            cp += 2 * w * (Jp.T @ z0)
            c0 += w * float(z0 @ z0)
            if lowrank and why is None:
                JtJ = sparse.csr_matrix(JtJ)
                diag = JtJ.diagonal()
                off = JtJ - sparse.diags(diag, format="csr")
                off.eliminate_zeros()
                if off.nnz == 0:
                    Dvec += 2 * w * diag
                elif w > 0 and Jx.shape[0] <= nx:
                    Ucols.append(np.sqrt(2 * w) * Jx.T.toarray())
                else:
                    why = "a cost term that is neither diagonal nor of low rank"
        for a, z in linear:
            Jx, Jp, z0 = affine(z)
            a = np.asarray(a, dtype=float).reshape(-1)
            q0 += Jx.T @ a
            cp += Jp.T @ a
            c0 += float(a @ z0)
        self._terms = (list(squares), list(linear))
        self._f = None
        self.g = g
        """The symbolic constraints (MX)."""
        maps = [affine(z) for z in pieces] or [affine(g)]
        Ax = sparse.vstack([mp[0] for mp in maps], format="csc")
        Ap = np.vstack([mp[1] for mp in maps])
        b0 = np.concatenate([mp[2] for mp in maps])
        H = sparse.csc_matrix(0.5 * (H + H.T))
        Ax = sparse.csc_matrix(Ax)
        self._full = (H, q0, Qxp, c0, cp, Cpp)  # the objective before condensing (objective())
        self._b0, self._Bp = b0, Ap
        self.lbx = self._bounds(lbx, nx, -np.inf, "lbx")
        self.ubx = self._bounds(ubx, nx, np.inf, "ubx")
        self.lbg = self._bounds(lbg, self.ng, -np.inf, "lbg")
        self.ubg = self._bounds(ubg, self.ng, np.inf, "ubg")
        for lo, hi, name in ((self.lbx, self.ubx, "x"), (self.lbg, self.ubg, "g")):
            self._check_order(lo, hi, name)
        self.solver_name = solver
        self.info = solver_info(solver)
        self._solver_options = solver_options
        self._fallback = fallback
        self._lowrank, self._lowrank_why = None, why
        if lowrank and why is None:
            if np.any(np.isfinite(self.lbg) | np.isfinite(self.ubg)):
                self._lowrank_why = "constraint rows (it takes bounds only)"
            else:
                U = np.hstack(Ucols) if Ucols else np.zeros((nx, 0))
                self._lowrank = (Dvec, U)
        # Lazy bounds: where dropping a variable's bounds lets it be condensed out, a first stage
        # solves without them; its solution is returned when it satisfies them (it is then optimal
        # for the full problem too), otherwise the full problem is solved.
        lazy = np.zeros(nx, dtype=bool) if lazy is None else np.asarray(lazy, dtype=bool).reshape(-1)
        if lazy.shape != (nx,):
            raise ValueError(f"lazy must have {nx} entries, got {lazy.size}")
        unconstrained = np.diff(Ax.indptr) == 0
        lazy &= unconstrained & ~(np.isinf(self.lbx) & np.isinf(self.ubx))
        data = (H, q0, Qxp, c0, cp, Cpp, Ax)
        self._stages = []
        if lazy.any():
            relaxed = _Stage(*data, np.where(lazy, -np.inf, self.lbx), np.where(lazy, np.inf, self.ubx), self)
            if relaxed.recover is not None and np.all(np.isin(np.flatnonzero(lazy), relaxed.recover[0])):
                self._stages.append(relaxed)
                self._lazy = np.flatnonzero(lazy)
        self._stages.append(_Stage(*data, self.lbx, self.ubx, self))
        primary = self._stages[0]
        self.A, self.semidefinite = primary.A, primary.semidefinite

    @property
    def H(self) -> ca.DM:
        """The Hessian of the (first-stage) QP handed to the solver, as a CasADi matrix."""
        return self._stages[0].H

    @property
    def f(self):
        """The symbolic objective (MX), equal to ``0.5 x'Hx + q(p)'x + c(p)`` (built on first access)."""
        if self._f is None:
            f = 0
            squares, linear = self._terms
            for w, M, z in squares:
                if M is not None:
                    M = _to_dm(M) if sparse.issparse(M) else ca.DM(np.asarray(M, dtype=float))
                f = f + w * ca.sumsqr(z if M is None else ca.mtimes(M, z))
            for a, z in linear:
                f = f + ca.dot(ca.DM(np.asarray(a, dtype=float).reshape(-1)), z)
            self._f = f
        return self._f

    @property
    def solver_used(self) -> str:
        """The solver of the first stage: :attr:`solver_name`, or the ``fallback`` when the
        special-purpose solver did not fit the QP."""
        return self._stages[0].name

    def data(self, p):
        """The parameter-dependent QP data ``(q, c, b)`` of the first stage (see :meth:`conic_args`)."""
        return self._stages[0].data(np.asarray(p, dtype=float).reshape(-1))

    def conic_args(self, p):
        """Arguments of the first stage's ``conic`` call for ``p`` (warm start included), and ``c(p)``.

        The solver sees the condensed problem: :attr:`n_solver` variables.
        """
        return self._stages[0].conic_args(p)

    @property
    def n_solver(self) -> int:
        """Number of variables of the (first-stage) QP handed to the solver."""
        return len(self._stages[0].keep)

    @property
    def _solver(self):
        return self._stages[0].solver

    @property
    def _warm(self):
        return self._stages[0].warm

    def evaluate(self, x, p) -> float:
        """The symbolic objective ``f(x, p)`` evaluated by CasADi (a cross-check of the assembly)."""
        return float(ca.Function("f", [self._x, self._p], [self.f])(x, p))

    def objective(self, x, p) -> float:
        """``0.5 x'Hx + q(p)'x + c(p)`` from the assembled matrices."""
        x, p = np.asarray(x, float).reshape(-1), np.asarray(p, float).reshape(-1)
        H, q0, Qxp, c0, cp, Cpp = self._full
        return float(0.5 * x @ (H @ x) + (q0 + Qxp @ p) @ x + c0 + cp @ p + p @ (Cpp @ p))

    @staticmethod
    def _check_order(lo, hi, name):
        bad = np.nonzero(lo > hi)[0]
        if bad.size:
            raise ValueError(f"inconsistent bounds on {name}: lower above upper at entries {bad.tolist()[:10]}")

    @staticmethod
    def _bounds(val, n, default, name):
        return np.full(n, default) if val is None else as_vector(val, n, name)

    def reset_warm_start(self) -> None:
        """Forget the previous solution (the next solve starts cold)."""
        for st in self._stages:
            st.warm = None
            if isinstance(st.solver, (DaqpWorkspace, InteriorPointWorkspace, LowRankBoxWorkspace)):
                st.solver.reset()

    def set_bounds(self, lbx=None, ubx=None) -> None:
        """Change the variables' bounds between solves, without building the QP again.

        Only the values of the finite bounds may change: which bounds are infinite decides
        what the QP condenses out, so it is kept. The warm start is kept (a solver starts
        from it and finds the new active set).

        Parameters
        ----------
        lbx, ubx : array_like, optional
            New bounds of ``x``, ``(nx,)``; None keeps the present ones.

        Raises
        ------
        ValueError
            If a bound is NaN, the shape is wrong, a lower bound is above its upper bound, or
            a bound changes between finite and infinite.
        """
        lo = self.lbx if lbx is None else self._bounds(lbx, self.nx, -np.inf, "lbx")
        hi = self.ubx if ubx is None else self._bounds(ubx, self.nx, np.inf, "ubx")
        for new, old, name in ((lo, self.lbx, "lbx"), (hi, self.ubx, "ubx")):  # NaN: refused by _bounds
            moved = np.flatnonzero(np.isfinite(new) != np.isfinite(old))
            if moved.size:
                raise ValueError(f"set_bounds keeps which bounds are infinite (the QP's structure): {name} changes "
                                 f"between finite and infinite at entries {moved.tolist()[:10]}; build the QP again")
        self._check_order(lo, hi, "x")
        self.lbx, self.ubx = lo.copy(), hi.copy()
        relaxed = len(self._stages) > 1  # the first stage solves without the lazy bounds
        for k, st in enumerate(self._stages):
            l, h = self.lbx, self.ubx
            if relaxed and k == 0:
                l, h = l.copy(), h.copy()
                l[self._lazy], h[self._lazy] = -np.inf, np.inf
            st.lbx, st.ubx = l[st.keep], h[st.keep]

    def solve(self, p) -> QPSolution:
        """Solve the QP for the parameter value ``p`` (1-D array of length ``np``)."""
        t0 = time.perf_counter()
        p = np.asarray(p, dtype=float).reshape(-1)
        for k, stage in enumerate(self._stages):
            sol = stage.solve(p)
            last = k == len(self._stages) - 1
            if last:
                break
            if sol.success:
                x = sol.x[self._lazy]
                lo, hi = self.lbx[self._lazy], self.ubx[self._lazy]
                tol = 1e-9 * (1.0 + np.maximum(np.abs(np.where(np.isfinite(lo), lo, 0)),
                                               np.abs(np.where(np.isfinite(hi), hi, 0))))
                if np.all(x >= lo - tol) and np.all(x <= hi + tol):
                    break
        sol.solve_time = time.perf_counter() - t0
        return sol


class _Stage:
    """One QP handed to the solver: free, strictly convex variables condensed out exactly."""

    def __init__(self, H, q0, Qxp, c0, cp, Cpp, Ax, lbx, ubx, owner):
        nx = H.shape[0]
        self.nx = nx
        free = np.isinf(lbx) & np.isinf(ubx) & (np.diff(Ax.indptr) == 0)
        self.keep = np.arange(nx)
        self.recover = None
        cf = None
        if free.any() and not free.all():
            fi, ki = np.flatnonzero(free), np.flatnonzero(~free)
            H = sparse.csc_matrix(H)  # kept sparse: the full DeePC QP has thousands of variables
            try:
                cf = linalg.cho_factor(H[fi][:, fi].toarray())
            except linalg.LinAlgError:
                cf = None
            if cf is not None:
                Hkf = H[ki][:, fi].toarray()
                Kf = linalg.cho_solve(cf, Hkf.T)          # Hff^-1 Hfk
                a0 = linalg.cho_solve(cf, q0[fi])         # Hff^-1 q0f
                Ap_ = linalg.cho_solve(cf, Qxp[fi])       # Hff^-1 Qf
                H = sparse.csc_matrix(H[ki][:, ki] - sparse.csc_matrix(Hkf) @ sparse.csc_matrix(Kf))
                c0 = c0 - 0.5 * float(q0[fi] @ a0)
                cp = cp - Qxp[fi].T @ a0
                Cpp = Cpp - 0.5 * (Qxp[fi].T @ Ap_)
                q0, Qxp = q0[ki] - Hkf @ a0, Qxp[ki] - Hkf @ Ap_
                Ax = Ax[:, ki]
                self.keep, self.recover = ki, (fi, Kf, a0, Ap_)
        self._Hsym, self._Hdm = 0.5 * (H + H.T), None
        self.A = _to_dm(Ax)
        self.q0, self.Qxp, self.c0, self.cp, self.Cpp = q0, Qxp, c0, cp, Cpp
        self.b0, self.Bp = owner._b0, owner._Bp
        self.lbg, self.ubg = owner.lbg, owner.ubg
        self.lbx, self.ubx = lbx[self.keep], ubx[self.keep]
        self.info = owner.info
        name = owner.solver_name
        lowrank = None
        if self.info.backend == "lowrank":
            lowrank, why = self._lowrank_factors(owner, H, cf)
            if lowrank is None:
                if owner._fallback is None:
                    raise ValueError(f"solver {name!r} cannot solve this QP: {why}")
                log.info("solver %s does not fit this QP (%s): using %s", name, why, owner._fallback)
                name = owner._fallback
                self.info = solver_info(name)
        self.name = name
        self.semidefinite = False if lowrank is not None else not _is_positive_definite(H)
        extra = self.info.semidefinite_options if self.semidefinite else None
        if extra:
            log.info("the QP Hessian is only positive semi-definite: using %s options %s", name, extra)
        user = owner._solver_options if name == owner.solver_name else None
        opts = merged_options(name, {**(extra or {}), **(user or {})})
        try:
            if lowrank is not None:
                self.solver = LowRankBoxWorkspace(*lowrank, opts)
            elif self.info.backend == "daqp":
                self.solver = DaqpWorkspace(np.array(self.H), np.array(self.A), opts)
            elif self.info.backend == "ipm":
                self.solver = InteriorPointWorkspace(sparse.csc_matrix(0.5 * (H + H.T)), Ax, opts)
            else:
                self.solver = ca.conic("qp", name, {"h": self.H.sparsity(), "a": self.A.sparsity()}, opts)
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"could not create QP solver {name!r} with options {opts}: {_short(exc)}") from None
        self.warm = None

    @property
    def H(self) -> ca.DM:
        """The (condensed) Hessian as a CasADi matrix (built on first access)."""
        if self._Hdm is None:
            self._Hdm = _to_dm(self._Hsym)
        return self._Hdm

    def _lowrank_factors(self, owner, H, cf):
        """``(d, U)`` with this stage's (condensed) Hessian ``= diag(d) + U U'``, or ``(None, why)``."""
        if owner._lowrank is None:
            return None, owner._lowrank_why
        D, U = owner._lowrank
        if self.recover is not None:
            # H_kk - H_kf H_ff^-1 H_fk = D_k + U_k (I - U_f' H_ff^-1 U_f) U_k' (D is diagonal: H_kf = U_k U_f')
            fi, ki = self.recover[0], self.keep
            Uf = U[fi]
            C = np.eye(U.shape[1]) - Uf.T @ linalg.cho_solve(cf, Uf)
            ev, V = np.linalg.eigh(0.5 * (C + C.T))
            keep = ev > 1e-14 * max(1.0, float(ev.max(initial=0.0)))
            D, U = D[ki], U[ki] @ (V[:, keep] * np.sqrt(ev[keep]))
        n = D.size
        if np.any(D <= 0):
            return None, "a bounded variable without a diagonal weight of its own"
        if U.shape[1] > max(n // 4, 1):
            return None, f"a Hessian of rank {U.shape[1]} beyond the diagonal, more than a quarter of {n}"
        Hd = np.asarray(sparse.csr_matrix(H).toarray())
        Hd = 0.5 * (Hd + Hd.T)
        err = np.abs(Hd - U @ U.T - np.diag(D)).max(initial=0.0)
        if err > 1e-9 * max(1.0, np.abs(Hd).max(initial=0.0)):
            return None, f"a Hessian that is not diagonal plus low rank (mismatch {err:.2g})"
        return (D, U), None

    def data(self, p):
        return self.q0 + self.Qxp @ p, self.c0 + self.cp @ p + p @ (self.Cpp @ p), self.b0 + self.Bp @ p

    def conic_args(self, p):
        q, c, b = self.data(np.asarray(p, dtype=float).reshape(-1))
        # the low-rank solver keeps its own factors: no dense CasADi Hessian is built for it
        h = None if isinstance(self.solver, LowRankBoxWorkspace) else self.H
        args = dict(h=h, g=q, a=self.A, lbx=self.lbx, ubx=self.ubx, lba=self.lbg - b, uba=self.ubg - b)
        if self.warm is not None and self.info.warm_start:
            args.update(x0=self.warm[0], lam_x0=self.warm[1], lam_a0=self.warm[2])
        return args, c

    def expand(self, xk, p):
        if self.recover is None:
            return xk
        fi, Kf, a0, Ap_ = self.recover
        x = np.empty(self.nx)
        x[self.keep] = xk
        x[fi] = -(Kf @ xk) - a0 - Ap_ @ p
        return x

    def solve(self, p) -> QPSolution:
        t0 = time.perf_counter()
        args, c = self.conic_args(p)
        try:
            sol = self.solver(**args)
            stats = self.solver.stats()
            status = str(stats.get("return_status", "unknown"))
            success = bool(stats.get("success", False))
            iters = stats.get("iter_count", stats.get("iterations"))
        except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # a solver that raises is a failed solve (reported, never an input to apply)
            log.debug("QP solver %s raised: %s", self.info.name, exc)
            sol, status, success, iters = None, f"solver error: {_short(exc)}", False, None
        elapsed = time.perf_counter() - t0
        if sol is None:
            self.warm = None
            return QPSolution(np.full(self.nx, np.nan), np.nan, False, status, elapsed, None)
        x = self.expand(np.asarray(sol["x"]).reshape(-1), p)
        if not np.isfinite(x).all():
            success = False
        self.warm = (sol["x"], sol["lam_x"], sol["lam_a"]) if success else None
        cost = float(sol["cost"]) + float(c)
        return QPSolution(x, cost, success, status, elapsed, int(iters) if iters is not None else None)


class _AffineMaps:
    """``z -> (Jx, Jp, z0)`` with ``z = Jx x + Jp p + z0`` for affine MX expressions of ``(x, p)``."""

    def __init__(self, x, p):
        self.x, self.p = x, p
        self.zx, self.zp = ca.DM.zeros(x.shape[0]), ca.DM.zeros(p.shape[0])

    def __call__(self, z):
        if isinstance(z, LinearTerm):
            sel = ca.jacobian(z.v, self.x)  # v is made of symbols of x: a constant selection
            if ca.depends_on(sel, ca.vertcat(self.x, self.p)) or ca.depends_on(z.v, self.p):
                raise ValueError("LinearTerm.v must be made of symbols of the decision variable")
            S = sparse.csc_matrix(ca.DM(ca.Function("sel", [self.x], [sel])(self.zx)).sparse())
            Jx = sparse.csc_matrix(S.T @ np.asarray(z.M, dtype=float).T).T
            if z.rest is None:
                return Jx, np.zeros((Jx.shape[0], self.p.shape[0])), np.zeros(Jx.shape[0])
            Rx, Rp, r0 = self(z.rest)
            return sparse.csc_matrix(Jx + Rx), Rp, r0
        n = z.shape[0]
        if n == 0:
            return sparse.csc_matrix((0, self.x.shape[0])), np.zeros((0, self.p.shape[0])), np.zeros(0)
        Jx, Jp = ca.jacobian(z, self.x), ca.jacobian(z, self.p)
        if ca.depends_on(Jx, ca.vertcat(self.x, self.p)) or ca.depends_on(Jp, ca.vertcat(self.x, self.p)):
            raise ValueError("an objective term or constraint is not affine in (x, p): not a QP")
        Jx, Jp, z0 = ca.Function("affine", [self.x, self.p], [Jx, Jp, z])(self.zx, self.zp)
        # Jp through SciPy: the same array as np.asarray(DM) (C order: the same BLAS paths), faster when large
        return (sparse.csc_matrix(ca.DM(Jx).sparse()), np.ascontiguousarray(ca.DM(Jp).sparse().toarray()),
                np.asarray(ca.DM(z0)).reshape(-1))


def _to_dm(S) -> ca.DM:
    """CasADi matrix of a SciPy sparse matrix: dense when a quarter or more is filled."""
    S = sparse.csc_matrix(S)
    S.sum_duplicates()  # CasADi needs sorted, unique row indices in each column
    S.eliminate_zeros()
    S.sort_indices()
    n = S.shape[0] * S.shape[1]
    if n and S.nnz >= 0.25 * n:
        return ca.DM(S.toarray())
    return ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist()), S.data.tolist())


def _is_positive_definite(H, rtol: float = 1e-10) -> bool:
    """True when the smallest eigenvalue of ``H`` exceeds ``rtol`` times the largest."""
    if H.shape[0] == 0:
        return True
    H = H.toarray() if sparse.issparse(H) else np.asarray(H)
    if np.any(np.diag(H) <= 0):
        return False
    ev = np.linalg.eigvalsh(0.5 * (H + H.T))
    return bool(ev[0] > rtol * max(ev[-1], 1e-300))


def _short(exc: Exception) -> str:
    """The last meaningful line of a CasADi error message."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__
