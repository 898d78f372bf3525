"""The plant interface shared by every backend (SUMO, MFD regions, LTI).

A plant is a discrete-time system sampled every ``dt`` seconds. Its full input
vector is ``u = (chosen inputs, exogenous inputs)``: the first ``n_inputs``
entries are set by a controller (e.g. green ratios), the last ``n_exogenous``
are measured but not chosen (e.g. the region-to-region demand). Its output is
``y`` with ``n_outputs`` entries (e.g. mean region densities).

Arrays are time-major: a trajectory of ``T`` samples of ``q`` signals is
shaped ``(T, q)``.

The life cycle is::

    y0 = plant.reset(seed=0)          # start a run, deterministic for a seed
    d = plant.exogenous()             # exogenous inputs over the coming step
    dhat = plant.forecast(horizon)    # forecast of them, (horizon, n_exogenous)
    y = plant.step(u_chosen)          # apply chosen inputs for one step
    dm = plant.measured_exogenous()   # exogenous inputs that acted over that step
    q = plant.backlog()               # vehicles waiting to enter, per exogenous input
    ...
    plant.done()                      # True once the demand is released and the network empty
    m = plant.metrics()               # run metrics (dict), after or during a run
    plant.close()                     # release resources (also a context manager)

Outputs are never NaN: a region without a working sensor returns its last
valid value (0 before any), see :meth:`Plant._fill_missing`.
"""
from __future__ import annotations

import abc
import logging
from typing import Sequence

import numpy as np

from identification.validation import as_vector  # noqa: F401 (re-exported for compatibility)

__all__ = ["Plant", "PlantError", "as_vector", "EXOGENOUS_MODES", "check_exogenous_mode",
           "draw_failed_sensors", "inflow_forecast"]

logger = logging.getLogger(__name__)

#: What :meth:`Plant.measured_exogenous` reports for the traffic plants: ``"inflow"`` (the
#: flow that actually entered the network) or ``"schedule"`` (the scheduled demand).
EXOGENOUS_MODES = ("inflow", "schedule")

#: Backlog (vehicles) above which an exogenous input counts as queued in :func:`inflow_forecast`.
BACKLOG_TOL = 1e-9


class PlantError(RuntimeError):
    """A plant failed during a run (e.g. the simulator reported an error)."""


def check_exogenous_mode(mode: str) -> str:
    """Validate an ``exogenous_mode`` option.

    Parameters
    ----------
    mode : str
        One of :data:`EXOGENOUS_MODES`.

    Returns
    -------
    str
        ``mode``.

    Raises
    ------
    ValueError
        If ``mode`` is not one of :data:`EXOGENOUS_MODES`.
    """
    if mode not in EXOGENOUS_MODES:
        raise ValueError(f"exogenous_mode must be one of {EXOGENOUS_MODES}, got {mode!r}")
    return mode


def draw_failed_sensors(n_sensors: int, fraction: float, seed: int | None) -> np.ndarray:
    """Indices of the sensors that fail for a whole run: a fraction drawn from a seed.

    Parameters
    ----------
    n_sensors : int
        Number of sensors.
    fraction : float
        Share of them that fails, in ``[0, 1)``; ``round(fraction * n_sensors)`` fail.
    seed : int or None
        Seed of ``numpy.random.default_rng`` (the same seed fails the same sensors).

    Returns
    -------
    numpy.ndarray
        Indices of the failed sensors, drawn without replacement (int, unsorted).

    Raises
    ------
    ValueError
        If ``fraction`` is outside ``[0, 1)``.
    """
    frac = float(fraction)
    if not 0.0 <= frac < 1.0:
        raise ValueError(f"sensor failure fraction must be in [0, 1), got {frac}")
    rng = np.random.default_rng(seed)
    return rng.choice(int(n_sensors), int(round(frac * n_sensors)), replace=False)


def inflow_forecast(schedule: np.ndarray, backlog: np.ndarray, inflow: np.ndarray,
                    bias) -> np.ndarray:
    """Exogenous forecast of the ``"inflow"`` mode: the schedule, raised where a queue waits.

    For an input with a backlog (vehicles due but not yet entered, above
    :data:`BACKLOG_TOL`) every sample of the forecast is
    ``max(schedule, last measured inflow)``: the queue keeps entering at the
    rate it did. Other inputs keep the schedule. The result is multiplied by
    ``bias``.

    Parameters
    ----------
    schedule : numpy.ndarray
        Scheduled inputs, ``(horizon, n)``.
    backlog : numpy.ndarray
        Vehicles waiting per input, ``(n,)``.
    inflow : numpy.ndarray
        Last measured inflow per input, ``(n,)``, same unit as ``schedule``.
    bias : float or numpy.ndarray
        Multiplicative forecast bias (scalar or ``(n,)``).

    Returns
    -------
    numpy.ndarray
        ``(horizon, n)``.
    """
    queued = np.asarray(backlog, dtype=float) > BACKLOG_TOL
    raised = np.where(queued, np.maximum(schedule, np.asarray(inflow, dtype=float)), schedule)
    return raised * bias


class Plant(abc.ABC):
    """Abstract discrete-time plant.

    Subclasses set the attributes below in ``__init__`` and implement
    :meth:`reset`, :meth:`step`; plants with exogenous inputs override
    :meth:`exogenous` and :meth:`forecast`.

    Attributes
    ----------
    dt : float
        Sampling time in seconds.
    input_names, exogenous_names, output_names : tuple of str
        Names of the chosen inputs, exogenous inputs and outputs.
    input_units, exogenous_units, output_units : tuple of str
        Units of each signal.
    u_min, u_max : numpy.ndarray
        Bounds of the chosen inputs, shape ``(n_inputs,)``.
    u_nominal : numpy.ndarray
        Nominal chosen input (the no-control plan), shape ``(n_inputs,)``.
    hold : int
        Number of samples a chosen input is held (the duty cycle in samples);
        1 when inputs may change every sample.
    """

    dt: float = 1.0
    input_names: tuple = ()
    exogenous_names: tuple = ()
    output_names: tuple = ()
    input_units: tuple = ()
    exogenous_units: tuple = ()
    output_units: tuple = ()
    hold: int = 1

    # -- sizes ---------------------------------------------------------
    @property
    def n_inputs(self) -> int:
        """Number of chosen inputs."""
        return len(self.input_names)

    @property
    def n_exogenous(self) -> int:
        """Number of exogenous (measured, not chosen) inputs."""
        return len(self.exogenous_names)

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return len(self.output_names)

    @property
    def exogenous_indices(self) -> tuple:
        """Indices of the exogenous inputs in the full input vector."""
        return tuple(range(self.n_inputs, self.n_inputs + self.n_exogenous))

    # -- life cycle ----------------------------------------------------
    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new run and return the initial output, shape ``(n_outputs,)``."""

    @abc.abstractmethod
    def step(self, u: Sequence[float]) -> np.ndarray:
        """Apply the chosen inputs ``u`` (``(n_inputs,)``) for one sample.

        Returns the output measured at the end of the sample, ``(n_outputs,)``.
        """

    def exogenous(self) -> np.ndarray:
        """Actual exogenous inputs over the coming sample, ``(n_exogenous,)``."""
        return np.zeros(self.n_exogenous)

    def forecast(self, horizon: int) -> np.ndarray:
        """Forecast of the exogenous inputs from the coming sample on.

        Returns an array of shape ``(horizon, n_exogenous)``.
        """
        return np.zeros((int(horizon), self.n_exogenous))

    def measured_exogenous(self) -> np.ndarray:
        """Exogenous inputs that acted over the last completed sample, as the plant observes them.

        Default: what :meth:`exogenous` returned before that sample (recorded by
        :meth:`_record_exogenous` in ``step``); zeros before any step. The traffic
        plants measure the flow that entered instead (their ``exogenous_mode``).

        Returns
        -------
        numpy.ndarray
            Shape ``(n_exogenous,)``.
        """
        last = getattr(self, "_measured_d", None)
        return np.zeros(self.n_exogenous) if last is None else np.array(last, dtype=float)

    def backlog(self) -> np.ndarray:
        """Vehicles (or units of input) due but not yet entered, per exogenous input.

        Default: zeros (the exogenous inputs act as scheduled).

        Returns
        -------
        numpy.ndarray
            Shape ``(n_exogenous,)``.
        """
        return np.zeros(self.n_exogenous)

    def done(self) -> bool:
        """Whether the run can end: the demand is all released and nothing is left in the system.

        Default: False (e.g. an LTI plant never ends by itself).

        Returns
        -------
        bool
        """
        return False

    def finish(self, cap: float | None = None) -> dict:
        """End the run: simulate on with the last inputs until the network is empty or ``cap``.

        Parameters
        ----------
        cap : float, optional
            Simulation time (s) to stop at the latest; None: the plant's own cap. A cap already
            passed stops the run where it is.

        Returns
        -------
        dict
            :meth:`metrics` at the end.

        Raises
        ------
        NotImplementedError
            For a plant without a run-out (an LTI plant has no network to empty).
        """
        raise NotImplementedError(f"{type(self).__name__} has no run-out (finish)")

    def road_data(self) -> dict:
        """Per-road (or per-region) density and flow of the run, time-major.

        Returns
        -------
        dict
            ``time`` (T,), ``density`` and ``flow`` (T, n), ``region`` (n,) the region of each
            column, ``lane_km`` (n,).

        Raises
        ------
        NotImplementedError
            For a plant without road sensors.
        """
        raise NotImplementedError(f"{type(self).__name__} has no road sensors (road_data)")

    def metrics(self) -> dict:
        """Metrics of the current or last run (backend-specific keys)."""
        return {}

    def close(self) -> None:
        """Release resources held by the plant (idempotent)."""

    # -- helpers -------------------------------------------------------
    def _record_exogenous(self, d) -> None:
        """Store the exogenous inputs of the sample being stepped (for :meth:`measured_exogenous`).

        Parameters
        ----------
        d : array_like or None
            ``(n_exogenous,)``; None forgets them (at a reset).
        """
        self._measured_d = None if d is None else np.array(d, dtype=float)

    def _reset_missing(self) -> None:
        """Forget the last valid outputs and the regions reported missing (at a reset)."""
        self._last_valid = np.zeros(self.n_outputs)
        self._missing = []

    @property
    def regions_without_sensors(self) -> list:
        """Regions (``region_names``, else output names) without a valid value during the run."""
        return list(getattr(self, "_missing", []))

    def _fill_missing(self, y: np.ndarray) -> np.ndarray:
        """Replace non-finite outputs by their last valid value (0 before any).

        The first time an output is missing in a run it is logged (one warning
        naming its region: ``region_names`` when the plant has them, else the
        output name) and recorded in :attr:`regions_without_sensors`.

        Parameters
        ----------
        y : numpy.ndarray
            Measured outputs, ``(n_outputs,)``; changed in place.

        Returns
        -------
        numpy.ndarray
            ``y``, finite.
        """
        if getattr(self, "_last_valid", None) is None:
            self._reset_missing()
        bad = ~np.isfinite(y)
        if bad.any():
            names = getattr(self, "region_names", None) or self.output_names
            for r in np.flatnonzero(bad):
                name = names[r]
                if name not in self._missing:
                    self._missing.append(name)
                    logger.warning("region %r has no working sensor: its output holds its last valid "
                                   "value (%g) while it has none", name, self._last_valid[r])
            y[bad] = self._last_valid[bad]
        self._last_valid = y.copy()
        return y

    def full_input(self, u, d=None) -> np.ndarray:
        """Concatenate chosen inputs and exogenous inputs into ``(m,)``."""
        u = as_vector(u, self.n_inputs, "u")
        d = self.exogenous() if d is None else as_vector(d, self.n_exogenous, "d")
        return np.concatenate([u, d])

    def check_input(self, u) -> np.ndarray:
        """Validate chosen inputs against shape, NaN and the bounds ``[u_min, u_max]``.

        Raises
        ------
        ValueError
            If ``u`` has the wrong shape, holds NaN/inf, or lies outside the bounds
            by more than 1e-9.
        """
        u = as_vector(u, self.n_inputs, "u")
        if not np.isfinite(u).all():
            raise ValueError("u contains inf")
        lo = getattr(self, "u_min", None)
        hi = getattr(self, "u_max", None)
        if lo is not None and np.any(u < np.asarray(lo) - 1e-9):
            i = int(np.argmax(np.asarray(lo) - u))
            raise ValueError(f"input {self.input_names[i]}={u[i]:g} below its bound {np.asarray(lo)[i]:g}")
        if hi is not None and np.any(u > np.asarray(hi) + 1e-9):
            i = int(np.argmax(u - np.asarray(hi)))
            raise ValueError(f"input {self.input_names[i]}={u[i]:g} above its bound {np.asarray(hi)[i]:g}")
        return u

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
