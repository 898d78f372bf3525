"""A multi-region MFD model identified from data, for nonlinear and linear MPC.

The model follows the region form of Geroliminis, Haddad & Ramezani (2013) with
the accumulations ``n_i`` (veh) of the ``p`` regions as its state and the region
densities ``y_i = n_i / lane_km_i`` (veh/km per lane, the plants' output unit) as
its output. Over one sample of ``dt`` seconds it integrates, by explicit Euler on
``substeps`` equal sub-steps of ``h`` hours::

    n_i <- n_i + h * ( sum_e [enters(e) == i] d_e          exogenous entries (veh/h)
                       + sum_j a_ji P_j g_ji(u)             transfers j -> i
                       - sum_{j != i} a_ij P_i g_ij(u)      transfers i -> j
                       - a_ii P_i )                         trip completions in i

with the production ``P_i = lane_km_i * Phi_i(n_i / lane_km_i)`` (veh km/h),
``Phi_i`` a fitted MFD (:class:`identification.mfd_fit.MFDFit`), and
``g_ij(u) = u_g / u_nominal_g`` when the transfer ``i -> j`` is gated by the
chosen input ``g`` (e.g. a boundary green ratio), else 1. The rates
``a_ij = theta_ij / L_i`` (1/km) combine the trip length ``L_i`` of region ``i``
(outflow ``P_i / L_i``) with the share ``theta_ij`` of that outflow bound for
``j`` (``theta_ii`` the completing share): ``L_i = 1 / sum_j a_ij``. The model
has no receiving capacity and no origin queues; it is smooth except where a
fitted MFD is clipped at zero (densities beyond the fit's jam density).

Identification (:func:`fit_region_model`)
-----------------------------------------
The conservation equation is linear in the unknown rates ``a``: with the sample
pairs ``(n_k, n_{k+1})`` from consecutive outputs (``n = y * lane_km``),

    (n_{k+1} - n_k) / dt_h - E d_k = Phi_k a,

where ``Phi_k`` holds the productions averaged over the sample (trapezoid rule,
``(P(n_k) + P(n_{k+1})) / 2``) times the gates ``g(u_k)``. Non-negative least
squares over every region and sample gives a first estimate; it is then refined
by bounded nonlinear least squares on the one-step prediction error of the
sub-stepped model in density units (``refine=True``), which recovers the rates
exactly on data simulated by the model itself.

Linearisation
-------------
:meth:`RegionModel.linearize` returns a discrete-time ``control.StateSpace`` for
:class:`toolbox.LinearMPC`, on *absolute* signals: the affine term
``c = f(x0, u0, d0) - A x0 - B u0 - B_d d0`` is carried by an extra constant
state ``s`` (``s' = s = 1``), so the model is ``(x, s)' = [[A, c], [0, 1]] (x, s) +
[[B, B_d], [0, 0]] (u, d)`` and ``y_k = H x_{k+1} = [H A, H c] (x, s) + [H B, H B_d] (u, d)``
(``H = diag(1 / lane_km)``; ``y_k`` is the output at the end of sample ``k``, as
the plants return it). LinearMPC's least-squares state estimator recovers ``s``
from ``(u_ini, y_ini)`` like any other state. At exactly the critical density
``dP/dn = 0`` (where the paper's linear MPC linearises the production) the
accumulations enter ``A`` only through the identity: the model then sees the
inputs but not the curvature of the MFD; that is expected.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from typing import Sequence

import casadi as ca
import numpy as np
from scipy.optimize import least_squares, nnls

from .mfd_fit import MFDFit

__all__ = ["RegionStructure", "RegionModel", "fit_region_model", "lattice_structure", "mfd_casadi"]

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------
# structure
# ---------------------------------------------------------------------------
@dataclasses.dataclass
class RegionStructure:
    """How the regions of a :class:`RegionModel` exchange vehicles (plain data).

    Attributes
    ----------
    n_regions : int
        Number of regions ``p`` (output order).
    n_inputs : int
        Number of chosen inputs (e.g. green ratios).
    exogenous : sequence of (int, int)
        For each exogenous input (a demand in veh/h): the region it enters and the
        region it is bound for.
    transfers : dict
        ``(i, j) -> g``: vehicles move from region ``i`` to region ``j``, gated by
        chosen input ``g`` (an index) or ungated (``None``).
    completions : sequence of int
        Regions in which trips end.
    region_names : sequence of str, optional
        Labels.

    Raises
    ------
    ValueError
        On indices out of range, self-transfers, no outflow anywhere, or a demand
        bound for a region it cannot reach.
    """

    n_regions: int
    n_inputs: int
    exogenous: Sequence[tuple]
    transfers: dict
    completions: Sequence[int]
    region_names: Sequence[str] | None = None

    def __post_init__(self):
        p, m = self.n_regions, self.n_inputs
        if isinstance(p, bool) or int(p) != p or p < 1:
            raise ValueError(f"n_regions must be a positive integer, got {p!r}")
        if isinstance(m, bool) or int(m) != m or m < 0:
            raise ValueError(f"n_inputs must be a non-negative integer, got {m!r}")
        self.n_regions, self.n_inputs = int(p), int(m)
        exo = []
        for e, pair in enumerate(self.exogenous):
            if len(pair) != 2 or not all(0 <= int(v) < p for v in pair):
                raise ValueError(f"exogenous input {e}: need (enters, bound_for) region indices in [0, {p}), got {pair!r}")
            exo.append((int(pair[0]), int(pair[1])))
        self.exogenous = tuple(exo)
        tr = {}
        for key, g in dict(self.transfers).items():
            if len(key) != 2 or not all(0 <= int(v) < p for v in key):
                raise ValueError(f"transfer {key!r}: need a pair of region indices in [0, {p})")
            i, j = int(key[0]), int(key[1])
            if i == j:
                raise ValueError(f"transfer {key!r}: a region cannot transfer to itself (use completions)")
            if g is not None and not (0 <= int(g) < m):
                raise ValueError(f"transfer {key!r}: gate must be None or an input index in [0, {m}), got {g!r}")
            tr[(i, j)] = None if g is None else int(g)
        self.transfers = tr
        comp = sorted({int(c) for c in self.completions})
        if any(not 0 <= c < p for c in comp):
            raise ValueError(f"completions must be region indices in [0, {p}), got {self.completions!r}")
        self.completions = tuple(comp)
        if not comp:
            raise ValueError("no region completes trips: vehicles could never leave")
        if self.region_names is not None and len(self.region_names) != p:
            raise ValueError(f"region_names must have {p} entries")
        for e, (a, b) in enumerate(self.exogenous):
            if b not in self._reachable(a):
                raise ValueError(f"exogenous input {e} enters region {a} but its destination {b} is not reachable")
            if b not in comp:
                raise ValueError(f"exogenous input {e} is bound for region {b}, which completes no trips")

    def _reachable(self, a: int) -> set:
        seen, stack = {a}, [a]
        while stack:
            i = stack.pop()
            for (s, t) in self.transfers:
                if s == i and t not in seen:
                    seen.add(t)
                    stack.append(t)
        return seen

    @property
    def pairs(self) -> list:
        """The unknown rates, in order: completions ``(i, i)`` then transfers ``(i, j)``, sorted."""
        return sorted([(c, c) for c in self.completions] + list(self.transfers))


def lattice_structure() -> RegionStructure:
    """The 2-region lattice: regions (inner, outer), inputs (boundary, interior).

    One exogenous input ``d_outer_inner`` enters the outer region bound for the inner;
    the transfer outer -> inner is gated by input 0 (``boundary``); trips complete
    only in the inner region.

    Returns
    -------
    RegionStructure
    """
    return RegionStructure(n_regions=2, n_inputs=2, exogenous=[(1, 0)], transfers={(1, 0): 0},
                           completions=[0], region_names=("inner", "outer"))


# ---------------------------------------------------------------------------
# MFD as a CasADi expression
# ---------------------------------------------------------------------------
def mfd_casadi(fit: MFDFit, rho):
    """The fitted flow ``Phi(rho)`` (veh/h per lane) as a CasADi expression.

    Negative densities are read as 0 and negative flows clipped to 0 (``fmax``), as
    :meth:`MFDFit.__call__` with ``clip=True`` does for ``rho >= 0``.

    Parameters
    ----------
    fit : MFDFit
        A polynomial, trapezoidal or triangular fit.
    rho : casadi.SX or casadi.MX
        Density (veh/km per lane).

    Returns
    -------
    casadi expression
    """
    r = ca.fmax(rho, 0)
    if fit.method == "polynomial":
        coef = [float(c) for c in fit.params["coefficients"]]  # ascending powers
        out = 0
        for c in reversed(coef):  # Horner
            out = out * r + c
    elif fit.method in ("trapezoidal", "triangular"):
        p = fit.params
        v, q = float(p["free_flow_speed"]), float(p["capacity"])
        hi, jam = float(p["critical_density_high"]), float(p["jam_density"])
        w = q / max(jam - hi, 1e-12)
        out = ca.fmin(ca.fmin(v * r, q), w * (jam - r))
    else:
        raise ValueError(f"unsupported MFD fit method {fit.method!r}")
    return ca.fmax(out, 0)


# ---------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------
def _as_fits(fits, p: int) -> list:
    fits = list(fits)
    if len(fits) != p:
        raise ValueError(f"need one MFD fit per region ({p}), got {len(fits)}")
    for i, f in enumerate(fits):
        if not isinstance(f, MFDFit):
            raise ValueError(f"fits[{i}] must be an identification.mfd_fit.MFDFit, got {type(f).__name__}")
    return fits


def _positive_vector(v, n: int, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    arr = np.full(n, float(arr)) if arr.ndim == 0 else arr.reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {np.shape(v)}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if not (np.isfinite(arr).all() and (arr > 0).all()):
        raise ValueError(f"{name} must be finite and > 0, got {arr}")
    return arr


class RegionModel:
    """Fitted multi-region MFD model (see the module docstring for the equations).

    Parameters
    ----------
    fits : sequence of MFDFit
        One fitted MFD (density -> flow per lane) per region.
    lane_km : array_like
        Lane-kilometres of each region, ``(p,)``.
    dt : float
        Sampling time (s).
    structure : RegionStructure
        Entries, transfers, gates and completions.
    u_nominal : array_like
        Nominal chosen inputs ``(m,)`` (> 0 where they gate a transfer).
    rates : array_like
        ``(p, p)`` rates ``a_ij`` (1/km): transfers ``i -> j`` off the diagonal,
        completions on it; entries outside the structure must be 0.
    substeps : int, optional
        Euler sub-steps per sample; default ``ceil(dt / 6 s)``.

    Attributes
    ----------
    p, m, n_exo, dt, lane_km, rates, trip_length, shares, structure, u_nominal, substeps
    """

    def __init__(self, fits: Sequence[MFDFit], lane_km, dt: float, structure: RegionStructure, u_nominal,
                 rates, substeps: int | None = None):
        if not isinstance(structure, RegionStructure):
            raise ValueError("structure must be a RegionStructure")
        self.structure = structure
        self.p = p = structure.n_regions
        self.m = structure.n_inputs
        self.n_exo = len(structure.exogenous)
        self.fits = _as_fits(fits, p)
        self.lane_km = _positive_vector(lane_km, p, "lane_km")
        if isinstance(dt, bool) or not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt = float(dt)
        self.u_nominal = _positive_vector(u_nominal, self.m, "u_nominal") if self.m else np.zeros(0)
        a = np.asarray(rates, dtype=float)
        if a.shape != (p, p):
            raise ValueError(f"rates must have shape ({p}, {p}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("rates contain NaN or inf")
        if (a < 0).any():
            raise ValueError("rates must be >= 0")
        allowed = np.zeros((p, p), dtype=bool)
        for i, j in structure.pairs:
            allowed[i, j] = True
        if (a[~allowed] != 0).any():
            raise ValueError("rates are non-zero outside the structure's transfers and completions")
        self.rates = a
        if substeps is None:
            substeps = max(1, int(math.ceil(self.dt / 6.0 - 1e-9)))
        if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self._F = self._function(symbolic_rates=False)
        x = ca.SX.sym("x", p)
        self._H = ca.Function("region_output", [x], [x / ca.DM(self.lane_km)], ["x"], ["y"])

    # -- derived parameters -------------------------------------------------
    @property
    def trip_length(self) -> np.ndarray:
        """Trip length ``L_i = 1 / sum_j a_ij`` (km) of each region (inf without outflow)."""
        tot = self.rates.sum(1)
        with np.errstate(divide="ignore"):
            return np.where(tot > 0, 1.0 / np.where(tot > 0, tot, 1.0), np.inf)

    @property
    def shares(self) -> np.ndarray:
        """Shares ``theta_ij = a_ij L_i`` of each region's outflow, ``(p, p)`` (rows sum to 1)."""
        tot = self.rates.sum(1, keepdims=True)
        return np.divide(self.rates, tot, out=np.zeros_like(self.rates), where=tot > 0)

    # -- dynamics -----------------------------------------------------------
    def _function(self, symbolic_rates: bool) -> ca.Function:
        """``(x, u, d[, a]) -> x_next`` with the sub-stepped Euler integration."""
        return _step_function(self.fits, self.lane_km, self.dt, self.structure, self.u_nominal,
                              None if symbolic_rates else self.rates, self.substeps)

    def casadi_step(self) -> ca.Function:
        """The dynamics as a ``casadi.Function`` ``(x, u, d) -> x_next`` (SX, differentiable).

        Returns
        -------
        casadi.Function
        """
        return self._F

    def casadi_output(self) -> ca.Function:
        """The output map ``x -> y = x / lane_km`` as a ``casadi.Function``."""
        return self._H

    def _check(self, x, u, d):
        x = _vec(x, self.p, "x")
        u = _vec(u, self.m, "u")
        d = _vec(d, self.n_exo, "d")
        return x, u, d

    def step(self, x, u, d) -> np.ndarray:
        """Accumulations after one sample.

        Parameters
        ----------
        x : array_like
            Accumulations ``(p,)`` (veh).
        u : array_like
            Chosen inputs ``(m,)``.
        d : array_like
            Exogenous inputs ``(n_exo,)`` (veh/h).

        Returns
        -------
        numpy.ndarray
            ``(p,)``.
        """
        x, u, d = self._check(x, u, d)
        return np.asarray(self._F(x, u, d), dtype=float).reshape(-1)

    def output(self, x) -> np.ndarray:
        """Densities ``y = n / lane_km`` (veh/km per lane) of accumulations ``x`` (``(p,)`` or ``(T, p)``)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.p,):
            raise ValueError(f"x must have shape ({self.p},) or (T, {self.p}), got {x.shape}")
        return x / self.lane_km

    def state_from_output(self, y) -> np.ndarray:
        """Accumulations ``n = y * lane_km`` from densities (``(p,)`` or ``(T, p)``)."""
        y = np.asarray(y, dtype=float)
        if y.shape[-1:] != (self.p,):
            raise ValueError(f"y must have shape ({self.p},) or (T, {self.p}), got {y.shape}")
        if np.isnan(y).any():
            raise ValueError("y contains NaN")
        return y * self.lane_km

    def simulate(self, x0, u, d) -> np.ndarray:
        """Outputs ``(T, p)`` at the end of each sample, from accumulations ``x0``.

        Parameters
        ----------
        x0 : array_like
            Initial accumulations ``(p,)``.
        u : array_like
            Chosen inputs ``(T, m)``.
        d : array_like
            Exogenous inputs ``(T, n_exo)``.

        Returns
        -------
        numpy.ndarray
        """
        x = _vec(x0, self.p, "x0")
        u = _mat(u, self.m, "u")
        d = _mat(d, self.n_exo, "d", rows=u.shape[0])
        F = self._F.mapaccum(u.shape[0])
        xs = np.asarray(F(x, u.T, d.T), dtype=float).T
        return xs / self.lane_km

    def linearize(self, x0, u0, d0, affine: str = "state"):
        """Linearise the sample map about ``(x0, u0, d0)``.

        Parameters
        ----------
        x0, u0, d0 : array_like
            Operating point: accumulations ``(p,)``, chosen inputs ``(m,)``, exogenous ``(n_exo,)``.
        affine : {"state", "drop"}
            ``"state"``: absolute signals, the affine term carried by an extra constant
            state (the last one, equal to 1), ready for :class:`toolbox.LinearMPC`.
            ``"drop"``: the deviation model (``dx, (du, dd) -> dy``).

        Returns
        -------
        control.StateSpace
            Inputs ``(u, d)`` in that order, outputs the densities at the end of the
            sample (``D`` is non-zero), sampling time ``dt``.
        """
        import control

        if affine not in ("state", "drop"):
            raise ValueError(f"affine must be 'state' or 'drop', got {affine!r}")
        x0, u0, d0 = self._check(x0, u0, d0)
        x, u, d = ca.SX.sym("x", self.p), ca.SX.sym("u", self.m), ca.SX.sym("d", self.n_exo)
        f = self._F(x, u, d)
        J = ca.Function("region_lin", [x, u, d], [f, ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(f, d)])
        f0, A, B, Bd = (np.asarray(v, dtype=float) for v in J(x0, u0, d0))
        f0 = f0.reshape(-1)
        A = A.reshape(self.p, self.p)
        Bf = np.hstack([B.reshape(self.p, self.m), Bd.reshape(self.p, self.n_exo)])
        H = np.diag(1.0 / self.lane_km)
        if affine == "drop":
            return control.ss(A, Bf, H @ A, H @ Bf, self.dt)
        c = f0 - A @ x0 - Bf @ np.concatenate([u0, d0])
        Aa = np.block([[A, c[:, None]], [np.zeros((1, self.p)), np.ones((1, 1))]])
        Ba = np.vstack([Bf, np.zeros((1, Bf.shape[1]))])
        Ca = np.hstack([H @ A, (H @ c)[:, None]])
        return control.ss(Aa, Ba, Ca, H @ Bf, self.dt)

    def __repr__(self) -> str:
        return (f"RegionModel(p={self.p}, m={self.m}, n_exo={self.n_exo}, dt={self.dt:g}, "
                f"trip_length={np.round(self.trip_length, 4).tolist()})")


def _vec(v, n: int, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float).reshape(-1) if np.ndim(v) <= 1 else np.asarray(v, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {np.shape(v)}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains inf")
    return arr


def _mat(v, n: int, name: str, rows: int | None = None) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 1 and n == 1:
        arr = arr[:, None]
    if arr.ndim == 1 and arr.size == 0 and n == 0 and rows is not None:
        arr = np.zeros((rows, 0))
    if arr.ndim != 2 or arr.shape[1] != n or (rows is not None and arr.shape[0] != rows):
        want = f"({rows if rows is not None else 'T'}, {n})"
        raise ValueError(f"{name} must have shape {want} (time-major), got {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains inf")
    return arr


def _step_function(fits, lane_km, dt, structure: RegionStructure, u_nominal, rates, substeps) -> ca.Function:
    p, m, ne = structure.n_regions, structure.n_inputs, len(structure.exogenous)
    x, u, d = ca.SX.sym("x", p), ca.SX.sym("u", m), ca.SX.sym("d", ne)
    pairs = structure.pairs
    if rates is None:
        a_sym = ca.SX.sym("a", len(pairs))
        a = {pr: a_sym[k] for k, pr in enumerate(pairs)}
    else:
        a_sym = None
        a = {pr: float(rates[pr]) for pr in pairs}
    h = dt / substeps / 3600.0
    gate = {}
    for (i, j), g in structure.transfers.items():
        gate[(i, j)] = 1.0 if g is None else u[g] / float(u_nominal[g])
    entry = [0] * p
    for e, (i, _) in enumerate(structure.exogenous):
        entry[i] = entry[i] + d[e]
    n = x
    for _ in range(substeps):
        P = [float(lane_km[i]) * mfd_casadi(fits[i], n[i] / float(lane_km[i])) for i in range(p)]
        dn = [entry[i] for i in range(p)]
        for (i, j) in pairs:
            if i == j:
                dn[i] = dn[i] - a[(i, i)] * P[i]
            else:
                flow = a[(i, j)] * P[i] * gate[(i, j)]
                dn[i] = dn[i] - flow
                dn[j] = dn[j] + flow
        n = n + h * ca.vertcat(*dn)
    if a_sym is None:
        return ca.Function("region_step", [x, u, d], [n], ["x", "u", "d"], ["x_next"])
    return ca.Function("region_step_a", [x, u, d, a_sym], [n], ["x", "u", "d", "a"], ["x_next"])


def _trajectories(u, d, y, m: int, ne: int, p: int) -> list:
    """Normalise (arrays or lists of trajectories) into a list of (u, d, y) triples."""
    if isinstance(y, (list, tuple)):
        if not (isinstance(u, (list, tuple)) and isinstance(d, (list, tuple)) and len(u) == len(d) == len(y)):
            raise ValueError("u, d and y must all be arrays or lists of the same number of trajectories")
        triples = list(zip(u, d, y))
    else:
        triples = [(u, d, y)]
    out = []
    for k, (uk, dk, yk) in enumerate(triples):
        yk = np.asarray(yk, dtype=float)
        if yk.ndim != 2 or yk.shape[1] != p:
            raise ValueError(f"trajectory {k}: y must have shape (T, {p}) (time-major), got {yk.shape}")
        T = yk.shape[0]
        if T < 2:
            raise ValueError(f"trajectory {k}: need at least 2 samples, got {T}")
        if np.isinf(yk).any():
            raise ValueError(f"trajectory {k}: y contains inf")
        uk = _mat(uk, m, f"trajectory {k}: u", rows=T)
        dk = _mat(dk, ne, f"trajectory {k}: d", rows=T)
        out.append((uk, dk, yk))
    return out


def fit_region_model(u, d, y, fits: Sequence[MFDFit], lane_km, dt: float, structure: RegionStructure, u_nominal,
                     substeps: int | None = None, refine: bool = True) -> RegionModel:
    """Identify the rates (trip lengths and shares) of a :class:`RegionModel` from data.

    Parameters
    ----------
    u : array_like or list of array_like
        Chosen inputs ``(T, m)`` applied over each sample (or one array per trajectory).
    d : array_like or list of array_like
        Exogenous inputs ``(T, n_exo)`` (veh/h) over each sample.
    y : array_like or list of array_like
        Densities ``(T, p)`` (veh/km per lane) at the *end* of each sample, as
        ``plant.step`` returns them; NaN rows are skipped.
    fits : sequence of MFDFit
        Fitted MFD of each region (e.g. :func:`identification.mfd_fit.fit_regions`).
    lane_km : array_like
        Lane-kilometres ``(p,)``.
    dt : float
        Sampling time (s).
    structure : RegionStructure
        Which regions exchange vehicles and which inputs gate them.
    u_nominal : array_like
        Nominal chosen inputs ``(m,)``.
    substeps : int, optional
        Euler sub-steps of the model (default ``ceil(dt / 6 s)``).
    refine : bool
        Refine the linear least-squares estimate by nonlinear least squares on the
        one-step prediction error (see the module docstring).

    Returns
    -------
    RegionModel

    Raises
    ------
    ValueError
        On bad shapes, NaN inputs, or data that do not determine the rates (rank-deficient).
    """
    if not isinstance(structure, RegionStructure):
        raise ValueError("structure must be a RegionStructure")
    p, m, ne = structure.n_regions, structure.n_inputs, len(structure.exogenous)
    fits = _as_fits(fits, p)
    lane = _positive_vector(lane_km, p, "lane_km")
    unom = _positive_vector(u_nominal, m, "u_nominal") if m else np.zeros(0)
    trajs = _trajectories(u, d, y, m, ne, p)
    pairs = structure.pairs
    # sample transitions (n_k, u_k, d_k) -> n_{k+1}, with y_k at the end of sample k
    N0, N1, U, Dd = [], [], [], []
    for uk, dk, yk in trajs:
        ok = np.isfinite(yk).all(1)
        sel = ok[:-1] & ok[1:]
        N0.append(yk[:-1][sel] * lane)
        N1.append(yk[1:][sel] * lane)
        U.append(uk[1:][sel])
        Dd.append(dk[1:][sel])
    N0, N1, U, Dd = (np.concatenate(v) for v in (N0, N1, U, Dd))
    K = N0.shape[0]
    if K < len(pairs):
        raise ValueError(f"too few valid sample pairs ({K}) to estimate {len(pairs)} rates")
    dt_h = float(dt) / 3600.0
    E = np.zeros((p, ne))
    for e, (i, _) in enumerate(structure.exogenous):
        E[i, e] = 1.0

    def prod(nacc):
        return np.column_stack([lane[i] * fits[i](np.maximum(nacc[:, i] / lane[i], 0.0)) for i in range(p)])

    Pbar = 0.5 * (prod(N0) + prod(N1))
    lhs = (N1 - N0) / dt_h - Dd @ E.T                    # (K, p)
    Phi = np.zeros((K, p, len(pairs)))
    for c, (i, j) in enumerate(pairs):
        if i == j:
            Phi[:, i, c] -= Pbar[:, i]
        else:
            g = structure.transfers[(i, j)]
            gate = np.ones(K) if g is None else U[:, g] / unom[g]
            Phi[:, i, c] -= Pbar[:, i] * gate
            Phi[:, j, c] += Pbar[:, i] * gate
    # equal weight per density unit (veh/km per lane)
    wts = (1.0 / lane)[None, :, None]
    Amat = (Phi * wts).reshape(K * p, len(pairs))
    bvec = (lhs * wts[..., 0]).reshape(-1)
    scale = np.linalg.norm(Amat, axis=0)
    if np.linalg.matrix_rank(Amat / np.where(scale > 0, scale, 1.0)) < len(pairs) or (scale == 0).any():
        raise ValueError("the data do not determine the rates (rank-deficient regression: "
                         "too little production or excitation in some region)")
    a0 = nnls(Amat / scale, bvec)[0] / scale
    logger.info("region model: linear least-squares rates %s", dict(zip(pairs, np.round(a0, 5))))
    sub = max(1, int(math.ceil(float(dt) / 6.0 - 1e-9))) if substeps is None else substeps
    a = a0
    if refine:
        Fa = _step_function(fits, lane, float(dt), structure, unom, None, int(sub))
        Fm = Fa.map(K)
        asym = ca.SX.sym("a", len(pairs))
        pred = Fm(N0.T, U.T, Dd.T, ca.repmat(asym, 1, K))
        res = ca.vec((pred - N1.T) / ca.repmat(ca.DM(lane), 1, K))
        rf = ca.Function("res", [asym], [res, ca.jacobian(res, asym)])

        def fun(av):
            return np.asarray(rf(av)[0], dtype=float).reshape(-1)

        def jac(av):
            return np.asarray(rf(av)[1], dtype=float)

        x0 = np.maximum(a0, 1e-6 * max(a0.max(), 1e-3))
        sol = least_squares(fun, x0, jac=jac, bounds=(0.0, np.inf), x_scale=np.abs(x0) + 1e-9, method="trf",
                            xtol=1e-12, ftol=1e-12, gtol=1e-12)
        if sol.success and np.isfinite(sol.x).all():
            a = sol.x
        else:
            logger.warning("region model: nonlinear refinement failed (%s); keeping the linear estimate",
                           sol.message)
        logger.info("region model: refined rates %s (rms residual %.3g veh/km)", dict(zip(pairs, np.round(a, 5))),
                    float(np.sqrt(np.mean(fun(a) ** 2))))
    rates = np.zeros((p, p))
    for c, pr in enumerate(pairs):
        rates[pr] = a[c]
    return RegionModel(fits, lane, dt, structure, unom, rates, substeps=sub)
