"""The receding-horizon loop (Algorithm 1 of the paper), for any plant and controller.

A *controller* is anything that satisfies the :class:`~toolbox.controller.Controller`
protocol: ``solve(u_ini, y_ini, y_ref, u_ref=None, d=None)`` returning a
:class:`~toolbox.controller.ControlResult` (``u`` ``(horizon, m)``, ``success``,
``status``, ``solve_time``), and the attributes ``dt``, ``m``, ``p``, ``T_ini`` and
``horizon``. :class:`~toolbox.DeePC`, :class:`~toolbox.LinearMPC`,
:class:`~toolbox.NonlinearMPC`, :class:`~toolbox.FeedbackGating` and
:class:`ConstantController` all are. The loop reads ``T_ini``, ``horizon`` and ``dt``
(a controller without them is refused with a TypeError) and checks ``dt`` against the
plant's when it is not None.

Fallback: when a solve fails (``success`` False, any exception raised by the
controller, or an answer that is not finite), the loop applies the previously
applied chosen input (the plant's ``u_nominal`` before the first success), counts
the failure in ``ClosedLoopResult.failures``, keeps the message in
``ClosedLoopResult.statuses`` and logs a warning. A controller never stops the run
(``KeyboardInterrupt`` and ``SystemExit`` still do).

Exogenous inputs: the window handed to the controller holds the exogenous inputs as
the plant *measured* them over each past sample (``plant.measured_exogenous()``,
e.g. the flow that actually entered the network), the horizon their forecast
(``plant.forecast``).

Run length: ``steps`` samples, or with ``until_done=True`` until the plant reports
``done()`` (the network is empty after the demand), at most ``steps``: every
controller stays in the loop to the end, no input is frozen for a run-out.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from tqdm.auto import tqdm

from .controller import ControlResult, Controller, held_plan
from .validation import check_int, check_sampling_time

__all__ = ["closed_loop", "ClosedLoopResult", "ConstantController"]

log = logging.getLogger(__name__)


class ConstantController:
    """A controller that always returns the same chosen input (e.g. the fixed-time plan).

    Parameters
    ----------
    u : array_like or None
        Chosen input, ``(m_c,)``; None applies the ``u_ref`` each solve is given (with
        ``closed_loop(..., u_ref="nominal")``: the plant's own nominal plan, read after its reset).
    horizon : int
        Horizon of the returned plans.
    T_ini : int
        Window length it asks for (unused).
    dt : float, optional
        Sampling time (s); None (default): unitless, any plant.
    m : int, optional
        Number of inputs (chosen and exogenous) of the plans, when known; None by default.
    p : int, optional
        Number of outputs, when known; None by default (the controller reads none).

    Attributes
    ----------
    u, horizon, T_ini, dt, m, p
        As given (``u`` as a float vector or None).
    """

    def __init__(self, u: ArrayLike | None, horizon: int = 1, T_ini: int = 1, *, dt: float | None = None,
                 m: int | None = None, p: int | None = None):
        self.u = None if u is None else np.asarray(u, dtype=float).reshape(-1)
        self.horizon, self.T_ini = check_int(horizon, "horizon"), check_int(T_ini, "T_ini")
        self.dt = check_sampling_time(dt)
        self.m = None if m is None else check_int(m, "m")
        self.p = None if p is None else check_int(p, "p", 0)

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None) -> ControlResult:
        """Return the constant plan (exogenous columns appended from ``d``).

        Parameters
        ----------
        u_ini, y_ini, y_ref : array_like
            The window and the reference (not used).
        u_ref : array_like, optional
            The input applied when the controller was built with ``u`` None (its first row).
        d : array_like, optional
            Forecast of the exogenous inputs, appended to the plan.

        Returns
        -------
        ControlResult
            ``u`` ``(horizon, m)``; nothing is predicted (``y`` and ``cost`` None).

        Raises
        ------
        ValueError
            When the controller applies ``u_ref`` and none is given.
        """
        u = self.u
        if u is None:
            if u_ref is None:
                raise ValueError("ConstantController(None) applies u_ref: give u_ref (e.g. closed_loop(..., u_ref='nominal'))")
            u = np.asarray(u_ref, dtype=float)
            u = u.reshape(-1, u.shape[-1])[0] if u.ndim else u.reshape(1)
        return ControlResult(u=held_plan(u, self.horizon, d), success=True, status="constant", solve_time=0.0)


@dataclass
class ClosedLoopResult:
    """Record of a closed-loop run (time-major arrays, one row per sample).

    Attributes
    ----------
    t : numpy.ndarray
        Time at the start of each sample (s), ``(T,)``.
    u : numpy.ndarray
        Chosen inputs applied, ``(T, m_c)``.
    d : numpy.ndarray
        Exogenous inputs that acted, ``(T, n_exogenous)``.
    y : numpy.ndarray
        Outputs, ``(T, p)``.
    y_ref : numpy.ndarray
        Output reference at each sample, ``(T, p)``.
    controlled : numpy.ndarray
        True for samples whose input came from the controller (False during warm-up).
    solve_times : numpy.ndarray
        Wall time of each solve (s).
    statuses : list of str
        Solver status of each solve.
    failures : int
        Solves that failed and fell back to the previous input.
    metrics : dict
        ``plant.metrics()`` at the end of the run.
    extra : dict
        Further per-sample signals, each with first dimension ``T``, that the run's caller
        recorded beside it (e.g. from ``on_solve``); empty unless the caller adds some.
    """

    t: np.ndarray
    u: np.ndarray
    d: np.ndarray
    y: np.ndarray
    y_ref: np.ndarray
    controlled: np.ndarray
    solve_times: np.ndarray
    statuses: list = field(default_factory=list)
    failures: int = 0
    metrics: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @property
    def u_full(self) -> np.ndarray:
        """Chosen and exogenous inputs side by side, ``(T, m)``."""
        return np.hstack([self.u, self.d])


def _reference(y_ref, k: int, n: int, p: int, dt: float) -> np.ndarray:
    if callable(y_ref):
        return np.array([np.asarray(y_ref((k + i) * dt), dtype=float).reshape(p) for i in range(n)])
    arr = np.asarray(y_ref, dtype=float)
    if arr.ndim == 1:
        if arr.shape != (p,):
            raise ValueError(f"y_ref must have shape ({p},), (T, {p}) or be a function of time")
        return np.tile(arr, (n, 1))
    if arr.ndim != 2 or arr.shape[1] != p:
        raise ValueError(f"y_ref must have shape ({p},), (T, {p}) or be a function of time, got {arr.shape}")
    idx = np.minimum(np.arange(k, k + n), arr.shape[0] - 1)
    return arr[idx]


def _measured_exogenous(plant, before: np.ndarray) -> np.ndarray:
    """What the plant measured of its exogenous inputs over the last sample (else ``before``)."""
    read = getattr(plant, "measured_exogenous", None)
    if read is None:
        return before
    d = np.asarray(read(), dtype=float).reshape(-1)
    return d if d.shape == before.shape and np.all(np.isfinite(d)) else before


def _answer(controller, res, mc: int, horizon: int, lo: np.ndarray, hi: np.ndarray):
    """Check a controller's answer: ``(plan, None)`` when usable, else ``(None, reason)``."""
    if not bool(getattr(res, "success", False)):
        return None, str(getattr(res, "status", "failed"))
    u = np.asarray(getattr(res, "u", None), dtype=float)
    if u.ndim != 2 or u.shape[0] < 1 or u.shape[1] < mc:
        return None, f"{type(controller).__name__} returned u of shape {u.shape}, expected ({horizon}, >= {mc})"
    u = u[:, :mc]
    if not np.all(np.isfinite(u)):
        return None, f"{type(controller).__name__} reported success with a non-finite input"
    return np.clip(u, lo, hi), None


def _run_bounds(bounds, lo, hi, mc: int):
    """Check a run's input bounds ``(u_min, u_max)`` against the plant's ``[lo, hi]``."""
    try:
        b_lo, b_hi = (np.asarray(b, dtype=float) for b in bounds)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"u_bounds must be (u_min, u_max), got {bounds!r}") from exc
    if b_lo.shape != (mc,) or b_hi.shape != (mc,):
        raise ValueError(f"u_bounds must be two arrays of shape ({mc},), got {b_lo.shape} and {b_hi.shape}")
    if np.isnan(b_lo).any() or np.isnan(b_hi).any():
        raise ValueError(f"u_bounds contain NaN: u_min {b_lo.tolist()}, u_max {b_hi.tolist()}")
    tol = 1e-9
    if np.any(b_lo < lo - tol) or np.any(b_hi > hi + tol) or np.any(b_lo > b_hi):
        raise ValueError(f"u_bounds [{b_lo.tolist()}, {b_hi.tolist()}] must be ordered and within the plant's "
                         f"bounds [{lo.tolist()}, {hi.tolist()}]")
    return np.maximum(b_lo, lo), np.minimum(b_hi, hi)


def closed_loop(plant, controller: Controller, steps: int, y_ref, u_ref=None, apply: int | None = None,
                seed: int | None = None, reset: bool = True, progress: bool = True,
                on_step=None, until_done: bool = False, u_bounds=None, on_solve=None) -> ClosedLoopResult:
    """Run Algorithm 1: solve, apply the first ``apply`` inputs, shift the window, repeat.

    The first ``controller.T_ini`` samples are a warm-up with the plant's nominal
    input (clipped to ``u_bounds`` where given), to fill the initial window.

    Parameters
    ----------
    plant : models.Plant
        The plant (any backend).
    controller : Controller
        Any :class:`~toolbox.controller.Controller` (see the module docstring). Its inputs are
        ``(chosen, exogenous)`` in the plant's order, i.e. exogenous indices ``plant.exogenous_indices``.
    steps : int
        Total number of samples, warm-up included (with ``until_done``: the most).
    y_ref : array_like or callable
        Output reference: ``(p,)``, ``(T, p)`` indexed by sample, or a function of
        time in seconds returning ``(p,)``.
    u_ref : array_like, "nominal" or callable, optional
        Input reference passed to the controller (``(m_c,)`` or ``(horizon, m_c)``).
        ``"nominal"``: the plant's ``u_nominal`` read after the reset (a SUMO plant learns
        its lights' own plans when the simulation starts); a callable is called as
        ``u_ref(plant)`` after the reset and returns the reference (e.g. the plan with some
        inputs moved).
    apply : int, optional
        Inputs applied per solve (``j`` in Algorithm 1); default ``plant.hold``.
    seed : int, optional
        Passed to ``plant.reset``.
    reset : bool
        Reset the plant (and the controller's warm start) first.
    progress : bool
        Show a tqdm progress bar.
    on_step : callable, optional
        Called as ``on_step(k, plant)`` after each sample (e.g. to record extra data).
    on_solve : callable, optional
        Called as ``on_solve(k, result)`` after each solve, with the sample ``k`` whose input
        window it used and the controller's result (None when ``solve`` raised), whether or
        not the loop accepted the answer (e.g. to record what the controller predicted).
    until_done : bool
        Stop as soon as ``plant.done()`` is True (after the warm-up): the controller stays
        in the loop until the network is empty, with ``steps`` as the cap.
    u_bounds : tuple or callable, optional
        The chosen inputs' bounds of this run, ``(u_min, u_max)``, each ``(m_c,)`` and within
        the plant's bounds, or a function ``u_bounds(plant)`` called after the reset that returns
        them (e.g. a floor at the plan the plant reads when it starts). They are given to the
        controller with its ``set_input_bounds`` for the run, and its own bounds are given back
        at the end; the controller's inputs, and the previous input applied after a failed
        solve, are clipped to them, and so is the plan the warm-up runs. None: the controller's
        own bounds, applied inputs clipped to the plant's.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    ValueError
        For bad ``apply``/``steps``, or a controller whose ``dt`` differs from the plant's.
    TypeError
        For a controller without ``solve``, ``T_ini``, ``horizon`` or ``dt``, or without
        ``set_input_bounds`` when ``u_bounds`` is given.
    """
    missing = [a for a in ("solve", "T_ini", "horizon", "dt") if not hasattr(controller, a)]
    if missing:
        raise TypeError(f"{type(controller).__name__} is not a toolbox.controller.Controller: it has no "
                        f"{', '.join(missing)}")
    steps = int(steps)
    T_ini = int(controller.T_ini)
    horizon = int(controller.horizon)
    j = int(apply if apply is not None else max(getattr(plant, "hold", 1), 1))
    if j < 1 or j > horizon:
        raise ValueError(f"apply must be between 1 and the horizon {horizon}, got {j}")
    if steps <= T_ini:
        raise ValueError(f"steps ({steps}) must exceed the warm-up length T_ini ({T_ini})")
    p, mc, ne = plant.n_outputs, plant.n_inputs, plant.n_exogenous
    cdt = controller.dt
    if cdt is not None and abs(float(cdt) - float(plant.dt)) > 1e-9 * max(1.0, abs(float(plant.dt))):
        raise ValueError(f"{type(controller).__name__} has dt = {float(cdt):g} s but the plant samples every "
                         f"{float(plant.dt):g} s")
    if until_done and not callable(getattr(plant, "done", None)):
        raise ValueError(f"until_done needs a plant with done(); {type(plant).__name__} has none")
    if u_bounds is not None and not callable(getattr(controller, "set_input_bounds", None)):
        raise TypeError(f"u_bounds needs a controller with set_input_bounds; {type(controller).__name__} has none")
    if reset:
        plant.reset(seed)
        if hasattr(controller, "reset"):
            controller.reset()
    if isinstance(u_ref, str):
        if u_ref != "nominal":
            raise ValueError(f"u_ref must be an array, 'nominal' or a callable, got {u_ref!r}")
        u_ref = np.asarray(plant.u_nominal, dtype=float).copy()
    elif callable(u_ref):
        u_ref = np.asarray(u_ref(plant), dtype=float)
        if u_ref.shape not in ((mc,), (horizon, mc)) or not np.all(np.isfinite(u_ref)):
            raise ValueError(f"u_ref(plant) must return finite values shaped ({mc},) or (horizon, {mc}) = "
                             f"({horizon}, {mc}), got shape {u_ref.shape}")
    U = np.zeros((steps, mc))
    Dx = np.zeros((steps, ne))
    Y = np.zeros((steps, p))
    ctrl_mask = np.zeros(steps, dtype=bool)
    solve_times, statuses = [], []
    failures = 0
    last_u = np.asarray(plant.u_nominal, dtype=float).copy()
    lo, hi = np.asarray(plant.u_min, dtype=float), np.asarray(plant.u_max, dtype=float)
    own = None
    if u_bounds is not None:
        lo, hi = _run_bounds(u_bounds(plant) if callable(u_bounds) else u_bounds, lo, hi, mc)
    Yref = np.zeros((steps, p))
    plan, plan_pos = None, 0
    bar = tqdm(total=steps, desc=type(controller).__name__, disable=not progress, leave=False)
    try:
        if u_bounds is not None:
            own = controller.set_input_bounds(lo, hi)
        for k in range(steps):
            Yref[k] = _reference(y_ref, k, 1, p, plant.dt)[0]
            if k >= T_ini and (plan is None or plan_pos >= j):
                u_ini = np.hstack([U[k - T_ini:k], Dx[k - T_ini:k]])
                y_ini = Y[k - T_ini:k]
                ref = _reference(y_ref, k, horizon, p, plant.dt)
                t0 = time.perf_counter()
                try:
                    res = controller.solve(u_ini, y_ini, ref, u_ref=u_ref, d=plant.forecast(horizon) if ne else None)
                    st = float(getattr(res, "solve_time", time.perf_counter() - t0))
                    got, why = _answer(controller, res, mc, horizon, lo, hi)
                    status = str(getattr(res, "status", "")) if why is None else why
                except Exception as exc:  # noqa: BLE001 - any controller fault falls back (documented)
                    got, st, res = None, time.perf_counter() - t0, None
                    status = f"error: {type(exc).__name__}: {exc}"
                if on_solve is not None:
                    on_solve(k, res)
                solve_times.append(st)
                statuses.append(status)
                if got is not None:
                    plan = got
                    if plan.shape[0] < horizon:
                        plan = np.vstack([plan, np.tile(plan[-1], (horizon - plan.shape[0], 1))])
                else:
                    failures += 1
                    log.warning("solve failed at sample %d (%s): applying the previous input", k, status)
                    plan = np.tile(np.clip(last_u, lo, hi), (horizon, 1))
                plan_pos = 0
            if plan is not None and k >= T_ini:
                u = plan[plan_pos]
                plan_pos += 1
                ctrl_mask[k] = True
            else:  # the warm-up: the plan (within the run's bounds, where they are given)
                u = np.asarray(plant.u_nominal, dtype=float)
                if u_bounds is not None:
                    u = np.clip(u, lo, hi)
            before = np.asarray(plant.exogenous(), dtype=float).reshape(-1) if ne else np.zeros(0)
            Y[k] = plant.step(u)
            Dx[k] = _measured_exogenous(plant, before) if ne else 0.0
            U[k] = u
            last_u = u
            if on_step is not None:
                on_step(k, plant)
            bar.update(1)
            if until_done and k >= T_ini and plant.done():
                steps = k + 1
                break
    finally:
        bar.close()
        if own is not None:
            controller.set_input_bounds(*own)
    if failures:
        log.warning("%d of %d solves failed and fell back to the previous input", failures, len(statuses))
    U, Dx, Y, Yref, ctrl_mask = U[:steps], Dx[:steps], Y[:steps], Yref[:steps], ctrl_mask[:steps]
    return ClosedLoopResult(t=np.arange(steps) * plant.dt, u=U, d=Dx, y=Y, y_ref=Yref, controlled=ctrl_mask,
                            solve_times=np.array(solve_times), statuses=statuses, failures=failures,
                            metrics=plant.metrics())
