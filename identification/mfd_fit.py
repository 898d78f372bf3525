"""Fitting a region's Macroscopic Fundamental Diagram (MFD) flow = f(density).

Per-sensor densities ``(T, s)`` [veh/km] and flows ``(T, s)`` [veh/h] are
aggregated into the region's average density/flow per time step (NaN entries,
i.e. missing sensors, are ignored), then fitted by

* ``"polynomial"`` -- ``f(rho) = sum_k c_k rho^k`` (default cubic through the
  origin, ``f(0) = 0``), linear least squares;
* ``"trapezoidal"`` (alias ``"piecewise"``) -- ``f = min(v rho, q_cap,
  w (rho_max - rho))`` clipped at 0: free-flow slope, capacity, congested branch;
* ``"triangular"`` -- the same without a capacity plateau;
* ``"binned"`` -- the mean flow in density bins; the capacity ``q_max`` is the largest bin
  mean, the *plateau* the run of adjacent bins within ``plateau_share`` of it (or, with
  ``plateau="span"``, every bin from the first to the last within it), and the
  critical density the middle of the plateau (real MFDs are often flat over a range of
  densities: the argmax of a smooth fit then sits at an arbitrary point of that range);

the piecewise-affine fits by bounded nonlinear least squares
(:func:`scipy.optimize.least_squares`, several starts).

The result (:class:`MFDFit`) gives the critical density ``rho_cr`` (argmax of
the fit; for a trapezoid, the lowest density reaching capacity), the capacity,
and the gridlock (jam) density ``rho_max`` where the fitted flow returns to zero
(flagged ``extrapolated`` if beyond the observed densities). :meth:`MFDFit.plot`
and :func:`save_mfd_plot` draw the paper's Fig. 4.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import least_squares

from .atomic import atomic_path

__all__ = ["MFDFit", "aggregate_region", "fit_mfd", "fit_regions", "save_mfd_plot", "weighted_mean"]

logger = logging.getLogger(__name__)

_METHODS = ("polynomial", "trapezoidal", "triangular", "piecewise", "binned")


def _pairs(density, flow):
    d = np.asarray(density, dtype=float)
    f = np.asarray(flow, dtype=float)
    if d.shape != f.shape:
        raise ValueError(f"density and flow must have the same shape, got {d.shape} and {f.shape}")
    if d.ndim not in (1, 2) or d.size == 0:
        raise ValueError(f"density/flow must be non-empty time-major arrays (T,) or (T, s), got shape {d.shape}")
    if np.isinf(d).any() or np.isinf(f).any():
        raise ValueError("density/flow contain inf")
    return (d[:, None], f[:, None]) if d.ndim == 1 else (d, f)


def weighted_mean(values, weights=None, valid=None) -> np.ndarray:
    """Weighted mean over the last axis of ``values``, of the valid entries only.

    The one definition of a region's aggregate of its sensors: :func:`aggregate_region` (the
    MFD fit) and :mod:`models.aggregates` (the plants' outputs) both use it.

    Parameters
    ----------
    values : array_like, shape (..., s)
        Readings of ``s`` sensors (NaN or inf: no reading).
    weights : array_like, shape (s,), optional
        Non-negative sensor weights (e.g. lane-kilometres); equal by default.
    valid : array_like of bool, shape (..., s), optional
        Entries to use; by default those with a finite reading.

    Returns
    -------
    numpy.ndarray, shape (...)
        The mean; NaN where no valid entry has a positive weight.
    """
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values) if valid is None else np.asarray(valid, dtype=bool) & np.isfinite(values)
    w = ok.astype(float) if weights is None else np.where(ok, np.asarray(weights, dtype=float), 0.0)
    total = w.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, (np.where(ok, values, 0.0) * w).sum(axis=-1) / total, np.nan)


def aggregate_region(density, flow, weights=None, min_sensors: int = 1):
    """Average the valid sensors of a region at each time step.

    Parameters
    ----------
    density : array_like
        Per-sensor densities ``(T, s)`` [veh/km]; NaN marks a missing value.
    flow : array_like
        Per-sensor flows ``(T, s)`` [veh/h]; NaN marks a missing value.
    weights : array_like, optional
        Non-negative sensor weights ``(s,)`` (e.g. lane-kilometres); equal by default.
    min_sensors : int
        Time steps with fewer valid sensors (finite density *and* flow) are dropped.

    Returns
    -------
    tuple of numpy.ndarray
        Region density and flow (:func:`weighted_mean` of the sensors valid in both), each
        ``(N,)`` with ``N <= T``.
    """
    d, f = _pairs(density, flow)
    s = d.shape[1]
    if weights is not None:
        w = np.asarray(weights, dtype=float).reshape(-1)
        if w.shape != (s,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights must be {s} finite non-negative numbers, got {weights!r}")
        weights = w
    valid = np.isfinite(d) & np.isfinite(f)
    rho, phi = weighted_mean(d, weights, valid), weighted_mean(f, weights, valid)
    keep = (valid.sum(axis=1) >= min_sensors) & np.isfinite(rho)
    return rho[keep], phi[keep]


def _trapezoid(params, rho):
    v, a, b, c = params
    q = v * a
    w = q / max(c, 1e-12)
    return np.maximum(np.minimum(np.minimum(v * rho, q), w * (a + b + c - rho)), 0.0)


@dataclass
class MFDFit:
    """A fitted MFD of one region.

    Attributes
    ----------
    method : str
        ``"polynomial"``, ``"trapezoidal"`` or ``"triangular"``.
    critical_density : float
        Density maximising the fitted flow on ``[0, jam_density]`` (or the data
        range if the fit never returns to zero) [veh/km].
    capacity : float
        Fitted flow at the critical density [veh/h].
    jam_density : float
        Gridlock density where the fitted flow returns to zero; NaN if the fit
        never does.
    extrapolated : bool
        True if ``jam_density`` lies beyond the largest fitted density (or is NaN).
    capacity_observed : bool
        False when the data end before the flow falls past its maximum, so that
        ``critical_density`` is not measured: for ``"binned"``, no filled bin lies past the
        plateau (the value is where the data stop, a lower bound of the real one); for the
        other methods, the critical density is above 95 % of the largest fitted density (an
        extrapolation of the curve).
    rmse : float
        Root-mean-square residual of the fit [veh/h].
    params : dict
        Fit parameters: ``coefficients`` (ascending powers) for polynomials;
        ``free_flow_speed``, ``capacity``, ``congested_speed``, ``jam_density``,
        ``critical_density_high`` (end of the plateau) for piecewise fits.
    density, flow : numpy.ndarray
        The fitted (aggregated) points.
    scatter_density, scatter_flow : numpy.ndarray
        Per-sensor points for plotting (the fitted points if none were given).
    name : str
        Region label used in plots.
    density_unit, flow_unit : str
        Units used in axis labels.
    """

    method: str
    critical_density: float
    capacity: float
    jam_density: float
    extrapolated: bool
    rmse: float
    params: dict
    density: np.ndarray = field(repr=False)
    flow: np.ndarray = field(repr=False)
    scatter_density: np.ndarray = field(repr=False)
    scatter_flow: np.ndarray = field(repr=False)
    name: str = ""
    density_unit: str = "veh/km"
    flow_unit: str = "veh/h"
    capacity_observed: bool = True

    def __call__(self, density, clip: bool = True):
        """Evaluate the fitted flow.

        Parameters
        ----------
        density : float or array_like
            Densities at which to evaluate.
        clip : bool
            Clip negative flows (outside ``[0, jam_density]`` for polynomials) to 0.

        Returns
        -------
        float or numpy.ndarray
            Flow, same shape as ``density``.
        """
        rho = np.asarray(density, dtype=float)
        if self.method == "polynomial":
            out = Polynomial(self.params["coefficients"])(rho)
        elif self.method == "binned":
            p = self.params
            xs = np.concatenate([[0.0], p["bin_centres"]])
            qs = np.concatenate([[0.0], p["bin_flow"]])
            if np.isfinite(self.jam_density) and self.jam_density > xs[-1]:
                xs, qs = np.append(xs, self.jam_density), np.append(qs, 0.0)
            out = np.interp(rho, xs, qs)
        else:
            p = self.params
            out = _trapezoid((p["free_flow_speed"], p["critical_density"],
                              p["critical_density_high"] - p["critical_density"],
                              p["jam_density"] - p["critical_density_high"]), rho)
        out = np.maximum(out, 0.0) if clip else out
        return float(out) if out.ndim == 0 else out

    def plot(self, ax=None, color: str = "tab:green", show_data: bool = True, label: str | None = None):
        """Draw the MFD like the paper's Fig. 4.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Axes to draw on; a new Agg figure is created if omitted.
        color : str
            Colour of the fitted curve.
        show_data : bool
            Draw the sensors' scatter (light grey dots).
        label : str, optional
            Legend label of the curve; default names the method.

        Returns
        -------
        matplotlib.axes.Axes
        """
        if ax is None:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(5, 3.6))
            FigureCanvasAgg(fig)
            ax = fig.add_subplot(1, 1, 1)
        if show_data:
            ax.scatter(self.scatter_density, self.scatter_flow, s=6, color="0.78", alpha=0.6,
                       linewidths=0, label="sensor data", zorder=1)
        top = np.nanmax([np.max(self.scatter_density), np.max(self.density),
                         self.jam_density if np.isfinite(self.jam_density) else 0.0])
        grid = np.linspace(0.0, top, 400)
        ax.plot(grid, self(grid), color=color, lw=2, label=label or f"MFD fit ({self.method})", zorder=3)
        ymax = max(np.max(self.scatter_flow), self.capacity) * 1.05
        ax.axvline(self.critical_density, color="0.25", ls="--", lw=1, zorder=2)
        if self.method == "binned":
            ax.axvspan(self.params["critical_density_low"], self.params["critical_density_high"],
                       color=color, alpha=0.12, lw=0, label="plateau", zorder=0)
        ax.text(self.critical_density, ymax, r"$\rho_{\mathrm{cr}}$" + f" = {self.critical_density:.1f} ",
                va="top", ha="right", rotation=90, fontsize=8,
                bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 1})
        if np.isfinite(self.jam_density):
            ax.axvline(self.jam_density, color="0.25", ls="--", lw=1, zorder=2)
            ax.text(self.jam_density, ymax, r"$\rho_{\max}$" + f" = {self.jam_density:.1f}"
                    + (" (extrap.)" if self.extrapolated else "") + " ",
                    va="top", ha="right", rotation=90, fontsize=8,
                    bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 1})
        ax.set_xlim(0.0, top * 1.02)
        ax.set_ylim(0.0, ymax * 1.08)
        ax.set_xlabel(f"density [{self.density_unit}]")
        ax.set_ylabel(f"flow [{self.flow_unit}]")
        if self.name:
            ax.set_title(self.name)
        ax.legend(loc="lower center", fontsize=7, frameon=False)
        return ax


def _fit_polynomial(rho, phi, degree, through_origin):
    scale = float(np.max(np.abs(rho))) or 1.0
    x = rho / scale
    powers = np.arange(1 if through_origin else 0, degree + 1)
    V = x[:, None] ** powers[None, :]
    if np.linalg.matrix_rank(V) < len(powers):
        raise ValueError(f"the densities take too few distinct values for a degree-{degree} polynomial")
    c = np.linalg.lstsq(V, phi, rcond=None)[0]
    coef = np.zeros(degree + 1)
    coef[powers] = c / scale ** powers
    poly = Polynomial(coef)
    rmax = float(np.max(rho))
    roots = poly.roots()
    real = np.sort(roots[np.abs(roots.imag) <= 1e-9 * max(1.0, rmax)].real)
    # critical density: argmax over [0, R], R = first zero after the flow has become positive
    pos = real[real > 1e-9 * rmax]
    jam = np.nan
    d_roots = poly.deriv().roots()
    d_real = d_roots[np.abs(d_roots.imag) <= 1e-9 * max(1.0, rmax)].real
    cands = np.concatenate([[0.0, rmax], d_real[(d_real > 0) & (d_real < rmax)]])
    rc = float(cands[np.argmax(poly(cands))])
    after = pos[pos > rc]
    if after.size:
        upper = float(after[0])  # search the whole feasible range [0, first zero]
        cands = np.concatenate([[0.0, upper], d_real[(d_real > 0) & (d_real < upper)]])
        rc = float(cands[np.argmax(poly(cands))])
        after = pos[pos > rc]
        jam = float(after[0]) if after.size else np.nan
    params = {"coefficients": coef.tolist(), "degree": int(degree), "through_origin": bool(through_origin)}
    return params, rc, float(poly(rc)), jam, poly(rho)


def _fit_piecewise(rho, phi, triangular):
    rmax = float(np.max(rho))
    low = rho <= np.quantile(rho, 0.3)
    v0 = float(np.sum(rho[low] * phi[low]) / max(np.sum(rho[low] ** 2), 1e-300))
    v0 = v0 if v0 > 0 else float(np.max(phi) / rmax)
    best = None
    for frac in (0.2, 0.35, 0.5, 0.65, 0.8):
        a0 = frac * rmax
        c0 = max(rmax - a0, 0.1 * rmax)
        x0 = np.array([v0, a0, 0.0 if triangular else 0.05 * rmax, c0])
        if triangular:
            def res(z):
                return _trapezoid((z[0], z[1], 0.0, z[2]), rho) - phi
            z0 = x0[[0, 1, 3]]
        else:
            def res(z):
                return _trapezoid(z, rho) - phi
            z0 = x0
        lb = np.full(z0.size, 0.0)
        lb[-1] = 1e-6 * rmax
        sol = least_squares(res, z0, bounds=(lb, np.inf), x_scale=np.abs(z0) + 1e-3 * rmax)
        if best is None or sol.cost < best[0]:
            best = (sol.cost, sol.x)
    z = best[1]
    v, a, b, c = (z[0], z[1], 0.0, z[2]) if triangular else tuple(z)
    q = v * a
    params = {"free_flow_speed": float(v), "capacity": float(q), "congested_speed": float(q / c),
              "critical_density": float(a), "critical_density_high": float(a + b),
              "jam_density": float(a + b + c)}
    return params, float(a), float(q), float(a + b + c), _trapezoid((v, a, b, c), rho)


def _fit_binned(rho, phi, bin_width, min_bin, share, plateau="adjacent"):
    """Binned MFD: bin means, capacity, plateau and its middle (see the module docstring)."""
    rmax = float(np.max(rho))
    width = rmax / 25.0 if bin_width is None else float(bin_width)
    if not np.isfinite(width) or width <= 0:
        raise ValueError(f"bin_width must be a positive number, got {bin_width!r}")
    if not 0 < share <= 1:
        raise ValueError(f"plateau_share must be in (0, 1], got {share!r}")
    idx = np.floor(rho / width).astype(int)
    counts = np.bincount(idx)
    sums = np.bincount(idx, weights=phi)
    keep = np.flatnonzero(counts >= min_bin)
    if keep.size < 3:
        raise ValueError(f"too few density bins with at least {min_bin} points for a binned MFD "
                         f"({keep.size} < 3; bin width {width:.3g})")
    q = sums[keep] / counts[keep]
    centres = (keep + 0.5) * width
    top = int(np.argmax(q))
    qmax = float(q[top])
    if plateau == "span":  # unimodal: a bin between two that reach the share is a dip of noise
        near = np.flatnonzero(q >= share * qmax)
        lo, hi = int(near[0]), int(near[-1])
    else:
        lo = hi = top
        while lo > 0 and keep[lo - 1] == keep[lo] - 1 and q[lo - 1] >= share * qmax:
            lo -= 1
        while hi < keep.size - 1 and keep[hi + 1] == keep[hi] + 1 and q[hi + 1] >= share * qmax:
            hi += 1
    low, high = float(keep[lo] * width), float((keep[hi] + 1) * width)
    rc = 0.5 * (low + high)
    # gridlock: a bin past the plateau whose flow has fallen to 5 % of capacity
    jam = np.nan
    past = np.flatnonzero((np.arange(keep.size) > hi) & (q <= 0.05 * qmax))
    if past.size:
        jam = float(centres[past[0]])
    params = {"bin_width": width, "bin_centres": centres.tolist(), "bin_flow": q.tolist(),
              "bin_counts": counts[keep].tolist(), "plateau_share": float(share), "plateau": plateau,
              "critical_density_low": low, "critical_density_high": high,
              "bins_past_plateau": int(keep.size - 1 - hi)}
    fitted = np.interp(rho, np.concatenate([[0.0], centres]), np.concatenate([[0.0], q]))
    return params, rc, qmax, jam, fitted


def fit_mfd(density, flow, method: str = "polynomial", degree: int = 3, through_origin: bool = True,
            aggregate: bool = True, weights=None, min_points: int | None = None, name: str = "",
            density_unit: str = "veh/km", flow_unit: str = "veh/h", bin_width: float | None = None,
            min_bin: int = 5, plateau_share: float = 0.95, plateau: str = "adjacent",
            warn_unmeasured: bool = True) -> MFDFit:
    """Fit one region's MFD.

    Parameters
    ----------
    density : array_like
        Per-sensor densities ``(T, s)`` or region densities ``(T,)`` [veh/km];
        NaN entries are ignored.
    flow : array_like
        Flows of the same shape [veh/h].
    method : {"polynomial", "trapezoidal", "triangular", "piecewise", "binned"}
        Model family (``"piecewise"`` = ``"trapezoidal"``).
    degree : int
        Polynomial degree (``>= 2``).
    through_origin : bool
        Constrain the polynomial to ``f(0) = 0`` (no constant term).
    aggregate : bool
        For ``(T, s)`` input, fit the region averages per time step
        (:func:`aggregate_region`); if False, fit all sensor points pooled.
    weights : array_like, optional
        Sensor weights for the aggregation.
    min_points : int, optional
        Required number of valid points; default ``degree + 2`` for
        polynomials, 6 for piecewise fits.
    name : str
        Region label (plot title).
    density_unit, flow_unit : str
        Units for the plot labels.
    bin_width : float, optional
        ``"binned"``: width of the density bins; default a 25th of the largest density.
    min_bin : int
        ``"binned"``: bins with fewer points are left out.
    plateau_share : float
        ``"binned"``: bins whose mean flow is at least this share of the capacity, adjacent
        to the best bin, make the plateau; the critical density is its middle.
    plateau : {"adjacent", "span"}
        ``"binned"``: which bins make the plateau. ``"adjacent"`` (default): the run of adjacent
        bins within ``plateau_share`` of the best one. ``"span"``: every bin from the first to
        the last within ``plateau_share`` of it. An MFD is unimodal, so a bin between two that
        reach capacity lies on the plateau too: a dip below the share there is noise (bins of
        few points), and ``"adjacent"`` then takes the island of the noisiest bin for the
        plateau (``docs/lattice.rst``, "The plateau of the binned MFD", has the figures).
    warn_unmeasured : bool
        Log a critical density the data do not measure (``MFDFit.capacity_observed`` False)
        as a warning (default), or at INFO level, for a region whose critical density nothing
        uses.

    Returns
    -------
    MFDFit

    Raises
    ------
    ValueError
        For an unknown method, mismatched shapes, or too few valid points.
    """
    if method not in _METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {_METHODS}")
    if plateau not in ("adjacent", "span"):
        raise ValueError(f"plateau must be 'adjacent' or 'span', got {plateau!r}")
    method = "trapezoidal" if method == "piecewise" else method
    if isinstance(degree, bool) or int(degree) != degree or degree < 2:
        raise ValueError(f"degree must be an integer >= 2, got {degree!r}")
    d, f = _pairs(density, flow)
    valid = np.isfinite(d) & np.isfinite(f)
    sd, sf = d[valid], f[valid]
    if d.shape[1] > 1 and aggregate:
        rho, phi = aggregate_region(d, f, weights)
    else:
        rho, phi = sd, sf
    need = ({"polynomial": degree + 2, "binned": 3 * min_bin}.get(method, 6) if min_points is None
            else int(min_points))
    if rho.size < need:
        raise ValueError(f"too few valid density/flow points to fit the MFD ({method}): {rho.size} < {need}")
    if np.max(rho) <= 0:
        raise ValueError("all valid densities are <= 0; cannot fit an MFD")
    if method == "polynomial":
        params, rc, cap, jam, fitted = _fit_polynomial(rho, phi, int(degree), through_origin)
    elif method == "binned":
        params, rc, cap, jam, fitted = _fit_binned(rho, phi, bin_width, int(min_bin), float(plateau_share), plateau)
    else:
        params, rc, cap, jam, fitted = _fit_piecewise(rho, phi, method == "triangular")
    extrap = bool(not np.isfinite(jam) or jam > np.max(rho))
    if not np.isfinite(jam) and method != "binned":  # bins rarely reach gridlock: expected there
        logger.warning("MFD fit %s: the fitted flow never returns to zero; jam density unknown", name or method)
    elif extrap:
        logger.info("MFD fit %s: jam density %.3g extrapolated beyond the data (max %.3g)", name or method,
                    jam, np.max(rho))
    rmse = float(np.sqrt(np.mean((fitted - phi) ** 2)))
    observed = params["bins_past_plateau"] > 0 if method == "binned" else bool(rc <= 0.95 * np.max(rho))
    level = logging.WARNING if warn_unmeasured else logging.INFO
    if not observed and method == "binned":
        logger.log(level, "MFD fit %s: the flow has not fallen past its maximum by the last density bin with %d "
                       "points (it ends at %.3g veh/km; the densest sample is %.3g): the critical density %.3g "
                       "(the middle of a plateau that reaches the last bin) is not measured, a lower bound of the "
                       "real one. Collect data at a higher demand", name or method, int(min_bin),
                       params["critical_density_high"], np.max(rho), rc)
    elif not observed:
        logger.log(level, "MFD fit %s: the data end (%.3g) before the flow falls past its maximum: the critical "
                       "density %.3g is not measured (the curve's extrapolation). Collect data at a higher demand",
                       name or method, np.max(rho), rc)
    return MFDFit(method=method, critical_density=float(rc), capacity=float(cap), jam_density=float(jam),
                  extrapolated=extrap, rmse=rmse, params=params, density=rho, flow=phi,
                  scatter_density=sd, scatter_flow=sf, name=name, density_unit=density_unit,
                  flow_unit=flow_unit, capacity_observed=observed)


def fit_regions(density, flow, regions: dict, weights=None, **kwargs) -> dict:
    """Fit the MFD of each region from the columns of per-sensor arrays.

    Parameters
    ----------
    density, flow : array_like
        Per-sensor arrays ``(T, s)``.
    regions : dict
        Region name -> sequence of sensor column indices.
    weights : array_like, optional
        Weights of all ``s`` sensors (e.g. lane-kilometres), each region aggregating its own
        columns' (:func:`aggregate_region`); equal by default.
    **kwargs
        Passed to :func:`fit_mfd` (``name`` is set to the region name).

    Returns
    -------
    dict
        Region name -> :class:`MFDFit`.
    """
    d, f = _pairs(density, flow)
    if weights is not None:
        weights = np.asarray(weights, dtype=float).reshape(-1)
        if weights.shape != (d.shape[1],):
            raise ValueError(f"weights must hold one value per sensor ({d.shape[1]}), got shape {weights.shape}")
    out = {}
    for rname, cols in regions.items():
        cols = np.asarray(cols, dtype=int).reshape(-1)
        if cols.size == 0 or cols.min() < 0 or cols.max() >= d.shape[1]:
            raise ValueError(f"region {rname!r}: sensor indices {cols.tolist()} out of range 0..{d.shape[1] - 1}")
        out[rname] = fit_mfd(d[:, cols], f[:, cols], name=str(rname),
                             weights=None if weights is None else weights[cols], **kwargs)
    return out


def save_mfd_plot(fits, path, ncols: int | None = None, dpi: int = 120) -> Path:
    """Write a PNG with one MFD panel per region, atomically.

    Parameters
    ----------
    fits : MFDFit or list of MFDFit or dict of str to MFDFit
        Fits to draw (dict keys become titles where a fit has no name).
    path : str or os.PathLike
        Target ``.png``; its directory must exist.
    ncols : int, optional
        Panels per row; default ``min(3, n)``.
    dpi : int
        Resolution.

    Returns
    -------
    pathlib.Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if isinstance(fits, MFDFit):
        items = [("", fits)]
    elif isinstance(fits, dict):
        items = list(fits.items())
    else:
        items = [("", f) for f in fits]
    if not items or not all(isinstance(f, MFDFit) for _, f in items):
        raise ValueError("fits must be a non-empty MFDFit, list of MFDFit or dict of MFDFit")
    n = len(items)
    ncols = min(3, n) if ncols is None else max(1, int(ncols))
    nrows = -(-n // ncols)
    fig = Figure(figsize=(4.8 * ncols, 3.6 * nrows))
    FigureCanvasAgg(fig)
    for k, (key, fit) in enumerate(items):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        fit.plot(ax=ax)
        if not fit.name and key:
            ax.set_title(str(key))
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    logger.info("wrote MFD plot of %d region(s) to %s", n, path)
    return path
