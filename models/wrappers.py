"""Plant wrappers that change what a controller sees, not how the plant works."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .base import Plant, as_vector

__all__ = ["GroupedPlant"]


class GroupedPlant(Plant):
    """A plant whose chosen inputs are shared by groups, and whose exogenous inputs are a subset.

    Group ``k``'s single input is the mean of its members (e.g. one green ratio for
    all boundary lights): each member gets the group value plus its own offset from
    the group's nominal mean, clipped to its bounds, so that the group's nominal
    input gives every member exactly its own nominal value. Inputs in no group are
    held at their nominal value. Only the exogenous inputs listed in ``exogenous``
    are passed on (e.g. the demand entries that are not identically zero); the
    same selection applies to :meth:`measured_exogenous`, :meth:`backlog` and
    :meth:`forecast`. The life-cycle methods (``reset``, ``step``, ``done``,
    ``finish``, ``metrics``, ``close``) and the road sensors (``road_data``) delegate
    to the wrapped plant explicitly, with one signature for every backend; other
    attributes (``history``, ``lane_km`` ...) through ``__getattr__``.

    Parameters
    ----------
    plant : Plant
        The wrapped plant; it keeps running the simulation.
    groups : dict
        Group name -> sequence of input indices (or names) of ``plant``.
    exogenous : sequence of int or str, optional
        Exogenous inputs of ``plant`` to keep (indices into its exogenous inputs,
        or names); all by default.
    """

    def __init__(self, plant: Plant, groups: dict, exogenous: Sequence | None = None):
        self.plant = plant
        names = list(plant.input_names)
        self._groups = []
        used = set()
        for gname, members in groups.items():
            idx = [names.index(x) if isinstance(x, str) else int(x) for x in members]
            if not idx or any(i < 0 or i >= len(names) for i in idx):
                raise ValueError(f"group {gname!r} must list inputs of the plant, got {members!r}")
            if used & set(idx):
                raise ValueError(f"group {gname!r} overlaps another group")
            used |= set(idx)
            self._groups.append(np.array(idx))
        exo_names = list(plant.exogenous_names)
        if exogenous is None:
            self._exo = np.arange(len(exo_names))
        else:
            self._exo = np.array([exo_names.index(x) if isinstance(x, str) else int(x) for x in exogenous], dtype=int)
        self.input_names = tuple(groups)
        self.exogenous_names = tuple(exo_names[i] for i in self._exo)
        self.output_names = plant.output_names
        self.input_units = tuple(plant.input_units[g[0]] for g in self._groups) if plant.input_units else ()
        self.exogenous_units = tuple(plant.exogenous_units[i] for i in self._exo) if plant.exogenous_units else ()
        self.output_units = plant.output_units
        self.dt = plant.dt
        self.hold = plant.hold
        lo, hi = (np.asarray(v, dtype=float) for v in (plant.u_min, plant.u_max))
        self.u_min = np.array([lo[g].max() for g in self._groups])
        self.u_max = np.array([hi[g].min() for g in self._groups])

    @property
    def members(self) -> dict:
        """Group name -> the names of the wrapped plant's inputs in it (e.g. ``"boundary"`` -> the gates)."""
        names = list(self.plant.input_names)
        return {g: tuple(names[i] for i in idx) for g, idx in zip(self.input_names, self._groups)}

    @property
    def u_nominal(self) -> np.ndarray:
        """Mean nominal input of each group (read from the plant: it may change on reset)."""
        nom = np.asarray(self.plant.u_nominal, dtype=float)
        return np.array([nom[g].mean() for g in self._groups])

    def expand(self, u) -> np.ndarray:
        """The wrapped plant's input vector for grouped inputs ``u``."""
        u = as_vector(u, self.n_inputs, "u")
        nom = np.asarray(self.plant.u_nominal, dtype=float)
        full = nom.copy()
        for val, g in zip(u, self._groups):
            full[g] = val + (nom[g] - nom[g].mean())
        return np.clip(full, self.plant.u_min, self.plant.u_max)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset the wrapped plant; see its ``reset``."""
        return self.plant.reset(seed)

    def step(self, u: Sequence[float]) -> np.ndarray:
        """Step the wrapped plant with the group inputs ``u`` expanded (:meth:`expand`)."""
        return self.plant.step(self.expand(self.check_input(u)))

    def exogenous(self) -> np.ndarray:
        """The wrapped plant's exogenous inputs of the coming sample, the kept ones only."""
        return np.asarray(self.plant.exogenous(), dtype=float)[self._exo]

    def measured_exogenous(self) -> np.ndarray:
        """The wrapped plant's measured exogenous inputs of the last sample, the kept ones only."""
        return np.asarray(self.plant.measured_exogenous(), dtype=float)[self._exo]

    def backlog(self) -> np.ndarray:
        """The wrapped plant's backlog per exogenous input, the kept ones only."""
        return np.asarray(self.plant.backlog(), dtype=float)[self._exo]

    def forecast(self, horizon: int) -> np.ndarray:
        """The wrapped plant's forecast, ``(horizon, n_exogenous)``, the kept inputs only."""
        return np.asarray(self.plant.forecast(horizon), dtype=float)[:, self._exo]

    def done(self) -> bool:
        """Whether the wrapped plant's run can end (its ``done()``)."""
        return bool(self.plant.done())

    @property
    def regions_without_sensors(self) -> list:
        """The wrapped plant's regions without a working sensor during the run."""
        return list(getattr(self.plant, "regions_without_sensors", []))

    def metrics(self) -> dict:
        """The wrapped plant's metrics."""
        return self.plant.metrics()

    def finish(self, cap: float | None = None) -> dict:
        """Run the wrapped plant on until it is empty or ``cap``, and return its metrics.

        Parameters
        ----------
        cap : float, optional
            Simulation time (s) at which to stop at the latest; None: the wrapped plant's own
            cap. A cap at or before the present time ends the run where it is.

        Returns
        -------
        dict
            The wrapped plant's metrics at the end.
        """
        return self.plant.finish(cap)

    def road_data(self) -> dict:
        """The wrapped plant's road sensors, time-major.

        Returns
        -------
        dict
            ``density`` and ``flow`` (T, n), ``region`` (n,) the region of each column and
            ``lane_km`` (n,) its lane-kilometres: a column per road (SUMO) or per region (MFD).
        """
        return self.plant.road_data()

    def close(self) -> None:
        """Close the wrapped plant."""
        self.plant.close()

    def __getattr__(self, name):
        # history(), lane_km ... of the wrapped plant
        if name == "plant":
            raise AttributeError(name)
        return getattr(self.plant, name)
