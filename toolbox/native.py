"""DAQP called through its own Python interface, with a persistent (hot-started) workspace.

CasADi's ``daqp`` plugin sets DAQP up again on every call (factorising the
Hessian and forming the dual problem) and starts from an empty working set. The
QPs of a receding-horizon loop keep their Hessian and constraint matrix and only
change the linear term and the bounds, so :class:`DaqpWorkspace` sets DAQP up
once and then only updates ``f`` and the bounds: the factorisation is reused and
each solve starts from the previous active set. On the lattice-size DeePC QP
this is about 3.5x faster than the CasADi plugin for the same solution
(``benchmarks/bench_deepc.py`` prints both).

The object mimics the part of a CasADi ``conic`` Function that
:class:`toolbox.qp.ParametricQP` uses: ``workspace(h=, g=, a=, lbx=, ubx=, lba=,
uba=, ...)`` returns a dict with ``x``, ``cost``, ``lam_x``, ``lam_a``, and
:meth:`DaqpWorkspace.stats` gives ``return_status``, ``success`` and
``iter_count``.
"""
from __future__ import annotations

import numpy as np

from .validation import as_vector

__all__ = ["DaqpWorkspace", "InteriorPointWorkspace", "LowRankBoxWorkspace", "daqp_available"]

_INF = 1e30  # DAQP's infinity
_ACTIVE, _IMMUTABLE = 1, 4
_EXIT = {1: "optimal", 2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
         -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial active set"}


def daqp_available() -> bool:
    """True when the ``daqp`` package with its ``Model`` workspace class is importable."""
    try:
        import daqp
    except ImportError:
        return False
    return hasattr(daqp, "Model")


def _flag(ret):
    """DAQP's exit flag from a ``setup``/``update`` return value (a tuple, an int or None)."""
    return ret[0] if isinstance(ret, tuple) else ret


def _finite(v, sign):
    v = np.asarray(v, dtype=float).reshape(-1)
    return np.where(np.isinf(v), sign * _INF, v)


class DaqpWorkspace:
    """A DAQP workspace for QPs that share ``H`` and ``A`` and differ in ``g`` and the bounds.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Hessian (symmetric, positive definite; semi-definite with ``eps_prox > 0``).
    A : array_like, shape (nc, n)
        Constraint matrix (may have no rows).
    options : dict, optional
        DAQP settings (``primal_tol``, ``eps_prox``, ``iter_limit``, ...: the keys of
        ``daqp.Model().settings``). Unknown keys raise ValueError.

    Raises
    ------
    ImportError
        If the ``daqp`` package is not installed.
    ValueError
        If an option is unknown or the matrices have inconsistent shapes.
    """

    def __init__(self, H, A, options=None):
        try:
            import daqp
        except ImportError:
            raise ImportError("solver 'daqp-native' needs the daqp package: pip install 'daqp>=0.11'") from None
        if not hasattr(daqp, "Model"):
            raise ImportError("solver 'daqp-native' needs daqp.Model: pip install 'daqp>=0.11'")
        self._daqp = daqp
        self.H = np.ascontiguousarray(np.asarray(H, dtype=float))
        A = np.asarray(A, dtype=float)
        n = self.H.shape[0]
        if self.H.shape != (n, n):
            raise ValueError(f"H must be square, got shape {self.H.shape}")
        if A.size == 0:
            A = np.zeros((0, n))
        if A.ndim != 2 or A.shape[1] != n:
            raise ValueError(f"A must have {n} columns (one per variable), got shape {A.shape}")
        self.A = np.ascontiguousarray(A)
        self.n, self.nc = n, self.A.shape[0]
        probe = daqp.Model()
        known = set(probe.settings)
        options = dict(options or {})
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown daqp option(s) {unknown}; known: {sorted(known)}")
        for key, val in options.items():  # a value of the wrong type fails here, not at a solve
            try:
                probe.settings = {key: val}
            except (TypeError, ValueError, OverflowError) as exc:
                raise ValueError(f"daqp option {key}={val!r}: {exc}") from None
        self.options = options
        self._model = None
        self._sense = None
        self._setups = 0
        self._stats = {"return_status": "not solved", "success": False, "iter_count": 0}

    @property
    def is_set_up(self) -> bool:
        """True while DAQP holds a workspace (factorisation and working set) for the next solve."""
        return self._model is not None

    @property
    def setups(self) -> int:
        """How many times DAQP has been set up (a hot-started solve does not add one)."""
        return self._setups

    def reset(self) -> None:
        """Drop the workspace: the next call sets DAQP up again and starts cold."""
        self._model = None
        self._sense = None

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call."""
        return dict(self._stats)

    def __call__(self, h=None, g=None, a=None, lbx=None, ubx=None, lba=None, uba=None, **_warm):
        """Solve with the workspace's ``H`` and ``A`` (``h`` and ``a`` are ignored: fixed).

        Initial guesses (``x0``, ``lam_x0``, ``lam_a0``) are not needed: the
        workspace keeps the previous active set.
        """
        n, nc = self.n, self.nc
        f = as_vector(np.zeros(n) if g is None else g, n, "g")
        lo = np.concatenate([_finite(as_vector(-np.inf if lbx is None else lbx, n, "lbx"), -1.0),
                             _finite(as_vector(-np.inf if lba is None else lba, nc, "lba"), -1.0)])
        hi = np.concatenate([_finite(as_vector(np.inf if ubx is None else ubx, n, "ubx"), 1.0),
                             _finite(as_vector(np.inf if uba is None else uba, nc, "uba"), 1.0)])
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            raise ValueError(f"inconsistent bounds: lower above upper at entries {bad.tolist()[:10]}")
        sense = np.where(lo == hi, _ACTIVE | _IMMUTABLE, 0).astype(np.intc)
        updated = False
        if self._model is not None and np.array_equal(sense, self._sense):
            flag = _flag(self._model.update(f=f, bupper=hi, blower=lo))
            updated = flag is None or flag >= 0  # a refused update: set up afresh below
        if not updated:
            model = self._daqp.Model()
            for key, val in self.options.items():
                model.settings = {key: val}
            flag = _flag(model.setup(self.H, f, self.A, hi, lo, sense))
            if flag is not None and flag < 0:
                self.reset()
                self._stats = {"return_status": f"setup failed: {_EXIT.get(flag, flag)}", "success": False,
                               "iter_count": 0}
                raise RuntimeError(f"daqp setup failed: {_EXIT.get(flag, flag)}")
            self._model, self._sense = model, sense
            self._setups += 1
        x, _fval, flag, info = self._model.solve()
        ok = flag in (1, 2)
        self._stats = {"return_status": _EXIT.get(flag, str(flag)), "success": ok,
                       "iter_count": int(info.get("iterations", 0))}
        if not ok:
            self.reset()  # a failed working set is not a good start for the next QP
        x = np.asarray(x, dtype=float)
        lam = np.asarray(info.get("lam", np.zeros(n + nc)), dtype=float)
        cost = 0.5 * float(x @ (self.H @ x)) + float(f @ x)
        return {"x": x, "cost": cost, "lam_x": lam[:n], "lam_a": lam[n:n + nc]}


class InteriorPointWorkspace:
    """A primal-dual interior-point QP solver for QPs with few constraint rows and many simple variables.

    Solves::

        min_x 0.5 x'Hx + g'x   s.t.  lba <= A x <= uba,  lbx <= x <= ubx

    by Mehrotra's predictor-corrector method on the normal equations. Inequality rows
    get a bounded slack, so every step solves one positive definite system of the size
    of the constraint rows, ``S = Abar (H + D)^-1 Abar'``, where ``D`` is the diagonal
    barrier term. ``H`` is expected to be non-zero on few variables (its inverse is a
    small dense block and a diagonal): this is the shape of the full DeePC QP with the
    l1 regulariser split into ``g = g+ - g-``, whose thousands of data columns enter
    only through bounded, linear-cost variables. Each iteration then costs one product
    of the (dense) constraint matrix with its scaled transpose, and the iterations do
    not grow with the data. Equality rows that are linear combinations of others
    (rank-deficient data) are dropped once at set-up; their consistency is checked
    after each solve.

    Parameters
    ----------
    H : array_like or scipy.sparse matrix, shape (n, n)
        Hessian (symmetric positive semi-definite).
    A : array_like or scipy.sparse matrix, shape (nc, n)
        Constraint matrix (may have no rows).
    options : dict, optional
        ``tol`` (1e-9: relative primal, dual and complementarity tolerance),
        ``max_iter`` (100), ``reg`` (1e-10: primal and dual regularisation, relative).
        Unknown keys raise ValueError.

    Raises
    ------
    ValueError
        If an option is unknown or the matrices have inconsistent shapes.
    """

    _DEFAULTS = {"tol": 1e-9, "max_iter": 100, "reg": 1e-10}

    def __init__(self, H, A, options=None):
        from scipy import sparse

        options = dict(options or {})
        unknown = sorted(set(options) - set(self._DEFAULTS))
        if unknown:
            raise ValueError(f"unknown ipm option(s) {unknown}; known: {sorted(self._DEFAULTS)}")
        self.options = {**self._DEFAULTS, **options}
        for key in ("tol", "reg"):
            val = self.options[key]
            if isinstance(val, bool) or not np.isfinite(float(val)) or float(val) <= 0:
                raise ValueError(f"ipm option {key} must be a positive number, got {val!r}")
        mi = self.options["max_iter"]
        if isinstance(mi, bool) or int(mi) != mi or int(mi) < 1:
            raise ValueError(f"ipm option max_iter must be an integer >= 1, got {mi!r}")
        Hs = sparse.csr_matrix(H, dtype=float)
        n = Hs.shape[0]
        if Hs.shape != (n, n):
            raise ValueError(f"H must be square, got shape {Hs.shape}")
        As = sparse.csr_matrix(A, dtype=float) if np.size(A) or sparse.issparse(A) else sparse.csr_matrix((0, n))
        if As.shape[1] != n:
            raise ValueError(f"A must have {n} columns (one per variable), got shape {As.shape}")
        self.n, self.nc = n, As.shape[0]
        self.A = As.toarray()
        curved = np.flatnonzero((abs(Hs).sum(axis=0).A1 + abs(Hs).sum(axis=1).A1) > 0)
        self._K = curved  # variables with curvature: a small dense block
        self._Z = np.setdiff1d(np.arange(n), curved)
        self.H = Hs
        self._HKK = Hs[curved][:, curved].toarray()
        self._pattern = None
        self._stats = {"return_status": "not solved", "success": False, "iter_count": 0}

    def reset(self) -> None:
        """Nothing to forget: every solve starts cold (kept for the workspace interface)."""

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call."""
        return dict(self._stats)

    def _setup(self, eq, ineq):
        """Standard form for a pattern of equality and inequality rows: ``Abar z = b``, bounds on ``z``."""
        A, n = self.A, self.n
        Ae, Ai = A[eq], A[ineq]
        # drop equality rows that depend on others (kept: an independent set, found by pivoted QR)
        keep = np.arange(Ae.shape[0])
        if Ae.shape[0]:
            from scipy import linalg

            _, R, piv = linalg.qr(Ae.T, mode="economic", pivoting=True)
            dr = np.abs(np.diag(R))
            rank = int(np.sum(dr > 1e-10 * max(dr[0] if dr.size else 0.0, 1e-300))) if dr.size else 0
            keep = np.sort(piv[:rank])
        mi = Ai.shape[0]
        Abar = np.zeros((keep.size + mi, n + mi))
        Abar[: keep.size, :n] = Ae[keep]
        Abar[keep.size:, :n] = Ai
        Abar[keep.size:, n:] = -np.eye(mi)
        self._pattern = (eq.tobytes(), ineq.tobytes())
        self._keep, self._Abar = keep, Abar
        self._Zbar = np.concatenate([self._Z, np.arange(n, n + mi)])
        self._AK, self._AZ = Abar[:, self._K], Abar[:, self._Zbar]

    def __call__(self, h=None, g=None, a=None, lbx=None, ubx=None, lba=None, uba=None, **_warm):
        """Solve with the workspace's ``H`` and ``A`` (``h`` and ``a`` are ignored: fixed).

        Returns a dict with ``x``, ``cost``, ``lam_x`` and ``lam_a`` (CasADi's sign
        convention: the gradient of the objective equals ``-(lam_x + A' lam_a)``).
        """
        from scipy import linalg

        n, nc = self.n, self.nc
        f = as_vector(np.zeros(n) if g is None else g, n, "g")
        lx = as_vector(-np.inf if lbx is None else lbx, n, "lbx")
        ux = as_vector(np.inf if ubx is None else ubx, n, "ubx")
        la = as_vector(-np.inf if lba is None else lba, nc, "lba")
        ua = as_vector(np.inf if uba is None else uba, nc, "uba")
        if np.any(lx > ux) or np.any(la > ua):
            raise ValueError("inconsistent bounds: lower above upper")
        eq = np.isfinite(la) & (la == ua)
        ineq = ~eq & (np.isfinite(la) | np.isfinite(ua))
        if self._pattern != (eq.tobytes(), ineq.tobytes()):
            self._setup(eq, ineq)
        Abar, K, Zb = self._Abar, self._K, self._Zbar
        mi = int(ineq.sum())
        N, m = n + mi, Abar.shape[0]
        b = np.concatenate([la[eq][self._keep], np.zeros(mi)])
        lo = np.concatenate([lx, la[ineq]])
        hi = np.concatenate([ux, ua[ineq]])
        q = np.concatenate([f, np.zeros(mi)])
        hasl, hasu = np.isfinite(lo), np.isfinite(hi)
        tol, reg = float(self.options["tol"]), float(self.options["reg"])
        scale = max(1.0, np.abs(Abar).max() if Abar.size else 1.0, np.abs(self._HKK).max() if self._HKK.size else 1.0)
        rho, delta = reg * scale, reg * scale
        # starting point: inside the bounds, unit multipliers
        z = np.zeros(N)
        width = np.where(hasl & hasu, hi - lo, np.inf)
        margin = np.minimum(1.0, 0.5 * width)
        z = np.where(hasl, np.maximum(z, lo + margin), z)
        z = np.where(hasu, np.minimum(z, hi - margin), z)
        zl, zu = np.where(hasl, 1.0, 0.0), np.where(hasu, 1.0, 0.0)
        y = np.zeros(m)
        Hz = self.H
        status, ok, it = "iteration limit", False, 0
        nb = max(int(hasl.sum() + hasu.sum()), 1)
        bnorm, qnorm = 1.0 + np.abs(b).max(initial=0.0), 1.0 + np.abs(q).max(initial=0.0)
        for it in range(1, int(self.options["max_iter"]) + 1):
            tl = np.where(hasl, z - lo, 1.0)
            tu = np.where(hasu, hi - z, 1.0)
            if np.any(tl <= 0) or np.any(tu <= 0):  # an iterate on its bounds: lost to rounding
                status = "numerical failure (iterate left the interior)"
                break
            Pz = np.zeros(N)
            Pz[:n] = Hz @ z[:n]
            rd = Pz + q - Abar.T @ y - zl + zu
            rp = Abar @ z - b
            mu = (np.sum(np.where(hasl, tl * zl, 0.0)) + np.sum(np.where(hasu, tu * zu, 0.0))) / nb
            obj = 0.5 * z[:n] @ Pz[:n] + q @ z
            if (np.abs(rp).max(initial=0.0) <= tol * bnorm and np.abs(rd).max(initial=0.0) <= tol * qnorm
                    and mu * nb <= tol * (1.0 + abs(obj))):
                status, ok = "optimal", True
                break
            if not np.isfinite(mu) or np.abs(z).max(initial=0.0) > 1e15 or np.abs(y).max(initial=0.0) > 1e15:
                status = "diverged (infeasible or unbounded)"
                break
            Dg = np.where(hasl, zl / tl, 0.0) + np.where(hasu, zu / tu, 0.0)
            # M = P + D + rho I: a dense block on the curved variables, a diagonal elsewhere
            MK = self._HKK + np.diag(Dg[K] + rho)
            try:
                cK = linalg.cho_factor(MK) if K.size else None
                dZ = 1.0 / (Dg[Zb] + rho)
                WK = linalg.solve_triangular(cK[0], self._AK.T, trans="T", lower=cK[1]) if K.size else np.zeros((0, m))
                FZ = self._AZ * np.sqrt(dZ)
                S = WK.T @ WK + FZ @ FZ.T + delta * np.eye(m)
                cS = linalg.cho_factor(S)
            except (linalg.LinAlgError, ValueError):
                status = "singular Newton system"
                break

            def minv(r):
                out = np.empty(N)
                if K.size:
                    out[K] = linalg.cho_solve(cK, r[K])
                out[Zb] = dZ * r[Zb]
                return out

            def newton(rcl, rcu):
                r1 = -rd + np.where(hasl, rcl / tl, 0.0) - np.where(hasu, rcu / tu, 0.0)
                dy = linalg.cho_solve(cS, -rp - Abar @ minv(r1))
                dz = minv(r1 + Abar.T @ dy)
                dzl = np.where(hasl, (rcl - zl * dz) / tl, 0.0)
                dzu = np.where(hasu, (rcu + zu * dz) / tu, 0.0)
                return dz, dy, dzl, dzu

            def step(dz, dzl, dzu):
                ratios = [1.0]
                for t, dt, mask in ((tl, dz, hasl), (tu, -dz, hasu), (zl, dzl, hasl), (zu, dzu, hasu)):
                    neg = mask & (dt < 0)
                    if neg.any():
                        ratios.append(np.min(-t[neg] / dt[neg]))
                return min(ratios)

            dz, dy, dzl, dzu = newton(np.where(hasl, -tl * zl, 0.0), np.where(hasu, -tu * zu, 0.0))
            alpha = step(dz, dzl, dzu)
            mu_aff = (np.sum(np.where(hasl, (tl + alpha * dz) * (zl + alpha * dzl), 0.0))
                      + np.sum(np.where(hasu, (tu - alpha * dz) * (zu + alpha * dzu), 0.0))) / nb
            sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
            rcl = np.where(hasl, sigma * mu - tl * zl - dz * dzl, 0.0)
            rcu = np.where(hasu, sigma * mu - tu * zu + dz * dzu, 0.0)
            dz, dy, dzl, dzu = newton(rcl, rcu)
            alpha = min(1.0, 0.995 * step(dz, dzl, dzu))
            z, y, zl, zu = z + alpha * dz, y + alpha * dy, zl + alpha * dzl, zu + alpha * dzu
        x = z[:n]
        # rows dropped as dependent: an inconsistent right-hand side means an infeasible problem
        Ax = self.A @ x
        viol = np.maximum(np.where(np.isfinite(la), la - Ax, 0.0), np.where(np.isfinite(ua), Ax - ua, 0.0))
        if ok and viol.max(initial=0.0) > 1e3 * tol * (1.0 + np.abs(np.where(np.isfinite(la), la, 0.0)).max(initial=0.0)):
            ok, status = False, "infeasible (inconsistent equality constraints)"
        self._stats = {"return_status": status, "success": ok, "iter_count": it}
        # multipliers in CasADi's convention: grad f = -(lam_x + A' lam_a)
        lam_x = -(zl - zu)[:n]
        lam_a = np.zeros(nc)
        rows_e = np.flatnonzero(eq)[self._keep]
        lam_a[rows_e] = -y[: self._keep.size]
        lam_a[np.flatnonzero(ineq)] = -(zl - zu)[n:]
        cost = 0.5 * float(x @ (self.H @ x)) + float(f @ x)
        return {"x": x, "cost": cost, "lam_x": lam_x, "lam_a": lam_a}



class LowRankBoxWorkspace:
    """An interior-point solver for box-constrained QPs whose Hessian is diagonal plus low rank.

    Solves::

        min_x 0.5 x'(diag(d) + U U')x + g'x   s.t.  lbx <= x <= ubx

    with ``d > 0`` and ``U`` of few columns ``k``: the reduced DeePC QP with many chosen inputs
    and few outputs (``d`` from the input weight, ``U`` from the regulariser and the outputs).
    Mehrotra's predictor-corrector method; each iteration factorises one ``k x k`` matrix,
    ``I + U'(diag(d) + Sigma)^-1 U`` (Sherman-Morrison-Woodbury), so it costs ``O(n k^2)``
    instead of the ``O(n^3)`` of a dense factorisation, and the iteration count (about 15)
    does not grow with the number of active bounds, unlike an active-set method's. The
    interior point's estimate of the active set is then polished: the QP with those bounds
    fixed is solved exactly (one more ``k x k`` system), corrected by a few primal-dual
    active-set steps where it breaks the optimality conditions, and kept when it satisfies
    them, so the solution is exact like an active-set solver's. Each solve first tries the
    previous solve's active set the same way (at most 4 steps; a closed loop often needs 1-2).

    Parameters
    ----------
    d : array_like, shape (n,)
        Diagonal of the Hessian, positive and finite.
    U : array_like, shape (n, k)
        Low-rank factor of the Hessian (``k`` may be 0).
    options : dict, optional
        ``tol`` (1e-10: relative dual residual and complementarity), ``max_iter`` (100).
        Unknown keys raise ValueError.

    Raises
    ------
    ValueError
        If an option is unknown, ``d`` is not positive and finite, or the shapes disagree.
    """

    _DEFAULTS = {"tol": 1e-10, "max_iter": 100}

    def __init__(self, d, U, options=None):
        options = dict(options or {})
        unknown = sorted(set(options) - set(self._DEFAULTS))
        if unknown:
            raise ValueError(f"unknown lowrank option(s) {unknown}; known: {sorted(self._DEFAULTS)}")
        self.options = {**self._DEFAULTS, **options}
        tol, mi = self.options["tol"], self.options["max_iter"]
        if isinstance(tol, bool) or not np.isfinite(float(tol)) or float(tol) <= 0:
            raise ValueError(f"lowrank option tol must be a positive number, got {tol!r}")
        if isinstance(mi, bool) or int(mi) != mi or int(mi) < 1:
            raise ValueError(f"lowrank option max_iter must be an integer >= 1, got {mi!r}")
        self.d = np.asarray(d, dtype=float).reshape(-1)
        n = self.d.size
        if not np.all(np.isfinite(self.d)) or np.any(self.d <= 0):
            raise ValueError("lowrank needs a positive, finite diagonal d")
        U = np.asarray(U, dtype=float)
        self.U = np.ascontiguousarray(U.reshape(n, -1) if U.size else np.zeros((n, 0)))
        if self.U.shape[0] != n:
            raise ValueError(f"U must have {n} rows, got shape {self.U.shape}")
        self.n, self.k = n, self.U.shape[1]
        self._hdiag = self.d + np.einsum("ij,ij->i", self.U, self.U)
        self._active = None  # (at lower, at upper) of the last solution
        self._stats = {"return_status": "not solved", "success": False, "iter_count": 0}

    def reset(self) -> None:
        """Forget the previous active set."""
        self._active = None

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call."""
        return dict(self._stats)

    def _solver(self, extra=None, rows=None):
        """A function ``r -> (diag(d + extra) + U U')^-1 r`` on the variables ``rows`` (all: None)."""
        from scipy import linalg

        dd = self.d if rows is None else self.d[rows]
        if extra is not None:
            dd = dd + extra
        di = 1.0 / dd
        Ur = self.U if rows is None else self.U[rows]
        if not self.k:
            return lambda r: di * r
        W = Ur * np.sqrt(di)[:, None]
        S = W.T @ W
        S[np.diag_indices(self.k)] += 1.0
        cS = linalg.cho_factor(S, check_finite=False)

        def solve(r):
            y = di * r
            return y - di * (Ur @ linalg.cho_solve(cS, Ur.T @ y, check_finite=False))
        return solve

    def _grad(self, x, f):
        return self.d * x + (self.U @ (self.U.T @ x) if self.k else 0.0) + f

    def _fixed(self, f, lo, hi, at_lo, at_hi, tol, rounds):
        """The QP with the bounds ``at_lo``/``at_hi`` held, corrected (at most ``rounds`` times) where
        it breaks the optimality conditions (a primal-dual active-set step: free variables past a
        bound are fixed there, fixed ones pulled inwards are freed): the solution, or None."""
        gtol = tol * (1.0 + np.abs(f).max(initial=0.0))
        xtol = 1e-12 * (1.0 + np.abs(np.where(np.isfinite(lo), lo, 0.0)) + np.abs(np.where(np.isfinite(hi), hi, 0.0)))
        at_lo, at_hi = at_lo & np.isfinite(lo), at_hi & np.isfinite(hi) & ~at_lo
        seen = set()
        for _ in range(rounds):
            key = (at_lo.tobytes(), at_hi.tobytes())
            if key in seen:
                return None
            seen.add(key)
            free = ~(at_lo | at_hi)
            x = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
            if free.any():
                rhs = -f[free]
                if self.k and (~free).any():
                    rhs = rhs - self.U[free] @ (self.U[~free].T @ x[~free])
                x[free] = self._solver(rows=free)(rhs)
            if not np.all(np.isfinite(x)):
                return None
            r = self._grad(x, f)
            below, above = free & (x < lo - xtol), free & (x > hi + xtol)
            pulled_lo, pulled_hi = at_lo & (r < -gtol), at_hi & (r > gtol)
            if not (below.any() or above.any() or pulled_lo.any() or pulled_hi.any()):
                return np.clip(x, lo, hi)
            at_lo = (at_lo & ~pulled_lo) | below
            at_hi = (at_hi & ~pulled_hi) | above
        return None

    def __call__(self, h=None, g=None, a=None, lbx=None, ubx=None, lba=None, uba=None, **_warm):
        """Solve with the workspace's ``d`` and ``U`` (``h`` and ``a`` are ignored: fixed).

        Returns a dict with ``x``, ``cost``, ``lam_x`` and ``lam_a`` (CasADi's sign convention:
        the gradient of the objective equals ``-(lam_x + A' lam_a)``; there are no rows).
        """
        n = self.n
        f = as_vector(np.zeros(n) if g is None else g, n, "g")
        lo = as_vector(-np.inf if lbx is None else lbx, n, "lbx")
        hi = as_vector(np.inf if ubx is None else ubx, n, "ubx")
        for bound in (lba, uba):
            if bound is not None and np.any(np.isfinite(np.asarray(bound, dtype=float))):
                raise ValueError("lowrank solves bound constraints only (a constraint row was given)")
        if np.any(lo > hi):
            raise ValueError("inconsistent bounds: lower above upper")
        tol = float(self.options["tol"])
        x, status, ok, it = None, "iteration limit", False, 0
        if self._active is not None:  # from the previous active set
            x = self._fixed(f, lo, hi, *self._active, tol, rounds=4)
            if x is not None:
                status, ok = "optimal (from the previous active set)", True
        if x is None:
            x, zl, zu, status, ok, it = self._interior_point(f, lo, hi, tol)
            if ok:
                sl, su = x - lo, hi - x
                at_lo = np.isfinite(lo) & (zl > sl)
                at_hi = np.isfinite(hi) & (zu > su) & ~at_lo
                xp = self._fixed(f, lo, hi, at_lo, at_hi, tol, rounds=10)
                if xp is not None:
                    x = xp
                    status = "optimal"
                else:
                    status = "optimal (interior point, not polished)"
                    x = np.clip(x, lo, hi)
        self._stats = {"return_status": status, "success": ok, "iter_count": it}
        r = self._grad(x, f)
        eps = 1e-12 * (1.0 + np.abs(x))
        self._active = (np.isfinite(lo) & (x <= lo + eps) & (r > 0),
                        np.isfinite(hi) & (x >= hi - eps) & (r < 0)) if ok else None
        Ux = self.U.T @ x if self.k else np.zeros(0)
        cost = 0.5 * float(self.d @ (x * x)) + 0.5 * float(Ux @ Ux) + float(f @ x)
        return {"x": x, "cost": cost, "lam_x": -r, "lam_a": np.zeros(0 if lba is None else np.size(lba))}

    def _interior_point(self, f, lo, hi, tol):
        hl, hu = np.isfinite(lo), np.isfinite(hi)
        x = np.where(hl & hu, 0.5 * (lo + hi), np.where(hl, lo + 1.0, np.where(hu, hi - 1.0, 0.0)))
        zl, zu = np.where(hl, 1.0, 0.0), np.where(hu, 1.0, 0.0)
        nb = max(int(hl.sum() + hu.sum()), 1)
        fs = 1.0 + np.abs(f).max(initial=0.0)
        status, ok, it = "iteration limit", False, 0
        for it in range(1, int(self.options["max_iter"]) + 1):
            sl, su = np.where(hl, x - lo, 1.0), np.where(hu, hi - x, 1.0)
            if np.any(sl <= 0) or np.any(su <= 0):
                status = "numerical failure (iterate left the interior)"
                break
            rd = self._grad(x, f) - zl + zu
            mu = (float(np.sum(np.where(hl, sl * zl, 0.0))) + float(np.sum(np.where(hu, su * zu, 0.0)))) / nb
            if np.abs(rd).max(initial=0.0) <= tol * fs and mu <= 1e-2 * tol * fs:
                status, ok = "optimal", True
                break
            if not np.isfinite(mu) or np.abs(x).max(initial=0.0) > 1e15:
                status = "diverged"
                break
            sig_ = np.where(hl, zl / sl, 0.0) + np.where(hu, zu / su, 0.0)
            try:
                solve = self._solver(extra=sig_)
            except (np.linalg.LinAlgError, ValueError):
                status = "singular Newton system"
                break

            def newton(rcl, rcu):
                rhs = -rd + np.where(hl, rcl / sl, 0.0) - np.where(hu, rcu / su, 0.0)
                dx = solve(rhs)
                return dx, np.where(hl, (rcl - zl * dx) / sl, 0.0), np.where(hu, (rcu + zu * dx) / su, 0.0)

            def step(dx, dzl, dzu):
                a = 1.0
                for t, dt, msk in ((sl, dx, hl), (su, -dx, hu), (zl, dzl, hl), (zu, dzu, hu)):
                    neg = msk & (dt < 0)
                    if neg.any():
                        a = min(a, float(np.min(-t[neg] / dt[neg])))
                return a

            dx, dzl, dzu = newton(np.where(hl, -sl * zl, 0.0), np.where(hu, -su * zu, 0.0))
            a = step(dx, dzl, dzu)
            mu_aff = (float(np.sum(np.where(hl, (sl + a * dx) * (zl + a * dzl), 0.0)))
                      + float(np.sum(np.where(hu, (su - a * dx) * (zu + a * dzu), 0.0)))) / nb
            sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
            dx, dzl, dzu = newton(np.where(hl, sigma * mu - sl * zl - dx * dzl, 0.0),
                                  np.where(hu, sigma * mu - su * zu + dx * dzu, 0.0))
            a = min(1.0, 0.995 * step(dx, dzl, dzu))
            x, zl, zu = x + a * dx, zl + a * dzl, zu + a * dzu
        return x, zl, zu, status, ok, it
