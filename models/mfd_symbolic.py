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

:class:`toolbox.studies.oracle.OracleController` reads the plant's exact state and future
demand at each solve and runs :class:`toolbox.nmpc.NonlinearMPC` on these equations: an upper
baseline that no data-driven controller can beat on the same cost.
"""
from __future__ import annotations

import logging

import casadi as ca
import numpy as np

from .mfd import MFDRegionPlant

__all__ = ["mfd_casadi_step", "mfd_casadi_output", "mfd_state"]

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
