"""Linear model predictive control on a discrete-time state-space model.

Same cost, constraints and ``solve`` signature as :class:`~toolbox.DeePC`; the
predictor is ``y = O x0 + G u`` (``O`` the extended observability matrix, ``G``
the block-Toeplitz matrix of Markov parameters). The initial state is either
given (``solve(..., x0=...)``) or estimated from the last samples by least
squares on the observability matrix::

    y_ini = O_Tini x_first + G_Tini u_ini   =>   x_first = O_Tini^+ (y_ini - G_Tini u_ini)

and propagated to the start of the horizon.
"""
from __future__ import annotations

import time
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .controller import keyword_options
from .predictive import Bound, PredictiveController, PredictiveOptions, PredictiveResult, Weight
from .validation import as_array, check_int, check_sampling_time

__all__ = ["LinearMPC", "prediction_matrices"]


def _as_matrices(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float | None]:
    """``(A, B, C, D, dt)`` of a model: a tuple, a discrete-time ``control.StateSpace`` (``dt`` None
    when it is ``True``, unspecified) or an :class:`identification.sysid.ArxResult`."""
    if isinstance(model, (tuple, list)) and len(model) == 4:
        A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in model)
        dt = None
    else:
        if callable(getattr(model, "to_state_space", None)):  # an ArxResult: its shift-form realisation
            model = model.to_state_space()
        try:
            A, B, C, D = (np.asarray(M, dtype=float) for M in (model.A, model.B, model.C, model.D))
            dt = model.dt
        except AttributeError:
            raise ValueError("model must be a discrete-time control.StateSpace, an ArxResult or a tuple "
                             "(A, B, C, D)") from None
        if dt is None or dt == 0 or dt is False:
            raise ValueError("model must be discrete-time (dt > 0 or True); got a continuous-time system")
        dt = None if dt is True else check_sampling_time(dt, "the model's dt")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must have {n} rows, got shape {B.shape}")
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"C must have {n} columns, got shape {C.shape}")
    if D.shape != (C.shape[0], B.shape[1]):
        raise ValueError(f"D must have shape {(C.shape[0], B.shape[1])}, got {D.shape}")
    for name, M in zip("ABCD", (A, B, C, D)):
        if not np.isfinite(M).all():
            raise ValueError(f"{name} contains NaN or inf")
    return A, B, C, D, dt


def prediction_matrices(A, B, C, D, steps: int):
    """Return ``(O, G)`` with ``y = O x0 + G u`` for ``steps`` samples, stacked time-major."""
    n, m = B.shape
    p = C.shape[0]
    O = np.zeros((steps * p, n))
    G = np.zeros((steps * p, steps * m))
    Ak = np.eye(n)
    markov = [D]
    for k in range(steps):
        O[k * p:(k + 1) * p] = C @ Ak
        if k < steps - 1:
            markov.append(C @ Ak @ B)
        Ak = Ak @ A
    for i in range(steps):
        for j in range(i + 1):
            G[i * p:(i + 1) * p, j * m:(j + 1) * m] = markov[i - j]
    return O, G


class LinearMPC(PredictiveController):
    """Linear MPC with the same interface as :class:`~toolbox.DeePC`.

    Every option is a typed keyword-only parameter; the options shared with
    :class:`~toolbox.DeePC` come in the same order and are stored in :attr:`options`
    (a :class:`~toolbox.predictive.PredictiveOptions`). An unknown keyword raises a
    TypeError that lists the valid ones.

    Parameters
    ----------
    model : control.StateSpace, identification.sysid.ArxResult or tuple
        Discrete-time model ``(A, B, C, D)``; its inputs are the full input
        vector (chosen and exogenous).
    horizon : int
        Prediction horizon.
    Q, R : float or array_like
        Output and chosen-input weights, as for :class:`~toolbox.DeePC`.
    T_ini : int, optional
        Number of past samples the closed loop passes for state estimation
        (default: the model order).
    dt : float, optional
        Sampling time in seconds. Default: the model's (``control.StateSpace.dt`` when it is
        a number, ``ArxResult.dt``); None for a tuple or a ``dt=True`` model (unitless).
    prediction : {"auto", "condensed", "sparse"}
        ``"condensed"``: the outputs are ``y = O x0 + G u`` (a small dense QP);
        ``"sparse"``: the states are variables, linked by ``x_{k+1} = A x_k + B u_k``
        (well-posed for unstable models, whose condensed prediction grows like
        ``|eig(A)|^horizon`` and overflows the QP's precision). ``"auto"`` (default):
        sparse when the spectral radius of ``A`` exceeds 1.
    u_min, u_max, y_min, y_max, y_soft, R_delta, hold, exogenous, tracking, below_weight, y_linear, solver,
    solver_options
        As for :class:`~toolbox.DeePC` (see :class:`~toolbox.predictive.PredictiveOptions`).

    Raises
    ------
    ValueError
        On a bad model, weight, bound or option, or a ``dt`` that differs from the model's.
    TypeError
        An unknown keyword (the message lists the valid options).
    """

    @keyword_options
    def __init__(self, model: Any, horizon: int, Q: Weight, R: Weight, *, T_ini: int | None = None,
                 dt: float | None = None, prediction: str = "auto",
                 u_min: Bound = -np.inf, u_max: Bound = np.inf, y_min: Bound = -np.inf, y_max: Bound = np.inf,
                 y_soft: float | None = None, R_delta: Weight = 0.0, hold: int = 1, exogenous: Sequence[int] = (),
                 tracking: str | Sequence[str] = "two_sided", below_weight: float = 0.0, y_linear: Bound = 0.0,
                 solver: str | None = None,
                 solver_options: Mapping[str, Any] | None = None):
        opts = PredictiveOptions.select(locals())
        self.A, self.B, self.C, self.D, model_dt = _as_matrices(model)
        dt = check_sampling_time(dt)
        if dt is not None and model_dt is not None and abs(dt - model_dt) > 1e-9 * max(1.0, model_dt):
            raise ValueError(f"dt = {dt:g} s differs from the model's sampling time {model_dt:g} s")
        self.n = self.A.shape[0]
        self.T_ini = max(self.n, 1) if T_ini is None else check_int(T_ini, "T_ini")
        self._init_common(self.B.shape[1], self.C.shape[0], horizon, Q, R, opts, model_dt if dt is None else dt)
        if prediction not in ("auto", "condensed", "sparse"):
            raise ValueError(f"prediction must be 'auto', 'condensed' or 'sparse', got {prediction!r}")
        radius = float(np.max(np.abs(np.linalg.eigvals(self.A)))) if self.n else 0.0
        if prediction == "auto":
            # an unstable model's condensed prediction grows like radius**horizon (5**40 ~ 1e28 overflows
            # the QP's precision): keep the states as variables instead
            prediction = "sparse" if radius > 1.0 + 1e-9 else "condensed"
        self.prediction = prediction
        self._O, self._G = prediction_matrices(self.A, self.B, self.C, self.D, self.horizon)
        self._estimators = {}

    def _head_size(self):
        return self.n

    def _predictor(self, u, y, head):
        N, n, p = self.horizon, self.n, self.p
        z = np.zeros(N * p)
        if self.prediction == "condensed":
            g = y - ca.mtimes(ca.DM(self._O), head) - ca.mtimes(ca.DM(self._G), u)
            return None, g, z, z, [], [], np.zeros(0), np.zeros(0)
        # sparse: states x_1 .. x_{N-1} are variables, x_{k+1} = A x_k + B u_k, y_k = C x_k + D u_k
        xs = ca.MX.sym("x", (N - 1) * n)
        X = ca.vertcat(head, xs)  # x_0 .. x_{N-1}
        I_N = np.eye(N)
        Cb, Db, Bb = np.kron(I_N, self.C), np.kron(I_N, self.D), np.kron(I_N[: N - 1], self.B)  # B u_0 .. u_{N-2}
        Ab = np.kron(np.eye(N - 1, N), self.A)  # rows k: A x_k
        g_out = y - ca.mtimes(ca.DM(Cb), X) - ca.mtimes(ca.DM(Db), u)
        cons = [g_out]
        if N > 1:
            cons.append(xs - ca.mtimes(ca.DM(Ab), X) - ca.mtimes(ca.DM(Bb), u))
        zz = np.zeros(N * p + (N - 1) * n)
        return (xs if N > 1 else None, ca.vertcat(*cons), zz, zz, [], [],
                np.full((N - 1) * n, -np.inf), np.full((N - 1) * n, np.inf))

    def state_estimator(self, T_ini: int):
        """Return ``(Ku, Ky)`` with ``x_now = Ku u_ini + Ky y_ini`` (stacked, time-major).

        Raises
        ------
        ValueError
            If ``T_ini`` samples do not determine the state (observability matrix
            rank below the order).
        """
        if T_ini not in self._estimators:
            O, G = prediction_matrices(self.A, self.B, self.C, self.D, T_ini)
            rank = np.linalg.matrix_rank(O)
            if rank < self.n:
                raise ValueError(f"{T_ini} samples cannot determine the state: observability matrix rank {rank} < "
                                 f"order {self.n}; give more samples or x0")
            Op = np.linalg.pinv(O)
            # x_now = A^T x_first + sum_k A^{T-1-k} B u_k
            AT = np.linalg.matrix_power(self.A, T_ini)
            reach = np.hstack([np.linalg.matrix_power(self.A, T_ini - 1 - k) @ self.B for k in range(T_ini)])
            Ky = AT @ Op
            Ku = reach - AT @ Op @ G
            self._estimators[T_ini] = (Ku, Ky)
        return self._estimators[T_ini]

    def solve(self, u_ini: ArrayLike | None = None, y_ini: ArrayLike | None = None, y_ref: ArrayLike | None = None,
              u_ref: ArrayLike | None = None, d: ArrayLike | None = None, *, x0: ArrayLike | None = None,
              u_prev: ArrayLike | None = None) -> PredictiveResult:
        """Solve the MPC problem.

        Parameters
        ----------
        u_ini : array_like, optional
            Last inputs ``(T, m)``, used to estimate the state when ``x0`` is not given.
        y_ini : array_like, optional
            Last outputs ``(T, p)``, likewise.
        y_ref : array_like
            Output reference (required), as for :meth:`toolbox.DeePC.solve`.
        u_ref : array_like, optional
            Input reference, as for :meth:`toolbox.DeePC.solve`.
        d : array_like, optional
            Forecast of the exogenous inputs, as for :meth:`toolbox.DeePC.solve`.
        x0 : array_like, optional
            State at the start of the horizon, ``(n,)``.
        u_prev : array_like, optional
            Last applied input (chosen inputs, or all ``m``) for the ``R_delta`` cost;
            by default the last row of ``u_ini``.

        Returns
        -------
        PredictiveResult
        """
        t0 = time.perf_counter()
        if y_ref is None:
            raise ValueError("y_ref is required")
        if x0 is None:
            if u_ini is None or y_ini is None:
                raise ValueError("give either x0 or both u_ini and y_ini")
            ui = np.asarray(u_ini, dtype=float)
            if ui.ndim != 2 or ui.shape[0] < 1:
                raise ValueError(f"u_ini must have shape (T, {self.m}), got {np.shape(u_ini)}")
            Ti = ui.shape[0]
            ui = as_array(ui, (Ti, self.m), "u_ini")
            yi = as_array(y_ini, (Ti, self.p), "y_ini")
            Ku, Ky = self.state_estimator(Ti)
            x = Ku @ ui.reshape(-1) + Ky @ yi.reshape(-1)
        else:
            x = as_array(np.reshape(np.asarray(x0, dtype=float), (-1, 1)), (self.n, 1), "x0").reshape(-1)
        yref, uref, dd = self._prepare_refs(y_ref, u_ref, d)
        sol, u, y = self._solve_qp(x, yref, uref, dd, self._previous_input(u_prev, u_ini))
        return PredictiveResult(u=u, y=y, cost=sol.cost, success=sol.success, status=sol.status,
                                solve_time=time.perf_counter() - t0, iterations=sol.iterations)
