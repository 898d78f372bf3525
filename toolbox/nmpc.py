"""Nonlinear model predictive control on any CasADi discrete-time model.

:class:`NonlinearMPC` solves, at every call of :meth:`~NonlinearMPC.solve`, the
multiple-shooting nonlinear programme::

    min  J(x, u)
    s.t. x_{k+1} = f(x_k, u_k, d_k),        k = 0 .. N-1,  x_0 given
         y_k = h(x_{k+1})                   (the output measured at the *end* of sample k)
         u_min <= u_k <= u_max              (chosen inputs, held over blocks of ``hold``)
         y_min <= y_k <= y_max              (hard, or soft with weight ``y_soft``)

with CasADi's ``nlpsol`` (IPOPT by default, or ``"sqpmethod"``). The problem is
built once, with the initial state, references, demand forecast and previous
input as parameters, and re-solved warm-started from the previous solution
shifted by one hold block.

Output convention: ``y_k = h(x_{k+1})`` is the output at the end of sample ``k``,
as :meth:`models.base.Plant.step` returns it and :func:`toolbox.closed_loop`
records it (``Y[k] = plant.step(U[k])``). For a linear model ``x' = A x + B u``,
``y = C x`` this is the :class:`~toolbox.LinearMPC` model ``(A, B, C A, C B)``.

Objectives
----------
``"tracking"``
    ``sum_k ||y_k - yref_k||_Q^2 + ||u_k - uref_k||_R^2``, as :class:`~toolbox.DeePC`
    and :class:`~toolbox.LinearMPC` (same ``Q``, ``R``, ``hold``, ``exogenous``,
    ``R_delta`` and soft output bounds as :class:`~toolbox.predictive.PredictiveOptions`).
``"tts"``
    Total time spent (Geroliminis, Haddad & Ramezani 2013):
    ``sum_{k=1..N} vehicles(x_k) * dt_h + ||u_k - uref_k||_R^2`` (plus ``R_delta``
    and the soft-bound penalty), where ``vehicles`` is the sum of the states or a
    user-given CasADi function and ``dt_h = dt / 3600`` (veh h) when ``dt`` is
    given, else 1 (veh samples). ``Q`` and ``y_ref`` are not used.
"""
from __future__ import annotations

import logging
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from .controller import keyword_options
from .predictive import PredictiveResult
from .validation import (as_array, as_bounds, as_weight, check_bound_order, check_exogenous, check_int,
                         check_positive_weight, check_sampling_time, chosen_weight, input_bounds, previous_input,
                         references)

__all__ = ["NonlinearMPC", "region_nmpc"]

log = logging.getLogger(__name__)

_OBJECTIVES = ("tracking", "tts")
_SOLVERS = ("ipopt", "sqpmethod")


def _function_dims(fun, name: str, n_in: Sequence[int], sizes: Sequence[int | None]) -> list:
    """Check a casadi.Function's number of inputs and the sizes of its column-vector inputs."""
    if not isinstance(fun, ca.Function):
        raise ValueError(f"{name} must be a casadi.Function, got {type(fun).__name__}")
    if fun.n_in() not in n_in:
        raise ValueError(f"{name} must take {' or '.join(map(str, n_in))} inputs, takes {fun.n_in()}")
    if fun.n_out() < 1:
        raise ValueError(f"{name} must have an output")
    dims = []
    for i in range(fun.n_in()):
        s1, s2 = fun.size1_in(i), fun.size2_in(i)
        if s2 != 1 and s1 * s2 != 0:
            raise ValueError(f"{name} input {i} ({fun.name_in(i)}) must be a column vector, has shape ({s1}, {s2})")
        want = sizes[i] if i < len(sizes) else None
        if want is not None and s1 * s2 != want:
            raise ValueError(f"{name} input {i} ({fun.name_in(i)}) must have {want} entries, has {s1 * s2}")
        dims.append(s1 * s2)
    return dims


INEXACT_STATUSES = ("Solved_To_Acceptable_Level", "Search_Direction_Becomes_Too_Small",
                    "Maximum_Iterations_Exceeded")
"""IPOPT's endings whose last iterate is used when it is feasible and nearly stationary (:func:`accept_inexact`)."""


def accept_inexact(stats: dict, primal_tol: float = 1e-6, dual_tol: float = 1e-4) -> str | None:
    """Whether an IPOPT ending short of its tolerance still gives a usable plan, and why.

    IPOPT stops on :data:`INEXACT_STATUSES` with an iterate that is often optimal to all
    practical purposes. Such an iterate is used when its last recorded primal infeasibility is
    at most ``primal_tol`` (it satisfies the model and the bounds):

    * ``Search_Direction_Becomes_Too_Small``: IPOPT can no longer move it (its own message:
      the problem may be solved, but not to the tolerance). It is used whatever its dual
      infeasibility; on the SUMO lattice these endings are feasible to 1e-14 with a scaled dual
      infeasibility of 0.007-0.12, at inputs held on their bounds.
    * ``Maximum_Iterations_Exceeded`` and ``Solved_To_Acceptable_Level``: only when the (scaled)
      dual infeasibility is at most ``dual_tol`` too (stationary to that tolerance).

    Any other ending stays a failure.

    Parameters
    ----------
    stats : dict
        The CasADi solver's ``stats()``.
    primal_tol, dual_tol : float
        The tolerances.

    Returns
    -------
    str or None
        The status to report (IPOPT's, with what was measured) when the iterate is used; None
        when it is not.
    """
    status = str(stats.get("return_status", ""))
    if status not in INEXACT_STATUSES:
        return None
    it = stats.get("iterations") or {}
    pr, du = it.get("inf_pr") or [], it.get("inf_du") or []
    if not pr or not du:
        return None
    if pr[-1] <= primal_tol and (status == "Search_Direction_Becomes_Too_Small" or du[-1] <= dual_tol):
        return f"{status} (used: primal infeasibility {pr[-1]:.1e}, dual {du[-1]:.1e})"
    return None


def _merge_options(solver: str, user: dict | None) -> dict:
    """Solver options: silent defaults, then the user's (flat ``"ipopt.x"`` keys allowed)."""
    if solver == "ipopt":
        opts = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-8, "acceptable_tol": 1e-6,
                                               "acceptable_iter": 5}}
    else:
        opts = {"print_time": False, "print_header": False, "print_iteration": False, "print_status": False,
                "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False,
                                                   "print_info": False, "error_on_fail": False},
                "error_on_fail": False}
    for key, val in (user or {}).items():
        if key == solver and isinstance(val, dict):
            opts.setdefault(solver, {}).update(val)
        elif key.startswith(solver + "."):
            opts.setdefault(solver, {})[key[len(solver) + 1:]] = val
        elif key == "qpsol_options" and isinstance(val, dict) and isinstance(opts.get(key), dict):
            opts[key].update(val)
        else:
            opts[key] = val
    return opts


class NonlinearMPC:
    """Nonlinear MPC on a CasADi discrete-time model, built once and re-solved warm-started.

    Parameters
    ----------
    step : casadi.Function
        ``(x, u, d) -> x_next`` (or ``(x, u) -> x_next`` without exogenous inputs):
        ``x`` the ``n_states`` states, ``u`` the chosen inputs, ``d`` the exogenous
        inputs (in the order of ``exogenous``).
    output : casadi.Function
        ``x -> y``, the ``p`` outputs of a state; ``y_k = output(x_{k+1})``.
    n_states : int
        Number of states.
    horizon : int
        Prediction horizon ``N`` (samples).
    Q : float or array_like
        Output weight (scalar, ``(p,)`` or ``(p, p)``), tracking objective only.
    R : float or array_like
        Chosen-input weight (scalar, vector or matrix, for the chosen inputs or all ``m``).
    dt : float, optional
        Sampling time (s); sets the unit of the ``"tts"`` objective (veh h).
    u_min, u_max : float or array_like
        Bounds of the chosen inputs (scalar, one per chosen input, or one per input).
    y_min, y_max : float or array_like
        Output bounds over the horizon (scalar or one per output).
    hold : int
        Chosen inputs are held over blocks of ``hold`` samples aligned with the
        start of the horizon.
    exogenous : sequence of int
        Indices of the exogenous inputs in the full input vector ``(m,)``,
        ``m = m_c + n_exo``; their number must equal the size of ``step``'s ``d``.
    y_soft : float, optional
        None: hard output bounds. A positive weight ``w``: a violation ``e >= 0``
        costs ``w * (sum(e) + ||e||^2)``.
    R_delta : float or array_like
        Weight of the chosen-input increments between hold blocks (the first against
        the last applied input).
    objective : {"tracking", "tts"}
        See the module docstring.
    vehicles : casadi.Function, optional
        ``x -> scalar``, the vehicles in the system, for ``"tts"``; default the sum
        of the states.
    state_estimator : callable, optional
        ``(u_ini, y_ini) -> x`` (numpy), the state at the start of the horizon, used
        when :meth:`solve` gets no ``x0``.
    T_ini : int
        Window length the closed loop should pass (for the state estimator).
    shooting : {"multiple", "single"}
        ``"multiple"``: the predicted states are decision variables tied by the dynamics
        as equality constraints (robust for unstable models). ``"single"``: only the
        inputs are variables and the states are the model's rollout (a much smaller NLP,
        always dynamically consistent; good for stable models such as MFD regions).
    solver : {"ipopt", "sqpmethod"}
        CasADi NLP solver. With IPOPT, an ending short of its tolerance (steps too small,
        the iteration cap, an acceptable level) whose last iterate is feasible and nearly
        stationary counts as a success, its status saying so (:func:`accept_inexact`).
    solver_options : dict, optional
        Merged over the silent defaults (IPOPT ``print_level`` 0, ``tol`` 1e-8,
        ``acceptable_tol`` 1e-6 after 5 iterations, ``print_time`` False); ``{"ipopt": {...}}``
        or flat ``"ipopt.tol"`` keys.

    Attributes
    ----------
    T_ini, horizon, m, p, dt, n_states, m_c, n_exo, hold, chosen, exogenous

    Raises
    ------
    ValueError
        On any inconsistent dimension, weight, bound or option (before anything is built).
    TypeError
        On an unknown keyword.
    """

    @keyword_options
    def __init__(self, step: ca.Function, output: ca.Function, n_states: int, horizon: int, Q, R, *,
                 u_min, u_max, dt: float | None = None, y_min=-np.inf, y_max=np.inf, hold: int = 1,
                 exogenous: Sequence[int] = (), y_soft: float | None = None, R_delta=0.0,
                 objective: str = "tracking", vehicles: ca.Function | None = None,
                 state_estimator: Callable | None = None, T_ini: int = 1, shooting: str = "multiple",
                 solver: str = "ipopt", solver_options: dict | None = None):
        self.n_states = n = check_int(n_states, "n_states")
        self.horizon = N = check_int(horizon, "horizon")
        self.hold = check_int(hold, "hold")
        self.T_ini = check_int(T_ini, "T_ini")
        dims = _function_dims(step, "step", (2, 3), (n, None, None))
        if step.size1_out(0) * step.size2_out(0) != n:
            raise ValueError(f"step must return {n} states, returns {step.size1_out(0) * step.size2_out(0)}")
        self.m_c = dims[1]
        self.n_exo = dims[2] if len(dims) == 3 else 0
        if self.m_c < 1:
            raise ValueError("step has no chosen inputs: nothing to control")
        _function_dims(output, "output", (1,), (n,))
        self.p = output.size1_out(0) * output.size2_out(0)
        self.m = m = self.m_c + self.n_exo
        if (len(exogenous) if exogenous is not None else 0) != self.n_exo:
            raise ValueError(f"exogenous must list {self.n_exo} input indices (the size of step's d), "
                             f"got {exogenous!r}")
        self.exogenous = check_exogenous(exogenous, m)
        self.chosen = [i for i in range(m) if i not in self.exogenous]
        if objective not in _OBJECTIVES:
            raise ValueError(f"objective must be one of {_OBJECTIVES}, got {objective!r}")
        self.objective = objective
        self.Q = as_weight(Q, self.p, "Q")
        self.R = as_weight(chosen_weight(R, m, self.chosen), self.m_c, "R")
        self.R_delta = as_weight(chosen_weight(R_delta, m, self.chosen), self.m_c, "R_delta")
        self._use_delta = bool(np.any(self.R_delta))
        self.u_min = as_bounds(u_min, self.m_c, m, self.chosen, "u_min")
        self.u_max = as_bounds(u_max, self.m_c, m, self.chosen, "u_max")
        self.y_min = as_bounds(y_min, self.p, self.p, range(self.p), "y_min")
        self.y_max = as_bounds(y_max, self.p, self.p, range(self.p), "y_max")
        check_bound_order(self.u_min, self.u_max, "u")
        check_bound_order(self.y_min, self.y_max, "y")
        self.y_soft = check_positive_weight(y_soft, "y_soft")
        self.dt = check_sampling_time(dt)
        if vehicles is not None:
            _function_dims(vehicles, "vehicles", (1,), (n,))
            if vehicles.size1_out(0) * vehicles.size2_out(0) != 1:
                raise ValueError("vehicles must return a scalar")
            if objective != "tts":
                raise ValueError("vehicles is used by objective='tts' only")
        self.vehicles = vehicles
        if state_estimator is not None and not callable(state_estimator):
            raise ValueError("state_estimator must be callable (u_ini, y_ini) -> x")
        self.state_estimator = state_estimator
        if shooting not in ("multiple", "single"):
            raise ValueError(f"shooting must be 'multiple' or 'single', got {shooting!r}")
        self.shooting = shooting
        if solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {_SOLVERS}, got {solver!r}")
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ValueError("solver_options must be a dict")
        self.solver = solver
        self._solver_options = _merge_options(solver, solver_options)
        self.n_blocks = -(-N // self.hold)
        self._step, self._output = step, output
        self._nlp = None
        self._warm = None
        self._build()

    # ------------------------------------------------------------------
    @property
    def uses_increment_cost(self) -> bool:
        """True when ``R_delta`` is non-zero (``solve`` then needs the last applied input)."""
        return self._use_delta

    def _sym(self):
        """SX symbols if the model functions accept them (faster NLP), else MX."""
        try:
            x = ca.SX.sym("x", self.n_states)
            args = [x, ca.SX.sym("u", self.m_c)] + ([ca.SX.sym("d", self.n_exo)] if self._step.n_in() == 3 else [])
            self._step(*args)
            self._output(x)
            if self.vehicles is not None:
                self.vehicles(x)
            return ca.SX
        except Exception:  # MX-based functions cannot be called on SX
            return ca.MX

    def _build(self) -> None:
        S = self._sym()
        N, n, p, mc, ne, nb = self.horizon, self.n_states, self.p, self.m_c, self.n_exo, self.n_blocks
        single = self.shooting == "single"
        V = S.sym("v", mc, nb)
        X = S.sym("x", n, 0 if single else N)
        x0 = S.sym("x0", n)
        yref = S.sym("yref", p, N)
        uref = S.sym("uref", mc, N)
        D = S.sym("d", ne, N)
        uprev = S.sym("uprev", mc)
        g, lbg, ubg = [], [], []
        cost = 0
        Y = []
        xk = x0
        Rm, Qm = ca.DM(self.R), ca.DM(self.Q)
        vehicles = self.vehicles
        dt_h = self.dt / 3600.0 if self.dt is not None else 1.0
        for k in range(N):
            uk = V[:, k // self.hold]
            args = [xk, uk] + ([D[:, k]] if self._step.n_in() == 3 else [])
            xn = self._step(*args)
            if single:
                xk = xn
            else:
                g.append(X[:, k] - xn)
                lbg.append(np.zeros(n))
                ubg.append(np.zeros(n))
                xk = X[:, k]
            yk = self._output(xk)
            Y.append(yk)
            du = uk - uref[:, k]
            cost = cost + ca.mtimes([du.T, Rm, du])
            if self.objective == "tracking":
                ey = yk - yref[:, k]
                cost = cost + ca.mtimes([ey.T, Qm, ey])
            else:
                cost = cost + dt_h * (vehicles(xk) if vehicles is not None else ca.sum1(xk))
        if self._use_delta:
            Rd = ca.DM(self.R_delta)
            prev = uprev
            for b in range(nb):
                dv = V[:, b] - prev
                cost = cost + ca.mtimes([dv.T, Rd, dv])
                prev = V[:, b]
        Ycat = ca.vertcat(*Y)
        y_lo, y_hi = np.tile(self.y_min, N), np.tile(self.y_max, N)
        rows = np.flatnonzero(np.isfinite(y_lo) | np.isfinite(y_hi))
        extra, lbe, ube = [], [], []
        if rows.size:
            ysel = Ycat[rows.tolist()]
            if self.y_soft is None:
                g.append(ysel)
                lbg.append(y_lo[rows])
                ubg.append(y_hi[rows])
            else:
                E = S.sym("e", rows.size)
                extra.append(E)
                lbe.append(np.zeros(rows.size))
                ube.append(np.full(rows.size, np.inf))
                cost = cost + self.y_soft * (ca.sum1(E) + ca.sumsqr(E))
                g += [ysel - E, ysel + E]
                lbg += [np.full(rows.size, -np.inf), y_lo[rows]]
                ubg += [y_hi[rows], np.full(rows.size, np.inf)]
        self._n_extra = int(sum(e.shape[0] for e in extra))
        w = ca.vertcat(ca.vec(V), ca.vec(X), *extra)
        params = ca.vertcat(x0, ca.vec(yref), ca.vec(uref), ca.vec(D), uprev)
        nlp = {"x": w, "p": params, "f": cost, "g": ca.vertcat(*g) if g else S(0, 1)}
        self._nlp = ca.nlpsol("nmpc", self.solver, nlp, self._solver_options)
        nx = 0 if single else n * N
        self._lbx = np.concatenate([np.tile(self.u_min, nb), np.full(nx, -np.inf)] + lbe)
        self._ubx = np.concatenate([np.tile(self.u_max, nb), np.full(nx, np.inf)] + ube)
        self._lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self._ubg = np.concatenate(ubg) if ubg else np.zeros(0)
        self._yfun = ca.Function("nmpc_y", [w, params], [ca.reshape(Ycat, p, N)])
        self._nw = w.shape[0]
        self._np = params.shape[0]

    # ------------------------------------------------------------------
    def set_input_bounds(self, u_min, u_max) -> tuple:
        """Change the chosen inputs' bounds for the solves to come and return the ones replaced, as
        :meth:`toolbox.predictive.PredictiveController.set_input_bounds` (the NLP takes them per call)."""
        lo, hi = input_bounds(u_min, u_max, self.m_c, self.m, self.chosen)
        old = (self.u_min.copy(), self.u_max.copy())
        self.u_min, self.u_max = lo, hi
        if self._nlp is not None:
            k = self.n_blocks * self.m_c
            self._lbx, self._ubx = self._lbx.copy(), self._ubx.copy()
            self._lbx[:k], self._ubx[:k] = np.tile(lo, self.n_blocks), np.tile(hi, self.n_blocks)
        return old

    def reset(self) -> None:
        """Forget the warm start (e.g. before a new closed-loop run)."""
        self._warm = None

    def simulate(self, x0, u, d=None) -> tuple:
        """Simulate the model: states ``(T, n)`` after each sample and outputs ``(T, p)``.

        Parameters
        ----------
        x0 : array_like
            Initial state ``(n,)``.
        u : array_like
            Chosen inputs ``(T, m_c)`` or full inputs ``(T, m)`` (exogenous columns
            then taken from it).
        d : array_like, optional
            Exogenous inputs ``(T, n_exo)`` (when ``u`` holds only the chosen inputs).

        Returns
        -------
        tuple of numpy.ndarray
            ``(x, y)``.
        """
        x = as_array(np.reshape(np.asarray(x0, dtype=float), (-1, 1)), (self.n_states, 1), "x0").reshape(-1)
        ua = np.asarray(u, dtype=float)
        if ua.ndim != 2 or ua.shape[1] not in (self.m_c, self.m):
            raise ValueError(f"u must have shape (T, {self.m_c}) or (T, {self.m}), got {ua.shape}")
        T = ua.shape[0]
        if ua.shape[1] == self.m and self.m != self.m_c:
            dd, ua = ua[:, list(self.exogenous)], ua[:, self.chosen]
        else:
            dd = np.zeros((T, 0)) if not self.n_exo else as_array(d, (T, self.n_exo), "d")
        xs, ys = np.empty((T, self.n_states)), np.empty((T, self.p))
        for k in range(T):
            args = [x, ua[k]] + ([dd[k]] if self._step.n_in() == 3 else [])
            x = np.asarray(self._step(*args), dtype=float).reshape(-1)
            xs[k] = x
            ys[k] = np.asarray(self._output(x), dtype=float).reshape(-1)
        return xs, ys

    def _state(self, u_ini, y_ini, x0) -> np.ndarray:
        if x0 is not None:
            return as_array(np.reshape(np.asarray(x0, dtype=float), (-1, 1)), (self.n_states, 1), "x0").reshape(-1)
        if self.state_estimator is None:
            raise ValueError("no x0 given and the controller has no state_estimator")
        if u_ini is None or y_ini is None:
            raise ValueError("the state estimator needs u_ini and y_ini (or give x0)")
        ui = np.asarray(u_ini, dtype=float)
        if ui.ndim != 2 or ui.shape[0] < 1:
            raise ValueError(f"u_ini must have shape (T, {self.m}), got {np.shape(u_ini)}")
        ui = as_array(ui, (ui.shape[0], self.m), "u_ini")
        yi = as_array(y_ini, (ui.shape[0], self.p), "y_ini")
        x = np.asarray(self.state_estimator(ui, yi), dtype=float).reshape(-1)
        if x.shape != (self.n_states,) or not np.isfinite(x).all():
            raise ValueError(f"state_estimator must return {self.n_states} finite values, got {x!r}")
        return x

    def _refs(self, y_ref, u_ref, d):
        if y_ref is None:
            if self.objective == "tracking":
                raise ValueError("y_ref is required for the tracking objective")
            y_ref = np.zeros((self.horizon, self.p))
        return references(y_ref, u_ref, d, self.horizon, self.p, self.m, self.chosen)

    def _uprev(self, u_prev, u_ini) -> np.ndarray:
        if not self._use_delta:
            return np.zeros(self.m_c)
        return previous_input(u_prev, u_ini, self.m, self.chosen)

    def _guess(self, x, uref, dd) -> np.ndarray:
        """Initial guess: the previous inputs shifted by one hold block (else ``u_ref``), rolled out from ``x``."""
        nb, mc, N = self.n_blocks, self.m_c, self.horizon
        if self._warm is not None:
            V = self._warm.reshape(nb, mc)
            V = np.vstack([V[1:], V[-1:]])
        else:
            V = np.array([uref[b * self.hold] for b in range(nb)])
        V = np.clip(V, self.u_min, self.u_max)
        V = np.where(np.isfinite(V), V, np.clip(0.0, self.u_min, self.u_max))
        u = np.array([V[k // self.hold] for k in range(N)])
        xs, ys = self.simulate(x, u, dd)
        if not np.isfinite(xs).all():
            xs = np.tile(x, (N, 1))
            ys = np.tile(np.asarray(self._output(x), dtype=float).reshape(-1), (N, 1))
        e = np.zeros(self._n_extra)
        if self._n_extra:
            y_lo, y_hi = np.tile(self.y_min, N), np.tile(self.y_max, N)
            rows = np.flatnonzero(np.isfinite(y_lo) | np.isfinite(y_hi))
            yv = ys.reshape(-1)[rows]
            e = np.maximum(np.maximum(y_lo[rows] - yv, yv - y_hi[rows]), 0.0)
        xpart = np.zeros(0) if self.shooting == "single" else xs.reshape(-1)
        return np.concatenate([V.reshape(-1), xpart, e])

    def solve(self, u_ini: np.ndarray | None = None, y_ini: np.ndarray | None = None, y_ref: np.ndarray | None = None,
              u_ref: np.ndarray | None = None, d: np.ndarray | None = None, *, x0: np.ndarray | None = None,
              u_prev: np.ndarray | None = None) -> PredictiveResult:
        """Solve the nonlinear MPC problem.

        Parameters
        ----------
        u_ini, y_ini : array_like, optional
            Last samples ``(T, m)`` (exogenous columns included) and ``(T, p)``, given
            to the state estimator when ``x0`` is not given.
        y_ref : array_like
            Output reference ``(horizon, p)`` or ``(p,)``; required for ``"tracking"``.
        u_ref : array_like, optional
            Input reference ``(horizon, m)``/``(m,)`` or of the chosen inputs' size; zero by default.
        d : array_like, optional
            Forecast of the exogenous inputs ``(horizon, n_exo)``; required when there are any.
        x0 : array_like, optional
            State at the start of the horizon ``(n_states,)``.
        u_prev : array_like, optional
            Last applied input for the ``R_delta`` cost (default the last row of ``u_ini``).

        Returns
        -------
        PredictiveResult
            ``u`` ``(horizon, m)`` (exogenous columns equal ``d``), predicted ``y``
            ``(horizon, p)``, ``cost``, ``success``, ``status``, ``solve_time``,
            ``iterations``. On failure ``success`` is False and ``u``, ``y`` and ``cost``
            are NaN (see :class:`~toolbox.predictive.PredictiveResult`).
        """
        t0 = time.perf_counter()
        x = self._state(u_ini, y_ini, x0)
        yref, uref, dd = self._refs(y_ref, u_ref, d)
        up = self._uprev(u_prev, u_ini)
        N, nb, mc = self.horizon, self.n_blocks, self.m_c
        params = np.concatenate([x, yref.reshape(-1), uref.reshape(-1), dd.reshape(-1), up])
        w0 = self._guess(x, uref, dd)
        try:
            sol = self._nlp(x0=w0, p=params, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
            stats = self._nlp.stats()
            w = np.asarray(sol["x"], dtype=float).reshape(-1)
            cost = float(sol["f"])
            success, status = bool(stats.get("success", False)), str(stats.get("return_status", "unknown"))
            iters = stats.get("iter_count")
            if not success and self.solver == "ipopt":
                used = accept_inexact(stats)
                if used is not None:
                    success, status = True, used
        except RuntimeError as exc:  # evaluation errors inside the solver
            w, cost, success, status, iters = np.full(self._nw, np.nan), np.nan, False, f"error: {exc}", None
        # V is stored column-major (mc, nb): block b is column b
        V = w[: mc * nb].reshape(nb, mc)
        finite = bool(np.isfinite(w).all())
        if finite:
            V = np.clip(V, self.u_min, self.u_max)  # IPOPT may sit a hair outside its bounds
            self._warm = V.reshape(-1).copy()
            y = np.asarray(self._yfun(w, params), dtype=float).T
        else:
            success = False
            V = np.full((nb, mc), np.nan)
            y = np.full((N, self.p), np.nan)
        if not success:
            log.debug("NMPC solve failed: %s", status)
        uc = np.array([V[k // self.hold] for k in range(N)])
        u = np.zeros((N, self.m))
        u[:, self.chosen] = uc
        if self.n_exo:
            u[:, list(self.exogenous)] = dd
        return PredictiveResult(u=u, y=y, cost=cost, success=success, status=status,
                                solve_time=time.perf_counter() - t0,
                                iterations=None if iters is None else int(iters))


def region_nmpc(model, horizon: int, Q, R, *, objective: str = "tracking", **options) -> NonlinearMPC:
    """A :class:`NonlinearMPC` on a fitted region model, for any plant with region-density outputs.

    The state estimator reads the last output of ``y_ini``: ``n = y * lane_km``
    (:meth:`identification.mfd_model.RegionModel.state_from_output`).

    Parameters
    ----------
    model : identification.mfd_model.RegionModel
        The model (anything with ``casadi_step()``, ``casadi_output()``,
        ``state_from_output``, ``p``, ``m``, ``n_exo`` and ``dt``).
    horizon : int
        Prediction horizon (samples).
    Q, R : float or array_like
        Weights (see :class:`NonlinearMPC`).
    objective : {"tracking", "tts"}
        ``"tts"`` minimises the total accumulation (veh h).
    **options
        Any other keyword of :class:`NonlinearMPC` (``u_min`` and ``u_max`` required);
        ``exogenous`` defaults to the inputs after the chosen ones.

    Returns
    -------
    NonlinearMPC
    """
    for attr in ("casadi_step", "casadi_output", "state_from_output", "p", "m", "n_exo", "dt"):
        if not hasattr(model, attr):
            raise ValueError(f"model must be a RegionModel (it has no {attr!r})")
    options.setdefault("exogenous", tuple(range(model.m, model.m + model.n_exo)))
    options.setdefault("dt", model.dt)

    def estimator(u_ini, y_ini):
        return model.state_from_output(np.asarray(y_ini, dtype=float)[-1])

    options.setdefault("state_estimator", estimator)
    return NonlinearMPC(model.casadi_step(), model.casadi_output(), model.p, horizon, Q, R,
                        objective=objective, **options)
