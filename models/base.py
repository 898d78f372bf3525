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
    ...
    m = plant.metrics()               # run metrics (dict), after or during a run
    plant.close()                     # release resources (also a context manager)
"""
from __future__ import annotations

import abc
from typing import Sequence

import numpy as np

__all__ = ["Plant", "PlantError", "as_vector"]


class PlantError(RuntimeError):
    """A plant failed during a run (e.g. the simulator reported an error)."""


def as_vector(value, size: int, name: str) -> np.ndarray:
    """Validate a 1-D float vector of a given size (a scalar is broadcast).

    Parameters
    ----------
    value : array_like
        Scalar or sequence.
    size : int
        Required length.
    name : str
        Name used in error messages.

    Returns
    -------
    numpy.ndarray
        Float array of shape ``(size,)``.

    Raises
    ------
    ValueError
        If the shape is wrong or an entry is NaN.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    arr = arr.reshape(-1) if arr.ndim == 2 and 1 in arr.shape else arr
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {np.shape(value)}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    return arr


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

    def metrics(self) -> dict:
        """Metrics of the current or last run (backend-specific keys)."""
        return {}

    def close(self) -> None:
        """Release resources held by the plant (idempotent)."""

    # -- helpers -------------------------------------------------------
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
