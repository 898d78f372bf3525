"""Least-squares identification of discrete-time LTI models from input/output data.

Signals are time-major (``u`` is ``(T, m)``, ``y`` is ``(T, p)``). Every
estimator takes one trajectory or a list of them; regressors and Hankel columns
never cross a boundary between trajectories. Contents: :func:`arx` (MIMO ARX,
shift-form realisation), :func:`n4sid` (PO-MOESP on block Hankel matrices from
:mod:`identification.hankel`), :func:`simulate` / :func:`predict` /
:func:`prediction_error` (multi-step NRMSE), :func:`markov_parameters`,
:func:`minimal_realization`, and :func:`estimate_order` / :func:`estimate_lag`
(Lemma 1: ``rank H_L(w) = m L + n`` for ``L`` at least the lag).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import control
import numpy as np

from identification.hankel import as_io_trajectories, as_trajectories, as_trajectory, hankel, mosaic_hankel
from identification.validation import check_int, rank_and_gap

__all__ = [
    "ArxResult", "arx", "n4sid", "simulate", "estimate_initial_state", "predict",
    "prediction_error", "PredictionErrorResult", "markov_parameters", "minimal_realization",
    "OrderEstimate", "estimate_order", "LagEstimate", "estimate_lag", "nrmse",
]

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- helpers
def nrmse(y_true, y_pred) -> np.ndarray:
    """Normalised root-mean-square error per output.

    Parameters
    ----------
    y_true, y_pred : array_like
        Shape ``(N, p)``.

    Returns
    -------
    numpy.ndarray
        Shape ``(p,)``: ``rms(y_true - y_pred) / std(y_true)`` per column (0 is a
        perfect fit; 1 is as good as predicting the mean). A constant output
        column is normalised by its RMS value instead (or 1 if that is zero).
    """
    y_true = np.asarray(y_true, dtype=float).reshape(len(y_true), -1)
    y_pred = np.asarray(y_pred, dtype=float).reshape(len(y_pred), -1)
    err = np.sqrt(np.mean((y_true - y_pred) ** 2, axis=0))
    scale = np.std(y_true, axis=0)
    rms = np.sqrt(np.mean(y_true ** 2, axis=0))
    scale = np.where(scale > 1e-12 * np.maximum(rms, 1e-300), scale, np.where(rms > 0, rms, 1.0))
    return err / scale


def _observability(A, C, N):
    """``(N, p, n)`` array of ``C A^t``, ``t = 0..N-1``."""
    out = np.empty((N,) + C.shape)
    X = C
    for t in range(N):
        out[t] = X
        X = X @ A
    return out


def _ss_arrays(sys):
    if not isinstance(sys, control.StateSpace):
        raise ValueError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    return (np.asarray(sys.A, float), np.asarray(sys.B, float),
            np.asarray(sys.C, float), np.asarray(sys.D, float))


# ----------------------------------------------------------------------------- ARX
@dataclass
class ArxResult:
    """Result of :func:`arx`.

    Attributes
    ----------
    A : numpy.ndarray
        Shape ``(na, p, p)``; ``A[i-1]`` multiplies ``y(t-i)``.
    B : numpy.ndarray
        Shape ``(nb, p, m)``; ``B[j-1]`` multiplies ``u(t-j)``.
    D : numpy.ndarray
        Shape ``(p, m)``; direct term multiplying ``u(t)`` (zeros if not fitted).
    na, nb : int
        Output and input lags.
    direct : bool
        Whether the direct term was fitted.
    dt : float
        Sampling time.
    theta : numpy.ndarray
        Shape ``(p, p*na + m*nb [+ m])``: all coefficients, regressor order
        ``[y(t-1), ..., y(t-na), u(t-1), ..., u(t-nb), u(t)]``.
    residuals : list of numpy.ndarray
        One-step residuals per trajectory, each ``(T_k - max(na, nb), p)``.
    fit : numpy.ndarray
        Shape ``(p,)``: one-step-ahead NRMSE per output (see :func:`nrmse`).
    n_equations : int
        Number of regression equations used.
    """

    A: np.ndarray
    B: np.ndarray
    D: np.ndarray
    na: int
    nb: int
    direct: bool
    dt: float
    theta: np.ndarray
    residuals: list = field(repr=False)
    fit: np.ndarray = None
    n_equations: int = 0

    def to_state_space(self, minimal: bool = False, tol: float = 1e-8) -> control.StateSpace:
        """Shift-form (observer-form) state-space realisation.

        The state is ``x(t) = [y(t-1), ..., y(t-na), u(t-1), ..., u(t-nb)]`` of
        dimension ``p*na + m*nb``, so ``y(t) = C x(t) + D u(t)`` with
        ``C = [A_1 ... A_na B_1 ... B_nb]``.

        Parameters
        ----------
        minimal : bool
            If True, remove uncontrollable and unobservable directions with
            :func:`minimal_realization`.
        tol : float
            Relative rank tolerance used when ``minimal`` is True.

        Returns
        -------
        control.StateSpace
            Discrete-time system with ``dt`` set.
        """
        p, m = self.D.shape
        na, nb = self.na, self.nb
        n = p * na + m * nb
        C = np.hstack([*self.A, *self.B]) if n else np.zeros((p, 0))
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        ny = p * na
        if na:
            A[:p] = C
            B[:p] = self.D
            A[p:ny, : ny - p] = np.eye(ny - p)
        if nb:
            B[ny: ny + m] = np.eye(m)
            A[ny + m:, ny: n - m] = np.eye(m * (nb - 1))
        sys = control.ss(A, B, C, self.D, self.dt)
        return minimal_realization(sys, tol) if minimal else sys

    def predict_one_step(self, u, y) -> list:
        """One-step-ahead predictions ``(T_k - max(na, nb), p)`` for each given trajectory.

        Parameters
        ----------
        u, y : array_like or list of array_like
            Input ``(T, m)`` and measured output ``(T, p)`` trajectories.
        """
        us, ys = as_io_trajectories(u, y)
        return [(self.theta @ _arx_regressors(uk, yk, self.na, self.nb, self.direct)[0].T).T
                for uk, yk in zip(us, ys)]


def _arx_regressors(u, y, na, nb, direct):
    """Regressor matrix ``(N, n_reg)`` and targets ``(N, p)`` of one trajectory."""
    t0 = max(na, nb)
    T, p = y.shape
    m = u.shape[1]
    if T <= t0:
        return np.zeros((0, p * na + m * nb + (m if direct else 0))), y[:0]
    cols = [y[t0 - i: T - i] for i in range(1, na + 1)]
    cols += [u[t0 - j: T - j] for j in range(1, nb + 1)]
    if direct:
        cols.append(u[t0:T])
    return np.hstack(cols), y[t0:]


def arx(u, y, na: int, nb: int, dt: float = 1.0, ridge: float = 0.0, direct: bool = False) -> ArxResult:
    """Fit a MIMO ARX model by least squares.

    The model is ``y(t) = sum_{i=1}^{na} A_i y(t-i) + sum_{j=1}^{nb} B_j u(t-j)
    [+ D u(t)]``.

    Parameters
    ----------
    u : array_like or list of array_like
        Input trajectory ``(T, m)`` or list of them.
    y : array_like or list of array_like
        Output trajectory ``(T, p)`` or list of them, time-aligned with ``u``.
    na : int
        Number of past outputs (``>= 0``).
    nb : int
        Number of past inputs (``>= 1``).
    dt : float
        Sampling time stored in the result and the state-space model.
    ridge : float
        Tikhonov weight ``>= 0``: minimises ``||Y - Theta Phi||^2 + ridge ||Theta||^2``.
    direct : bool
        Also fit a direct feed-through term ``D u(t)``.

    Returns
    -------
    ArxResult

    Raises
    ------
    ValueError
        On invalid shapes, NaN/inf, mismatched lengths, bad orders, or fewer
        regression equations than parameters per output.
    """
    na = check_int(na, "na", 0)
    nb = check_int(nb, "nb", 1)
    if not np.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be a finite number >= 0, got {ridge!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    us, ys = as_io_trajectories(u, y)
    m, p = us[0].shape[1], ys[0].shape[1]
    n_reg = p * na + m * nb + (m if direct else 0)
    blocks = [_arx_regressors(uk, yk, na, nb, direct) for uk, yk in zip(us, ys)]
    Phi = np.vstack([b[0] for b in blocks])
    Y = np.vstack([b[1] for b in blocks])
    if Phi.shape[0] < n_reg:
        raise ValueError(
            f"too little data for ARX(na={na}, nb={nb}): {Phi.shape[0]} regression equations "
            f"(samples after the first max(na, nb)={max(na, nb)} of each trajectory) for "
            f"{n_reg} parameters per output")
    if ridge > 0:
        theta = np.linalg.solve(Phi.T @ Phi + ridge * np.eye(n_reg), Phi.T @ Y).T
    else:
        theta, _, rank, _ = np.linalg.lstsq(Phi, Y, rcond=None)
        theta = theta.T
        if rank < n_reg:
            logger.debug("ARX regressor matrix is rank deficient (%d < %d); using the minimum-norm solution",
                         rank, n_reg)
    A = theta[:, : p * na].reshape(p, na, p).transpose(1, 0, 2)
    B = theta[:, p * na: p * na + m * nb].reshape(p, nb, m).transpose(1, 0, 2)
    D = theta[:, p * na + m * nb:] if direct else np.zeros((p, m))
    residuals = [b[1] - b[0] @ theta.T for b in blocks]
    fit = nrmse(Y, Y - np.vstack(residuals))
    logger.info("ARX(na=%d, nb=%d) fitted on %d equations; one-step NRMSE %s", na, nb, len(Y), fit)
    return ArxResult(A=np.ascontiguousarray(A), B=np.ascontiguousarray(B), D=np.array(D), na=na, nb=nb,
                     direct=bool(direct), dt=float(dt), theta=theta, residuals=residuals, fit=fit,
                     n_equations=int(len(Y)))


# ----------------------------------------------------------------------------- realisations
def _orth_krylov(A, B, tol):
    """Orthonormal basis of the Krylov (controllable) subspace of ``(A, B)`` (block Arnoldi)."""
    n = A.shape[0]
    scale = max(np.linalg.norm(A, 2), np.linalg.norm(B, 2), 1e-300)
    V = np.zeros((n, 0))
    W = B
    while V.shape[1] < n and W.size:
        W = W - V @ (V.T @ W)
        W = W - V @ (V.T @ W)
        U, s, _ = np.linalg.svd(W, full_matrices=False)
        r = int(np.sum(s > tol * scale))
        if r == 0:
            break
        r = min(r, n - V.shape[1])
        V = np.hstack([V, U[:, :r]])
        W = A @ U[:, :r]
    return V


def minimal_realization(sys: control.StateSpace, tol: float = 1e-8) -> control.StateSpace:
    """Remove uncontrollable, then unobservable, directions of a state-space model.

    Orthogonal projections onto the Krylov subspaces (block Arnoldi with SVD
    rank decisions), so it needs no slycot.

    Parameters
    ----------
    sys : control.StateSpace
        Model to reduce.
    tol : float
        Rank tolerance relative to ``max(||A||, ||B||)`` (resp. ``||C||``).

    Returns
    -------
    control.StateSpace
        Model with the same transfer function and ``dt``.
    """
    A, B, C, D = _ss_arrays(sys)
    if A.shape[0] == 0:
        return sys
    V = _orth_krylov(A, B, tol)
    A, B, C = V.T @ A @ V, V.T @ B, C @ V
    W = _orth_krylov(A.T, C.T, tol)
    A, B, C = W.T @ A @ W, W.T @ B, C @ W
    logger.debug("minimal realisation: %d -> %d states", sys.nstates, A.shape[0])
    return control.ss(A, B, C, D, sys.dt)


def markov_parameters(sys: control.StateSpace, count: int) -> np.ndarray:
    """First ``count`` Markov parameters ``D, CB, CAB, ..., CA^{count-2}B``.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete-time model.
    count : int
        Number of parameters (``>= 1``).

    Returns
    -------
    numpy.ndarray
        Shape ``(count, p, m)``; entry ``k`` is the impulse response at time ``k``.
    """
    count = check_int(count, "count", 1)
    A, B, C, D = _ss_arrays(sys)
    out = [D]
    X = B
    for _ in range(count - 1):
        out.append(C @ X)
        X = A @ X
    return np.array(out)


# ----------------------------------------------------------------------------- subspace
def _forced_state_basis(A, u):
    """Array ``Z`` of shape ``(T, n, n*m)``: state response to ``u`` for each unit entry of ``B``.

    ``x(t) = Z[t] @ vec(B)`` (row-major ``vec``) when ``x(0) = 0``.
    """
    T, m = u.shape
    n = A.shape[0]
    Z = np.zeros((T, n, n * m))
    z = np.zeros((n, n * m))
    eye = np.eye(n)
    for t in range(T):
        Z[t] = z
        # row-major vec(B): entry (i, j) at index i*m + j -> unit vector e_i times u_j(t)
        z = A @ z + np.kron(eye, u[t][None, :])
    return Z


def n4sid(u, y, order: int, horizon: int | None = None, dt: float = 1.0) -> control.StateSpace:
    """Subspace identification (past-output MOESP) of a state-space model.

    ``A`` and ``C`` come from the extended observability matrix, read off the
    SVD of the LQ factor of the block Hankel data matrices ``[U_f; U_p; Y_p;
    Y_f]`` (past instruments remove the noise); ``B``, ``D`` and one initial
    state per trajectory are then fitted by linear least squares on the
    output equation.

    Parameters
    ----------
    u : array_like or list of array_like
        Input trajectory ``(T, m)`` or list of them.
    y : array_like or list of array_like
        Output trajectory ``(T, p)`` or list of them.
    order : int
        State dimension ``n >= 1``.
    horizon : int, optional
        Past/future block-row count ``s`` (needs ``s*p > n``); default
        ``max(2*order, ceil(order/p) + 1)``.
    dt : float
        Sampling time of the returned model.

    Returns
    -------
    control.StateSpace
        Model of order ``order`` with ``dt`` set.

    Raises
    ------
    ValueError
        On invalid data, an order larger than the horizon allows, or too few
        Hankel columns for the LQ decomposition.
    """
    order = check_int(order, "order", 1)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    us, ys = as_io_trajectories(u, y)
    m, p = us[0].shape[1], ys[0].shape[1]
    s = max(2 * order, -(-order // p) + 1) if horizon is None else check_int(horizon, "horizon", 1)
    if s * p <= order:
        raise ValueError(f"horizon {s} too short for order {order}: need horizon * p > order (p={p})")
    n_rows = 2 * s * (m + p)
    lengths = [len(t) for t in us]
    n_cols = sum(max(T - 2 * s + 1, 0) for T in lengths)
    if n_cols < n_rows:
        raise ValueError(
            f"too little data for n4sid with horizon {s}: {n_cols} Hankel columns of depth {2 * s} "
            f"but at least {n_rows} are needed (trajectory lengths {lengths})")
    Hu = mosaic_hankel(us, 2 * s)
    Hy = mosaic_hankel(ys, 2 * s)
    Up, Uf = Hu[: s * m], Hu[s * m:]
    Yp, Yf = Hy[: s * p], Hy[s * p:]
    M = np.vstack([Uf, Up, Yp, Yf]) / np.sqrt(n_cols)
    L = np.linalg.qr(M.T, mode="r").T
    i1, i2 = s * m, s * m + s * (m + p)
    L32 = L[i2:, i1:i2]
    U_, sv, _ = np.linalg.svd(L32, full_matrices=False)
    logger.info("n4sid singular values (horizon %d): %s", s, np.array2string(sv[: min(len(sv), 2 * order + 2)],
                                                                           precision=3))
    if sv[0] == 0:
        raise ValueError("n4sid: the data carry no dynamics (all singular values are zero)")
    Gamma = U_[:, :order] * np.sqrt(sv[:order])
    C = Gamma[:p]
    A = np.linalg.lstsq(Gamma[:-p], Gamma[p:], rcond=None)[0]
    # B, D and the initial states: y(t) = C A^t x0 + C Z(t) vec(B) + D u(t)
    n = order
    k = len(us)
    rows, targets = [], []
    for idx, (uk, yk) in enumerate(zip(us, ys)):
        T = len(uk)
        Z = _forced_state_basis(A, uk)                      # (T, n, n*m)
        CZ = np.einsum("pi,tij->tpj", C, Z)                 # (T, p, n*m)
        obs = _observability(A, C, T)
        Dreg = np.einsum("pq,tj->tpqj", np.eye(p), uk).reshape(T, p, p * m)
        X0 = np.zeros((T, p, n * k))
        X0[:, :, idx * n:(idx + 1) * n] = obs
        rows.append(np.concatenate([CZ, Dreg, X0], axis=2).reshape(T * p, -1))
        targets.append(yk.reshape(-1))
    theta = np.linalg.lstsq(np.vstack(rows), np.concatenate(targets), rcond=None)[0]
    B = theta[: n * m].reshape(n, m)
    D = theta[n * m: n * m + p * m].reshape(p, m)
    return control.ss(A, B, C, D, dt)


# ----------------------------------------------------------------------------- prediction
def simulate(sys: control.StateSpace, u, x0=None) -> np.ndarray:
    """Simulate a discrete-time state-space model.

    Parameters
    ----------
    sys : control.StateSpace
        Model with ``n`` states, ``m`` inputs, ``p`` outputs.
    u : array_like
        Input ``(T, m)``.
    x0 : array_like, optional
        Initial state ``(n,)``; zero by default.

    Returns
    -------
    numpy.ndarray
        Output ``(T, p)``.
    """
    A, B, C, D = _ss_arrays(sys)
    u = as_trajectory(u, "u", B.shape[1])
    n = A.shape[0]
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
    if x.shape != (n,):
        raise ValueError(f"x0 must have {n} entries, got {x.size}")
    X = np.empty((u.shape[0], n))
    for t in range(u.shape[0]):
        X[t] = x
        x = A @ x + B @ u[t]
    return X @ C.T + u @ D.T


def estimate_initial_state(sys: control.StateSpace, u, y) -> np.ndarray:
    """Least-squares initial state from a stretch of data.

    Solves ``min_x0 || y - y_forced - O x0 ||`` with ``O = [C; CA; ...]`` the
    observability matrix over the ``len(y)`` samples.

    Parameters
    ----------
    sys : control.StateSpace
        Model.
    u : array_like
        Inputs ``(N, m)``.
    y : array_like
        Measured outputs ``(N, p)``.

    Returns
    -------
    numpy.ndarray
        State estimate ``(n,)`` at the first sample.
    """
    A, B, C, D = _ss_arrays(sys)
    u = as_trajectory(u, "u", B.shape[1])
    y = as_trajectory(y, "y", C.shape[0])
    if len(u) != len(y):
        raise ValueError(f"u has {len(u)} samples but y has {len(y)}")
    n = A.shape[0]
    if n == 0:
        return np.zeros(0)
    O = _observability(A, C, len(y)).reshape(-1, n)
    resid = (y - simulate(sys, u)).reshape(-1)
    return np.linalg.lstsq(O, resid, rcond=None)[0]


def predict(sys: control.StateSpace, u, u_init, y_init) -> np.ndarray:
    """Multi-step output prediction from past data (``u_ini``, ``y_ini``) and future inputs.

    Parameters
    ----------
    sys : control.StateSpace
        Model.
    u : array_like
        Future inputs ``(N, m)``.
    u_init : array_like
        Past inputs ``(T_ini, m)``.
    y_init : array_like
        Past outputs ``(T_ini, p)``; ``T_ini * p >= n`` is needed for a
        unique state estimate.

    Returns
    -------
    numpy.ndarray
        Predicted outputs ``(N, p)``.
    """
    A, B, _, _ = _ss_arrays(sys)
    u_init = as_trajectory(u_init, "u_init", B.shape[1])
    x0 = estimate_initial_state(sys, u_init, y_init)
    x = x0
    for t in range(len(u_init)):
        x = A @ x + B @ u_init[t]
    return simulate(sys, u, x)


@dataclass
class PredictionErrorResult:
    """Result of :func:`prediction_error`.

    Attributes
    ----------
    nrmse : numpy.ndarray
        ``(p,)`` NRMSE of all predicted samples per output.
    rmse : numpy.ndarray
        ``(p,)`` RMSE per output.
    horizon : int
        Prediction length per window.
    n_init : int
        Samples used to estimate the state of each window.
    n_windows : int
        Number of windows evaluated.
    """

    nrmse: np.ndarray
    rmse: np.ndarray
    horizon: int
    n_init: int
    n_windows: int


def prediction_error(sys: control.StateSpace, u, y, horizon: int, n_init: int | None = None,
                     stride: int | None = None) -> PredictionErrorResult:
    """Multi-step prediction error over sliding windows.

    In each window the state is estimated from ``n_init`` samples by least
    squares on the observability matrix, then the next ``horizon`` outputs are
    predicted from the inputs alone and compared with the data.

    Parameters
    ----------
    sys : control.StateSpace
        Model.
    u, y : array_like or list of array_like
        Validation trajectories ``(T, m)`` / ``(T, p)``.
    horizon : int
        Prediction length (``>= 1``).
    n_init : int, optional
        Samples for the state estimate; default ``max(ceil(n/p), 1)`` doubled.
    stride : int, optional
        Shift between windows; default ``horizon``.

    Returns
    -------
    PredictionErrorResult

    Raises
    ------
    ValueError
        If no trajectory is long enough for one window.
    """
    horizon = check_int(horizon, "horizon", 1)
    us, ys = as_io_trajectories(u, y)
    _ss_arrays(sys)
    p = sys.noutputs
    n_init = 2 * max(-(-sys.nstates // p), 1) if n_init is None else check_int(n_init, "n_init", 1)
    stride = horizon if stride is None else check_int(stride, "stride", 1)
    true, pred = [], []
    for uk, yk in zip(us, ys):
        for k in range(0, len(uk) - n_init - horizon + 1, stride):
            a, b = k + n_init, k + n_init + horizon
            pred.append(predict(sys, uk[a:b], uk[k:a], yk[k:a]))
            true.append(yk[a:b])
    if not true:
        raise ValueError(f"no trajectory is long enough for one window of n_init + horizon = "
                         f"{n_init + horizon} samples")
    Yt, Yp = np.vstack(true), np.vstack(pred)
    return PredictionErrorResult(nrmse=nrmse(Yt, Yp), rmse=np.sqrt(np.mean((Yt - Yp) ** 2, axis=0)),
                                 horizon=horizon, n_init=n_init, n_windows=len(true))


# ----------------------------------------------------------------------------- order / lag
@dataclass
class OrderEstimate:
    """Result of :func:`estimate_order`.

    Attributes
    ----------
    singular_values : numpy.ndarray
        Singular values of the (mosaic) Hankel matrix, descending.
    rank : int
        Chosen numerical rank.
    order : int
        ``rank - n_inputs * depth`` (clipped at 0): the state dimension.
    depth : int
        Hankel depth ``L``.
    tol : float or None
        Relative threshold used, or None for the gap rule.
    gap : float
        Ratio ``sv[rank-1] / sv[rank]`` at the chosen rank (inf if full rank
        or the next value is zero).
    """

    singular_values: np.ndarray
    rank: int
    order: int
    depth: int
    tol: float | None
    gap: float


def estimate_order(w, depth: int, n_inputs: int = 0, tol: float | None = None) -> OrderEstimate:
    """Estimate the state dimension from the singular values of ``H_L(w)``.

    For a trajectory ``w = (u, y)`` of an LTI system with ``m`` inputs, a
    persistently exciting input and ``L`` at least the lag,
    ``rank H_L(w) = m L + n`` (Lemma 1); for outputs of an autonomous system
    (``n_inputs = 0``) the rank is ``n``.

    Parameters
    ----------
    w : array_like or list of array_like
        Trajectory ``(T, q)`` (inputs in the first ``n_inputs`` columns is
        customary but not required) or list of them (mosaic Hankel).
    depth : int
        Hankel depth ``L``; must exceed the lag for a meaningful result.
    n_inputs : int
        Number of free input signals ``m`` in ``w``.
    tol : float, optional
        Relative threshold: singular values above ``tol * sv_max`` count.
        By default, the largest ratio between consecutive singular values
        (at ranks ``>= m L``) is used; if no ratio exceeds 10 the matrix is
        taken as full rank.

    Returns
    -------
    OrderEstimate
    """
    n_inputs = check_int(n_inputs, "n_inputs", 0)
    depth = check_int(depth, "depth", 1)
    trajs = as_trajectories(w, "w")
    H = mosaic_hankel(trajs, depth) if len(trajs) > 1 else hankel(trajs[0], depth)
    if H.shape[1] < H.shape[0]:
        logger.warning("Hankel matrix of depth %d has fewer columns (%d) than rows (%d): the rank "
                       "is limited by the data, not the system", depth, H.shape[1], H.shape[0])
    sv = np.linalg.svd(H, compute_uv=False)
    r, gap = rank_and_gap(sv, tol, n_inputs * depth)
    return OrderEstimate(singular_values=sv, rank=r, order=max(r - n_inputs * depth, 0), depth=depth,
                         tol=tol, gap=gap)


@dataclass
class LagEstimate:
    """Result of :func:`estimate_lag`.

    Attributes
    ----------
    lag : int
        Smallest depth ``L`` with ``rank H_L = m L + n``.
    order : int
        State dimension ``n`` read at the largest depth.
    ranks : numpy.ndarray
        Numerical ranks for depths ``1, ..., max_depth``.
    """

    lag: int
    order: int
    ranks: np.ndarray


def estimate_lag(w, n_inputs: int, max_depth: int, tol: float | None = 1e-8) -> LagEstimate:
    """Estimate the lag and order from the ranks of ``H_L(w)``, ``L = 1..max_depth``.

    Parameters
    ----------
    w : array_like or list of array_like
        Trajectory ``(T, q)`` or list of them.
    n_inputs : int
        Number of free inputs ``m``.
    max_depth : int
        Largest depth tried; must exceed the true lag.
    tol : float, optional
        Relative rank threshold (see :func:`estimate_order`); None for the gap rule.

    Returns
    -------
    LagEstimate
    """
    max_depth = check_int(max_depth, "max_depth", 1)
    ranks = np.array([estimate_order(w, L, n_inputs, tol).rank for L in range(1, max_depth + 1)])
    n = int(ranks[-1] - n_inputs * max_depth)
    hit = [L for L in range(1, max_depth + 1) if ranks[L - 1] == n_inputs * L + n]
    return LagEstimate(lag=int(hit[0]), order=max(n, 0), ranks=ranks)
