"""Does a gate meter? Its measured response to its own green ratio, and the region's to the gates.

Perimeter control assumes two things of the lights it re-times: that more green at a gate lets
more vehicles into the protected region, and that letting more in raises the region's density.
Neither holds at every junction. A light whose re-timed stage serves the roads leaving the region
as much as those entering it meters nothing; at multi-stage junctions the stage that lets traffic
in may also discharge the region's own queues, so that more green *lowers* the density. Both are
measured here from an excitation run in which every light draws its own random ratio, time-major:

* :func:`metering_gains`: per gate, the least-squares slope of the net flow into the region over
  its links (vehicles in minus vehicles out, veh/h) on its own green ratio, the other gates' mean
  ratio a second regressor, with its standard error. A gate *meters* when the slope is positive
  by more than ``z`` standard errors.
* :func:`density_gain`: the effect of the gates' mean ratio on the region's density, from
  ``y(k+1) = a y(k) + b u(k) + c d(k) + e`` (a first-order ARX model fitted by least squares):
  its static gain ``b / (1 - a)`` with a standard error (delta method). Feedback gating assumes
  it is positive.
* :func:`input_gains`: the same model for every chosen input and every region, the other inputs
  (and the exogenous ones) as regressors: which way the data say each input moves each region's
  density, and whether they say it at all. A data-driven controller learns its lever from these
  data; where no sign is identified, its moves of that input are a guess that can change from one
  data set to the next.

These are plain regressions on measured data: no plant, no network (the flows over each gate's
links come from :func:`models.city.gate_roads` and SUMO's ``edgeData``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .hankel import as_trajectory

__all__ = ["MeteringGains", "DensityGain", "metering_gains", "density_gain", "input_gains"]


def _ols(X: np.ndarray, y: np.ndarray) -> tuple:
    """Least-squares coefficients and their covariance (homoscedastic residuals)."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    dof = X.shape[0] - X.shape[1]
    resid = y - X @ coef
    sigma2 = float(resid @ resid) / dof
    return coef, sigma2 * np.linalg.pinv(X.T @ X)


@dataclass
class MeteringGains:
    """Per gate, the slope of its net inflow on its own green ratio (:func:`metering_gains`)."""

    names: list
    """The gates, in column order."""
    gain: np.ndarray
    """Slope (veh/h of net inflow per unit of green ratio), ``(n,)``."""
    se: np.ndarray
    """Standard error of each slope, ``(n,)``."""
    mean_flow: np.ndarray
    """Mean net inflow over the gate (veh/h), ``(n,)``."""
    z: float
    """Standard errors by which a slope must be positive for the gate to meter."""
    samples: int
    """Samples the slopes were fitted on."""

    @property
    def metering(self) -> np.ndarray:
        """Whether each gate meters: ``gain > z * se``."""
        return self.gain > self.z * self.se

    def non_metering(self) -> list:
        """The gates whose slope is not significantly positive."""
        return [n for n, ok in zip(self.names, self.metering) if not ok]

    def as_dict(self) -> dict:
        """JSON-ready: one entry per gate, and the gates that do not meter."""
        return {"z": self.z, "samples": self.samples,
                "gates": {n: {"gain_veh_h": float(g), "se_veh_h": float(s), "mean_net_inflow_veh_h": float(q),
                              "meters": bool(m)}
                          for n, g, s, q, m in zip(self.names, self.gain, self.se, self.mean_flow, self.metering)},
                "non_metering": self.non_metering()}


@dataclass
class DensityGain:
    """The region's density response to the gates' mean ratio (:func:`density_gain`)."""

    one_step: float
    """``b``: density change (veh/km) one sample after a unit change of the mean ratio."""
    pole: float
    """``a``, the density's own coefficient."""
    static: float
    """``b / (1 - a)`` (NaN when ``a >= 1``): the steady-state change (veh/km) per unit ratio."""
    se: float
    """Standard error of :attr:`static` (delta method; NaN when ``a >= 1``)."""
    samples: int
    """Samples the model was fitted on."""
    one_step_se: float = float("nan")
    """Standard error of :attr:`one_step`."""

    def sign(self, z: float = 2.0) -> int:
        """+1 (opening the gates raises the density), -1 (it lowers it) or 0 (not significant at ``z``)."""
        return _sign(self.static, self.se, z)

    def one_step_sign(self, z: float = 2.0) -> int:
        """:meth:`sign` of :attr:`one_step`: defined also where the density does not settle (``a >= 1``)."""
        return _sign(self.one_step, self.one_step_se, z)

    def as_dict(self, z: float = 2.0) -> dict:
        """JSON-ready, :meth:`sign` and :meth:`one_step_sign` at ``z`` (``static``, ``se`` None when ``a >= 1``)."""
        def finite(v):
            return float(v) if np.isfinite(v) else None
        return {"static_veh_km": finite(self.static), "se_veh_km": finite(self.se), "one_step_veh_km": self.one_step,
                "one_step_se_veh_km": finite(self.one_step_se), "pole": self.pole, "samples": self.samples,
                "sign": self.sign(z), "one_step_sign": self.one_step_sign(z)}


def _sign(value: float, se: float, z: float) -> int:
    """+1 or -1 where ``value`` is more than ``z`` standard errors from zero, else 0 (also for NaN)."""
    if value > z * se:
        return 1
    if value < -z * se:
        return -1
    return 0


def metering_gains(u: ArrayLike, q: ArrayLike, names=None, z: float = 2.0) -> MeteringGains:
    """Slope of each gate's net inflow on its own green ratio.

    Parameters
    ----------
    u : array_like
        Green ratio of each gate over each sample, ``(T, n)``, each with a part drawn
        independently per gate, so that each slope is the gate's own effect (with two gates or
        more, the others' mean ratio is a regressor too: a common part takes its effect).
    q : array_like
        Net flow into the region over each gate's links in the same samples (veh/h), ``(T, n)``.
    names : sequence of str, optional
        The gates (default ``gate_0`` ...).
    z : float
        A gate meters when its slope exceeds ``z`` standard errors (default 2).

    Returns
    -------
    MeteringGains

    Raises
    ------
    ValueError
        If the shapes differ, a value is not finite, there are fewer than 4 samples, or a gate's
        ratio never varies (its slope cannot be measured).
    """
    u, q = as_trajectory(u, "u"), as_trajectory(q, "q")
    if u.shape != q.shape:
        raise ValueError(f"u {u.shape} and q {q.shape} must have the same shape (T, n_gates)")
    T, n = u.shape
    if T < 4:
        raise ValueError(f"need at least 4 samples to fit a slope with its error, got {T}")
    names = [f"gate_{i}" for i in range(n)] if names is None else list(names)
    if len(names) != n:
        raise ValueError(f"{len(names)} names for {n} gates")
    if not z >= 0:
        raise ValueError(f"z must be >= 0, got {z!r}")
    gain, se = np.zeros(n), np.zeros(n)
    for j in range(n):
        if np.ptp(u[:, j]) <= 1e-12:
            raise ValueError(f"the ratio of gate {names[j]!r} never varies: its slope cannot be measured")
        cols = [np.ones(T), u[:, j]]
        if n > 1:
            rest = np.delete(u, j, axis=1).mean(axis=1)
            if np.ptp(rest) > 1e-12:
                cols.append(rest)
        X = np.column_stack(cols)
        if np.linalg.matrix_rank(X) < X.shape[1] or T <= X.shape[1]:
            raise ValueError(f"the ratio of gate {names[j]!r} moves with the others': its own slope cannot be "
                             f"measured (draw part of each gate's ratio independently)")
        coef, cov = _ols(X, q[:, j])
        gain[j], se[j] = coef[1], np.sqrt(max(cov[1, 1], 0.0))
    return MeteringGains(names, gain, se, q.mean(axis=0), float(z), T)


def density_gain(y: ArrayLike, u: ArrayLike, d: ArrayLike | None = None, runs=None) -> DensityGain:
    """Static effect of the gates' mean ratio on a region's density (first-order ARX).

    Parameters
    ----------
    y : array_like
        The region's density over each sample (veh/km), ``(T,)`` or ``(T, 1)``.
    u : array_like
        The gates' mean green ratio over the same samples, ``(T,)`` or ``(T, 1)``.
    d : array_like, optional
        Exogenous inputs over the same samples (e.g. the demand), ``(T, p)``: regressors too.
    runs : sequence of int, optional
        Samples per run when several runs are stacked (no regression pair spans two runs);
        default one run.

    Returns
    -------
    DensityGain

    Raises
    ------
    ValueError
        On a shape mismatch, non-finite values, ``runs`` not summing to ``T``, or fewer
        regression pairs than three more than the regressors.
    """
    y, u = as_trajectory(y, "y", n_signals=1), as_trajectory(u, "u", n_signals=1)
    T = len(y)
    d = np.zeros((T, 0)) if d is None else as_trajectory(d, "d")
    if len(u) != T or len(d) != T:
        raise ValueError(f"y, u and d must have the same length, got {T}, {len(u)}, {len(d)}")
    runs = [T] if runs is None else [int(r) for r in runs]
    if sum(runs) != T or min(runs) < 1:
        raise ValueError(f"runs {runs} must be positive and sum to the {T} samples")
    rows, target = [], []
    start = 0
    for r in runs:
        for k in range(start, start + r - 1):
            rows.append(np.concatenate([[y[k, 0], u[k, 0]], d[k], [1.0]]))
            target.append(y[k + 1, 0])
        start += r
    X, t = np.array(rows), np.array(target)
    if len(X) < X.shape[1] + 3:
        raise ValueError(f"{len(X)} regression pairs are too few for {X.shape[1]} regressors")
    coef, cov = _ols(X, t)
    a, b = float(coef[0]), float(coef[1])
    se_b = float(np.sqrt(max(cov[1, 1], 0.0)))
    if a >= 1.0:
        return DensityGain(b, a, float("nan"), float("nan"), len(X), se_b)
    jac = np.array([b / (1.0 - a) ** 2, 1.0 / (1.0 - a)])  # d static / d (a, b)
    se = float(np.sqrt(max(jac @ cov[:2, :2] @ jac, 0.0)))
    return DensityGain(b, a, b / (1.0 - a), se, len(X), se_b)


def input_gains(u: ArrayLike, y: ArrayLike, n_inputs: int, runs=None, input_names=None,
                output_names=None) -> dict:
    """Effect of each chosen input on each output, one sample on and static (:func:`density_gain` per pair).

    Each pair's model is ``y_j(k+1) = a y_j(k) + b u_i(k) + c' w(k) + e``, with ``w`` every other
    column of ``u`` (the other chosen inputs and the exogenous ones) as regressors.

    Parameters
    ----------
    u : array_like
        Inputs, ``(T, m)``: the ``n_inputs`` chosen ones first, then any exogenous ones.
    y : array_like
        Outputs, ``(T, p)`` (e.g. the regions' densities).
    n_inputs : int
        How many of ``u``'s columns are chosen inputs (1..m).
    runs : sequence of int, optional
        Samples per run when several runs are stacked (:func:`density_gain`).
    input_names, output_names : sequence of str, optional
        Names of the chosen inputs and of the outputs; default ``"u0"``, ``"y0"``, ...

    Returns
    -------
    dict
        Input name -> output name -> :class:`DensityGain`.

    Raises
    ------
    ValueError
        On a shape mismatch, non-finite values, names of the wrong count, ``n_inputs`` out of
        range, or too few samples (:func:`density_gain`).
    """
    u, y = as_trajectory(u, "u"), as_trajectory(y, "y")
    if len(u) != len(y):
        raise ValueError(f"u and y must have the same length, got {len(u)} and {len(y)}")
    m, p = u.shape[1], y.shape[1]
    if not (isinstance(n_inputs, (int, np.integer)) and 1 <= n_inputs <= m):
        raise ValueError(f"n_inputs must be an integer in 1..{m} (the columns of u), got {n_inputs!r}")
    ins = [f"u{i}" for i in range(n_inputs)] if input_names is None else [str(v) for v in input_names]
    outs = [f"y{j}" for j in range(p)] if output_names is None else [str(v) for v in output_names]
    if len(ins) != n_inputs or len(outs) != p:
        raise ValueError(f"{len(ins)} input names for {n_inputs} inputs, {len(outs)} output names for {p} outputs")
    return {ins[i]: {outs[j]: density_gain(y[:, j], u[:, i], np.delete(u, i, axis=1), runs) for j in range(p)}
            for i in range(n_inputs)}
