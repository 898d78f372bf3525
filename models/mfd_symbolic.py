"""The MFD plant's own equations in CasADi, and an oracle controller built on them.

:func:`mfd_casadi_step` writes one sample of :class:`models.mfd.MFDRegionPlant`
(its ``_advance``: the sub-stepped production, trip exits, boundary and
internal light factors, receiving capacity and origin queues) as a
``casadi.Function`` ``(x, u, r) -> x_next`` with

* ``x = (n.ravel(), w.ravel())``: the ``p*p`` region/destination stocks and the
  ``p*p`` origin queues (veh), ``2 p^2`` states;
* ``u``: the plant's light green ratios (or, through an affine map, the group
  values of a :class:`models.wrappers.GroupedPlant`);
* ``r``: the demand rates (veh/h) at the mid-points of the plant's ``nsub``
  sub-steps, ``(nsub * p * p,)`` sub-step-major (``demand="substep"``, exactly the
  plant's schedule), or one ``(p * p,)`` rate held over the sample (``demand="sample"``).

Smoothing
---------
The plant's kinks that are active in ordinary runs are smoothed for IPOPT with
``smax(a, b) = (a + b + sqrt((a - b)^2 + eps^2)) / 2`` (and ``smin`` alike), with
``eps = smoothing`` in vehicles (default 0.01 veh; the error of each smoothed
operation is at most ``eps / 2``): the clipping of the accumulation to
``[0, n_jam]`` in the production, the clipping of the free space to
``[0, n_jam - n_cr]`` in the receiving capacity and ``min(S / want, 1)`` (written
``S / smax(want, S)``). Kinks that never bind in the plant's operating range are
kept exact (``fmin``/``fmax``): an exit amount larger than its stock, a
negative internal-light factor, a negative speed, and the free-space limit of the
receiving capacity (the capacity per sub-step is far below the free space).
``smoothing=0`` gives the exact non-smooth equations. The speed ``P_i / n_i`` is
evaluated as the cubic's ``P(x) / x`` (no division by an empty region): equal
to the plant's for ``0 < n_i <= n_jam``.

Only cubic MFDs (:class:`models.mfd_functions.CubicMFD`, the lattice preset) are
supported.

:class:`OracleController` reads the plant's exact state and future demand at each
solve and runs :class:`toolbox.nmpc.NonlinearMPC` on these equations: an upper
baseline that no data-driven controller can beat on the same cost.
"""
from __future__ import annotations

import logging

import casadi as ca
import numpy as np

from .mfd import MFDRegionPlant
from .wrappers import GroupedPlant

__all__ = ["mfd_casadi_step", "mfd_casadi_output", "mfd_state", "OracleController"]

logger = logging.getLogger(__name__)


def _smax(a, b, eps: float):
    if eps <= 0:
        return ca.fmax(a, b)
    return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps ** 2))


def _smin(a, b, eps: float):
    if eps <= 0:
        return ca.fmin(a, b)
    return 0.5 * (a + b - ca.sqrt((a - b) ** 2 + eps ** 2))


def _check_plant(plant) -> MFDRegionPlant:
    if not isinstance(plant, MFDRegionPlant):
        raise ValueError(f"need a models.mfd.MFDRegionPlant (its equations are what is written in CasADi), "
                         f"got {type(plant).__name__}")
    if plant._cubic is None:
        raise ValueError("only cubic MFDs (CubicMFD) are supported by the symbolic plant")
    return plant


def mfd_state(plant: MFDRegionPlant) -> np.ndarray:
    """The plant's exact current state, the state of :func:`mfd_casadi_step`.

    Parameters
    ----------
    plant : MFDRegionPlant
        The plant.

    Returns
    -------
    numpy.ndarray
        ``(n.ravel(), w.ravel())``, ``(2 p^2,)`` (veh).
    """
    plant = _check_plant(plant)
    return np.concatenate([plant.n.reshape(-1), plant.w.reshape(-1)])


def mfd_casadi_output(plant: MFDRegionPlant) -> ca.Function:
    """The noise-free output ``x -> rho = n.sum(1) / lane_km`` as a ``casadi.Function``.

    Parameters
    ----------
    plant : MFDRegionPlant
        The plant.

    Returns
    -------
    casadi.Function
        ``x (2 p^2) -> y (p)``, region densities (veh/km per lane).
    """
    plant = _check_plant(plant)
    p = plant.p
    x = ca.SX.sym("x", 2 * p * p)
    rho = ca.mtimes(ca.DM(plant._R), x[: p * p]) / ca.DM(plant.lane_km)
    return ca.Function("mfd_output", [x], [rho], ["x"], ["y"])


def mfd_casadi_step(plant: MFDRegionPlant, smoothing: float = 0.01, demand: str = "substep",
                    input_map: tuple | None = None, input_box: tuple | None = None) -> ca.Function:
    """One sample of the plant's dynamics as a ``casadi.Function`` ``(x, u, r) -> x_next``.

    Parameters
    ----------
    plant : MFDRegionPlant
        The plant whose equations (and parameters) are used.
    smoothing : float
        Width ``eps`` (veh) of the smoothed kinks (see the module docstring); 0: exact.
    demand : {"substep", "sample"}
        ``r`` holds the rates at every sub-step (``nsub * p * p``) or one rate for the sample (``p * p``).
    input_map : tuple (M, b), optional
        Light green ratios ``= clip(M u + b, plant.u_min, plant.u_max)`` for chosen inputs ``u``
        (e.g. the group values of a GroupedPlant); default the lights themselves.
    input_box : tuple (lo, hi), optional
        Bounds of the chosen inputs ``u``: the clipping of the mapped lights is left out
        when it cannot bind inside them (as for the groups of the lattice).

    Returns
    -------
    casadi.Function

    Raises
    ------
    ValueError
        For a plant that is not a cubic-MFD ``MFDRegionPlant`` or bad options.
    """
    plant = _check_plant(plant)
    if not (np.isfinite(smoothing) and smoothing >= 0):
        raise ValueError(f"smoothing must be >= 0 (vehicles), got {smoothing!r}")
    if demand not in ("substep", "sample"):
        raise ValueError(f"demand must be 'substep' or 'sample', got {demand!r}")
    eps = float(smoothing)
    p, nsub = plant.p, plant._nsub
    pp = p * p
    m_full = plant.n_inputs
    if input_map is None:
        M, b = np.eye(m_full), np.zeros(m_full)
    else:
        M, b = (np.asarray(v, dtype=float) for v in input_map)
        if M.ndim != 2 or M.shape[0] != m_full or b.shape != (m_full,):
            raise ValueError(f"input_map must be (M ({m_full}, m), b ({m_full},)), got shapes {M.shape}, {b.shape}")
    m = M.shape[1]
    x = ca.SX.sym("x", 2 * pp)
    uc = ca.SX.sym("u", m)
    r = ca.SX.sym("r", nsub * pp if demand == "substep" else pp)
    u = ca.mtimes(ca.DM(M), uc) + ca.DM(b)
    if input_map is not None:
        lo, hi = (np.asarray(v, dtype=float) for v in input_box) if input_box is not None else \
            (np.full(m, -np.inf), np.full(m, np.inf))
        Mp, Mn = np.maximum(M, 0.0), np.minimum(M, 0.0)
        with np.errstate(invalid="ignore"):
            u_lo = np.nan_to_num(Mp @ lo + Mn @ hi, nan=-np.inf) + b
            u_hi = np.nan_to_num(Mp @ hi + Mn @ lo, nan=np.inf) + b
        if (u_lo < plant.u_min - 1e-12).any() or (u_hi > plant.u_max + 1e-12).any():
            # the plant clips the lights to their bounds; left out when it cannot bind on the
            # box of the chosen inputs (a kink exactly at a bound stalls IPOPT)
            u = ca.fmin(ca.fmax(u, ca.DM(plant.u_min)), ca.DM(plant.u_max))
    # light factors (MFDRegionPlant._factors)
    unom = plant.u_nominal
    ratio = u / ca.DM(unom)
    stock_u = [1.0] * pp
    if plant._bnd_pairs:
        bf = ca.mtimes(ca.DM(plant._Bm), ratio)
        for s in range(pp):
            if plant._stock_bnd[s] >= 0:
                stock_u[s] = bf[int(plant._stock_bnd[s])]
    stock_u = ca.vertcat(*stock_u)
    f_int = [1.0] * p
    if plant._has_internal.any():
        dev = (ca.mtimes(ca.DM(plant._Im), u) - ca.DM(plant._Im @ unom)) / 0.5
        for i in range(p):
            if plant._has_internal[i]:
                f_int[i] = ca.fmax(0.0, 1.0 - plant.settings.internal_sensitivity * dev[i] ** 2)
    f_int = ca.vertcat(*f_int)
    hh = plant._h / 3600.0
    uh = stock_u * hh
    R, RT, A, T = (ca.DM(v) for v in (plant._R, plant._RT, plant._A, plant._T))
    trm, dgm = ca.DM(plant._trm), ca.DM(plant._dgm)
    nh = [int(v) for v in plant._nh_flat]
    invL = f_int / ca.DM(plant.trip_length)
    njam = ca.DM(plant.n_jam)
    span = ca.DM(plant.n_jam - plant.n_critical)
    inv_span = ca.DM(plant._inv_span)
    cap_h = ca.DM(plant.receiving_capacity * hh)
    ca_, cb_, cc_ = (ca.DM(v) for v in plant._cubic)
    n, w = x[:pp], x[pp:]
    for q in range(nsub):
        g = (r[q * pp:(q + 1) * pp] if demand == "substep" else r) * hh
        w = w + g
        ni = ca.mtimes(R, n)
        xc = _smax(_smin(ni, njam, eps), 0.0, eps)
        speed = ca.fmax((ca_ * xc + cb_) * xc + cc_, 0.0)  # P(x) / x of the cubic, km/h
        rate = ca.mtimes(RT, speed * invL) * uh
        out = n * ca.fmin(rate, 1.0)  # clipped to the stock
        space = njam - ni
        S = ca.fmin(cap_h * _smax(_smin(space, span, eps), 0.0, eps) * inv_span, ca.fmax(space, 0.0))
        trout = out * trm
        want = ca.mtimes(A, trout) + ca.mtimes(R, w)
        if eps > 0:
            scale = S / _smax(want, S, eps)
        else:
            scale = S / ca.fmax(ca.fmax(want, S), 1e-300)
        tr = trout * ca.vertcat(*[scale[k] for k in nh])
        comp = out * dgm
        en = w * ca.mtimes(RT, scale)
        n = n - tr - comp + ca.mtimes(T, tr) + en
        w = w - en
    return ca.Function("mfd_step", [x, uc, r], [ca.vertcat(n, w)], ["x", "u", "r"], ["x_next"])


class OracleController:
    """Nonlinear MPC on the MFD plant's own equations, with its exact state and future demand.

    At each :meth:`solve` it reads the plant's current stocks and queues
    (``plant.n``, ``plant.w``) and clock (``plant.t``, ``plant.k``), builds the
    demand at every sub-step of the horizon from the plant's demand schedule
    (``plant._rate``) times the plant's own demand fluctuation (``plant._eps``:
    drawn in order from the plant's seeded generator and cached, so reading it
    ahead is exact and changes nothing; ``use_noise=False`` uses the noise-free
    schedule), and solves a :class:`toolbox.nmpc.NonlinearMPC` on
    :func:`mfd_casadi_step`. The forecast bias is not applied (the oracle knows
    the demand). Measurement noise does not reach it.

    Parameters
    ----------
    plant : MFDRegionPlant or GroupedPlant
        The plant the closed loop runs (a GroupedPlant around an MFDRegionPlant: the
        controller's inputs are the group values).
    horizon : int
        Prediction horizon (samples).
    Q : float or array_like
        Output weight (``objective="tracking"`` only).
    R : float or array_like
        Weight of the chosen inputs' deviation from ``u_ref`` (default the plant's nominal plan).
    objective : {"tts", "tracking"}
        ``"tts"``: total time spent (vehicles in the network and origin queues, veh h).
    hold : int, optional
        Input hold (default ``plant.hold``).
    smoothing : float
        See :func:`mfd_casadi_step`.
    use_noise : bool
        Include the plant's demand fluctuation in the demand the oracle sees.
    shooting : {"multiple", "single"}
        NLP form (:class:`toolbox.nmpc.NonlinearMPC`); both solve every lattice sample
        (measured), multiple shooting about 1.5 times faster.
    **options
        Passed to :class:`toolbox.nmpc.NonlinearMPC` (``R_delta``, ``y_min``, ``y_max``,
        ``y_soft``, ``solver``, ``solver_options``; IPOPT's ``max_iter`` defaults to 300 here).

    Attributes
    ----------
    T_ini : int
        1 (the state is read, not estimated).
    horizon, m, p, dt, hold, nmpc

    Raises
    ------
    ValueError
        If ``plant`` is not an MFDRegionPlant (possibly inside a GroupedPlant).
    """

    T_ini = 1

    def __init__(self, plant, horizon: int, Q=0.0, R=1.0, *, objective: str = "tts", hold: int | None = None,
                 smoothing: float = 0.01, use_noise: bool = True, shooting: str = "multiple", **options):
        from toolbox.nmpc import NonlinearMPC

        if isinstance(plant, GroupedPlant):
            inner = plant.plant
            if not isinstance(inner, MFDRegionPlant):
                raise ValueError(f"OracleController needs an MFDRegionPlant inside the GroupedPlant, "
                                 f"got {type(inner).__name__}")
            nom = np.asarray(inner.u_nominal, dtype=float)
            M = np.zeros((inner.n_inputs, plant.n_inputs))
            b = nom.copy()
            for k, g in enumerate(plant._groups):
                M[g, k] = 1.0
                b[g] = nom[g] - nom[g].mean()
            imap = (M, b)
        elif isinstance(plant, MFDRegionPlant):
            inner, imap = plant, None
        else:
            raise ValueError(f"OracleController needs an MFDRegionPlant (or a GroupedPlant around one), "
                             f"got {type(plant).__name__}: it reads the plant's exact state and equations")
        _check_plant(inner)
        self.plant, self._mfd = plant, inner
        self.use_noise = bool(use_noise)
        self.dt = float(inner.dt)
        self.p = inner.p
        self.m_c = plant.n_inputs
        self.n_exo = plant.n_exogenous
        self.m = self.m_c + self.n_exo
        self._nsub, self._pp = inner._nsub, inner.p * inner.p
        step = mfd_casadi_step(inner, smoothing=smoothing, demand="substep", input_map=imap,
                               input_box=(plant.u_min, plant.u_max))
        ne = self._nsub * self._pp
        self.hold = int(plant.hold if hold is None else hold)
        options.setdefault("solver_options", {"ipopt.max_iter": 300})
        self.nmpc = NonlinearMPC(step, mfd_casadi_output(inner), 2 * self._pp, horizon, Q, R, dt=self.dt,
                                 u_min=plant.u_min, u_max=plant.u_max, hold=self.hold,
                                 exogenous=tuple(range(self.m_c, self.m_c + ne)), objective=objective,
                                 shooting=shooting, **options)
        self.horizon = self.nmpc.horizon

    def reset(self) -> None:
        """Forget the warm start."""
        self.nmpc.reset()

    def _last_chosen(self) -> np.ndarray:
        """The last applied chosen input (group means of the lights for a GroupedPlant)."""
        last = np.asarray(self._mfd._u_last, dtype=float)
        if isinstance(self.plant, GroupedPlant):
            return np.array([last[g].mean() for g in self.plant._groups])
        return last

    def demand(self, horizon: int | None = None) -> np.ndarray:
        """The demand the plant will see at each sub-step, ``(horizon, nsub * p * p)`` (veh/h)."""
        N = self.horizon if horizon is None else int(horizon)
        pl = self._mfd
        h = pl._h
        out = np.empty((N, self._nsub, self._pp))
        for k in range(N):
            t0 = pl.t + k * pl.dt
            for q in range(self._nsub):
                out[k, q] = np.asarray(pl._rate(t0 + (q + 0.5) * h), dtype=float).reshape(-1)
        if self.use_noise and pl.settings.demand_noise > 0:
            out *= pl._eps(pl.k, pl.k + N)[:, None, None]
        return out.reshape(N, -1)

    def solve(self, u_ini=None, y_ini=None, y_ref=None, u_ref=None, d=None):
        """Plan from the plant's exact current state (``u_ini``, ``y_ini`` are not used).

        Parameters
        ----------
        u_ini, y_ini : array_like, optional
            Ignored (the closed loop passes them).
        y_ref : array_like, optional
            Output reference (tracking objective only).
        u_ref : array_like, optional
            Input reference; default the plant's nominal plan.
        d : array_like, optional
            Forecast ``(horizon, n_exogenous)`` of the wrapped plant's exogenous inputs: only
            copied into the returned ``u`` (the oracle uses the true demand).

        Returns
        -------
        toolbox.predictive.PredictiveResult
            ``u`` ``(horizon, m)`` (chosen inputs, then the exogenous columns).
        """
        N = self.horizon
        if u_ref is None:
            u_ref = np.asarray(self.plant.u_nominal, dtype=float)
        res = self.nmpc.solve(y_ref=y_ref, u_ref=u_ref, d=self.demand(N), x0=mfd_state(self._mfd),
                              u_prev=self._last_chosen() if self.nmpc.uses_increment_cost else None)
        if self.n_exo:
            dd = np.asarray(self.plant.forecast(N) if d is None else d, dtype=float).reshape(N, self.n_exo)
        else:
            dd = np.zeros((N, 0))
        res.u = np.hstack([res.u[:, : self.m_c], dd])
        return res
