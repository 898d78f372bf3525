"""SUMO traffic plant: green ratios in, region densities out.

:class:`SumoPlant` wraps a SUMO run of a :class:`~models.networks.Network`
under a :class:`~models.demand.TriangularDemand` behind the
:class:`~models.base.Plant` interface. SUMO runs in process through libsumo
(default) or over TraCI, with ``--mesosim --meso-junction-control`` (without
junction control, meso ignores the lights); a user's scenario runs in its own
traffic model instead (:attr:`models.scenario.SumoScenario.traffic_model`).

Inputs
------
One green ratio ``lambda`` per controlled light (``input_names`` = light
ids): the share of the light's green time given to its primary stage, the
cycle length and the fixed phases (yellow, or without green) unchanged. The
phase classification, the choice of the primary stage (``lambda_stage``) and
the re-timing are described in :mod:`models.sumo_tls`.

Lights change only at cycle boundaries (``t = k * cycle``): ``hold = cycle /
dt`` samples; the ``u`` given to the :meth:`SumoPlant.step` that starts a cycle
is used for the whole cycle. A different ``u`` given mid-cycle is not applied
then; it is kept as pending and applied at the next cycle boundary, unless the
step starting that cycle brings a newer value (the newest value wins).

Outputs
-------
Mean density (veh/km per lane) of each region. Every road (edge) has one
"sensor" reading ``edge.getLastStepVehicleNumber(e) / (length_km * lanes)``,
sampled every ``sample_interval`` s within the sample and averaged; the
region value aggregates the roads with ``aggregate``. Roads whose sensor
failed (``sensor_failures``) return nothing and are left out, never counted
as zero; :attr:`SumoPlant.failed_sensors` lists them. A region with no working
sensor returns its last valid value (0 before any; never NaN), with one warning
per run, and is listed in ``metrics()["regions_without_sensors"]``. Note: the meso edge
getter ``getLastStepMeanSpeed`` changes the simulation's outcome in SUMO 1.28,
so it is never called; road flows come from an ``edgeData`` output instead.

Exogenous inputs
----------------
The demand matrix ``d_ij`` (veh/h) from region ``i`` to region ``j``,
flattened row-major (names ``d_<i>_<j>``). :meth:`SumoPlant.exogenous` and
the schedule part of :meth:`SumoPlant.forecast` are the scheduled demand (what
is known in advance). What :meth:`SumoPlant.measured_exogenous` reports after a
step depends on ``exogenous_mode``:

* ``"inflow"`` (default): the flow that actually entered the network over the
  last sample, per OD pair: the vehicles SUMO inserted
  (``simulation.getDepartedIDList()`` after every SUMO step, mapped to their
  origin and destination regions through the trips the plant wrote, ids
  ``t<index>``), divided by ``dt`` in hours. :meth:`SumoPlant.forecast` then
  raises the schedule of an OD pair with a backlog (vehicles due by the
  schedule but not yet inserted, :meth:`SumoPlant.backlog`) to the last
  measured inflow of that pair, for every sample (the queue keeps entering at
  the rate it did; :func:`models.base.inflow_forecast`).
* ``"schedule"``: the scheduled demand everywhere (the behaviour before the
  option existed).

A user's scenario
-----------------
``SumoPlant(network, scenario=SumoScenario.from_sumocfg(path))`` (or
:func:`models.city.scenario_plant`, which also builds the regions) runs a scenario as
its user has it (:mod:`models.scenario`): its net, route and additional files as the
configuration names them, no generated trips, its time window (the plant's time starts
at the scenario's ``begin``; ``cap`` is at most its ``end``), the demand scaled by
``demand_scale`` through SUMO's ``--scale``, the plant's options added without clashing
(:func:`models.sumo_run.scenario_command`). With the nominal (fixed) plan the plant
changes nothing in the simulation: it equals plain SUMO run on the same files with the
same seed and options (``tests/test_scenario.py``).

Its lights are taken as they run (:mod:`models.sumo_tls`): each controlled light's running
program (``trafficlight.getProgram``) is re-timed on **its own cycle**, with its own phase
structure. The sampling time ``dt`` is common: by default the longest cycle of the
controlled lights' programs (rounded up to a whole number of SUMO steps); ``hold`` is the
longest cycle in samples (1 by default). A new ratio for a light is installed at that
light's next cycle boundary (when its program next enters phase 0; the newest value given
by then wins) and read back (:func:`models.sumo_tls.check_program`: the same program
runs, with the durations set; else :class:`~models.base.PlantError`). A light whose
running program has no two green stages (:func:`models.sumo_tls.classify_phases`) or is
of a type the plant does not re-time (rail signals and crossings, NEMA) is left uncontrolled
(actuated and delay-based programs are re-timed by scaling their phase bounds with the
durations, :func:`models.sumo_tls.apply_durations`): its input is ignored, it is
listed in :attr:`SumoPlant.uncontrolled_lights` and ``metrics()["uncontrolled_lights"]``,
with a warning. If SUMO switches a light to another program during the run (a WAUT), the
plant logs a warning, records it (``metrics()["program_switches"]``) and controls the new
program from then on (or leaves the light uncontrolled if it cannot be split).

Every backend installs phase durations whose switch times are whole SUMO steps
(:func:`models.sumo_tls.step_durations`), and installs nothing when a ratio rounds to the plan
running (a ratio that rounds to a light's own plan runs that plan as it is): the ratio's
resolution is one step of the light's green. Fractional durations used to run up to a step long
each, and a light restarted at its cycle boundary lost the delays from its last phase (a yellow).
The reading and re-timing live in :mod:`models.sumo_lights` (:class:`~models.sumo_lights.LightPrograms`).

Exogenous inputs of a scenario plant: ``d_into_<region>`` (veh/h), the flow entering each
region: vehicles departing on its roads plus vehicles moving onto one of its roads from a
road outside it (through traffic included). Measured every SUMO step (departures from
``simulation.getDepartedIDList()``; crossings from the vehicles newly on the region's entry
roads, those with a predecessor outside the region, whose previous route edge is outside
it). :meth:`SumoPlant.exogenous` and the schedule of :meth:`SumoPlant.forecast` come from
the route files at free-flow travel times (:class:`models.demand.RouteDemand`); the
backlog is the scheduled entries so far minus the measured ones. For the two-region city,
``d_into_inner`` is the input the controllers see.

One simulation per process
--------------------------
libsumo runs one simulation per process. The plant whose libsumo run is open
is recorded in this module; :meth:`SumoPlant.reset` of another plant while it
runs raises :class:`~models.base.PlantError` (close the first, or use separate
processes, or ``mode="traci"``, which is not restricted). A plant whose run was
closed behind its back (e.g. ``libsumo.close()``) raises ``PlantError`` on
``step``, ``done`` and ``metrics``. Temporary run folders are removed at
:meth:`SumoPlant.close`, at exit and on SIGTERM (:mod:`models.sumo_run`).
"""
from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from models.aggregates import AGGREGATES  # noqa: F401 (re-exported)
from models.base import (Plant, PlantError, as_vector,  # noqa: F401 (as_vector re-exported)
                         check_exogenous_mode, draw_failed_sensors)
from models.demand import LATTICE_DEMAND_SCALE, RouteDemand, TriangularDemand
from models.networks import LATTICE_CYCLE, Network, lattice
from models.scenario import ScenarioError, SumoScenario
from models.sumo_exogenous import ExogenousSignals
from models.sumo_lights import CYCLE_TOL, LightPrograms  # noqa: F401 (CYCLE_TOL re-exported)
from models.sumo_outputs import RunOutputs
from models.sumo_scenario_step import ScenarioSteps
from models.sumo_run import make_temp_run_dir, remove_temp_run_dir, scenario_command
from models.sumo_session import SumoSession
from models.sumo_tls import network_cycle

__all__ = ["SumoPlant", "AGGREGATES", "MAX_SIM_SEED_OFFSET"]

MAX_SIM_SEED_OFFSET = 1_000_000_000
"""The largest ``sim_seed_offset``: a run's seed plus it stays within SUMO's 32-bit ``--seed``."""

logger = logging.getLogger(__name__)


class SumoPlant(SumoSession, ScenarioSteps, LightPrograms, ExogenousSignals, RunOutputs, Plant):
    """SUMO plant (mesoscopic, or a scenario's own model) with green-ratio inputs and region-density outputs.

    Parameters
    ----------
    network : models.networks.Network
        Network, regions and controlled lights.
    demand : models.demand.TriangularDemand, optional
        Demand; trips are drawn from it for every run with the run's seed.
        Required without a ``scenario``; must be None with one.
    dt : float, optional
        Sampling time (s); must divide ``cycle``. Default: ``cycle`` (hold 1).
        For a scenario: any multiple of the step length; default the longest
        cycle of the controlled lights (module docstring).
    cycle : float, optional
        The plant's cycle (s): it samples once per cycle (or ``cycle / dt`` times) and holds
        the green ratios over it. Default: the network's program cycle (``network.meta["cycle"]``
        or the first light's program). A static light whose program has this cycle is re-timed
        at the plant's cycle boundaries (restarted at phase 0, in step with the others); a
        light whose program has another cycle keeps its own, and an actuated one its
        actuation: both are re-timed in phase (the current phase ends when it would have,
        the new durations apply from the next). No control runs every program as loaded. With
        a scenario each light is re-timed at its own cycle boundary.
    lambda_min, lambda_max : float
        Bounds of the green ratios.
    seed : int
        Default seed of :meth:`reset` (trips and SUMO's ``--seed``).
    sim_seed_offset : int
        Added to the run's seed for SUMO's own ``--seed`` only (its random draws: each vehicle's
        speed factor, departure details, ``--scale``'s choice of vehicles); the trips stay the
        seed's. ``0``: SUMO's seed is the run's. A run with another offset is a *twin* of the
        run: the same demand, another draw of the simulator's randomness.
    cap : float
        Time (s) at which :meth:`finish` stops at the latest.
    mode : {"libsumo", "traci"}
        In-process libsumo (fast, one run per process at a time) or TraCI
        (a ``sumo`` subprocess from the eclipse-sumo wheel).
    gui : bool
        Use ``sumo-gui`` (forces ``mode="traci"``).
    aggregate : {"mean", "length_weighted"} or callable
        Region aggregate of the road densities: plain mean, lane-length
        weighted mean (= vehicles per lane-km of the region), or
        ``f(density, lane_km) -> float`` over the valid roads.
    emission_class : str
        SUMO emission class of the single car type.
    out_dir : str or pathlib.Path, optional
        Keep each run's files (trips, tripinfo, edgeData, statistics, log) in
        ``out_dir/run-<seed>-<n>``; default: a temp folder deleted at close.
    sample_interval : float
        Seconds between density samples inside a sample (divides ``dt``).
    sensor_failures : set of str or float, optional
        Failed sensors: edge ids, or a fraction in ``[0, 1)`` of the roads
        drawn with ``sensor_seed``. Failed roads are left out of the aggregate.
    sensor_seed : int
        Seed for a random fraction of failed sensors.
    lambda_stage : {"inflow", "first"}
        Which stage ``lambda`` refers to (see :mod:`models.sumo_tls`).
    lambda_nominal : float, optional
        Nominal (no-control) ratio; default the programs' own split (0.5 for
        the lattice's 42/42 s programs).
    time_to_teleport : float
        SUMO ``--time-to-teleport`` (s); ``-1`` disables teleports. A scenario
        whose configuration sets ``time-to-teleport`` keeps its own value.
    forecast_bias : float
        Default factor applied by :meth:`forecast`.
    exogenous_mode : {"inflow", "schedule"}
        What :meth:`measured_exogenous` reports and whether :meth:`forecast`
        accounts for the backlog (module docstring): the inserted flow
        (``"inflow"``) or the scheduled demand (``"schedule"``).
    vtype_attrs : dict, optional
        Extra attributes of the car ``vType`` (e.g. ``{"length": "5"}``).
    sumo_args : sequence of str
        Extra SUMO command-line options.
    step_length : float
        SUMO step length (s); a scenario's own ``step-length`` takes precedence.
    scenario : models.scenario.SumoScenario, optional
        Run this scenario as given instead of generated trips (module docstring).
        Its net must be ``network``'s.
    demand_scale : float
        Scenario only: SUMO's ``--scale`` on top of the scenario's own (> 0).
    stages : dict, optional
        Light id -> index of the green stage (0: the program's first) whose share is that
        light's ratio, overriding ``lambda_stage`` there (e.g. the stages ``deepc-traffic gates
        --stages`` finds metering the inflow). A light without that stage is left uncontrolled
        and listed.
    """

    def __init__(self, network: Network, demand: TriangularDemand | None = None, dt: float | None = None,
                 cycle: float | None = None, lambda_min: float = 0.1, lambda_max: float = 0.9,
                 seed: int = 0, cap: float = 7200.0, mode: str = "libsumo", gui: bool = False,
                 sim_seed_offset: int = 0,
                 aggregate: str | Callable = "mean", emission_class: str = "HBEFA3/PC_G_EU4",
                 out_dir=None, sample_interval: float = 5.0, sensor_failures=None,
                 sensor_seed: int = 0, lambda_stage: str = "inflow",
                 lambda_nominal: float | None = None, time_to_teleport: float = 300.0,
                 forecast_bias: float = 1.0, vtype_attrs: dict | None = None,
                 sumo_args: Sequence[str] = (), step_length: float = 1.0,
                 exogenous_mode: str = "inflow", scenario: SumoScenario | None = None,
                 demand_scale: float = 1.0, stages: dict | None = None):
        if not isinstance(network, Network):
            raise TypeError(f"network must be a models.networks.Network, got {type(network).__name__}")
        if mode not in ("libsumo", "traci"):
            raise ValueError(f"mode must be 'libsumo' or 'traci', got {mode!r}")
        if gui and mode == "libsumo":
            logger.info("gui=True: using mode='traci'")
            mode = "traci"
        if lambda_stage not in ("inflow", "first"):
            raise ValueError(f"lambda_stage must be 'inflow' or 'first', got {lambda_stage!r}")
        self.stages = dict(stages or {})
        unknown = sorted(set(self.stages) - set(network.controlled_lights))
        if unknown:
            raise ValueError(f"stages: {', '.join(unknown)} not among the controlled lights")
        if any(not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0 for v in self.stages.values()):
            raise ValueError(f"stages must map light ids to green-stage indices >= 0, got {self.stages!r}")
        if not 0.0 < lambda_min < lambda_max < 1.0:
            raise ValueError(f"need 0 < lambda_min < lambda_max < 1, got {lambda_min}, {lambda_max}")
        if isinstance(aggregate, str):
            if aggregate not in AGGREGATES:
                raise ValueError(f"unknown aggregate {aggregate!r}; use {sorted(AGGREGATES)} or a callable")
            self._aggregate = AGGREGATES[aggregate]
        elif callable(aggregate):
            self._aggregate = aggregate
        else:
            raise TypeError("aggregate must be a name or a callable")
        self.network = network
        self.scenario = self._check_scenario(scenario, demand, demand_scale)
        self.demand_scale = float(demand_scale)
        if scenario is not None:
            demand = RouteDemand.from_scenario(scenario, network, demand_scale)
            if scenario.step_length is not None and abs(scenario.step_length - step_length) > 1e-12:
                logger.info("scenario %s: step length %g s (its configuration's)", scenario.name,
                            scenario.step_length)
                step_length = scenario.step_length
            if scenario.end is not None and cap > scenario.end:
                cap = scenario.end
        self.demand = demand
        self.mode = mode
        self.gui = bool(gui)
        self.seed = seed
        if (isinstance(sim_seed_offset, bool) or not isinstance(sim_seed_offset, (int, np.integer))
                or not 0 <= sim_seed_offset <= MAX_SIM_SEED_OFFSET):
            raise ValueError(f"sim_seed_offset must be an integer in [0, {MAX_SIM_SEED_OFFSET}] (SUMO's --seed is a "
                             f"32-bit integer), got {sim_seed_offset!r}")
        self.sim_seed_offset = int(sim_seed_offset)
        self.cap = float(cap)
        self.emission_class = emission_class
        # absolute: SUMO resolves relative output paths against the additional file that names them
        self.out_dir = Path(out_dir).absolute() if out_dir is not None else None
        self.lambda_stage = lambda_stage
        self.time_to_teleport = float(time_to_teleport)
        self.forecast_bias = float(forecast_bias)
        self.exogenous_mode = check_exogenous_mode(exogenous_mode)
        self.vtype_attrs = dict(vtype_attrs or {})
        self.sumo_args = list(sumo_args)
        self.step_length = float(step_length)

        self._begin = self.scenario.begin if self.scenario is not None else 0.0
        if self.scenario is None:
            self.cycle = float(cycle if cycle is not None else network_cycle(network))
            self.dt = float(dt if dt is not None else self.cycle)
            hold = self.cycle / self.dt
            if self.dt <= 0 or abs(hold - round(hold)) > 1e-9 or round(hold) < 1:
                raise ValueError(f"dt={self.dt} must divide cycle={self.cycle}")
            self.hold = int(round(hold))
        else:
            self.cycles = self._static_cycles()
            known = [c for c in self.cycles.values() if c is not None]
            self.cycle = float(max(known)) if known else 90.0
            steps = np.ceil(self.cycle / self.step_length - 1e-9)
            self.dt = float(dt) if dt is not None else float(steps * self.step_length)
            if not self.dt > 0:
                raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
            self.hold = max(1, int(round(self.cycle / self.dt)))
        n_sub = self.dt / self.step_length
        if abs(n_sub - round(n_sub)) > 1e-9:
            raise ValueError(f"dt={self.dt} must be a multiple of step_length={self.step_length}")
        self._n_sub = int(round(n_sub))
        every = sample_interval / self.step_length
        if self.scenario is not None and sample_interval > 0 and self._n_sub % max(int(round(every)), 1):
            # a light's own cycle (e.g. 63 s) rarely is a multiple of 5 s: sample at the largest
            # whole number of steps up to sample_interval that divides dt
            every = max(k for k in range(1, max(int(round(every)), 1) + 1) if self._n_sub % k == 0)
            sample_interval = every * self.step_length
            logger.info("sample_interval %g s (it must divide dt=%g s)", sample_interval, self.dt)
        if sample_interval <= 0 or abs(every - round(every)) > 1e-9 or self._n_sub % int(round(every)):
            raise ValueError(f"sample_interval={sample_interval} must be a multiple of step_length "
                             f"dividing dt={self.dt}")
        self._sample_every = int(round(every))
        self.sample_interval = float(sample_interval)

        # signals
        lights = list(network.controlled_lights)
        self.input_names = tuple(lights)
        self.input_units = ("-",) * len(lights)
        self.u_min = np.full(len(lights), float(lambda_min))
        self.u_max = np.full(len(lights), float(lambda_max))
        regions = network.region_names
        self.region_names = tuple(regions)
        self.output_names = tuple(f"density_{r}" for r in regions)
        self.output_units = ("veh/km",) * len(regions)
        if self.scenario is None:
            self.exogenous_names = tuple(f"d_{a}_{b}" for a in regions for b in regions)
        else:
            self.exogenous_names = tuple(f"d_into_{r}" for r in regions)
        self.exogenous_units = ("veh/h",) * len(self.exogenous_names)
        if demand.n_regions != len(regions):
            raise ValueError(f"demand has {demand.n_regions} regions, network {len(regions)}")

        # roads and sensors
        geom = network.edge_geometry()
        self.edges = network.edges
        self._lane_km = np.array([geom[e][0] / 1000.0 * geom[e][1] for e in self.edges])
        region_of = network.region_of()
        self._region_idx = np.array([regions.index(region_of[e]) for e in self.edges])
        self.failed_sensors = self._draw_failures(sensor_failures, sensor_seed)
        self._ok = np.array([e not in self.failed_sensors for e in self.edges])
        self._read_idx = np.flatnonzero(self._ok)
        self._read_edges = [self.edges[i] for i in self._read_idx]
        for r, name in enumerate(regions):
            if not np.any(self._ok & (self._region_idx == r)):
                logger.warning("every sensor of region %r failed: it will return its last valid "
                               "density (0)", name)
        if self.failed_sensors:
            logger.info("%d failed sensor(s) left out of the aggregates", len(self.failed_sensors))

        if self.scenario is not None:
            self._index_entries()
        self._nominal_arg = lambda_nominal
        self.u_nominal = np.full(len(lights), 0.5 if lambda_nominal is None else float(lambda_nominal))
        self._plans = None
        self._uncontrolled = {}
        self._switches = []
        self._sim = None
        self._running = False
        self._run_dir = None
        self._run_count = 0
        self._t = 0.0
        self._k = 0
        self._metrics = {}
        self._lost = False
        self._finished = False
        self._trips = []
        self._edge_flow = None  # SUMO's edgeData, read at finish(): road_data() is NaN until then
        self._clear_records()
        self._clear_inflow()
        self._reset_missing()

    # -- presets -------------------------------------------------------------
    @classmethod
    def lattice(cls, scenario: str = "uncongested", seed: int = 0, cycle: float = LATTICE_CYCLE,
                demand_scale: float = LATTICE_DEMAND_SCALE, net_dir=None, **kw) -> "SumoPlant":
        """Plant of the paper's case study 1 (lattice, triangular demand).

        Parameters
        ----------
        scenario : {"uncongested", "congested"}
            Demand preset (the paper's 180 or 1080 veh/h peak per origin edge,
            times ``demand_scale``).
        seed : int
            Default run seed.
        cycle : float
            Cycle length of the lights (s); the network is built with it.
            The default, 65 s, is the calibrated value (``docs/calibration.md``).
        demand_scale : float
            Multiplier of the paper's peak flow; the default 0.8125 is the calibrated
            :data:`models.demand.LATTICE_DEMAND_SCALE` (2,600 trips uncongested, as the paper).
        net_dir : str or pathlib.Path, optional
            Where to build/cache the network (see :func:`models.networks.lattice`).
        **kw
            Other :class:`SumoPlant` arguments.

        Returns
        -------
        SumoPlant
        """
        net = lattice(out_dir=net_dir, cycle=cycle)
        demand = TriangularDemand.scenario(scenario, n_origins=len(net.regions["outer"]),
                                           scale=demand_scale)
        return cls(net, demand, cycle=cycle, seed=seed, **kw)

    # -- helpers -------------------------------------------------------------
    def _check_scenario(self, scenario, demand, scale):
        """Validate the scenario / demand combination before any run."""
        if scenario is None:
            if demand is None:
                raise ValueError("SumoPlant needs a demand (models.demand.TriangularDemand) or a scenario")
            return None
        if not isinstance(scenario, SumoScenario):
            raise TypeError(f"scenario must be a models.scenario.SumoScenario, got {type(scenario).__name__}")
        if demand is not None:
            raise ValueError("give either a generated demand or a scenario (its route files are the demand), "
                             "not both")
        if not (np.isfinite(scale) and scale > 0):
            raise ScenarioError(f"demand scale must be a positive number (SUMO's --scale), got {scale!r}")
        if Path(scenario.net_file).resolve() != Path(self.network.net_file).resolve():
            raise ValueError(f"the network ({self.network.net_file}) is not the scenario's "
                             f"({scenario.net_file})")
        scenario.check_lights(self.network.net)
        if not self.network.controlled_lights:
            raise ScenarioError(f"network {self.network.name} controls no traffic light")
        return scenario

    def _static_cycles(self) -> dict:
        """Cycle (s) of each controlled light's program as loaded (None when sumolib reads none)."""
        cycles = self.network.meta.get("cycles")
        if cycles is None:
            progs = self.scenario.light_programs(self.network.net)
            cycles = {}
            for lid in self.network.controlled_lights:
                entry = progs.get(lid, {"programs": {}, "loaded": None})
                prog = entry["programs"].get(entry["loaded"])
                cycles[lid] = float(sum(prog["durations"])) if prog else None
        return {lid: (None if cycles.get(lid) is None else float(cycles[lid]))
                for lid in self.network.controlled_lights}

    def _draw_failures(self, failures, seed) -> frozenset:
        if failures is None:
            return frozenset()
        if isinstance(failures, (float, int)) and not isinstance(failures, bool):
            return frozenset(self.edges[i] for i in draw_failed_sensors(len(self.edges), failures, seed))
        failures = frozenset(str(e) for e in failures)
        unknown = sorted(failures - set(self.edges))
        if unknown:
            raise ValueError(f"sensor_failures names roads not in any region: {', '.join(unknown)}")
        return failures

    def _clear_records(self):
        self._times, self._y, self._u, self._d, self._dens, self._dm = [], [], [], [], [], []
        self._u_run = []

    def _clear_inflow(self):
        """Forget the trips' OD pairs and the insertion counts (before a run)."""
        n = self.n_exogenous
        self._pair_of_id = {}
        self._trip_pair = np.zeros(0, dtype=int)
        self._due_departs = np.zeros(0)
        self._inserted = np.zeros(n)
        self._inflow = np.zeros(n)
        self._n_departed = 0
        self._on_entry = {}
        self._record_exogenous(None)

    def _index_trips(self):
        """OD pair (row-major ``d_ij`` index) of every trip of the run, by vehicle id."""
        names = list(self.region_names)
        region_of = self.network.region_of()
        p = len(names)

        def region(edge):
            try:
                return names.index(region_of[edge])
            except KeyError:
                raise PlantError(f"trip edge {edge!r} is in no region of the network") from None

        self._trip_pair = np.array([region(o) * p + region(d) for _, o, d in self._trips], dtype=int)
        # vehicle ids as models.demand.TriangularDemand.write_trips writes them
        self._pair_of_id = {f"t{i}": int(k) for i, k in enumerate(self._trip_pair)}
        # SUMO reads the departures as written (2 decimals)
        self._due_departs = np.round(np.array([t for t, _, _ in self._trips], dtype=float), 2)

    @property
    def time(self) -> float:
        """Current simulation time (s)."""
        return self._t

    @property
    def running(self) -> bool:
        """Whether a simulation is open."""
        return self._running

    def light_stages(self) -> dict:
        """The green stages of each re-timed light's program and the one its ratio is the share of.

        Returns
        -------
        dict
            Light id -> ``(n_stages, primary)``: the number of green stages and the primary's
            index (0: the program's first), for the lights re-timed in the run (after
            :meth:`reset`; empty before).
        """
        return {lid: (int(p["n_stages"]), int(p["primary_index"])) for lid, p in (self._plans or {}).items()}

    @property
    def uncontrolled_lights(self) -> dict:
        """Controlled lights left uncontrolled in the current run: light id -> reason.

        Read at :meth:`reset` (a program with no two green stages, a non-static program,
        no program SUMO lists) or after a program switch; their inputs are ignored.
        """
        return dict(self._uncontrolled)

    @property
    def program_switches(self) -> list:
        """Program switches SUMO made during the run: ``(time_s, light, old_id, new_id)``."""
        return list(self._switches)

    def __repr__(self) -> str:
        offset = f", sim_seed_offset={self.sim_seed_offset}" if self.sim_seed_offset else ""
        return (f"SumoPlant({self.network.name!r}, seed={getattr(self, '_seed', self.seed)}{offset}, "
                f"run {self._run_count}, id 0x{id(self):x})")

    # -- life cycle ------------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new run (closing any open one) and return the initial output.

        Parameters
        ----------
        seed : int, optional
            Seed of the trips and of SUMO; default the constructor's ``seed``.

        Returns
        -------
        numpy.ndarray
            Region densities at ``t = 0`` (zeros: the network starts empty).

        Raises
        ------
        PlantError
            If SUMO cannot start (its message is included), or (libsumo mode)
            another SumoPlant's run is open in this process.
        """
        self._check_libsumo_free()
        self.close()
        self._seed = self.seed if seed is None else int(seed)
        self._run_count += 1
        self._t = self._begin
        self._k = 0
        self._metrics = {}
        self._lost = False
        self._finished = False
        self._clear_records()
        self._reset_missing()
        self._edge_flow = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._run_dir = Path(tempfile.mkdtemp(prefix=f"run-{self._seed}-", dir=str(self.out_dir)))
            self._own_dir = False
        else:
            self._run_dir = make_temp_run_dir("sumoplant-")
            self._own_dir = True
        if self.scenario is None:
            routes = self._run_dir / "trips.rou.xml"
            self._trips = self.demand.sample_trips(self.network, self._seed)
            attrs = {"vClass": "passenger", "emissionClass": self.emission_class, **self.vtype_attrs}
            self.demand.write_trips(self.network, routes, trips=self._trips, vtype_attrs=attrs)
            self._departs = np.array([t for t, _, _ in self._trips])
            self._clear_inflow()
            self._index_trips()
            cmd = self._command(self._run_dir, routes)
        else:
            self._trips = []
            self._departs = self.demand.departs
            self._clear_inflow()
            cmd, self._edgedata_file = scenario_command(
                self.scenario, self._run_dir, period=self.dt, seed=self._seed + self.sim_seed_offset,
                step_length=self.step_length,
                time_to_teleport=self.time_to_teleport, scale=self.demand_scale, mode=self.mode,
                gui=self.gui, extra_args=self.sumo_args)
        logger.debug("starting SUMO: %s", " ".join(cmd))
        self._wall = time.perf_counter()
        try:
            self._start(cmd)
        except FileNotFoundError:
            raise
        except Exception as exc:  # noqa: BLE001 - libsumo/traci raise their own types
            self._fail(exc, "starting")
        try:
            if self._plans is None or self.scenario is not None:
                self._build_plans()
            mid = np.clip(0.5, self.u_min, self.u_max)
            self._applied = np.array([self._plans[lid]["lambda0"] if lid in self._plans else np.nan
                                      for lid in self.input_names])
            if self._nominal_arg is None:
                self.u_nominal = np.where(np.isnan(self._applied), mid, self._applied)
            if not self._plans:
                raise PlantError(f"none of the {self.n_inputs} controlled lights can be re-timed: "
                                 f"{self._uncontrolled}")
            tl = self._sim.trafficlight
            self._program = {lid: tl.getProgram(lid) for lid in self.input_names}
            self._waiting, self._phase = {}, {}
            self._installed = {lid: plan["durs"].copy() for lid, plan in self._plans.items()}
        except PlantError:
            self._abort()
            raise
        except Exception as exc:  # noqa: BLE001
            self._fail(exc, "reading the light programs")
        self._pending = np.where(np.isnan(self._applied), self.u_nominal, self._applied)
        self._last_u = self.u_nominal.copy()
        return np.zeros(self.n_outputs)

    def _require_running(self):
        self._check_alive()
        if not self._running:
            raise PlantError("no simulation running: call reset() first")

    def step(self, u) -> np.ndarray:
        """Apply the green ratios for one sample and return the region densities.

        Parameters
        ----------
        u : array_like
            Green ratio per controlled light, shape ``(n_inputs,)`` (a scalar
            is broadcast), within ``[u_min, u_max]``.

        Returns
        -------
        numpy.ndarray
            Mean density (veh/km per lane) of each region over the sample;
            a region without a working sensor gives its last valid value (0
            before any), never NaN.

        Raises
        ------
        ValueError
            If ``u`` is out of bounds or malformed.
        PlantError
            If no run is open, the run was closed by something else, or SUMO
            fails (the run is then closed).
        """
        u = self.check_input(u)
        self._require_running()
        self._pending = u.copy()
        if self.scenario is not None:
            return self._step_scenario(u)
        if self._k % self.hold == 0:
            try:
                self._retime(self._pending)
            except Exception as exc:  # noqa: BLE001
                self._fail(exc, "re-timing the lights")
        elif np.any(np.abs(u - self._applied) > 1e-12):
            logger.debug("input changed mid-cycle at t=%g s: applied at the next cycle boundary", self._t)
        d = self.exogenous()
        sim = self._sim
        edge_num = self._direct("edge", "getLastStepVehicleNumber")
        departed = self._direct("simulation", "getDepartedIDList")
        pair_of = self._pair_of_id
        read = self._read_edges
        acc = np.zeros(len(read))
        n_samples = 0
        entered = []
        try:
            for s in range(1, self._n_sub + 1):
                sim.simulationStep()
                entered += [pair_of.get(v, -1) for v in departed()]
                if s % self._sample_every == 0:
                    acc += [edge_num(e) for e in read]
                    n_samples += 1
        except Exception as exc:  # noqa: BLE001
            self._fail(exc, "simulating")
        counts = np.bincount(np.array(entered, dtype=int) + 1, minlength=self.n_exogenous + 1)
        if counts[0]:
            logger.debug("%d inserted vehicle(s) not among the plant's trips", counts[0])
        self._inserted += counts[1:]
        self._inflow = counts[1:] * (3600.0 / self.dt)
        self._record_exogenous(self._inflow if self.exogenous_mode == "inflow" else d)
        self._k += 1
        self._t = self._begin + self._k * self.dt
        return self._record_sample(u, d, acc, n_samples)

    def _record_sample(self, u, d, acc, n_samples) -> np.ndarray:
        """Region densities of the sample just simulated, recorded in the history."""
        dens = np.full(len(self.edges), np.nan)
        dens[self._read_idx] = acc / n_samples / self._lane_km[self._read_idx]
        y = self._fill_missing(self._aggregate_regions(dens))
        self._times.append(self._t)
        self._y.append(y)
        self._u.append(self._applied.copy())
        self._u_run.append(self.ratios_running())
        self._d.append(d)
        self._dm.append(self.measured_exogenous())
        self._dens.append(dens)
        self._last_u = u
        return y

    def _aggregate_regions(self, dens: np.ndarray) -> np.ndarray:
        y = np.full(self.n_outputs, np.nan)
        for r in range(self.n_outputs):
            m = (self._region_idx == r) & self._ok
            if m.any():
                y[r] = float(self._aggregate(dens[m], self._lane_km[m]))
        return y

    def done(self) -> bool:
        """Whether the run can end: ``t >= demand.duration`` and no vehicle is left (or the scenario's end).

        Nothing left means SUMO's ``simulation.getMinExpectedNumber() == 0``
        (no vehicle running, waiting to be inserted or yet to depart).

        Returns
        -------
        bool
            True also after :meth:`finish` ended the run.

        Raises
        ------
        PlantError
            If no run was started, the run was closed by something else, or
            SUMO fails.
        """
        if not self._running and self._finished and not self._lost:
            return True
        self._require_running()
        if self.scenario is not None and self.scenario.end is not None and self._t >= self.scenario.end - 1e-9:
            return True
        try:
            left = self._sim.simulation.getMinExpectedNumber()
        except Exception as exc:  # noqa: BLE001
            self._fail(exc, "querying the vehicle count")
        return left == 0 and self._t >= self.demand.duration

    def close(self) -> None:
        """Close any open simulation (without finishing it) and delete temp files."""
        self._abort()
        if getattr(self, "_run_dir", None) is not None and getattr(self, "_own_dir", False):
            remove_temp_run_dir(self._run_dir)
            self._run_dir = None

    def __del__(self):  # best effort: never leave libsumo open
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
