"""Data-enabled predictive control (DeePC), plain and regularised.

The problem (eq. (4) of the paper, with the regularisers of Coulson et al. 2019)::

    min_{u, y, g, sigma}  sum_k ||y_k - yref_k||_Q^2 + ||u_k - uref_k||_R^2
                          + lambda_g * psi(g) + lambda_y * ||sigma||
    s.t.  [Up; Yp; Uf; Yf] g = [u_ini; y_ini + sigma; u; y],
          u in U (bounds, hold, exogenous = d),  y in Y (bounds)

Two formulations give the same optimum:

``"reduced"`` (default for ``g_norm`` ``"l2"`` and ``"projection"``, and without
regularisation). Let ``H = [Up; Yp; Uf; Yf] = U_r S_r V_r^T`` be a thin SVD of
numerical rank ``r``. Every feasible ``w = (u_ini, y_ini + sigma, u, y)`` lies in
``im H`` (``U_perp^T w = 0``), and the ``g`` of least norm is
``g = V_r S_r^{-1} U_r^T w``. Because ``||g||^2`` and ``||(I - Pi) g||^2`` are
both minimised by that ``g`` for a given ``w``, they become quadratic forms in
``w``. The QP is then posed in ``(u, y, sigma)`` only: its size depends on
``(m + p) * (T_ini + horizon)``, never on the number of data columns, and the
data enter through matrices computed once.

``"full"`` keeps ``g`` as a variable (one per data column); it is required for
the l1 regulariser and serves as a reference to cross-check the reduced one. With
the l1 regulariser ``g`` is split, ``g = g+ - g-`` with ``g+, g- >= 0`` and
``||g||_1 = 1'(g+ + g-)``: bounds instead of ``2 * n_columns`` inequality rows, which
the default solver ``"ipm"`` (:class:`toolbox.native.InteriorPointWorkspace`) solves in
about 20 iterations of one ``rows x rows`` system whatever the number of columns.

When the data matrix is rank deficient (noise-free data), constraints that
involve only ``(u_ini, y_ini)`` are dropped after projecting onto the ones that
involve the future: with consistent data this is exact, and with an
inconsistent ``(u_ini, y_ini)`` it takes its least-squares projection instead of
declaring the problem infeasible.

Many chosen inputs (the size rule, :data:`LARGE`): when the chosen inputs over the
horizon, ``m_c * n_blocks``, number at least ``LARGE`` (400; the lattice has 72 to 144),
the reduced formulation takes a fast path:

- *build*: when ``H`` has full row rank (noisy data), a QR factorisation of ``H'``
  (rows ordered ``[Up; Uf; Yp; Yf]``) replaces the SVDs: with ``H' = Q R``,
  ``||g||^2 = ||R^-T w||^2`` and ``||(I - Pi) g||^2 = ||(R^-T w)_Yf||^2`` (the last
  ``p * horizon`` rows of ``R^-T``), and the singular values for the PE report come from the
  Gram matrix ``H H'`` when it resolves them (its smallest eigenvalue above ``1e-8`` times
  its largest), else from ``R``. A rank-deficient ``H`` takes the SVD route above.
- *solver*: with no ``solver`` (and no ``solver_options``) given, ``"lowrank"``
  (:class:`toolbox.native.LowRankBoxWorkspace`): with few outputs the regulariser and the
  outputs add a term of rank at most ``p * horizon`` to the diagonal input weight, and the
  QP has bounds only, which that interior point solves in ``O(n k^2)`` per iteration. A QP
  without that structure (a non-diagonal ``R``, ``R_delta``, soft or one-sided output costs,
  constraint rows, the ``"l2"`` regulariser, whose term has full rank) falls back to
  ``"daqp-native"`` (:attr:`DeePC.solver` says which). Below ``LARGE`` nothing changes.
"""
from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike
from scipy import linalg

from identification.excitation import pe_report, pe_report_from_singular_values
from identification.hankel import as_io_trajectories, mosaic_hankel, n_columns

from .controller import keyword_options
from .predictive import Bound, PredictiveController, PredictiveOptions, PredictiveResult, Weight
from .qp import LinearTerm, ParametricQP
from .validation import as_array, check_int, numerical_rank

__all__ = ["DeePC", "DeePCOptions", "LARGE"]

log = logging.getLogger(__name__)

LARGE = 400
"""Size rule of the fast path (see the module docstring): the reduced DeePC with at least this
many chosen-input variables (``m_c * n_blocks``) builds from a QR factorisation and, when no
solver is given, solves with ``"lowrank"``."""

_GRAM_RESOLVES = 1e-8  # smallest/largest eigenvalue of H H' above which it gives the singular values


@dataclass
class DeePCOptions(PredictiveOptions):
    """Options of :class:`DeePC` (in addition to :class:`~toolbox.predictive.PredictiveOptions`).

    Each field is a typed keyword-only parameter of :class:`DeePC`, after the shared ones.
    """

    lambda_g: float = 0.0
    """Weight of the regulariser on ``g``; 0 gives the hard constraints of eq. (4)."""
    g_norm: str = "l2"
    """Regulariser on ``g``: ``"l1"`` (``||g||_1``), ``"l2"`` (``||g||_2^2``) or
    ``"projection"`` (``||(I - Pi) g||_2^2`` with ``Pi`` the projector onto the row
    space of ``[Up; Yp; Uf]``)."""
    lambda_y: float = 0.0
    """Weight of the slack on ``y_ini``; 0 means no slack (``y_ini`` matched exactly)."""
    slack_norm: str = "l2"
    """Norm of the slack: ``"l1"`` or ``"l2"`` (squared)."""
    formulation: str = "auto"
    """``"reduced"``, ``"full"`` or ``"auto"`` (reduced unless ``g_norm="l1"``)."""
    rank_tol: float = 1e-9
    """Relative singular-value threshold for the numerical rank of the data matrix."""
    pe_check: str = "error"
    """What to do when the inputs are not persistently exciting (``rank H_L(u) < m L``)
    or an ``order`` bound is given and ``rank H_L(w) < m L + order``: ``"error"``
    (ValueError), ``"warn"`` or ``"off"``."""
    order: int | None = None
    """Upper bound on the system order, for the generalised PE check."""


class DeePC(PredictiveController):
    """DeePC controller built from recorded trajectories.

    Every option is a typed keyword-only parameter (stored in :attr:`options`, a
    :class:`DeePCOptions`); an unknown keyword raises a TypeError that lists the valid ones.

    Parameters
    ----------
    u_data : array_like or list of array_like
        Recorded inputs, ``(T, m)``, or a list of trajectories (mosaic Hankel
        matrix: no column crosses a trajectory boundary).
    y_data : array_like or list of array_like
        Recorded outputs, ``(T, p)``, matching ``u_data``.
    T_ini : int
        Length of the initial window (at least the lag of the system).
    horizon : int
        Prediction horizon ``T_f``.
    Q : float, array_like
        Output weight: scalar, vector (diagonal) or ``(p, p)`` matrix.
    R : float, array_like
        Input weight on the chosen inputs: scalar, vector or matrix, of the
        chosen inputs' size or of size ``m`` (exogenous entries ignored).
    dt : float, optional
        Sampling time of the data in seconds; None (default): unitless.
        :func:`~toolbox.closed_loop` refuses a plant with another ``dt``.
    u_min, u_max : float or array_like
        Bounds of the chosen inputs (:attr:`PredictiveOptions.u_min`).
    y_min, y_max : float or array_like
        Bounds of the outputs over the horizon (:attr:`PredictiveOptions.y_min`).
    y_soft : float, optional
        None: hard output bounds; a positive weight makes them soft (:attr:`PredictiveOptions.y_soft`).
    R_delta : float or array_like
        Weight of the input increments (:attr:`PredictiveOptions.R_delta`).
    hold : int
        Chosen inputs change only every ``hold`` steps (:attr:`PredictiveOptions.hold`).
    exogenous : sequence of int
        Indices of the measured, not chosen, inputs (:attr:`PredictiveOptions.exogenous`).
    tracking : str or sequence of str
        ``"two_sided"`` or ``"upper"``, or one per output (:attr:`PredictiveOptions.tracking`).
    below_weight : float
        On ``"upper"`` outputs, the relative weight below the reference, in [0, 1]
        (:attr:`PredictiveOptions.below_weight`).
    y_linear : float or array_like
        Linear weight of the predicted outputs, ``sum_k c' y_k`` (:attr:`PredictiveOptions.y_linear`).
    solver : str, optional
        QP solver (:attr:`PredictiveOptions.solver`).
    solver_options : mapping, optional
        Solver options (:attr:`PredictiveOptions.solver_options`).
    lambda_g : float
        Weight of the regulariser on ``g`` (:attr:`DeePCOptions.lambda_g`).
    g_norm : {"l2", "l1", "projection"}
        Regulariser on ``g`` (:attr:`DeePCOptions.g_norm`).
    lambda_y : float
        Weight of the slack on ``y_ini`` (:attr:`DeePCOptions.lambda_y`).
    slack_norm : {"l2", "l1"}
        Norm of the slack (:attr:`DeePCOptions.slack_norm`).
    formulation : {"auto", "reduced", "full"}
        See the module docstring (:attr:`DeePCOptions.formulation`).
    rank_tol : float
        Relative singular-value threshold (:attr:`DeePCOptions.rank_tol`).
    pe_check : {"error", "warn", "off"}
        Persistency-of-excitation check (:attr:`DeePCOptions.pe_check`).
    order : int, optional
        Upper bound on the system order (:attr:`DeePCOptions.order`).

    Raises
    ------
    ValueError
        Bad shapes, NaN/inf, ``T_ini + horizon`` longer than the data, too few
        data columns, data not persistently exciting, inconsistent bounds.
    TypeError
        An unknown keyword (the message lists the valid options).

    Examples
    --------
    >>> ctrl = DeePC(u_d, y_d, T_ini=4, horizon=10, Q=1.0, R=0.1,
    ...              u_min=-1, u_max=1, lambda_g=1e-2)          # doctest: +SKIP
    >>> res = ctrl.solve(u_ini, y_ini, y_ref=np.ones(p))       # doctest: +SKIP
    """

    @keyword_options
    def __init__(self, u_data: ArrayLike | Sequence[ArrayLike], y_data: ArrayLike | Sequence[ArrayLike],
                 T_ini: int, horizon: int, Q: Weight, R: Weight, *, dt: float | None = None,
                 u_min: Bound = -np.inf, u_max: Bound = np.inf, y_min: Bound = -np.inf, y_max: Bound = np.inf,
                 y_soft: float | None = None, R_delta: Weight = 0.0, hold: int = 1, exogenous: Sequence[int] = (),
                 tracking: str | Sequence[str] = "two_sided", below_weight: float = 0.0, y_linear: Bound = 0.0,
                 solver: str | None = None,
                 solver_options: Mapping[str, Any] | None = None, lambda_g: float = 0.0, g_norm: str = "l2",
                 lambda_y: float = 0.0, slack_norm: str = "l2", formulation: str = "auto", rank_tol: float = 1e-9,
                 pe_check: str = "error", order: int | None = None):
        opts = DeePCOptions.select(locals())
        us, ys = as_io_trajectories(u_data, y_data, "u_data", "y_data")
        m, p = us[0].shape[1], ys[0].shape[1]
        self.T_ini = check_int(T_ini, "T_ini")
        self._init_common(m, p, horizon, Q, R, opts, dt)
        if opts.g_norm not in ("l1", "l2", "projection"):
            raise ValueError(f"g_norm must be 'l1', 'l2' or 'projection', got {opts.g_norm!r}")
        if opts.slack_norm not in ("l1", "l2"):
            raise ValueError(f"slack_norm must be 'l1' or 'l2', got {opts.slack_norm!r}")
        for name in ("lambda_g", "lambda_y"):
            val = getattr(opts, name)
            if not np.isfinite(val) or val < 0:
                raise ValueError(f"{name} must be a finite non-negative number, got {val!r}")
        if opts.pe_check not in ("error", "warn", "off"):
            raise ValueError(f"pe_check must be 'error', 'warn' or 'off', got {opts.pe_check!r}")
        form = opts.formulation
        if form == "auto":
            form = "full" if (opts.g_norm == "l1" and opts.lambda_g > 0) else "reduced"
        if form not in ("reduced", "full"):
            raise ValueError(f"formulation must be 'auto', 'reduced' or 'full', got {opts.formulation!r}")
        if form == "reduced" and opts.g_norm == "l1" and opts.lambda_g > 0:
            raise ValueError("the l1 regulariser needs formulation='full' (||g||_1 does not reduce to the data span)")
        self.formulation = form
        self._lazy_outputs = form == "reduced"
        self.large = form == "reduced" and self.nv >= LARGE
        """True when the fast path of many chosen inputs applies (:data:`LARGE`)."""
        if self.large:
            self._structured = True
            if opts.solver is None and not opts.solver_options:
                self.solver, self._solver_fallback = "lowrank", self.solver
        if opts.solver is None and form == "full":
            # l1: thousands of curvature-free variables and few rows, the interior point's case
            self.solver = "ipm" if (opts.g_norm == "l1" and opts.lambda_g > 0) else "osqp"
        L = self.T_ini + self.horizon
        longest = max(t.shape[0] for t in us)
        if L > longest:
            raise ValueError(f"T_ini + horizon = {L} is longer than the longest data trajectory ({longest} samples)")
        self.n_columns = n_columns([t.shape[0] for t in us], L)
        if self.n_columns < m * L:
            raise ValueError(
                f"too little data: {self.n_columns} Hankel columns of depth {L}, but at least m*L = {m * L} are needed "
                f"(one trajectory of at least {(m + 1) * L - 1} samples)")
        Hu, Hy = mosaic_hankel(us, L), mosaic_hankel(ys, L)
        Ti = self.T_ini
        self.H = np.vstack([Hu[: m * Ti], Hy[: p * Ti], Hu[m * Ti:], Hy[p * Ti:]])
        self._np_past = (m + p) * Ti
        self._pred_basis, self._pred_qp, self._pred_map = None, None, None  # predict()'s, built on first use
        self._R = None
        self.factorization = "svd"
        """``"qr"`` (the fast path's build, :data:`LARGE`) or ``"svd"``."""
        if self.large and self._factor_qr(Hu, Hy, opts):
            self.factorization = "qr"
            return
        # One SVD of H serves the PE check (rows reordered: same singular values) and the reduction.
        if form == "reduced":
            svd = np.linalg.svd(self.H, full_matrices=self.H.shape[1] < self.H.shape[0])
            sv = svd[1]
        else:
            svd, sv = None, np.linalg.svd(self.H, compute_uv=False)
        self.pe_report = pe_report(Hu, Hy, L, order=opts.order, tol=opts.rank_tol, io_singular_values=sv)
        self._check_pe(opts.pe_check)
        self.rank = numerical_rank(sv, opts.rank_tol, self.H.shape)
        if form == "reduced":
            self._prepare_reduced(opts, svd)
        else:
            self._prepare_full(opts)

    # -- data preparation ------------------------------------------------------
    def _factor_qr(self, Hu, Hy, opts) -> bool:
        """The fast path's build (module docstring); False when ``H`` is not of full row rank."""
        H = self.H
        rows, cols = H.shape
        if cols < rows:
            return False
        m, p, Ti, N = self.m, self.p, self.T_ini, self.horizon
        npast = self._np_past
        # rows [Up; Uf; Yp; Yf]: H_L(u) first (its singular values from R's leading block), Yf last
        perm = np.r_[0:m * Ti, npast:npast + m * N, m * Ti:npast, npast + m * N:rows]
        Hp = H[perm]
        R = linalg.qr(Hp.T, mode="r", check_finite=False)[0][:rows]
        mL = m * (Ti + N)

        def singular_values(A, tri):
            """Those of ``A`` (= those of ``tri``): from the Gram matrix when it resolves them, else from ``tri``."""
            dg = np.abs(np.diag(tri))  # sigma_min <= min |R_ii|, sigma_max >= max |R_ii|
            if dg.min(initial=np.inf) >= np.sqrt(_GRAM_RESOLVES) * dg.max(initial=0.0):
                ev = linalg.eigh(A @ A.T, eigvals_only=True, check_finite=False)
                if ev[0] >= _GRAM_RESOLVES * ev[-1] > 0:
                    return np.sqrt(ev[::-1])
            return linalg.svdvals(tri, check_finite=False)

        sv = singular_values(Hp, R)
        if numerical_rank(sv, opts.rank_tol, H.shape) < rows:
            return False
        su = singular_values(Hp[:mL], R[:mL, :mL])
        self.pe_report = pe_report_from_singular_values(Hu.shape, Hy.shape, Ti + N, opts.order, opts.rank_tol, su, sv)
        self._check_pe(opts.pe_check)
        self.rank = rows
        self._R, self._perm, self._Hp = R, perm, Hp
        self._E = np.zeros((0, rows))
        if opts.g_norm == "projection":
            # ||(I - Pi) g||^2 = ||(R^-T w)_Yf||^2: the last p*N rows of R^-T, columns back in H's row order
            nY = p * N
            last = linalg.solve_triangular(R, np.eye(rows)[:, rows - nY:], check_finite=False).T
        else:
            last = linalg.solve_triangular(R, np.eye(rows), check_finite=False).T  # ||g||^2 = ||R^-T w||^2
        self._Preg = np.empty_like(last)
        self._Preg[:, perm] = last
        return True

    def _least_norm_g(self, w: np.ndarray) -> np.ndarray:
        """The ``g`` of least norm with ``H g = w``."""
        if self._R is not None:
            wp = w[self._perm]
            a = linalg.solve_triangular(self._R, wp, trans="T", check_finite=False)
            return self._Hp.T @ linalg.solve_triangular(self._R, a, check_finite=False)
        return self._Vr @ (self._K @ w)

    def _check_pe(self, mode):
        r = self.pe_report
        problems = []
        if not r.inputs_exciting:
            problems.append(f"inputs not persistently exciting of order {r.depth}: rank H_L(u) = {r.input_rank} < m*L = {r.input_required}")
        if r.generalized_pe is False:
            problems.append(f"data not persistently exciting: rank H_L(w) = {r.io_rank} < m*L + n = {r.io_required}")
        if problems and mode != "off":
            msg = "; ".join(problems)
            if mode == "error":
                raise ValueError(msg + " (collect more or richer data, or pass pe_check='warn')")
            warnings.warn(msg, RuntimeWarning, stacklevel=3)

    def _prepare_reduced(self, opts, svd):
        H = self.H
        rows, cols = H.shape
        U, s, Vt = svd
        r = self.rank
        Ur, sr, Vr = U[:, :r], s[:r], Vt[:r].T
        self._K = (Ur / sr).T  # a = K w are the coordinates of the least-norm g in V_r
        self._Vr = Vr
        # Equality constraints w in im H, projected onto those that involve the future.
        E = U[:, r:].T
        npast = self._np_past
        if E.shape[0]:
            Ue, se, _ = np.linalg.svd(E[:, npast:], full_matrices=False)
            rf = numerical_rank(se, opts.rank_tol, E[:, npast:].shape) if se.size else 0
            self._E = Ue[:, :rf].T @ E
        else:
            self._E = np.zeros((0, rows))
        if opts.g_norm == "projection":
            Z = H[: rows - self.horizon * self.p]
            _, sz, Vzt = np.linalg.svd(Z, full_matrices=False)
            rz = numerical_rank(sz, opts.rank_tol, Z.shape)
            W = Vr.T @ Vzt[:rz].T  # (r, rz), orthonormal columns inside span(V_r)
            Uw, sw, _ = np.linalg.svd(W, full_matrices=True)
            kw = numerical_rank(sw, 1e-8, W.shape) if sw.size else 0
            self._Preg = Uw[:, kw:].T @ self._K  # ||(I - Pi) g||^2 = ||Preg w||^2
        else:
            self._Preg = self._K

    def _prepare_full(self, opts):
        npast = self._np_past
        Hp = self.H[:npast]
        U, s, _ = np.linalg.svd(Hp, full_matrices=False)
        rp = numerical_rank(s, opts.rank_tol, Hp.shape)
        self._Qp = U[:, :rp].T  # independent combinations of the past rows
        if opts.g_norm == "projection":
            Z = self.H[: self.H.shape[0] - self.horizon * self.p]
            _, sz, Vzt = np.linalg.svd(Z, full_matrices=False)
            rz = numerical_rank(sz, opts.rank_tol, Z.shape)
            self._Vz = Vzt[:rz].T

    # -- QP pieces ---------------------------------------------------------------
    def _head_size(self):
        return self._np_past

    def _slack(self):
        """Slack variables on y_ini: ``(sigma expression, squares, linear, variable blocks)``."""
        n = self.T_ini * self.p
        lam = self.options.lambda_y
        if lam <= 0:
            return None, [], [], []
        if self.options.slack_norm == "l2":
            s = ca.MX.sym("sigma", n)
            return s, [(lam, None, s)], [], [(s, -np.inf, np.inf)]
        sp, sm = ca.MX.sym("sig_plus", n), ca.MX.sym("sig_minus", n)
        return sp - sm, [], [(np.full(n, lam), sp), (np.full(n, lam), sm)], [(sp, 0.0, np.inf), (sm, 0.0, np.inf)]

    def _predictor(self, u, y, head):
        m, Ti = self.m, self.T_ini
        u_ini, y_ini = head[: m * Ti], head[m * Ti:]
        sigma, squares, linear, blocks = self._slack()
        y_past = y_ini + sigma if sigma is not None else y_ini
        lam = self.options.lambda_g
        g_cons, lb, ub = [], [], []
        if self.formulation == "reduced":
            w = ca.vertcat(u_ini, y_past, u, y)
            if lam > 0:
                squares.append((lam, self._Preg, w))
            if self._E.shape[0]:
                g_cons.append(ca.mtimes(ca.DM(self._E), w))
                lb.append(np.zeros(self._E.shape[0]))
                ub.append(np.zeros(self._E.shape[0]))
        else:
            ncol = self.H.shape[1]
            split = lam > 0 and self.options.g_norm == "l1"
            if split:
                # l1: g = g+ - g-, g+ and g- >= 0, ||g||_1 = 1'(g+ + g-): bounds instead of 2 * ncol rows
                gpm = ca.MX.sym("g_pm", 2 * ncol)
                blocks.append((gpm, 0.0, np.inf))
                gvar, widen = gpm, (lambda M: np.hstack([M, -M]))  # noqa: E731
            else:
                g = ca.MX.sym("g", ncol)
                blocks.append((g, -np.inf, np.inf))
                gvar, widen = g, (lambda M: M)  # noqa: E731
            npast = self._np_past
            # the data matrix enters as LinearTerm: its Jacobian is the matrix (no CasADi AD of a dense product)
            g_cons.append(LinearTerm(widen(self._Qp @ self.H[:npast]), gvar,
                                     -ca.mtimes(ca.DM(self._Qp), ca.vertcat(u_ini, y_past))))
            g_cons.append(LinearTerm(widen(self.H[npast:]), gvar, -ca.vertcat(u, y)))
            neq = self._Qp.shape[0] + self.H.shape[0] - npast
            lb.append(np.zeros(neq))
            ub.append(np.zeros(neq))
            if lam > 0:
                if self.options.g_norm == "l2":
                    squares.append((lam, None, g))
                elif self.options.g_norm == "projection":
                    # ||(I - Pi) g||^2 = ||g||^2 - ||Vz' g||^2 (Vz orthonormal)
                    squares.append((lam, None, g))
                    squares.append((-lam, self._Vz.T, g))
                else:
                    linear.append((np.full(2 * ncol, lam), gpm))
        extra = ca.vertcat(*[b[0] for b in blocks]) if blocks else None
        lbe = np.concatenate([np.full(b[0].shape[0], b[1]) for b in blocks]) if blocks else np.zeros(0)
        ube = np.concatenate([np.full(b[0].shape[0], b[2]) for b in blocks]) if blocks else np.zeros(0)
        return (extra, g_cons, np.concatenate(lb) if lb else None, np.concatenate(ub) if ub else None,
                squares, linear, lbe, ube)

    # -- solving -----------------------------------------------------------------
    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None) -> PredictiveResult:
        """Solve the DeePC problem for the current initial window.

        Parameters
        ----------
        u_ini : array_like
            Last ``T_ini`` inputs, ``(T_ini, m)`` (exogenous columns included).
        y_ini : array_like
            Last ``T_ini`` outputs, ``(T_ini, p)``.
        y_ref : array_like
            Output reference, ``(horizon, p)`` or ``(p,)`` (broadcast).
        u_ref : array_like, optional
            Input reference, ``(horizon, m)``/``(m,)`` (exogenous columns ignored) or
            of the chosen inputs' size; zero by default.
        d : array_like, optional
            Forecast of the exogenous inputs, ``(horizon, n_exogenous)``; required
            when the controller has exogenous inputs.

        Returns
        -------
        PredictiveResult
            ``u``, ``y``, ``g`` (least-norm for the reduced formulation), ``sigma_y``
            when a slack is used, ``cost``, ``success``, ``status``, ``solve_time``.
        """
        t0 = time.perf_counter()
        ui, yi = self._window(u_ini, y_ini)
        yref, uref, dd = self._prepare_refs(y_ref, u_ref, d)
        head = np.concatenate([ui.reshape(-1), yi.reshape(-1)])
        sol, u, y = self._solve_qp(head, yref, uref, dd, self._previous_input(None, ui))
        nv_y = self.nv + self.horizon * self.p
        sigma = None
        if self.options.lambda_y > 0:
            n = self.T_ini * self.p
            if self.options.slack_norm == "l2":
                sigma = sol.x[nv_y: nv_y + n]
            else:
                sigma = sol.x[nv_y: nv_y + n] - sol.x[nv_y + n: nv_y + 2 * n]
            sigma = sigma.reshape(self.T_ini, self.p)
        if self.formulation == "full":
            off = nv_y + (0 if sigma is None else (self.T_ini * self.p * (1 if self.options.slack_norm == "l2" else 2)))
            g = sol.x[off: off + self.H.shape[1]]
            if self.options.lambda_g > 0 and self.options.g_norm == "l1":
                g = g - sol.x[off + self.H.shape[1]: off + 2 * self.H.shape[1]]
        else:
            w = np.concatenate([ui.reshape(-1), (yi + (sigma if sigma is not None else 0)).reshape(-1),
                                u.reshape(-1), y.reshape(-1)])
            g = (lambda: self._least_norm_g(w))
        return PredictiveResult(u=u, y=y, cost=sol.cost, success=sol.success, status=sol.status,
                                solve_time=time.perf_counter() - t0, sigma_y=sigma,
                                iterations=sol.iterations, _g=g)

    def _window(self, u_ini, y_ini) -> tuple[np.ndarray, np.ndarray]:
        """The initial window, validated: ``((T_ini, m), (T_ini, p))``."""
        return as_array(u_ini, (self.T_ini, self.m), "u_ini"), as_array(y_ini, (self.T_ini, self.p), "y_ini")

    # -- prediction ----------------------------------------------------------------
    def predict(self, u_ini: ArrayLike, y_ini: ArrayLike, u: ArrayLike) -> np.ndarray:
        """The outputs DeePC's data model predicts for a given future input.

        The ``g`` behind the prediction is the one the controller's own problem would pick for
        these inputs: with the hard constraints of eq. (4) (``lambda_g = lambda_y = 0``) the
        ``g`` of least norm with ``[Up; Yp; Uf] g = [u_ini; y_ini; u]`` (least squares when the
        window is inconsistent with the data); when regularised, the minimiser of the same
        regulariser ``lambda_g psi(g) + lambda_y ||sigma||`` with the inputs fixed (in closed
        form for the quadratic regularisers and slack, through a QP with the controller's solver
        when a norm is l1; least norm among ties). The outputs are ``Yf g``.

        Parameters
        ----------
        u_ini : array_like
            Last ``T_ini`` inputs, ``(T_ini, m)`` (exogenous columns included).
        y_ini : array_like
            Last ``T_ini`` outputs, ``(T_ini, p)``.
        u : array_like
            Future inputs, ``(horizon, m)`` (exogenous columns included).

        Returns
        -------
        numpy.ndarray
            Predicted outputs, ``(horizon, p)``.

        Raises
        ------
        ValueError
            On wrong shapes, NaN or inf.
        RuntimeError
            If the QP of an l1 regulariser or slack fails.
        """
        ui, yi = self._window(u_ini, y_ini)
        uf = as_array(u, (self.horizon, self.m), "u")
        opts = self.options
        npast = self._np_past
        if (opts.lambda_g > 0 and opts.g_norm == "l1") or (opts.lambda_y > 0 and opts.slack_norm == "l1"):
            g = self._predict_qp(np.concatenate([ui.reshape(-1), yi.reshape(-1), uf.reshape(-1)]))
            return (self.H[npast + self.m * self.horizon:] @ g).reshape(self.horizon, self.p)
        Kb, Ky = self._prediction_map()
        if opts.lambda_y > 0:
            b = np.concatenate([ui.reshape(-1), uf.reshape(-1)])
            return (Kb @ b + Ky @ yi.reshape(-1)).reshape(self.horizon, self.p)
        b = np.concatenate([ui.reshape(-1), yi.reshape(-1), uf.reshape(-1)])
        return (Kb @ b).reshape(self.horizon, self.p)

    def _prediction_map(self) -> tuple[np.ndarray, np.ndarray | None]:
        """``(K_b, K_y)``: :meth:`predict`'s outputs are linear in its window and inputs when no
        norm is l1, ``y = K_b b + K_y y_ini`` with ``b = [u_ini; u]`` (``[u_ini; y_ini; u]`` and
        no ``K_y`` without a slack). Built once from :meth:`_predict_direct`'s steps with the
        data in place of one window; each prediction is then two products."""
        if self._pred_map is None:
            opts = self.options
            npast, mT, mN = self._np_past, self.m * self.T_ini, self.m * self.horizon
            Vr, Ha, Pg = self._prediction_basis()
            lam_g, lam_y = opts.lambda_g, opts.lambda_y
            rows_u = np.r_[0:mT, npast:npast + mN]
            A = Ha[rows_u] if lam_y > 0 else Ha[: npast + mN]
            Ua, sa, Vat = np.linalg.svd(A, full_matrices=True)
            ra = numerical_rank(sa, opts.rank_tol, A.shape)
            Ap = Vat[:ra].T @ (Ua[:, :ra].T / sa[:ra, None])  # a0 = Ap b, the least-norm solution of A a = b
            Nb = Vat[ra:].T
            Yp = Ha[mT:npast]
            blocks, rb, ry = [], [], []
            if lam_g > 0:
                blocks.append(np.sqrt(lam_g) * (Pg @ Nb))
                rb.append(-np.sqrt(lam_g) * (Pg @ Ap))
                ry.append(np.zeros((Pg.shape[0], npast - mT)))
            if lam_y > 0:
                blocks.append(np.sqrt(lam_y) * (Yp @ Nb))
                rb.append(-np.sqrt(lam_y) * (Yp @ Ap))
                ry.append(np.sqrt(lam_y) * np.eye(npast - mT))
            F = Ha[npast + mN:]
            Kb, Ky = F @ Ap, (np.zeros((F.shape[0], npast - mT)) if lam_y > 0 else None)
            if blocks and Nb.shape[1]:
                M = np.vstack(blocks)
                Mp = np.linalg.pinv(M, rcond=np.finfo(float).eps * max(M.shape))  # least norm among ties
                Kb = Kb + F @ Nb @ Mp @ np.vstack(rb)
                if lam_y > 0:
                    Ky = F @ Nb @ Mp @ np.vstack(ry)
            self._pred_map = (Kb, Ky)
        return self._pred_map

    def _predict_direct(self, ui: np.ndarray, yi: np.ndarray, uf: np.ndarray) -> np.ndarray:
        """:meth:`predict` without the l1 norms, solved for one window (two SVDs per call): the
        reference the linear map of :meth:`_prediction_map` is checked against."""
        opts = self.options
        npast, mT = self._np_past, self.m * self.T_ini
        Vr, Ha, Pg = self._prediction_basis()
        rows_u = np.r_[0:mT, npast:npast + self.m * self.horizon]
        rows_y = np.arange(mT, npast)
        lam_g, lam_y = opts.lambda_g, opts.lambda_y
        A = Ha[rows_u] if lam_y > 0 else Ha[: npast + self.m * self.horizon]
        b = np.concatenate([ui.reshape(-1), uf.reshape(-1)]) if lam_y > 0 else \
            np.concatenate([ui.reshape(-1), yi.reshape(-1), uf.reshape(-1)])
        # a = a0 + N z: a0 the least-norm solution of A a = b, N a basis of the null space of A
        Ua, sa, Vat = np.linalg.svd(A, full_matrices=True)
        ra = numerical_rank(sa, opts.rank_tol, A.shape)
        a0 = Vat[:ra].T @ ((Ua[:, :ra].T @ b) / sa[:ra])
        Nb = Vat[ra:].T
        blocks, rhs = [], []
        if lam_g > 0:
            blocks.append(np.sqrt(lam_g) * (Pg @ Nb))
            rhs.append(-np.sqrt(lam_g) * (Pg @ a0))
        if lam_y > 0:
            Yp = Ha[rows_y]
            blocks.append(np.sqrt(lam_y) * (Yp @ Nb))
            rhs.append(np.sqrt(lam_y) * (yi.reshape(-1) - Yp @ a0))
        a = a0
        if blocks and Nb.shape[1]:
            z = np.linalg.lstsq(np.vstack(blocks), np.concatenate(rhs), rcond=None)[0]  # least norm among ties
            a = a0 + Nb @ z
        return (Ha[npast + self.m * self.horizon:] @ a).reshape(self.horizon, self.p)

    def _prediction_basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(V_r, H V_r, P)``: ``g = V_r a`` spans every minimiser of the quadratic problems of
        :meth:`predict` (a null-space part of ``g`` changes no constraint and only adds to
        ``||g||^2`` and ``||(I - Pi) g||^2``), and ``psi(g) = ||P a||^2``."""
        if self._pred_basis is None:
            rank_tol = self.options.rank_tol
            _, s, Vt = np.linalg.svd(self.H, full_matrices=False)
            r = numerical_rank(s, rank_tol, self.H.shape)
            Vr = Vt[:r].T
            Pg = np.eye(r)
            if self.options.g_norm == "projection":
                Z = self.H[: self.H.shape[0] - self.horizon * self.p]
                _, sz, Vzt = np.linalg.svd(Z, full_matrices=False)
                W = Vr.T @ Vzt[: numerical_rank(sz, rank_tol, Z.shape)].T  # orthonormal columns in span(V_r)
                Pg = Pg - W @ W.T  # ||(I - Pi) V_r a||^2 = ||a||^2 - ||W'a||^2 = ||(I - W W') a||^2
            self._pred_basis = (Vr, self.H @ Vr, Pg)
        return self._pred_basis

    def _predict_qp(self, w: np.ndarray) -> np.ndarray:
        """``g`` of :meth:`predict` for an l1 regulariser or slack: a QP in ``g`` (and the slack)."""
        if self._pred_qp is None:
            self._pred_qp = self._build_prediction_qp()
        sol = self._pred_qp.solve(w)
        if not sol.success:
            raise RuntimeError(f"DeePC.predict: the QP of the regularised prediction failed ({sol.status})")
        ncol = self.H.shape[1]
        g = sol.x[:ncol]
        if self.options.lambda_g > 0 and self.options.g_norm == "l1":
            g = g - sol.x[ncol: 2 * ncol]
        return g

    def _build_prediction_qp(self) -> ParametricQP:
        m, p, Ti, N = self.m, self.p, self.T_ini, self.horizon
        opts, npast, ncol = self.options, self._np_past, self.H.shape[1]
        w = ca.MX.sym("w", npast + m * N)
        ui, yi, uf = w[: m * Ti], w[m * Ti: npast], w[npast:]
        sigma, squares, linear, blocks = self._slack()
        if opts.lambda_g > 0 and opts.g_norm == "l1":
            gv = ca.MX.sym("g_pm", 2 * ncol)
            blocks.insert(0, (gv, 0.0, np.inf))
            linear.append((np.full(2 * ncol, opts.lambda_g), gv))
            widen = (lambda M: np.hstack([M, -M]))  # noqa: E731
        else:
            gv = ca.MX.sym("g", ncol)
            blocks.insert(0, (gv, -np.inf, np.inf))
            # the quadratic regulariser, or a least-norm tie-break when there is none
            squares.append((opts.lambda_g if opts.lambda_g > 0 else 1e-10, None, gv))
            if opts.lambda_g > 0 and opts.g_norm == "projection":
                Z = self.H[: self.H.shape[0] - N * p]
                _, sz, Vzt = np.linalg.svd(Z, full_matrices=False)
                squares.append((-opts.lambda_g, Vzt[: numerical_rank(sz, opts.rank_tol, Z.shape)], gv))
            widen = (lambda M: M)  # noqa: E731
        y_past = yi if sigma is None else yi + sigma
        cons = [LinearTerm(widen(self.H[: m * Ti]), gv, -ui), LinearTerm(widen(self.H[m * Ti: npast]), gv, -y_past),
                LinearTerm(widen(self.H[npast: npast + m * N]), gv, -uf)]
        x = ca.vertcat(*[b[0] for b in blocks])
        lbx = np.concatenate([np.full(b[0].shape[0], b[1]) for b in blocks])
        ubx = np.concatenate([np.full(b[0].shape[0], b[2]) for b in blocks])
        nrow = npast + m * N
        return ParametricQP(x, w, squares, linear, cons, np.zeros(nrow), np.zeros(nrow), lbx, ubx,
                            solver=self.solver if self.formulation == "full" else "ipm",
                            solver_options=dict(opts.solver_options or {}) if self.formulation == "full" else None)
