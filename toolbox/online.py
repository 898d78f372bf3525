"""DeePC with online data updates: the closed loop's own samples join the data.

:class:`OnlineDeePC` wraps a :class:`~toolbox.deepc.DeePC`. Every solve it records the samples
of the initial window it has not seen yet (the window of one solve overlaps the previous one
by ``T_ini - s`` rows when ``s`` samples were applied in between; a window that overlaps none
starts a new segment). Every ``every`` solves, once the loop's segments hold a full Hankel
depth ``T_ini + horizon`` of samples, it builds a new DeePC from the offline trajectories and
the loop's segments together (a mosaic Hankel matrix: each segment is one more trajectory), so
the data come to cover the region the loop operates in. ``keep`` bounds the loop's samples
kept (the oldest are dropped). A rebuild that fails (e.g. the new data matrix is refused) keeps
the previous controller, is logged and counted (:attr:`OnlineDeePC.rebuild_failures`); it
never stops the loop. :meth:`OnlineDeePC.reset` (called by :func:`toolbox.closed_loop` before
each run) returns to the offline data, so runs do not leak data into each other.
"""
from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .deepc import DeePC
from .monitor import window_shift
from .validation import check_int

__all__ = ["OnlineDeePC"]

log = logging.getLogger(__name__)


class OnlineDeePC:
    """DeePC whose data take in the closed loop's samples (see the module docstring).

    Parameters
    ----------
    us, ys : sequence of array_like
        The offline trajectories, as for :class:`~toolbox.deepc.DeePC` (time-major, inputs
        with the exogenous columns).
    T_ini, horizon : int
        As for :class:`~toolbox.deepc.DeePC`.
    every : int
        Solves between rebuilds (at least 1).
    keep : int, optional
        Most samples of the loop kept (the newest); None: all.
    **options
        Every other keyword of :class:`~toolbox.deepc.DeePC` (weights, bounds, regulariser,
        solver, ``exogenous``, ``hold`` ...), used for every rebuild.

    Attributes
    ----------
    controller : DeePC
        The DeePC in use.
    rebuilds, rebuild_failures : int
        Rebuilds done and failed since the last :meth:`reset`.
    """

    def __init__(self, us: Sequence[ArrayLike], ys: Sequence[ArrayLike], T_ini: int, horizon: int, *,
                 every: int = 5, keep: int | None = None, **options):
        self.every = check_int(every, "every", 1)
        self.keep = None if keep is None else check_int(keep, "keep", 1)
        self._us = [np.asarray(u, dtype=float) for u in (us if isinstance(us, (list, tuple)) else [us])]
        self._ys = [np.asarray(y, dtype=float) for y in (ys if isinstance(ys, (list, tuple)) else [ys])]
        self._options = dict(options)
        self._offline = DeePC(self._us, self._ys, T_ini, horizon, **self._options)
        self.controller = self._offline
        self.T_ini, self.horizon = self._offline.T_ini, self._offline.horizon
        self.dt, self.m, self.p = self._offline.dt, self._offline.m, self._offline.p
        self._clear()

    def __getattr__(self, name):  # the wrapped DeePC's other attributes (pe_report, predict, qp, ...)
        if name.startswith("_") or name == "controller":
            raise AttributeError(name)
        return getattr(self.controller, name)

    def _clear(self):
        self._segments: list[list[np.ndarray]] = []  # each: [u rows, y rows] of one contiguous stretch
        self._last = None  # the previous window (u, y)
        self._since = 0
        self.rebuilds = 0
        self.rebuild_failures = 0

    # -- the controller protocol ------------------------------------------------------------
    def setup(self):
        """Build the offline DeePC's solver (rebuilds build their own)."""
        self._offline.setup()
        return self

    def set_input_bounds(self, u_min, u_max) -> tuple:
        """Change the input bounds of the offline DeePC, the one in use and every later rebuild
        (:meth:`toolbox.deepc.DeePC.set_input_bounds`). Returns the bounds before the change."""
        old = self._offline.set_input_bounds(u_min, u_max)
        if self.controller is not self._offline:
            self.controller.set_input_bounds(u_min, u_max)
        self._options.update(u_min=self._offline.u_min.copy(), u_max=self._offline.u_max.copy())
        return old

    def reset(self):
        """Back to the offline data (before each closed-loop run)."""
        self.controller = self._offline
        if hasattr(self._offline, "reset"):
            self._offline.reset()
        self._clear()

    def solve(self, u_ini: ArrayLike, y_ini: ArrayLike, y_ref: ArrayLike, u_ref: ArrayLike | None = None,
              d: ArrayLike | None = None):
        """Record the window's new samples, rebuild when due, then :meth:`DeePC.solve`."""
        self._record(np.asarray(u_ini, dtype=float), np.asarray(y_ini, dtype=float))
        self._since += 1
        if self._since >= self.every and self._loop_samples() >= self.T_ini + self.horizon:
            self._rebuild()
        return self.controller.solve(u_ini, y_ini, y_ref, u_ref=u_ref, d=d)

    # -- data --------------------------------------------------------------------------------
    def _record(self, u: np.ndarray, y: np.ndarray) -> None:
        if u.ndim != 2 or y.ndim != 2 or len(u) != len(y) or not (np.isfinite(u).all() and np.isfinite(y).all()):
            return  # a malformed or non-finite window is the wrapped DeePC's to refuse; it is not data
        n = len(u)
        shift = None if self._last is None else window_shift(*self._last, u, y)
        if shift is None or shift == n:
            self._segments.append([u.copy(), y.copy()])
        elif shift > 0:
            seg = self._segments[-1]
            seg[0] = np.vstack([seg[0], u[n - shift:]])
            seg[1] = np.vstack([seg[1], y[n - shift:]])
        self._last = (u.copy(), y.copy())
        if self.keep is not None:
            while self._loop_samples() > self.keep and self._segments:
                extra = self._loop_samples() - self.keep
                first = self._segments[0]
                if len(first[0]) <= extra:
                    self._segments.pop(0)
                else:
                    first[0], first[1] = first[0][extra:], first[1][extra:]

    def _loop_samples(self) -> int:
        return sum(len(s[0]) for s in self._segments)

    def _rebuild(self) -> None:
        self._since = 0
        L = self.T_ini + self.horizon
        segs = [s for s in self._segments if len(s[0]) >= L]
        if not segs:
            return
        try:
            ctrl = DeePC(self._us + [s[0] for s in segs], self._ys + [s[1] for s in segs], self.T_ini, self.horizon,
                         **self._options)
            ctrl.setup()
        except Exception as exc:  # noqa: BLE001  (any refusal keeps the controller in use)
            self.rebuild_failures += 1
            log.warning("online DeePC: rebuild with %d loop samples failed (%s); keeping the previous data",
                        self._loop_samples(), " ".join(str(exc).split())[:200])
            return
        self.controller = ctrl
        self.rebuilds += 1
        log.debug("online DeePC: rebuilt with %d loop samples in %d segment(s)", self._loop_samples(), len(segs))
