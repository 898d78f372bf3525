"""A synthetic multi-region accumulation plant built on macroscopic fundamental diagrams.

The model follows the p-region form of Geroliminis, Haddad & Ramezani (2013),
"Optimal perimeter control for two urban regions with macroscopic fundamental
diagrams: a model predictive approach" (IEEE T-ITS 14(1)), with a receiving
capacity, origin queues and traffic-light inputs added so that it can stand in
for the SUMO plant behind the :class:`models.base.Plant` interface.

State
-----
``n[i, j]``
    Vehicles currently in region ``i`` whose destination is region ``j``
    (``n_i = sum_j n[i, j]`` is the accumulation of region ``i``).
``w[i, j]``
    Vehicles waiting at their origin in region ``i`` (bound for ``j``) because
    region ``i`` could not accept them yet (the origin queue; SUMO's
    "depart delay").

Flows (veh/h, evaluated every internal sub-step of length ``h``)
----------------------------------------------------------------
* Production ``P_i = f_i * MFD_i(n_i)`` (veh km/h), with ``f_i`` the effect of
  the region's *internal* lights (``f_i = 1`` at the fixed-time plan).
* Exit flow of stock ``(i, j)``: ``M_ij = n_ij / n_i * P_i / L_i`` with ``L_i``
  the average trip length in region ``i`` (km). For ``j == i`` it is the trip
  completion flow; for ``j != i`` the vehicles reach the boundary towards the
  next region ``k`` on a shortest path from ``i`` to ``j`` and the transfer
  flow is ``u_ik * M_ij``, where ``u_ik = mean(lambda_l / lambda_nom_l)`` over
  the lights ``l`` on boundary ``i -> k`` (1 if it has none). The MFD thus
  describes the region under its fixed-time plan, and more green on a
  boundary lets more of the vehicles arriving at it through.
* Entries from the origin queue of region ``i`` are ``w_ij / h`` (everything
  queued tries to enter).
* Receiving capacity of region ``k``:
  ``S_k = Q_k * clip((n_jam,k - n_k) / (n_jam,k - n_cr,k), 0, 1)``, further
  limited to the free space ``n_jam,k - n_k`` per sub-step. When the
  transfers and entries into ``k`` exceed ``S_k`` they are all scaled down by
  the same factor; vehicles that cannot transfer stay in ``n_ij`` (so a jam
  propagates upstream) and vehicles that cannot enter stay in ``w``.

Every flow is moved from one stock to another in the same sub-step, so the
number of vehicles is conserved to float precision:
``generated = completed + n.sum() + w.sum()``. Amounts are clipped to the stock
they leave, so accumulations never go negative.

Measured exogenous input
------------------------
:meth:`MFDRegionPlant.exogenous` is the demand of the coming sample (what is
known in advance). :meth:`MFDRegionPlant.measured_exogenous` after a step
depends on ``exogenous_mode``: ``"inflow"`` (default) gives the flow that
entered the network from the origin queues ``w`` during the last sample
(the entries ``en`` of every sub-step summed, per stock ``(i, j)``, over
``dt`` in hours, veh/h); ``"schedule"`` gives the demand of that sample. In
``"inflow"`` mode :meth:`MFDRegionPlant.forecast` raises the forecast of a
stock with a backlog (``w > 0``, :meth:`MFDRegionPlant.backlog`) to
``max(schedule, last measured inflow)`` in every sample
(:func:`models.base.inflow_forecast`).

Sensors
-------
Each region is watched by ``n_sensors`` virtual road sensors (default: one
per 0.1 lane-km, i.e. one per 100 m single-lane road, so 48 inner and 160
outer for the lattice, as the SUMO lattice's roads). Sensor ``s`` of region
``i`` reads ``rho_i * c_s`` with a fixed factor ``c_s`` (the heterogeneity
of road densities within a region), drawn once from ``sensor_seed``:
log-normal with coefficient of variation ``sensor_spread`` (default 0.6, the
spread of the time-mean road densities measured on the SUMO lattice: 0.62 /
0.72 outer / inner uncongested), rescaled to mean exactly 1 over each
region. ``sensor_failures`` fails a fraction of all sensors for the whole run
(drawn from ``sensor_seed`` as :class:`models.sumo.SumoPlant` does); the
region output is the mean of its working sensors, ``rho_i * mean(c_s)``
over them. A region whose sensors all work returns ``rho_i`` itself
(bit-identical to the model without sensors); one without a working sensor
returns its last valid value (0 before any), with one warning per run, and
is listed in ``metrics()["regions_without_sensors"]``. Measurement noise
applies on top.

Metrics
-------
Trip times, depart delay, waiting time, time loss and emissions per
completed vehicle are computed from network-wide cumulative curves and
accumulators; :mod:`models.mfd_metrics` gives the definitions.

Example
-------
>>> plant = MFDRegionPlant.lattice("congested")
>>> y = plant.reset(seed=0)
>>> for _ in range(120):
...     y = plant.step(plant.u_nominal)
>>> m = plant.finish(cap=7200)
"""
from __future__ import annotations

import logging
import math
from typing import Sequence

import numpy as np

from .base import Plant, as_vector, check_exogenous_mode, draw_failed_sensors, inflow_forecast
from .mfd_config import POLLUTANTS, EmissionFactors, Light, MFDSettings, Region  # noqa: F401 (re-exported)
from .mfd_functions import MFD, CallableMFD, CubicMFD
from .mfd_graph import free_flow_trip_time, light_incidence, region_adjacency, shortest_next_hop
from .mfd_lattice import lattice_preset, triangular_profile
from .mfd_outputs import MFDOutputs

__all__ = [
    "MFD",
    "CubicMFD",
    "CallableMFD",
    "Region",
    "Light",
    "EmissionFactors",
    "MFDSettings",
    "MFDRegionPlant",
    "triangular_profile",
]

logger = logging.getLogger(__name__)

#: Lane-km watched by one virtual road sensor by default (a 100 m single-lane road).
SENSOR_LANE_KM = 0.1


# ---------------------------------------------------------------------------
# The plant
# ---------------------------------------------------------------------------
class MFDRegionPlant(MFDOutputs, Plant):
    """p-region accumulation plant with MFD dynamics, perimeter lights and origin queues.

    See the module docstring for the equations and :mod:`models.mfd_metrics` for the
    metric definitions.

    Parameters
    ----------
    regions : sequence of Region
        The ``p`` regions, in output order.
    lights : sequence of Light
        The controlled lights, in input order.
    demand : object with ``rate(t)`` or callable
        Demand ``d_ij(t)`` (veh/h) as a ``(p, p)`` array (origin row,
        destination column), given as an object with ``rate(t)`` (e.g.
        ``models.demand.TriangularDemand``) or a callable ``t -> (p, p)``.
    neighbours : sequence of (str, str), optional
        Pairs of adjacent regions (undirected). Default: every pair of regions
        linked by a boundary light, or all pairs if there are none. Trips to
        non-adjacent regions travel along a shortest path of adjacent regions.
    settings : MFDSettings, optional
        Settings; default :class:`MFDSettings()`.
    seed : int, optional
        Default seed of :meth:`reset` (demand and measurement noise).
    name : str
        Label used in logs.
    exogenous_mode : {"inflow", "schedule"}
        What :meth:`measured_exogenous` reports and whether :meth:`forecast`
        accounts for the origin queues (module docstring).
    sensor_failures : float, optional
        Fraction in ``[0, 1)`` of the virtual road sensors that fails for the
        whole run (module docstring, "Sensors"); None or 0: none.
    sensor_seed : int
        Seed of the failed sensors and of the sensor factors.
    n_sensors : int or sequence of int, optional
        Virtual sensors per region (a scalar: every region); default
        ``max(1, round(lane_km / 0.1))`` per region.
    sensor_spread : float
        Coefficient of variation of the per-sensor factors (>= 0).
    demand_end : float, optional
        Time (s) after which the demand is zero, for :meth:`done`; default the
        demand's ``duration`` when it has one, otherwise the demand counts as
        released once its rate is zero after some vehicles were generated.

    Raises
    ------
    ValueError
        On bad sizes, duplicate or unknown names, bad bounds, a disconnected
        region graph, a demand of the wrong shape, an unknown
        ``exogenous_mode`` or bad sensor settings.
    TypeError
        If ``sensor_failures`` is not a number (the MFD plant has no named roads).
    """

    cap: float = 7200.0
    """Simulation time (s) at which :meth:`finish` stops at the latest when given no ``cap``."""

    def __init__(self, regions: Sequence[Region], lights: Sequence[Light], demand,
                 neighbours: Sequence[tuple] | None = None,
                 settings: MFDSettings | None = None, seed: int | None = None,
                 name: str = "mfd", exogenous_mode: str = "inflow",
                 sensor_failures: float | None = None, sensor_seed: int = 0,
                 n_sensors: int | Sequence[int] | None = None, sensor_spread: float = 0.6,
                 demand_end: float | None = None):
        s = settings if settings is not None else MFDSettings()
        self.settings = s
        self.name = name
        self.default_seed = seed
        self.exogenous_mode = check_exogenous_mode(exogenous_mode)
        regions = list(regions)
        lights = list(lights)
        if not regions:
            raise ValueError("need at least one region")
        self.regions = tuple(regions)
        self.lights = tuple(lights)
        p = len(regions)
        self.p = p
        names = [r.name for r in regions]
        if len(set(names)) != p:
            raise ValueError(f"duplicate region names {names}")
        self.region_names = tuple(names)
        for r in regions:
            if not isinstance(r.mfd, MFD):
                raise ValueError(f"region {r.name}: mfd must be an MFD instance")
            if not (np.isfinite(r.lane_km) and r.lane_km > 0):
                raise ValueError(f"region {r.name}: lane_km must be > 0")
            if not (np.isfinite(r.trip_length_km) and r.trip_length_km > 0):
                raise ValueError(f"region {r.name}: trip_length_km must be > 0")
            if r.receiving_capacity is not None and not (
                    np.isfinite(r.receiving_capacity) and r.receiving_capacity > 0):
                raise ValueError(f"region {r.name}: receiving_capacity must be > 0")
        for k in ("dt", "cycle", "max_substep"):
            v = getattr(s, k)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"settings.{k} must be > 0, got {v}")
        for k in ("internal_sensitivity", "two_fluid_n", "demand_noise", "measurement_noise",
                  "measurement_noise_abs", "empty_tol"):
            v = getattr(s, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"settings.{k} must be >= 0, got {v}")
        if not (np.isfinite(s.receiving_factor) and s.receiving_factor > 0):
            raise ValueError("settings.receiving_factor must be > 0")
        self._ef = s.emissions.matrix()

        # --- signals ---------------------------------------------------
        self.dt = float(s.dt)
        self.hold = max(1, int(round(s.cycle / s.dt)))
        lnames = [lt.name for lt in lights]
        if len(set(lnames)) != len(lnames):
            raise ValueError("duplicate light names")
        self.input_names = tuple(lnames)
        self.input_units = ("-",) * len(lnames)
        self.exogenous_names = tuple(f"d_{a}_{b}" for a in names for b in names)
        self.exogenous_units = ("veh/h",) * (p * p)
        self.output_names = tuple(f"rho_{a}" for a in names)
        self.output_units = ("veh/km",) * p
        m = len(lnames)
        self.u_min = as_vector(s.u_min, m, "u_min")
        self.u_max = as_vector(s.u_max, m, "u_max")
        self.u_nominal = as_vector(s.u_nominal, m, "u_nominal")
        if m and (np.any(self.u_min < 0) or np.any(self.u_max > 1) or np.any(self.u_min > self.u_max)):
            raise ValueError("need 0 <= u_min <= u_max <= 1")
        if m and (np.any(self.u_nominal < self.u_min) or np.any(self.u_nominal > self.u_max)
                  or np.any(self.u_nominal <= 0)):
            raise ValueError("u_nominal must be > 0 and within [u_min, u_max]")

        # --- topology ----------------------------------------------------
        self.adjacency = adj = region_adjacency(names, lights, neighbours)
        self._next_hop = shortest_next_hop(adj)

        # flat stock index s = i * p + j ; the target region of stock s
        i_of = np.repeat(np.arange(p), p)
        j_of = np.tile(np.arange(p), p)
        target = self._next_hop.reshape(-1)
        self._i_of, self._j_of = i_of, j_of
        self._is_transfer = i_of != j_of
        self._target_stock = target * p + j_of  # where a transfer of stock s lands
        # A: (p, p*p), region k receives transfers of stocks with target k (i != j)
        A = np.zeros((p, p * p))
        A[target[self._is_transfer], np.nonzero(self._is_transfer)[0]] = 1.0
        self._A = A
        # T: (p*p, p*p) moves transfer amounts from stock s to its target stock
        T = np.zeros((p * p, p * p))
        tr = np.nonzero(self._is_transfer)[0]
        T[self._target_stock[tr], tr] = 1.0
        self._T = T
        self._R = np.kron(np.eye(p), np.ones((1, p)))  # (p, p*p): sum over destinations
        self._RT = np.ascontiguousarray(self._R.T)     # region value -> its stocks
        self._trm = self._is_transfer.astype(float)
        self._dgm = 1.0 - self._trm
        self._nh_flat = self._next_hop.reshape(-1).copy()
        # light -> boundary / internal incidence (averaging matrices)
        self._bnd_pairs, self._Bm, self._Im = light_incidence(names, lights)
        self._has_internal = self._Im.sum(1) > 0
        # stock s uses the boundary factor of pair (i, next_hop)
        self._stock_bnd = np.full(p * p, -1)
        for b, (a, c) in enumerate(self._bnd_pairs):
            self._stock_bnd[(i_of == a) & (target == c) & self._is_transfer] = b

        # --- region parameters -------------------------------------------
        self.lane_km = np.array([r.lane_km for r in regions], dtype=float)
        self.trip_length = np.array([r.trip_length_km for r in regions], dtype=float)
        self.n_jam = np.array([r.mfd.n_jam for r in regions], dtype=float)
        self.n_critical = np.array([r.mfd.n_critical for r in regions], dtype=float)
        self.p_max = np.array([r.mfd.p_max for r in regions], dtype=float)
        self.v_free = np.array([r.mfd.v_free for r in regions], dtype=float)
        if np.any(self.n_critical >= self.n_jam):
            raise ValueError("every MFD needs n_critical < n_jam")
        self.receiving_capacity = np.array([
            r.receiving_capacity if r.receiving_capacity is not None
            else s.receiving_factor * r.mfd.p_max / r.trip_length_km for r in regions])
        self._inv_span = 1.0 / (self.n_jam - self.n_critical)
        self._tf_exp = 1.0 / (1.0 + s.two_fluid_n)
        self.rho_critical = self.n_critical / self.lane_km
        self.rho_jam = self.n_jam / self.lane_km
        cubic = all(isinstance(r.mfd, CubicMFD) for r in regions)
        self._cubic = np.array([[r.mfd.a, r.mfd.b, r.mfd.c] for r in regions]).T if cubic else None
        # free-flow trip time (h) of an OD pair along its path of regions
        self._tff = free_flow_trip_time(self._next_hop, self.trip_length, self.v_free)

        # --- demand ----------------------------------------------------------
        if hasattr(demand, "rate"):
            self._rate = demand.rate
        elif callable(demand):
            self._rate = demand
        else:
            raise ValueError("demand must have a rate(t) method or be callable")
        self.demand = demand
        r0 = np.asarray(self._rate(0.0), dtype=float)
        if r0.shape != (p, p):
            raise ValueError(f"demand rate must have shape ({p}, {p}), got {r0.shape}")
        self._set_bias(s.forecast_bias)
        end = getattr(demand, "duration", None) if demand_end is None else demand_end
        if end is not None and not np.isfinite(float(end)):
            raise ValueError(f"demand_end must be a finite time in s, got {end!r}")
        self.demand_end = None if end is None else float(end)
        self._setup_sensors(sensor_failures, sensor_seed, n_sensors, sensor_spread)

        self._nsub = max(1, int(math.ceil(self.dt / s.max_substep - 1e-9)))
        self._h = self.dt / self._nsub
        self._started = False
        self.reset(seed)

    # ------------------------------------------------------------------
    def _setup_sensors(self, failures, seed, n_sensors, spread) -> None:
        """Draw the virtual road sensors: per-sensor factors and the failed ones."""
        p = self.p
        if n_sensors is None:
            counts = np.maximum(1, np.round(self.lane_km / SENSOR_LANE_KM)).astype(int)
        else:
            try:
                raw = np.broadcast_to(np.asarray(n_sensors, dtype=float), (p,))
            except ValueError:
                raw = np.zeros(p)
            if np.any(raw < 1) or np.any(raw != np.round(raw)):
                raise ValueError(f"n_sensors must be integers >= 1 (a scalar or {p} values), got {n_sensors!r}")
            counts = raw.astype(int)
        if not (np.isfinite(spread) and spread >= 0):
            raise ValueError(f"sensor_spread must be >= 0, got {spread!r}")
        if failures is not None and (isinstance(failures, bool) or not np.isscalar(failures)):
            raise TypeError(f"sensor_failures of the MFD plant must be a fraction in [0, 1), got {failures!r}")
        self.n_sensors = counts
        self.sensor_spread = float(spread)
        self.sensor_seed = int(seed)
        region = np.repeat(np.arange(p), counts)
        sigma = math.sqrt(math.log1p(self.sensor_spread ** 2))
        c = np.random.default_rng([self.sensor_seed, 1]).lognormal(-0.5 * sigma ** 2, sigma, region.size)
        c /= (np.bincount(region, weights=c) / counts)[region]  # mean exactly 1 per region
        self.sensor_factors = c
        self.sensor_region = region
        ok = np.ones(region.size, dtype=bool)
        if failures:
            ok[draw_failed_sensors(region.size, failures, self.sensor_seed)] = False
        self.failed_sensors = frozenset(f"{self.region_names[r]}:{k - int(np.sum(counts[:r]))}"
                                        for k, r in enumerate(region) if not ok[k])
        working = np.bincount(region, weights=ok, minlength=p)
        self._sensor_partial = (working > 0) & (working < counts)
        self._sensor_none = working == 0
        self._sensor_gain = np.where(working > 0, np.bincount(region, weights=c * ok, minlength=p)
                                     / np.maximum(working, 1), np.nan)
        if self.failed_sensors:
            logger.info("%s: %d of %d virtual sensors failed", self.name, len(self.failed_sensors),
                        region.size)

    def _set_bias(self, bias) -> None:
        b = np.asarray(bias, dtype=float)
        if b.ndim == 0:
            b = np.full((self.p, self.p), float(b))
        if b.shape != (self.p, self.p) or not np.all(np.isfinite(b)) or np.any(b < 0):
            raise ValueError(f"forecast_bias must be a scalar or ({self.p}, {self.p}) array >= 0")
        self._bias = b.reshape(-1)

    @property
    def forecast_bias(self) -> np.ndarray:
        """Multiplicative forecast bias, ``(p*p,)`` (settable with a scalar or ``(p, p)``)."""
        return self._bias.copy()

    @forecast_bias.setter
    def forecast_bias(self, value) -> None:
        self._set_bias(value)

    # ------------------------------------------------------------------
    # presets
    @classmethod
    def lattice(cls, scenario: str = "uncongested", seed: int | None = None,
                exogenous_mode: str = "inflow", sensor_failures: float | None = None,
                sensor_seed: int = 0, **overrides) -> "MFDRegionPlant":
        """Two-region stand-in for the paper's lattice (``/work/shared/lattice.md``).

        Regions (in the order of ``models.networks``): ``"inner"`` (48 core
        edges of 100 m, 4.8 lane-km) and ``"outer"`` (160 edges, 16 lane-km).
        Lights ``n3_3, n4_3, n3_4, n4_4`` are internal to the inner region; the
        eight core-boundary lights ``n2_3 ... n4_5`` sit on the outer -> inner
        boundary. All trips go outer -> inner, triangular in time (peak at
        1800 s, base 800 s). Per-lane MFDs are cubics (:meth:`CubicMFD.from_shape`)
        with jam density 133.3 veh/km (7.5 m per car), critical density 0.4 of
        it (53.3 veh/km) and an effective free-flow speed of 18 km/h (signals
        and junctions included), about 430 veh/h per lane at capacity; trip
        lengths 0.6 km (outer) and 0.3 km (inner), so the free-flow trip takes
        3.0 min; receiving capacity 1.6 times the largest trip-exit flow.
        Sampling 30 s, 90 s cycle (``hold = 3``), green ratios in [0.1, 0.9],
        fixed-time plan 0.5.

        The demand peaks are network-wide rates chosen for this model (not
        the paper's per-origin figures; it is a stand-in, not a calibration).
        Measured with the fixed-time plan, after :meth:`finish` (cap 7200 s):

        * ``"uncongested"`` (peak 6000 veh/h, 667 vehicles): inner density
          at most 18.9 veh/km (critical 53.3), travel time 3.39 min, waiting
          0.20 min, time loss 0.39 min, CO2 0.21 kg per vehicle, empty at
          3600 s.
        * ``"congested"`` (peak 22000 veh/h, 2444 vehicles): the inner region
          nearly gridlocks (128.1 of 133.3 veh/km) and recovers only once the
          backlog has gone, at 5100 s; travel time 18.1 min, waiting 10.1 min,
          time loss 13.1 min, CO2 0.74 kg per vehicle. A proportional
          perimeter controller on the boundary lights (inner density held near
          0.9 critical) gives 7.1 min and 0.34 kg.

        The congested preset sits close to the edge of the gridlock basin
        (the model is bistable): with ``demand_noise=0.15`` 3 of 8 seeds
        gridlock for good (about 650-730 vehicles unfinished at 7200 s).

        Parameters
        ----------
        scenario : {"uncongested", "congested"}
            Sets the default peak demand (network-wide, veh/h): 6000 and 22000.
        seed : int, optional
            Default seed of :meth:`reset`.
        exogenous_mode : {"inflow", "schedule"}
            See :class:`MFDRegionPlant`.
        sensor_failures : float, optional
            Fraction of the 208 virtual road sensors (48 inner, 160 outer)
            that fails; see :class:`MFDRegionPlant`.
        sensor_seed : int
            Seed of the failed sensors and sensor factors.
        **overrides
            Any :class:`MFDSettings` field, or preset parameters:
            ``peak`` (veh/h), ``peak_time`` (s), ``base`` (s), ``demand``
            (replaces the triangular demand), ``v_free`` (km/h),
            ``rho_jam``, ``rho_critical`` (veh/km per lane),
            ``trip_length_inner``, ``trip_length_outer`` (km),
            ``receiving_inner``, ``receiving_outer`` (veh/h).

        Returns
        -------
        MFDRegionPlant

        Raises
        ------
        ValueError
            On an unknown scenario; ``TypeError`` on an unknown override.
        """
        return cls(**lattice_preset(scenario, **overrides), seed=seed, exogenous_mode=exogenous_mode,
                   sensor_failures=sensor_failures, sensor_seed=sensor_seed)

    # ------------------------------------------------------------------
    # life cycle
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Empty the network, rewind the clock and reseed the noise.

        Parameters
        ----------
        seed : int, optional
            Seed of the demand fluctuation and measurement noise; default the
            ``seed`` given to the constructor.

        Returns
        -------
        numpy.ndarray
            Initial output (region densities, veh/km), shape ``(p,)``.
        """
        p = self.p
        seed = self.default_seed if seed is None else seed
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._meas_rng = np.random.default_rng(None if seed is None else [seed, 1])
        self._demand_eps = np.empty(0)
        self.t = 0.0
        self.k = 0
        self.n = np.zeros((p, p))
        self.w = np.zeros((p, p))
        self._n = self.n.reshape(-1)  # flat views used by the integrator
        self._w = self.w.reshape(-1)
        self._G_run = self._A_run = self._D_run = 0.0
        self.generated = np.zeros((p, p))
        self.completed = np.zeros(p)
        self.entered = 0.0
        self._u_last = self.u_nominal.copy()
        self._cache = None  # (k, per-substep rates (nsub, p*p))
        # time series per sub-step (left values) and accumulators
        self._cG, self._cA, self._cD = [], [], []
        self._vht = np.zeros(p)
        self._vkt = np.zeros(p)
        self._loss = 0.0
        self._stop = 0.0
        self._hist_y, self._hist_rho, self._hist_phi, self._hist_u, self._hist_d = [], [], [], [], []
        self._hist_dm = []
        self._entered_last = np.zeros(p * p)
        self._inflow = np.zeros(p * p)
        self._record_exogenous(None)
        self._reset_missing()
        self._started = True
        return self._measure(self.n.sum(1) / self.lane_km)

    def _measure(self, rho: np.ndarray) -> np.ndarray:
        s = self.settings
        y = rho.copy()
        if self._sensor_partial.any():  # mean of the working sensors' readings rho * c
            y = np.where(self._sensor_partial, rho * self._sensor_gain, y)
        if self._sensor_none.any():
            y[self._sensor_none] = np.nan
        if s.measurement_noise > 0 or s.measurement_noise_abs > 0:
            e = self._meas_rng.standard_normal((2, self.p))
            y = np.maximum(y * (1.0 + s.measurement_noise * e[0]) + s.measurement_noise_abs * e[1], 0.0)
        return self._fill_missing(y)

    def _eps(self, k0: int, k1: int) -> np.ndarray:
        """Demand fluctuation factors of samples ``k0 .. k1-1``, drawn in order."""
        if self.settings.demand_noise <= 0:
            return np.ones(k1 - k0)
        if self._demand_eps.size < k1:
            extra = max(k1 - self._demand_eps.size, 256)
            self._demand_eps = np.concatenate([self._demand_eps, self._rng.standard_normal(extra)])
        return np.maximum(1.0 + self.settings.demand_noise * self._demand_eps[k0:k1], 0.0)

    def _sub_rates(self) -> np.ndarray:
        """Actual demand (veh/h) at the mid-points of the sub-steps of sample ``k``, ``(nsub, p*p)``."""
        if self._cache is not None and self._cache[0] == self.k:
            return self._cache[1]
        h = self._h
        rates = np.empty((self._nsub, self.p * self.p))
        for q in range(self._nsub):
            rates[q] = np.asarray(self._rate(self.t + (q + 0.5) * h), dtype=float).reshape(-1)
        if not np.all(np.isfinite(rates)) or np.any(rates < 0):
            raise ValueError(f"demand rate at t={self.t} is negative or not finite")
        rates *= self._eps(self.k, self.k + 1)[0]
        self._cache = (self.k, rates)
        return rates

    def exogenous(self) -> np.ndarray:
        """Actual mean demand over the coming sample (veh/h), row-major ``(p*p,)``.

        The demand generated into the origin queues (with its fluctuation), in
        either ``exogenous_mode``; what entered is :meth:`measured_exogenous`.
        """
        return self._sub_rates().mean(0)

    def measured_exogenous(self) -> np.ndarray:
        """Exogenous input that acted over the last completed sample, ``(p*p,)`` veh/h.

        ``exogenous_mode="inflow"``: the vehicles that entered the network from
        the origin queues during the sample, per stock ``(i, j)``, over ``dt``
        in hours (their sum over the run times ``dt / 3600`` is
        :attr:`entered`); ``"schedule"``: :meth:`exogenous` of that sample.
        Zeros before any step.

        Returns
        -------
        numpy.ndarray
        """
        return super().measured_exogenous()

    def backlog(self) -> np.ndarray:
        """Vehicles waiting in the origin queues ``w``, row-major ``(p*p,)``.

        Returns
        -------
        numpy.ndarray
        """
        return self._w.copy()

    def _empty(self) -> bool:
        """Fewer than ``settings.empty_tol`` vehicles in the network and origin queues."""
        return self.n.sum() + self.w.sum() < self.settings.empty_tol

    def done(self) -> bool:
        """Whether the run can end: the demand is all released and the network empty.

        Released: ``t >= demand_end``, or without a ``demand_end`` the rate is
        zero now and some vehicles were generated. Empty: the test of
        :meth:`finish` (fewer than ``settings.empty_tol`` vehicles in the
        network and the origin queues).

        Returns
        -------
        bool
        """
        if not self._empty():
            return False
        if self.demand_end is not None:
            return self.t >= self.demand_end - 1e-9
        return self.generated.sum() > 0 and float(np.sum(self._rate(self.t))) == 0.0

    def forecast(self, horizon: int) -> np.ndarray:
        """Forecast of the demand from the coming sample on, ``(horizon, p*p)`` (veh/h).

        The nominal demand (no fluctuation) averaged over each sample, times
        the forecast bias. With ``exogenous_mode="inflow"`` a stock with a
        :meth:`backlog` gets ``max(schedule, last measured inflow)`` in every
        sample instead, times the bias (:func:`models.base.inflow_forecast`).

        Parameters
        ----------
        horizon : int
            Number of samples.

        Returns
        -------
        numpy.ndarray
        """
        horizon = int(horizon)
        if horizon < 0:
            raise ValueError("horizon must be >= 0")
        nsub, h = self._nsub, self._h
        out = np.empty((horizon, self.p * self.p))
        for r in range(horizon):
            t0 = self.t + r * self.dt
            acc = 0.0
            for q in range(nsub):
                acc = acc + np.asarray(self._rate(t0 + (q + 0.5) * h), dtype=float).reshape(-1)
            out[r] = acc / nsub
        if self.exogenous_mode == "inflow":
            return inflow_forecast(out, self._w, self._inflow, self._bias)
        return out * self._bias

    def step(self, u: Sequence[float]) -> np.ndarray:
        """Apply green ratios ``u`` for one sample (``dt`` seconds).

        The hold (``self.hold``) is not enforced here; the controller keeps
        the inputs constant over a cycle.

        Parameters
        ----------
        u : array_like
            Green ratios, shape ``(n_inputs,)``, within ``[u_min, u_max]``.

        Returns
        -------
        numpy.ndarray
            Region densities (veh/km) at the end of the sample, ``(p,)``, as
            the sensors read them (module docstring); never NaN.

        Raises
        ------
        ValueError
            If ``u`` has the wrong shape, NaN/inf or is out of bounds.
        """
        u = self.check_input(u)
        d = self.exogenous()
        rates = self._sub_rates()
        self._hist_u.append(u.copy())
        self._hist_d.append(d)
        rho_sum, phi_sum = self._advance(u, rates)
        self._inflow = self._entered_last * (3600.0 / self.dt)
        self._record_exogenous(self._inflow if self.exogenous_mode == "inflow" else d)
        self._hist_dm.append(self.measured_exogenous())
        self._u_last = u
        self.k += 1
        self._cache = None
        rho = self.n.sum(1) / self.lane_km
        y = self._measure(rho)
        self._hist_y.append(y)
        self._hist_rho.append(rho_sum / self._nsub)
        self._hist_phi.append(phi_sum / self._nsub)
        return y

    # ------------------------------------------------------------------
    def _factors(self, u: np.ndarray) -> tuple:
        """Boundary factor per stock ``(p*p,)`` and internal production factor ``(p,)``."""
        p = self.p
        ratio = u / self.u_nominal
        stock_u = np.ones(p * p)
        if self._bnd_pairs:
            bf = self._Bm @ ratio
            sel = self._stock_bnd >= 0
            stock_u[sel] = bf[self._stock_bnd[sel]]
        f = np.ones(p)
        if self._has_internal.any():
            dev = (self._Im @ u - self._Im @ self.u_nominal) / 0.5
            f = np.where(self._has_internal,
                         np.maximum(0.0, 1.0 - self.settings.internal_sensitivity * dev ** 2), 1.0)
        return stock_u, f

    def _production(self, ni: np.ndarray) -> np.ndarray:
        if self._cubic is not None:
            x = np.minimum(np.maximum(ni, 0.0), self.n_jam)
            a, b, c = self._cubic
            return np.maximum(((a * x + b) * x + c) * x, 0.0)
        return np.array([r.mfd.production(v) for r, v in zip(self.regions, ni)], dtype=float)

    def _advance(self, u: np.ndarray, rates: np.ndarray) -> tuple:
        """Integrate one sample; returns sums over sub-steps of density and flow."""
        p, nsub = self.p, self._nsub
        hh = self._h / 3600.0  # sub-step in hours
        stock_u, f_int = self._factors(u)
        uh = stock_u * hh
        R, RT, A, T = self._R, self._RT, self._A, self._T
        trm, dgm, nh = self._trm, self._dgm, self._nh_flat
        invL = f_int / self.trip_length
        njam, inv_span = self.n_jam, self._inv_span
        cap_h = self.receiving_capacity * hh
        cub = self._cubic
        tiny = 1e-300
        n, w = self._n, self._w
        ni_s = np.empty((nsub, p))
        P_s = np.empty((nsub, p))
        en_a = np.empty((nsub, p * p))
        cp_a = np.empty((nsub, p * p))
        g_all = rates * hh
        for q in range(nsub):
            w += g_all[q]
            ni = R @ n
            if cub is not None:
                x = np.minimum(np.maximum(ni, 0.0), njam)
                P = np.maximum(((cub[0] * x + cub[1]) * x + cub[2]) * x, 0.0)
            else:
                P = self._production(ni)
            # amounts (veh) leaving each stock this sub-step, clipped to the stock
            out = np.minimum(n * (RT @ (P * invL / np.maximum(ni, tiny))) * uh, n)
            # receiving capacity (veh in this sub-step), limited to the free space
            space = njam - ni
            S = np.minimum(cap_h * np.minimum(np.maximum(space * inv_span, 0.0), 1.0),
                           np.maximum(space, 0.0))
            trout = out * trm
            want = A @ trout + R @ w
            scale = np.minimum(S / np.maximum(want, tiny), 1.0)
            tr = trout * scale[nh]
            comp = out * dgm
            en = w * (RT @ scale)
            n -= tr + comp
            n += T @ tr + en
            w -= en
            ni_s[q] = ni
            P_s[q] = P
            en_a[q] = en
            cp_a[q] = comp
        P_s *= f_int
        en_s = en_a.sum(1)
        cp_s = cp_a.sum(1)
        self._entered_last = en_a.sum(0)
        comp_tot = cp_a.sum(0)
        self.generated += g_all.sum(0).reshape(p, p)
        self.completed += comp_tot.reshape(p, p).diagonal()
        # cumulative curves (left values of each sub-step)
        G0 = self._G_run
        g_sub = g_all.sum(1)
        self._cG.append(G0 + np.concatenate([[0.0], np.cumsum(g_sub[:-1])]))
        self._cA.append(self._A_run + np.concatenate([[0.0], np.cumsum(en_s[:-1])]))
        self._cD.append(self._D_run + np.concatenate([[0.0], np.cumsum(cp_s[:-1])]))
        self._G_run = G0 + g_sub.sum()
        self._A_run += en_s.sum()
        self._D_run += cp_s.sum()
        self.entered = self._A_run
        # accumulators (left values)
        self._vht += ni_s.sum(0) * hh
        self._vkt += P_s.sum(0) * hh
        vrel = np.minimum(P_s / (np.maximum(ni_s, tiny) * self.v_free), 1.0)
        self._loss += float(np.sum(ni_s * (1.0 - vrel))) * hh
        self._stop += float(np.sum(ni_s * (1.0 - vrel ** self._tf_exp))) * hh
        self.t = (self.k + 1) * self.dt
        return ni_s.sum(0) / self.lane_km, P_s.sum(0) / self.lane_km

    # ------------------------------------------------------------------
    def region_flow(self) -> np.ndarray:
        """Current region flows (production / lane-km, veh/h per lane), ``(p,)``."""
        _, f_int = self._factors(self._u_last)
        return self._production(self.n.sum(1)) * f_int / self.lane_km

    def region_density(self) -> np.ndarray:
        """Current noise-free region densities (veh/km per lane), ``(p,)``."""
        return self.n.sum(1) / self.lane_km

    def __repr__(self) -> str:
        return (f"MFDRegionPlant({self.name!r}, regions={self.region_names}, "
                f"lights={self.n_inputs}, dt={self.dt:g})")
