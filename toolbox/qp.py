"""A parametric QP built once from CasADi symbols and solved many times.

The problem is written symbolically (MX) as::

    min_x  f(x, p)          f quadratic in x, affine-quadratic in p
    s.t.   lbg <= g(x, p) <= ubg,   lbx <= x <= ubx

with ``g`` affine in ``x`` and ``p``. :class:`ParametricQP` checks that the
Hessian and the constraint Jacobian do not depend on ``p``, evaluates them
once, and keeps one compiled CasADi function ``p -> (q, c, b)`` for the
linear term, the constant term and the constraint offset. Each solve is then
one call of that function and one call of the ``conic`` plugin, warm-started
from the previous solution.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .solvers import merged_options, solver_info

__all__ = ["ParametricQP", "QPSolution"]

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


class ParametricQP:
    """Parametric convex QP: built once, solved many times.

    Parameters
    ----------
    x : casadi.MX
        Decision variable (column vector symbol).
    p : casadi.MX
        Parameter (column vector symbol).
    f : casadi.MX
        Scalar objective, quadratic in ``x``.
    g : casadi.MX, optional
        Constraint expressions, affine in ``x``.
    lbg, ubg : array_like, optional
        Constant bounds of ``g`` (may be infinite).
    lbx, ubx : array_like, optional
        Constant bounds of ``x`` (may be infinite).
    solver : str
        CasADi conic plugin (see :data:`toolbox.solvers.SOLVERS`).
    solver_options : dict, optional
        Plugin options, merged over the defaults of the plugin.

    Raises
    ------
    ValueError
        If the problem is not a QP with parameter-independent matrices, or the
        bounds are inconsistent.
    """

    def __init__(self, x, p, f, g=None, lbg=None, ubg=None, lbx=None, ubx=None,
                 solver="daqp", solver_options=None):
        self.nx = x.shape[0]
        self.np = p.shape[0]
        g = ca.MX(0, 1) if g is None else g
        self.ng = g.shape[0]
        zero_x = ca.DM.zeros(self.nx)
        Hs, grad = ca.hessian(f, x)
        J = ca.jacobian(g, x)
        if ca.depends_on(Hs, p) or ca.depends_on(J, p):
            raise ValueError("the problem's Hessian or constraint matrix depends on the parameters: not a parametric QP")
        if ca.depends_on(Hs, x) or ca.depends_on(J, x):
            raise ValueError("the objective is not quadratic or the constraints are not affine in x")
        mats = ca.Function("qp_mats", [x, p], [Hs, J])
        H, A = mats(zero_x, ca.DM.zeros(self.np))
        self.H = ca.DM(H)
        self.A = ca.DM(A)
        q = ca.substitute(grad, x, zero_x)
        c = ca.substitute(f, x, zero_x)
        b = ca.substitute(g, x, zero_x)
        self._data = ca.Function("qp_data", [p], [q, c, b])
        self.lbx = self._bounds(lbx, self.nx, -np.inf, "lbx")
        self.ubx = self._bounds(ubx, self.nx, np.inf, "ubx")
        self.lbg = self._bounds(lbg, self.ng, -np.inf, "lbg")
        self.ubg = self._bounds(ubg, self.ng, np.inf, "ubg")
        for lo, hi, name in ((self.lbx, self.ubx, "x"), (self.lbg, self.ubg, "g")):
            bad = np.nonzero(lo > hi)[0]
            if bad.size:
                raise ValueError(f"inconsistent bounds on {name}: lower above upper at entries {bad.tolist()[:10]}")
        self.solver_name = solver
        self.info = solver_info(solver)
        self.semidefinite = not _is_positive_definite(np.asarray(self.H))
        extra = self.info.semidefinite_options if self.semidefinite else None
        if extra:
            log.info("the QP Hessian is only positive semi-definite: using %s options %s", solver, extra)
        opts = merged_options(solver, {**(extra or {}), **(solver_options or {})})
        try:
            self._solver = ca.conic("qp", solver, {"h": self.H.sparsity(), "a": self.A.sparsity()}, opts)
        except RuntimeError as exc:
            raise ValueError(f"could not create QP solver {solver!r} with options {opts}: {_short(exc)}") from None
        self._warm = None

    @staticmethod
    def _bounds(val, n, default, name):
        if val is None:
            return np.full(n, default)
        arr = np.asarray(val, dtype=float).reshape(-1)
        if arr.size == 1:
            arr = np.full(n, float(arr[0]))
        if arr.shape != (n,):
            raise ValueError(f"{name} must have {n} entries, got {arr.size}")
        if np.isnan(arr).any():
            raise ValueError(f"{name} contains NaN")
        return arr

    def reset_warm_start(self) -> None:
        """Forget the previous solution (the next solve starts cold)."""
        self._warm = None

    def solve(self, p) -> QPSolution:
        """Solve the QP for the parameter value ``p`` (1-D array of length ``np``)."""
        t0 = time.perf_counter()
        q, c, b = self._data(p)
        b = np.asarray(b).reshape(-1)
        args = dict(h=self.H, g=q, a=self.A, lbx=self.lbx, ubx=self.ubx,
                    lba=self.lbg - b, uba=self.ubg - b)
        if self._warm is not None and self.info.warm_start:
            args.update(x0=self._warm[0], lam_x0=self._warm[1], lam_a0=self._warm[2])
        try:
            sol = self._solver(**args)
            stats = self._solver.stats()
            status = str(stats.get("return_status", "unknown"))
            success = bool(stats.get("success", False))
            iters = stats.get("iter_count", stats.get("iterations"))
        except RuntimeError as exc:
            sol, status, success, iters = None, f"solver error: {_short(exc)}", False, None
        elapsed = time.perf_counter() - t0
        if sol is None:
            self._warm = None
            return QPSolution(np.full(self.nx, np.nan), np.nan, False, status, elapsed, None)
        x = np.asarray(sol["x"]).reshape(-1)
        if not np.isfinite(x).all():
            success = False
        if success:
            self._warm = (sol["x"], sol["lam_x"], sol["lam_a"])
        else:
            self._warm = None
        cost = float(sol["cost"]) + float(c)
        return QPSolution(x, cost, success, status, elapsed, int(iters) if iters is not None else None)


def _is_positive_definite(H: np.ndarray, rtol: float = 1e-10) -> bool:
    """True when the smallest eigenvalue of ``H`` exceeds ``rtol`` times the largest."""
    if H.size == 0:
        return True
    ev = np.linalg.eigvalsh(0.5 * (H + H.T))
    return bool(ev[0] > rtol * max(ev[-1], 1e-300))


def _short(exc: Exception) -> str:
    """The last meaningful line of a CasADi error message."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__
