"""Switched DeePC: one data-driven predictor per operating regime.

A linear predictor built from every recorded window averages the regimes it saw: on a network
that is sometimes free-flowing and sometimes congested, how a region's density answers the
lights differs between the two branches of its MFD. :class:`RegimeDeePC` sorts the data's
Hankel windows (depth ``T_ini + horizon``) by a scheduling value, one output at the last sample
of each window's initial part, into the regimes that ``edges`` bound, builds one
:class:`~toolbox.deepc.DeePC` per regime from its windows alone (each window one data column),
and at each solve uses the regime of the last measured sample: the data chosen near the
operating region. Every regime keeps its own warm start; all share the cost and constraints.
"""
from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from identification.hankel import as_io_trajectories

from .deepc import DeePC
from .validation import check_int

__all__ = ["RegimeDeePC"]


class RegimeDeePC:
    """DeePC with one predictor per regime of a scheduling output.

    Parameters
    ----------
    u_data, y_data : array_like or sequence of array_like
        Recorded trajectories, ``(T, m)`` and ``(T, p)`` each, as for :class:`~toolbox.deepc.DeePC`.
    T_ini, horizon : int
        Initial window and prediction horizon (samples).
    output_index : int
        The output that schedules the regimes (e.g. the inner region's density).
    edges : sequence of float
        Increasing finite boundaries: regime 0 is ``y < edges[0]``, regime ``k`` is
        ``edges[k-1] <= y < edges[k]``, the last ``y >= edges[-1]``.
    **deepc_options
        Passed to every regime's :class:`~toolbox.deepc.DeePC` (``Q``, ``R``, bounds,
        ``lambda_g``, ``pe_check``...).

    Attributes
    ----------
    regimes : list of DeePC
        One controller per regime, in the order of ``edges``.
    columns : list of int
        Data windows (columns) of each regime.
    last_regime : int or None
        The regime of the last solve or prediction.
    T_ini, horizon, dt, m, p

    Raises
    ------
    ValueError
        Bad ``edges`` or ``output_index``, a regime with no data window, or a regime whose
        windows are too few (or not persistently exciting, with ``pe_check="error"``, the
        default of :class:`~toolbox.deepc.DeePC`), the message naming the regime and its range,
        and every error of :class:`~toolbox.deepc.DeePC`.

    Warns
    -----
    RuntimeWarning
        A regime's DeePC warnings (e.g. ``pe_check="warn"`` on data not persistently
        exciting), prefixed with the regime.
    """

    def __init__(self, u_data: ArrayLike | Sequence[ArrayLike], y_data: ArrayLike | Sequence[ArrayLike],
                 T_ini: int, horizon: int, *, output_index: int, edges: Sequence[float], **deepc_options):
        us, ys = as_io_trajectories(u_data, y_data, "u_data", "y_data")
        self.T_ini, self.horizon = check_int(T_ini, "T_ini"), check_int(horizon, "horizon")
        self.p = ys[0].shape[1]
        self.output_index = check_int(output_index, "output_index", minimum=0)
        if self.output_index >= self.p:
            raise ValueError(f"output_index must be below the {self.p} outputs, got {output_index}")
        self.edges = np.asarray(edges, dtype=float).reshape(-1)
        if self.edges.size == 0 or not np.all(np.isfinite(self.edges)) or np.any(np.diff(self.edges) <= 0):
            raise ValueError(f"edges must be increasing finite values (at least one), got {list(edges)!r}")
        L = self.T_ini + self.horizon
        windows = [[] for _ in range(self.edges.size + 1)]
        for u, y in zip(us, ys):
            for s in range(u.shape[0] - L + 1):
                windows[self.regime_of(y[s + self.T_ini - 1, self.output_index])].append((u[s:s + L], y[s:s + L]))
        self.columns = [len(w) for w in windows]
        self.regimes = []
        for k, win in enumerate(windows):
            if not win:
                raise ValueError(f"regime {k} ({self.describe(k)}) has no data window of depth {L}: the data never "
                                 f"reach it; collect data there or move the edges")
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    self.regimes.append(DeePC([w[0] for w in win], [w[1] for w in win], self.T_ini, self.horizon,
                                              **deepc_options))
            except ValueError as exc:
                raise ValueError(f"regime {k} ({self.describe(k)}, {len(win)} data windows): {exc}") from exc
            for w in caught:  # say which regime's data a warning is about (e.g. not persistently exciting)
                warnings.warn(f"regime {k} ({self.describe(k)}, {len(win)} data windows): {w.message}", w.category,
                              stacklevel=2)
        first = self.regimes[0]
        self.dt, self.m = first.dt, first.m
        self.last_regime = None
        """The regime of the last :meth:`solve` or :meth:`predict` (None before the first)."""

    def regime_of(self, value: float) -> int:
        """The regime of a scheduling value."""
        return int(np.searchsorted(self.edges, float(value), side="right"))

    def describe(self, k: int) -> str:
        """Range of regime ``k`` in words (e.g. ``"y[0] < 30"``)."""
        name = f"y[{self.output_index}]"
        if k == 0:
            return f"{name} < {self.edges[0]:g}"
        if k == self.edges.size:
            return f"{name} >= {self.edges[-1]:g}"
        return f"{self.edges[k - 1]:g} <= {name} < {self.edges[k]:g}"

    def _pick(self, y_ini) -> DeePC:
        y = np.asarray(y_ini, dtype=float)
        if y.ndim != 2 or y.shape[0] < 1 or y.shape[1] != self.p:
            raise ValueError(f"y_ini must have shape (T_ini, {self.p}), got {y.shape}")
        v = y[-1, self.output_index]
        if not np.isfinite(v):
            raise ValueError(f"the scheduling output y_ini[-1, {self.output_index}] is {v}: no regime")
        self.last_regime = self.regime_of(v)
        return self.regimes[self.last_regime]

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None):
        """Solve with the predictor of the regime of ``y_ini``'s last sample.

        Parameters are those of :meth:`toolbox.deepc.DeePC.solve`; the result is its result,
        with ``status`` prefixed by the regime (``"regime 1: ..."``).
        """
        res = self._pick(y_ini).solve(u_ini, y_ini, y_ref, u_ref=u_ref, d=d)
        res.status = f"regime {self.last_regime}: {res.status}"
        return res

    def predict(self, u_ini: ArrayLike, y_ini: ArrayLike, u: ArrayLike) -> np.ndarray:
        """The regularised prediction of the regime of ``y_ini``'s last sample (:meth:`toolbox.deepc.DeePC.predict`)."""
        return self._pick(y_ini).predict(u_ini, y_ini, u)

    def set_input_bounds(self, u_min, u_max) -> tuple:
        """Change every regime's input bounds (:meth:`toolbox.deepc.DeePC.set_input_bounds`).

        Returns the bounds before the change, ``(u_min, u_max)`` (those of the first regime; all
        regimes share them).
        """
        olds = [r.set_input_bounds(u_min, u_max) for r in self.regimes]
        return olds[0]

    def reset(self) -> None:
        """Forget every regime's warm start."""
        for r in self.regimes:
            r.reset()
