"""Case study 1 of the paper, end to end: data, MFD, DeePC vs linear MPC vs no control.

Pipeline (:func:`run_lattice`):

1. **Data.** Excitation runs of the plant with random green ratios (uniform in
   ``[lambda_min, lambda_max]``, a new value every duty cycle) under several demand
   levels and seeds; ``u = (lambda, d)``, ``y`` = mean region densities, one sample
   per cycle. Kept as HDF5 (``data.h5``); the last run is held out for validation.
2. **MFD.** Each region's MFD fitted to the region means of the per-road density
   and flow of the data runs. By default (``mfd_method="binned"``) the mean flow in
   density bins: the capacity ``q_max`` is the best bin, the plateau the adjacent bins
   within ``mfd_plateau_share`` of it, and the critical density ``rho_cr`` (the
   reference) the middle of the plateau; ``"polynomial"`` takes the argmax of a
   polynomial through the origin (``mfd_degree``). The gridlock density ``rho_max``
   (the output bound) is the physical jam density unless the data reach gridlock.
3. **Controllers.** The same cost, constraints and horizon for both:
   ``Q`` on the density error, ``R`` on the deviation of the green ratios from the
   nominal plan, ``lambda`` in its box, ``y in [0, rho_max]``, the demand fixed to
   its forecast. DeePC uses the data directly (projection regulariser, slack on
   ``y_ini``); MPC uses an ARX model identified by least squares from the same data
   and realised as state space (a linear model of the regional densities, like the
   linear MPC baseline of the paper). No control runs the fixed-time plan.
4. **Runs.** Each controller closes the loop (one input per cycle, ``j = 1`` cycle
   applied per solve) until the network is empty or the cap (``duration=None``, the
   default): it stays in the loop to the end, so every controller is judged on the
   same vehicles and no input is frozen for a run-out. A number ``duration`` gives the
   earlier protocol (control for that long, then the last input held to the end).
   The exogenous input in the controllers' window is what the plant measured
   (``exogenous="inflow"``: the flow that actually entered the network); over the
   horizon, the schedule (while vehicles wait to enter, at least the last inflow).

Choices (documented, not from the paper): the 12 lights are driven by two shared
green ratios, one for the 8 lights on the outer/inner boundary and one for the
4 interior lights (12 independent inputs need far more data for the same
excitation); the exogenous input is the one non-zero demand entry ``d_outer_inner``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import logging
import os
import shlex
import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from identification.atomic import atomic_path, write_text_atomic
from identification.datasets import Dataset, Trajectory, save_dataset
from identification.mfd_fit import fit_regions, save_mfd_plot
from identification.sysid import arx, prediction_error
from models.demand import LATTICE_DEMAND_SCALE
from models.demand import SCENARIOS as PAPER_PEAK  # the paper's peak per origin road (veh/h)
from models.networks import LATTICE_CYCLE

from .deepc import DeePC
from .gating import FeedbackGating
from .loop import ConstantController, closed_loop
from .mpc import LinearMPC
from .nmpc import region_nmpc

__all__ = ["LatticeSettings", "run_lattice", "make_plant", "parse_overrides", "PAPER", "SCENARIOS", "METRIC_KEYS"]

log = logging.getLogger(__name__)

SCENARIOS = ("uncongested", "congested")
DEFAULT_PEAK = {s: PAPER_PEAK[s] * LATTICE_DEMAND_SCALE for s in SCENARIOS}  # veh/h per origin road (calibrated)
PAPER = {  # Tables I and II (per vehicle; minutes and kg)
    "uncongested": {"deepc": {"travel_time_min": 5.84, "waiting_time_min": 2.89, "co2_kg": 0.958},
                    "mpc": {"travel_time_min": 6.56, "waiting_time_min": 3.51, "co2_kg": 1.075},
                    "no_control": {"travel_time_min": 9.33, "waiting_time_min": 6.74, "co2_kg": 1.501}},
    "congested": {"deepc": {"travel_time_min": 18.41, "waiting_time_min": 15.56, "co2_kg": 2.892},
                  "mpc": {"travel_time_min": 20.55, "waiting_time_min": 18.35, "co2_kg": 3.241},
                  "no_control": {"travel_time_min": 20.63, "waiting_time_min": 18.43, "co2_kg": 3.254}},
}
METRIC_KEYS = ("travel_time_min", "time_in_system_min", "waiting_time_min", "time_loss_min", "depart_delay_min", "co_kg", "co2_kg",
               "hc_kg", "pmx_kg", "nox_kg", "vehicles", "unfinished")
JAM_DENSITY = 1000.0 / 7.5  # veh/km per lane
CONTROLLER_KEYS = {"none": "no_control", "mpc": "mpc", "deepc": "deepc", "gating": "gating", "mpc_mfd": "mpc_mfd",
                   "nmpc": "nmpc", "oracle": "oracle"}
TABLE_ORDER = ("deepc", "mpc", "mpc_mfd", "nmpc", "gating", "oracle", "no_control")  # the table's column order
BOUNDARY = ("n2_3", "n2_4", "n5_3", "n5_4", "n3_2", "n4_2", "n3_5", "n4_5")
INTERIOR = ("n3_3", "n4_3", "n3_4", "n4_4")


@dataclass
class LatticeSettings:
    """Settings of the lattice comparison."""

    plant: str = "sumo"
    """``"sumo"`` (the lattice in SUMO mesoscopic, through libsumo), ``"mfd"`` (the synthetic MFD
    model) or ``"city"`` (Bad Hersfeld in SUMO, :mod:`models.city`: its 7 gates and 11 interior
    lights in two groups; first steps, not calibrated: ``docs/city.rst``)."""
    seed: int = 0
    """Seed of the evaluation runs (data runs use seeds derived from it)."""
    peak_flow: float | None = None
    """Peak demand per origin road (veh/h) for every scenario; None: the calibrated 146.25 / 877.5
    (0.8125 x the paper's 180 / 1080, ``docs/calibration.md``). The MFD plant scales its own
    preset by the same ratio to these defaults. For the city it is the network-wide peak
    (default :data:`models.city.CITY_PEAK`)."""
    duration: float | None = None
    """None (default): every controller stays in the loop until the network is empty or the
    ``cap``. A number: the controlled part of each run (s), after which the plant runs on
    with the last input held until empty or the cap (the earlier protocol, kept to compare:
    which input happens to be frozen then decides much of the result)."""
    exogenous: str = "inflow"
    """What the controllers see as the exogenous input: ``"inflow"`` (default), the flow that
    actually entered the network over each past sample, with the schedule (at least the last
    inflow while vehicles wait to enter) as the forecast; ``"schedule"``, the scheduled demand
    (the earlier protocol: in congestion it is 0 while thousands of vehicles still enter)."""
    samples_per_cycle: int = 1
    """Samples per light cycle (SUMO plant): the sampling time is ``cycle / samples_per_cycle``
    and the green ratios are held over the cycle (the paper's duty cycle: ``hold`` in the
    controllers, ``M u = 0``). ``T_ini`` and ``horizon`` count samples."""
    T_ini: int = 6
    """Initial window (samples)."""
    horizon: int = 6
    """Prediction horizon (samples)."""
    data_runs: int = 6
    """Number of excitation runs (the last is held out for validation)."""
    data_duration: float = 4500.0
    """Length of each excitation run (s)."""
    excitation_cycles: int = 1
    """Each random plan of the data runs is held for a number of cycles drawn uniformly from
    ``1..excitation_cycles`` (1: a new plan every cycle). Longer dwells put more of the
    excitation at the low frequencies where the densities respond."""
    Q: float = 1.0
    """Weight of the inner region's density error (per (veh/km)^2)."""
    Q_outer: float = 0.0
    """Weight of the outer region's density error. The paper tracks every region's critical
    density (``Q_outer = Q``); every trip of the lattice ends in the inner region, and tracking
    the outer region's critical density from below rewards holding vehicles in it (measured:
    ``docs/lattice.rst``), so by default only the inner region is tracked."""
    tracking: str = "two_sided"
    """Density tracking of both controllers: ``"two_sided"`` (the paper) or ``"upper"`` (only
    densities above the critical one are penalised)."""
    tracking_outer: str | None = None
    """Tracking mode of the outer region alone (None: ``tracking``); e.g. ``"upper"`` with
    ``Q_outer > 0`` keeps the outer region from exceeding its critical density without
    rewarding vehicles held in it."""
    R: float | None = None
    """DeePC's weight of the green-ratio deviation from the nominal plan. None: the value tuned
    for the plant (:data:`TUNED`, written by ``examples/tune_lattice.py --write``)."""
    R_mpc: float | None = None
    """MPC's weight of the green-ratio deviation (tuned on the same grid and seeds as ``R``);
    None: the value tuned for the plant."""
    R_delta: float = 0.0
    """Weight of the green-ratio increments from one cycle to the next (both controllers;
    :class:`~toolbox.predictive.PredictiveOptions`); 0 leaves the term out, as in the paper."""
    lambda_g: float | None = None
    """DeePC regulariser weight (projection form); None: the value tuned for the plant."""
    lambda_y: float = 1e3
    """DeePC weight of the slack on y_ini (squared l2)."""
    arx_order: int | None = None
    """Lags of the ARX model identified for MPC; None: the value tuned for the plant."""
    gating_kp: float | None = None
    """Proportional gain of the feedback-gating baseline (``"gating"``; green ratio per veh/km);
    None: the value tuned for the plant."""
    gating_ki: float | None = None
    """Integral gain of the feedback-gating baseline (green ratio per veh/km and cycle); None:
    the value tuned for the plant."""
    R_mpc_mfd: float | None = None
    """Input weight of the paper's linear MPC (``"mpc_mfd"``: the MFD region model linearised,
    :func:`identification.mfd_model.fit_region_model`); None: the value tuned for the plant."""
    mpc_mfd_density: float | None = None
    """Where ``"mpc_mfd"`` linearises its model: this multiple of each region's critical density
    (1: at ``rho_cr``, as the paper's MPC); None: the value tuned for the plant."""
    R_nmpc: float | None = None
    """Input weight of the nonlinear MPC on the fitted MFD region model (``"nmpc"``, total time
    spent objective, Geroliminis et al. 2013); None: the value tuned for the plant."""
    nmpc_horizon: int | None = None
    """Horizon of ``"nmpc"`` (samples); None: the value tuned for the plant."""
    oracle_horizon: int = 20
    """Horizon of ``"oracle"`` (MFD plant only: nonlinear MPC on the plant's own equations with
    the exact demand, total time spent; the bound a controller could reach)."""
    oracle_R: float = 0.1
    """Input weight of the oracle (per unit of green ratio squared, against veh h)."""
    mfd_method: str = "binned"
    """How the critical density is found: ``"binned"`` (default), the middle of the plateau of
    the binned MFD (:func:`identification.mfd_fit.fit_mfd`); ``"polynomial"``, the maximum of
    a polynomial through the origin of degree ``mfd_degree`` (the earlier default: on the
    lattice it sits at the low edge of a flat top, ``docs/lattice.rst``)."""
    mfd_plateau_share: float = 0.95
    """Binned MFD: bins whose mean flow is at least this share of the capacity, next to the
    best bin, make the plateau."""
    mfd_degree: int = 2
    """Degree of the MFD polynomial (``mfd_method="polynomial"``) whose maximum is the critical
    density. 2 (a parabola, as Greenshields) gives a steadier critical density over the seeds
    than 3, whose maximum wanders along the flat top of the inner region's MFD."""
    y_soft: float | None = 1e3
    """Weight of the soft density bounds ``[0, rho_max]`` of both controllers (None: hard bounds,
    as in the paper; a prediction that cannot meet them is then an infeasible QP, and the loop
    falls back to the previous input: measured up to 18 of 49 MPC solves in congestion)."""
    sensor_failure: float = 0.0
    """Fraction of road sensors returning no data (robustness study)."""
    forecast_bias: float = 1.0
    """Multiplier of the demand forecast given to the controllers (robustness study)."""
    sumo_options: str | None = None
    """Extra SUMO command-line options of the SUMO plants, as one string split like a shell
    does (e.g. ``"--meso-jam-threshold 0.6"``); options the plant sets itself are refused by
    SUMO when the first run starts. None: the plant's calibrated options
    (:data:`SUMO_OPTIONS`: the lattice runs with ``--meso-jam-threshold 0.6``, the regime in
    which no control drives the inner region into the congested branch of its MFD,
    ``docs/lattice.rst``; the city with none)."""
    cap: float = 7200.0
    """Simulation time at which a run is stopped at the latest (s)."""
    progress: bool = True
    """Show progress bars."""
    jobs: int = 0
    """Processes that run the scenarios side by side (libsumo runs one simulation per process);
    0: one per scenario, at most the number of CPU cores; 1: in this process. The results are the
    same either way."""

    def __post_init__(self):
        """Check every field before anything runs (a bad value fails here, not after the data runs).

        Tuned fields left at None take the values tuned for the plant (:data:`TUNED`).
        """
        def check(ok, msg):
            if not ok:
                raise ValueError(f"LatticeSettings: {msg}")

        check(self.plant in ("sumo", "mfd", "city"), f"plant must be 'sumo', 'mfd' or 'city', got {self.plant!r}")
        if self.sumo_options is None:
            self.sumo_options = SUMO_OPTIONS[self.plant]
        for name, value in tuned_values(self.plant).items():
            if getattr(self, name) is None:
                setattr(self, name, value)

        def is_int(v):
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

        def is_num(v):
            return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and np.isfinite(v)

        for name in ("samples_per_cycle", "T_ini", "horizon", "arx_order", "excitation_cycles", "nmpc_horizon",
                     "oracle_horizon"):
            v = getattr(self, name)
            check(is_int(v) and v >= 1, f"{name} must be a positive integer, got {v!r}")
        check(is_int(self.data_runs) and self.data_runs >= 2,
              f"data_runs must be an integer >= 2 (one run is held out), got {self.data_runs!r}")
        check(is_int(self.mfd_degree) and self.mfd_degree >= 2, f"mfd_degree must be an integer >= 2, got {self.mfd_degree!r}")
        check(self.samples_per_cycle == 1 or self.plant != "mfd",
              "samples_per_cycle applies to the SUMO plants; the MFD plant samples once per 90 s cycle")
        check(self.horizon >= self.samples_per_cycle,
              f"horizon ({self.horizon}) must cover at least one cycle ({self.samples_per_cycle} samples)")
        check(is_int(self.seed) and self.seed >= 0, f"seed must be a non-negative integer, got {self.seed!r}")
        check(self.exogenous in ("inflow", "schedule"), f"exogenous must be 'inflow' or 'schedule', got {self.exogenous!r}")
        check(self.mfd_method in ("binned", "polynomial"),
              f"mfd_method must be 'binned' or 'polynomial', got {self.mfd_method!r}")
        check(is_num(self.mfd_plateau_share) and 0 < self.mfd_plateau_share <= 1,
              f"mfd_plateau_share must be in (0, 1], got {self.mfd_plateau_share!r}")
        check(self.duration is None or (is_num(self.duration) and self.duration > 0),
              f"duration must be None (control until the network is empty) or a positive number, got {self.duration!r}")
        for name in ("data_duration", "cap", "forecast_bias"):
            v = getattr(self, name)
            check(is_num(v) and v > 0, f"{name} must be a positive number, got {v!r}")
        for name in ("Q", "Q_outer", "R", "R_delta", "lambda_g", "lambda_y", "gating_kp", "gating_ki", "R_mpc_mfd",
                     "R_nmpc", "oracle_R"):
            v = getattr(self, name)
            check(is_num(v) and v >= 0, f"{name} must be a non-negative number, got {v!r}")
        for name in ("peak_flow", "y_soft"):
            v = getattr(self, name)
            check(v is None or (is_num(v) and v > 0), f"{name} must be None or a positive number, got {v!r}")
        check(is_num(self.R_mpc) and self.R_mpc >= 0, f"R_mpc must be a non-negative number, got {self.R_mpc!r}")
        check(is_num(self.mpc_mfd_density) and self.mpc_mfd_density > 0,
              f"mpc_mfd_density must be a positive number, got {self.mpc_mfd_density!r}")
        check(is_num(self.sensor_failure) and 0 <= self.sensor_failure < 1,
              f"sensor_failure must be in [0, 1), got {self.sensor_failure!r}")
        check(self.tracking in ("two_sided", "upper"), f"tracking must be 'two_sided' or 'upper', got {self.tracking!r}")
        check(self.tracking_outer in (None, "two_sided", "upper"),
              f"tracking_outer must be None, 'two_sided' or 'upper', got {self.tracking_outer!r}")
        check(isinstance(self.progress, bool), f"progress must be True or False, got {self.progress!r}")
        check(is_int(self.jobs) and self.jobs >= 0, f"jobs must be a non-negative integer, got {self.jobs!r}")
        try:
            opts = shlex.split(self.sumo_options) if isinstance(self.sumo_options, str) else None
        except ValueError as exc:
            opts, why = None, str(exc)
        else:
            why = "expected a string of options"
        check(opts is not None, f"sumo_options {self.sumo_options!r}: {why}")
        check(not opts or self.plant != "mfd", "sumo_options apply to the SUMO plants, not plant='mfd'")
        dt = _plant_dt(self)
        window = self.T_ini + self.horizon
        steps = int(round(self.data_duration / dt))
        check(steps > window, f"data_duration ({self.data_duration:g} s = {steps} samples of {dt:g} s) must exceed "
                              f"T_ini + horizon ({window} samples)")
        check(self.cap > (self.T_ini + 1) * dt,
              f"cap ({self.cap:g} s) must leave room for the warm-up of T_ini = {self.T_ini} samples of {dt:g} s")
        if self.duration is not None:
            check(self.duration <= self.cap, f"the controlled period (duration {self.duration:g} s) is longer than the "
                                             f"cap ({self.cap:g} s)")
            check(self.duration > (self.T_ini + 1) * dt,
                  f"duration ({self.duration:g} s) must exceed the warm-up of T_ini = {self.T_ini} samples of {dt:g} s")


SUMO_OPTIONS = {"sumo": "--meso-jam-threshold 0.6", "city": "", "mfd": ""}
"""Calibrated extra SUMO options per plant (``LatticeSettings.sumo_options=None``)."""
TUNED_FILE = Path(__file__).with_name("tuned.json")
TUNED_FIELDS = ("R", "R_mpc", "lambda_g", "arx_order", "gating_kp", "gating_ki", "R_mpc_mfd", "mpc_mfd_density",
                "R_nmpc", "nmpc_horizon")
INT_FIELDS = ("arx_order", "nmpc_horizon")


def tuned_values(plant: str, path=None) -> dict:
    """The controller settings tuned for a plant (``examples/tune_lattice.py --write`` writes them).

    Parameters
    ----------
    plant : {"sumo", "mfd", "city"}
        The plant.
    path : str or os.PathLike, optional
        The file; default :data:`TUNED_FILE` (``toolbox/tuned.json``).

    Returns
    -------
    dict
        Field name -> value, for the fields of :data:`TUNED_FIELDS`.

    Raises
    ------
    ValueError
        If the file lacks the plant or a field.
    """
    table = json.loads(Path(TUNED_FILE if path is None else path).read_text())
    entry = table.get(plant)
    missing = [f for f in TUNED_FIELDS if entry is None or f not in entry]
    if missing:
        raise ValueError(f"{TUNED_FILE.name}: no tuned {', '.join(missing)} for plant {plant!r}")
    return {f: (int(entry[f]) if f in INT_FIELDS else float(entry[f])) for f in TUNED_FIELDS}


MFD_DT = 90.0  # the MFD plant samples once per 90 s cycle
MFD_PEAK = {"uncongested": 6000.0, "congested": 22000.0}  # network-wide veh/h of the MFD preset


def make_plant(settings: LatticeSettings, scenario: str, seed: int, scale: float = 1.0, sensors: bool = True):
    """The lattice plant of the chosen backend, with grouped lights and the one demand entry.

    Parameters
    ----------
    settings : LatticeSettings
        Backend, peak flow, cap, sensor failures and forecast bias.
    scenario : {"uncongested", "congested"}
        Demand preset.
    seed : int
        Seed of the run (trips, noise, failed sensors).
    scale : float
        Extra demand multiplier (data runs use several levels).
    sensors : bool
        Apply ``settings.sensor_failure`` (False for the data runs).

    Returns
    -------
    models.wrappers.GroupedPlant
    """
    from models.wrappers import GroupedPlant

    failures = settings.sensor_failure if (sensors and settings.sensor_failure > 0) else None
    groups = {"boundary": BOUNDARY, "interior": INTERIOR}
    peak_scale = 1.0 if settings.peak_flow is None else settings.peak_flow / DEFAULT_PEAK[scenario]  # lattice plants
    if settings.plant in ("sumo", "city"):
        dt = _plant_dt(settings)
        sumo = dict(seed=seed, cap=settings.cap, sensor_failures=failures, sensor_seed=seed,
                    forecast_bias=settings.forecast_bias, dt=dt, exogenous_mode=settings.exogenous,
                    sumo_args=tuple(shlex.split(settings.sumo_options)),
                    sample_interval=5.0 if float(dt / 5.0).is_integer() else dt)
    if settings.plant == "city":
        from models.city import CITY_PEAK, city_plant, gate_lights

        network = _city_network()
        peak = (CITY_PEAK[scenario] if settings.peak_flow is None else settings.peak_flow) * scale
        plant = city_plant(scenario, network=network, peak_total=peak, **sumo)
        gates, others = gate_lights(network)
        groups = {"boundary": gates, "interior": others} if others else {"boundary": gates}
    elif settings.plant == "sumo":
        from models.sumo import SumoPlant

        plant = SumoPlant.lattice(scenario, demand_scale=LATTICE_DEMAND_SCALE * scale * peak_scale, **sumo)
    elif settings.plant == "mfd":
        from models.mfd import MFDRegionPlant

        plant = MFDRegionPlant.lattice(scenario, seed=seed, peak=MFD_PEAK[scenario] * scale * peak_scale,
                                       forecast_bias=settings.forecast_bias, dt=MFD_DT, cycle=MFD_DT,
                                       sensor_failures=failures, sensor_seed=seed,
                                       exogenous_mode=settings.exogenous)
    else:
        raise ValueError(f"plant must be 'sumo', 'mfd' or 'city', got {settings.plant!r}")
    return GroupedPlant(plant, groups, exogenous=["d_outer_inner"])


def _finish(plant, cap):
    """Run the plant on until empty or the cap, and return its metrics."""
    from models.mfd import MFDRegionPlant

    inner = plant.plant
    if isinstance(inner, MFDRegionPlant):
        return inner.finish(cap=cap)
    return inner.finish()  # SumoPlant: until empty or its own cap


def parse_overrides(items):
    """Typed :class:`LatticeSettings` overrides from ``FIELD=VALUE`` strings.

    ``["horizon=6", "y_soft=none"]`` gives ``{"horizon": 6, "y_soft": None}``; values
    take the field's annotated type (``none`` only where the field may be None; booleans
    as true/false, yes/no or 1/0).

    Parameters
    ----------
    items : sequence of str or None
        ``FIELD=VALUE`` strings.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        For a malformed item, an unknown field or a value of the wrong type.
    """
    fields = {f.name: f for f in dataclasses.fields(LatticeSettings)}
    out = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"{item!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(fields))}")
        kinds = {t.strip() for t in str(fields[key].type).split("|")}
        low = text.strip().lower()
        if low == "none":
            if "None" not in kinds:
                raise ValueError(f"{item!r}: {key} cannot be None")
            out[key] = None
        elif "bool" in kinds:
            if low not in ("1", "0", "true", "false", "yes", "no"):
                raise ValueError(f"{item!r}: {key} takes true or false")
            out[key] = low in ("1", "true", "yes")
        elif "int" in kinds:
            try:
                out[key] = int(text)
            except ValueError:
                raise ValueError(f"{item!r}: {key} takes an integer") from None
        elif "float" in kinds:
            try:
                out[key] = float(text)
            except ValueError:
                raise ValueError(f"{item!r}: {key} takes a number") from None
        else:
            out[key] = text
    return out


# -- 1. data -------------------------------------------------------------------
DATA_LEVELS = (("uncongested", 1.0), ("congested", 0.6), ("congested", 1.0), ("uncongested", 2.0),
               ("congested", 0.8), ("uncongested", 1.5))


def collect_data(settings: LatticeSettings):
    """Excitation runs; returns ``(trajectories, road)`` with road = per-road density/flow arrays."""
    trajs, dens, flow, regions = [], [], [], None
    steps = int(round(settings.data_duration / _plant_dt(settings)))
    bar = tqdm(total=settings.data_runs * steps, desc="data runs", unit="sample", disable=not settings.progress,
               leave=False)
    for i in range(settings.data_runs):
        scenario, scale = DATA_LEVELS[i % len(DATA_LEVELS)]
        seed = 1000 + 17 * settings.seed + i
        plant = make_plant(settings, scenario, seed, scale=scale, sensors=False)
        rng = np.random.default_rng(seed)
        try:
            plant.reset(seed)
            U, D, Y = [], [], []
            left = 0  # cycles the current plan is still held for
            for k in range(steps):
                if k % plant.hold == 0:  # plans change only at the start of a cycle
                    if left == 0:
                        u = rng.uniform(plant.u_min, plant.u_max)
                        # (no extra draw for single-cycle plans: the default data stay as they were)
                        left = int(rng.integers(1, settings.excitation_cycles + 1)) if settings.excitation_cycles > 1 else 1
                    left -= 1
                Y.append(plant.step(u))
                D.append(plant.measured_exogenous())  # what entered over the sample (or the schedule)
                U.append(u)
                bar.update(1)
            _finish_data(plant)
            road = plant.road_data()
        finally:
            plant.close()
        U, D, Y = np.array(U), np.array(D), np.array(Y)
        rd, rf = np.asarray(road["density"], float), np.asarray(road["flow"], float)
        regions = road.get("region", road.get("regions"))
        lane_km = _region_lane_km(plant, road)
        dens.append(rd[:steps])
        flow.append(rf[:steps])
        trajs.append(Trajectory(u=np.hstack([U, D]), y=Y, dt=plant.dt,
                                input_names=list(plant.input_names) + list(plant.exogenous_names),
                                output_names=list(plant.output_names),
                                input_units=["-"] * plant.n_inputs + ["veh/h"] * plant.n_exogenous,
                                output_units=["veh/km"] * plant.n_outputs,
                                extra={"road_density": rd, "road_flow": rf},
                                metadata={"scenario": scenario, "demand_scale": scale, "seed": seed,
                                          "plant": settings.plant,
                                          "excitation": f"uniform, held 1..{settings.excitation_cycles} cycles"}))
    bar.close()
    log.info("data: %d runs of %d samples", settings.data_runs, steps)
    return trajs, {"density": np.vstack(dens), "flow": np.vstack(flow), "regions": list(regions),
                   "region_lane_km": lane_km}


def _region_lane_km(plant, road) -> dict:
    """Lane-kilometres of each region (from the roads, or the MFD plant's own regions)."""
    names = road.get("region", road.get("regions"))
    if "lane_km" in road:
        lane = np.asarray(road["lane_km"], float)
        return {r: float(lane[[i for i, n in enumerate(names) if n == r]].sum()) for r in dict.fromkeys(names)}
    return {r: float(v) for r, v in zip(names, plant.plant.lane_km)}


def _finish_data(plant):
    """End a data run where it is (SUMO writes its per-road flows then)."""
    from models.sumo import SumoPlant

    if isinstance(plant.plant, SumoPlant):
        plant.plant.finish(until_empty=False)


def region_names(plant):
    """Region names of a lattice plant, in the order of its outputs (``density_inner`` -> ``inner``)."""
    return [n.replace("density_", "").replace("rho_", "") for n in plant.output_names]


@functools.lru_cache(maxsize=1)
def _city_network():
    """The city's network, read once per process (parsing it takes seconds)."""
    from models.city import bad_hersfeld

    return bad_hersfeld()


def _plant_dt(settings):
    if settings.plant == "mfd":
        return MFD_DT
    if settings.plant == "city":
        return _city_network().meta["cycle"] / settings.samples_per_cycle
    return LATTICE_CYCLE / settings.samples_per_cycle  # validated by LatticeSettings


# -- 2. MFD ----------------------------------------------------------------------
def fit_lattice_mfd(road, region_names, degree: int = 2, method: str = "polynomial", plateau_share: float = 0.95):
    """Fit the MFD of each region from the data runs' road data; returns ``{region: MFDFit}``.

    ``method`` ``"polynomial"`` (of degree ``degree`` through the origin) or ``"binned"``
    (plateau of the binned MFD, ``plateau_share``), fitted to the region means
    (:func:`identification.mfd_fit.fit_mfd`).
    """
    names = road["regions"]
    if len(names) == len(region_names) and road["density"].shape[1] == len(region_names):
        cols = {r: [i] for i, r in enumerate(region_names)}  # region-level data (MFD plant)
    else:
        cols = {r: [i for i, n in enumerate(names) if n == r] for r in region_names}
    if method == "binned":
        return fit_regions(road["density"], road["flow"], cols, method="binned", plateau_share=plateau_share)
    return fit_regions(road["density"], road["flow"], cols, degree=degree)


# -- 3. controllers ---------------------------------------------------------------
def build_controllers(settings, data, fits, plant, which, road=None):
    """The controllers to compare, all with the same cost, constraints and horizon.

    ``road`` (the data runs' road data of :func:`collect_data`) is needed by the controllers
    built on the MFD region model (``mpc_mfd``, ``nmpc``).
    """
    us, ys = [t.u for t in data[:-1]], [t.y for t in data[:-1]]
    names = region_names(plant)
    rho_cr = np.array([fits[r].critical_density for r in names])
    # gridlock density: the fit's zero-flow density when the data reach it, else the physical jam
    # density of single-lane roads of SUMO's default car (5 m long, 2.5 m minimum gap)
    rho_max = np.array([fits[r].jam_density if (np.isfinite(fits[r].jam_density) and not fits[r].extrapolated)
                        else JAM_DENSITY for r in names])
    modes = tuple(settings.tracking if (r == "inner" or settings.tracking_outer is None) else settings.tracking_outer
                  for r in names)
    common = dict(u_min=plant.u_min, u_max=plant.u_max, y_min=0.0, y_max=rho_max, tracking=modes,
                  exogenous=plant.exogenous_indices, hold=plant.hold, y_soft=settings.y_soft,
                  R_delta=settings.R_delta)
    info = {"regions": names, "rho_cr": rho_cr.tolist(), "q_max": [float(fits[r].capacity) for r in names],
            "rho_max": rho_max.tolist(), "mfd_method": settings.mfd_method}
    Q = np.array([settings.Q if r == "inner" else settings.Q_outer for r in names])
    ctrls = {}
    if "deepc" in which:
        ctrls["deepc"] = DeePC(us, ys, settings.T_ini, settings.horizon, Q=Q, R=settings.R,
                               lambda_g=settings.lambda_g, g_norm="projection", lambda_y=settings.lambda_y,
                               pe_check="warn", **common)
        info["pe"] = ctrls["deepc"].pe_report.summary()
    if "mpc" in which:
        model = arx(us, ys, settings.arx_order, settings.arx_order, dt=plant.dt, ridge=1e-6)
        sys = model.to_state_space(minimal=True)
        ctrls["mpc"] = LinearMPC(sys, settings.horizon, Q=Q, R=settings.R_mpc,
                                 T_ini=max(settings.T_ini, sys.nstates // plant.n_outputs + 1), **common)
        val = data[-1]
        try:
            pe = prediction_error(sys, val.u, val.y, settings.horizon)
            info["mpc_validation_nrmse"] = np.asarray(pe.nrmse).tolist()
        except ValueError as exc:
            info["mpc_validation_nrmse"] = str(exc)
    if {"mpc_mfd", "nmpc"} & set(which):
        if road is None:
            raise ValueError("mpc_mfd and nmpc need the data runs' road data: build_controllers(..., road=road)")
        model = _region_model(settings, data, road, plant, names)
        info["region_model_trip_length_km"] = np.asarray(model.trip_length).tolist()
        if "mpc_mfd" in which:
            # the paper's MPC: the MFD region model linearised at (a multiple of) the critical density
            x0 = model.state_from_output(settings.mpc_mfd_density * rho_cr)
            d0 = np.mean(np.vstack([t.u[:, plant.n_inputs:] for t in data[:-1]]), axis=0)
            lin = model.linearize(x0, np.asarray(plant.u_nominal, float), d0)
            ctrls["mpc_mfd"] = LinearMPC(lin, settings.horizon, Q=Q, R=settings.R_mpc_mfd,
                                         T_ini=max(settings.T_ini, lin.nstates // plant.n_outputs + 1), **common)
        if "nmpc" in which:
            ctrls["nmpc"] = region_nmpc(model, settings.nmpc_horizon, Q=Q, R=settings.R_nmpc, objective="tts",
                                        u_min=plant.u_min, u_max=plant.u_max, hold=plant.hold,
                                        exogenous=plant.exogenous_indices, T_ini=settings.T_ini, dt=plant.dt)
    if "oracle" in which:
        # built per run: it reads the exact state and demand of the plant it controls
        ctrls["oracle"] = functools.partial(_oracle, settings=settings)
    if "gating" in which:
        # the classical perimeter-control baseline: PI on the inner density, acting on the boundary lights
        ctrls["gating"] = FeedbackGating(plant.n_inputs, plant.u_min, plant.u_max, K_P=settings.gating_kp,
                                         K_I=settings.gating_ki, output=names.index("inner"),
                                         input=list(plant.input_names).index("boundary"), horizon=settings.horizon)
    if "none" in which:
        # the network's own fixed-time plan: the loop reads it from the plant after the reset
        ctrls["none"] = ConstantController(None, horizon=settings.horizon, T_ini=settings.T_ini)
    return ctrls, rho_cr, info


def _region_model(settings, data, road, plant, names):
    """The MFD region model of the lattice fitted to the training runs (``mpc_mfd``, ``nmpc``).

    Its production uses a polynomial fit of each region's MFD (degree ``mfd_degree``), smooth
    for the solvers, whatever method gives the critical density.
    """
    from identification.mfd_model import fit_region_model, lattice_structure

    poly = fit_lattice_mfd(road, names, settings.mfd_degree, "polynomial")
    mi = plant.n_inputs
    lane = [road["region_lane_km"][r] for r in names]
    return fit_region_model([t.u[:, :mi] for t in data[:-1]], [t.u[:, mi:] for t in data[:-1]],
                            [t.y for t in data[:-1]], [poly[r] for r in names], lane, plant.dt,
                            lattice_structure(), np.asarray(plant.u_nominal, float))


def _oracle(plant, settings):
    from models.mfd_symbolic import OracleController

    return OracleController(plant, settings.oracle_horizon, R=settings.oracle_R, objective="tts")


def deepc_validation_error(ctrl: DeePC, traj, horizon):
    """Multi-step (open-loop, ``horizon`` samples) prediction NRMSE of DeePC on a held-out run."""
    Ti = ctrl.T_ini
    errs, ys = [], []
    for k in range(Ti, len(traj.y) - horizon, horizon):
        # the data-driven predictor: minimise the regularised fit with u fixed to the recorded inputs
        uf = traj.u[k:k + horizon]
        res = _predict_deepc(ctrl, traj.u[k - Ti:k], traj.y[k - Ti:k], uf)
        if res is not None:
            errs.append(res - traj.y[k:k + horizon])
            ys.append(traj.y[k:k + horizon])
    if not errs:
        return None
    e, y = np.vstack(errs), np.vstack(ys)
    return (np.sqrt(np.mean(e ** 2, axis=0)) / np.maximum(np.std(y, axis=0), 1e-12)).tolist()


def _predict_deepc(ctrl, u_ini, y_ini, u_future):
    """y predicted by DeePC's data model for given future inputs (least-norm g, slack-free)."""
    H = ctrl.H
    Ti, N, m, p = ctrl.T_ini, ctrl.horizon, ctrl.m, ctrl.p
    rows_known = np.r_[0:(m + p) * Ti, (m + p) * Ti:(m + p) * Ti + m * N]
    A = H[rows_known]
    b = np.concatenate([u_ini.ravel(), y_ini.ravel(), u_future.ravel()])
    g, *_ = np.linalg.lstsq(A, b, rcond=None)
    return (H[(m + p) * Ti + m * N:] @ g).reshape(N, p)


# -- 4. runs ----------------------------------------------------------------------
def run_scenario(settings, scenario, ctrls, rho_cr):
    """Run every controller on one scenario; returns ``{key: (metrics, record, road)}``."""
    out = {}
    for name, ctrl in ctrls.items():
        plant = make_plant(settings, scenario, settings.seed)
        if not hasattr(ctrl, "solve"):  # a factory of a controller that needs its own plant (the oracle)
            ctrl = ctrl(plant)
        until_done = settings.duration is None
        steps = int(np.floor((settings.cap if until_done else settings.duration) / plant.dt + 1e-9))
        t0 = time.perf_counter()
        try:
            rec = closed_loop(plant, ctrl, steps, rho_cr, u_ref="nominal", apply=1, seed=settings.seed,
                              progress=settings.progress, until_done=until_done)
            metrics = _finish(plant, settings.cap)
            road = plant.road_data()
        finally:
            plant.close()
        metrics = dict(metrics)
        st = rec.solve_times * 1e3 if name != "none" else np.zeros(0)
        metrics["solve_time_median_ms"] = float(np.median(st)) if st.size else 0.0
        metrics["solve_time_max_ms"] = float(np.max(st)) if st.size else 0.0
        metrics["solver_failures"] = int(rec.failures)
        metrics["wall_s"] = time.perf_counter() - t0
        metrics["travel_time_with_delay_min"] = metrics.get("travel_time_min", np.nan) + metrics.get(
            "depart_delay_min", 0.0)
        metrics.update(regime_figures(rec, road, region_names(plant)))
        metrics["controlled_until_s"] = float(len(rec.t) * plant.dt)
        log.info("%s / %s: travel time %.2f min, %d vehicles, %d unfinished", scenario, name,
                 metrics.get("travel_time_min", np.nan), metrics.get("vehicles", -1), metrics.get("unfinished", -1))
        out[CONTROLLER_KEYS[name]] = (metrics, rec, road)
    return out


_FORKED = {}  # what the scenario processes inherit (controllers are not pickled)


def _scenario_job(scenario):
    settings, ctrls, rho_cr = _FORKED["state"]
    return run_scenario(settings, scenario, ctrls, rho_cr)


def run_scenarios(settings, scenarios, ctrls, rho_cr) -> dict:
    """Run every controller on every scenario, the scenarios in parallel processes.

    ``settings.jobs`` processes (0: one per scenario, at most the CPU count) are forked
    after the controllers are built, so each inherits them; each process runs its scenario's
    simulations one after another (libsumo: one simulation per process). Where ``fork`` is
    not available, or with one job, everything runs in this process.

    Returns
    -------
    dict
        ``{scenario: {key: (metrics, record, road)}}`` as :func:`run_scenario` gives them.
    """
    import multiprocessing

    jobs = settings.jobs or min(len(scenarios), os.cpu_count() or 1)
    jobs = min(jobs, len(scenarios))
    if jobs <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return {scen: run_scenario(settings, scen, ctrls, rho_cr) for scen in scenarios}
    _FORKED["state"] = (settings, ctrls, rho_cr)
    try:
        with multiprocessing.get_context("fork").Pool(jobs) as pool:
            return dict(zip(scenarios, pool.map(_scenario_job, scenarios)))
    finally:
        _FORKED.clear()


def regime_figures(rec, road, names, region: str = "inner") -> dict:
    """Peak density of a region over a run and its mean flow at that sample.

    Parameters
    ----------
    rec : ClosedLoopResult
        The run (its outputs ``y`` are the region densities, in the order of ``names``).
    road : dict
        The plant's ``road_data()`` (per-road or per-region flows, time-major).
    names : sequence of str
        Region names in output order.
    region : str
        The region.

    Returns
    -------
    dict
        ``inner_density_peak_veh_km`` and ``inner_flow_at_peak_veh_h`` (NaN where the flow of
        that sample is not known), for ``region="inner"``.
    """
    y = np.asarray(rec.y, float)[:, list(names).index(region)]
    k = int(np.nanargmax(y)) if np.isfinite(y).any() else 0
    flow = _inner_flow(road, region)
    q = float(flow[k]) if k < len(flow) and np.isfinite(flow[k]) else float("nan")
    return {f"{region}_density_peak_veh_km": float(y[k]), f"{region}_flow_at_peak_veh_h": q}


def _inner_flow(road, region="inner"):
    names = road.get("region", road.get("regions"))
    flow = np.asarray(road["flow"], float)
    if flow.shape[1] == len(names) and len(set(names)) == len(names):
        return flow[:, list(names).index(region)]
    cols = [i for i, n in enumerate(names) if n == region]
    with np.errstate(all="ignore"):
        return np.nanmean(flow[:, cols], axis=1)


def plot_fig3(results, rho_cr, path):
    """Density and flow of the inner region and the control inputs, per scenario (like Fig. 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scen = list(results)
    fig, axes = plt.subplots(3, len(scen), figsize=(6 * len(scen), 9), squeeze=False, sharex="col")
    for j, s in enumerate(scen):
        for key, (metrics, rec, road) in results[s].items():
            t = rec.t / 60
            axes[0, j].plot(t, rec.y[:, 0], label=key)
            fl = _inner_flow(road)
            axes[1, j].plot(t, fl[:len(t)] if len(fl) >= len(t) else np.pad(fl, (0, len(t) - len(fl)),
                                                                             constant_values=np.nan), label=key)
            if key != "no_control":
                for i in range(rec.u.shape[1]):
                    axes[2, j].step(t, rec.u[:, i], where="post", label=f"{key}: {('boundary', 'interior')[i]}")
        axes[0, j].axhline(rho_cr[s][0], color="k", ls="--", lw=1, label=r"$\rho_{cr}$")
        axes[0, j].set_title(f"{s}: (a) density, inner region")
        axes[0, j].set_ylabel("density (veh/km)")
        axes[1, j].set_title("(b) flow, inner region")
        axes[1, j].set_ylabel("flow (veh/h)")
        axes[2, j].set_title("(c) green ratios")
        axes[2, j].set_ylabel(r"$\lambda$")
        axes[2, j].set_xlabel("time (min)")
        for a in axes[:, j]:
            a.legend(fontsize=7)
            a.grid(alpha=0.3)
    fig.tight_layout()
    _atomic_save(fig, path)
    plt.close(fig)


def _atomic_save(fig, path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def save_json(obj, path):
    """Write ``obj`` as JSON (NumPy values converted) atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, default=_json_default))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _change(gain_percent: float) -> str:
    return f"{abs(gain_percent):.1f}% {'lower' if gain_percent >= 0 else 'higher'}"


def unfinished_excess(m, base, share: float = 0.01) -> float:
    """Vehicles left unfinished beyond no control's, when above ``share`` of the demand (else 0)."""
    total = float(base.get("vehicles", 0)) + float(base.get("unfinished", 0))
    extra = float(m.get("unfinished", 0)) - float(base.get("unfinished", 0))
    return extra if total > 0 and extra > share * total else 0.0


def format_table(results_json) -> str:
    """Tables I/II layout: measured beside the paper's values."""
    lines = []
    rows = [("Travel time (min)", "travel_time_min"), ("  + insertion delay (min)", "travel_time_with_delay_min"),
            ("Time in system, all (min)", "time_in_system_min"),
            ("Waiting time (min)", "waiting_time_min"), ("Time loss (min)", "time_loss_min"),
            ("CO (kg)", "co_kg"), ("CO2 (kg)", "co2_kg"), ("HC (1e-4 kg)", "hc_kg"), ("PMx (1e-4 kg)", "pmx_kg"),
            ("NOx (1e-4 kg)", "nox_kg"), ("Vehicles completed", "vehicles"), ("Unfinished", "unfinished"),
            ("Solve time median (ms)", "solve_time_median_ms"), ("Solver failures", "solver_failures")]
    paper = PAPER if results_json.get("settings", {}).get("plant", "sumo") != "city" else {}
    for scen, ctrls in results_json["scenarios"].items():
        keys = [k for k in TABLE_ORDER if k in ctrls]
        lines.append(f"\n{scen.capitalize()} scenario (measured | paper)" if paper else f"\n{scen.capitalize()} scenario")
        lines.append(f"{'':28s}" + "".join(f"{k:>22s}" for k in keys))
        for label, key in rows:
            cells = []
            for k in keys:
                v = ctrls[k].get(key, np.nan)
                if key in ("hc_kg", "pmx_kg", "nox_kg"):
                    v = v * 1e4
                pv = paper.get(scen, {}).get(k, {}).get(key)
                cell = f"{v:10.3f}" if isinstance(v, float) else f"{v:10}"
                cell += f" | {pv:7.3f}" if pv is not None else " |        "
                cells.append(f"{cell:>22s}")
            lines.append(f"{label:28s}" + "".join(cells))
        if "no_control" in ctrls:
            base = ctrls["no_control"]["travel_time_min"]
            for k in keys:
                if k != "no_control":
                    gain = 100 * (1 - ctrls[k]["travel_time_min"] / base)
                    bd = ctrls["no_control"]["travel_time_with_delay_min"]
                    gd = 100 * (1 - ctrls[k]["travel_time_with_delay_min"] / bd)
                    line = (f"  {k}: travel time {_change(gain)} than no control "
                            f"(with the insertion delay added: {_change(gd)}")
                    bt = ctrls["no_control"].get("time_in_system_min")
                    if bt and np.isfinite(bt) and "time_in_system_min" in ctrls[k]:
                        line += f"; time in system of every vehicle: {_change(100 * (1 - ctrls[k]['time_in_system_min'] / bt))}"
                    line += ")"
                    extra = unfinished_excess(ctrls[k], ctrls["no_control"])
                    if extra:
                        line += (f"; NOT COMPARABLE on completed trips: {extra:.0f} more vehicles than with no control "
                                 "never finished (the completed-trip averages leave them out; the time in system "
                                 "counts them)")
                    lines.append(line)
    return "\n".join(lines)


CONTROLLERS = ("deepc", "mpc", "none", "gating", "mpc_mfd", "nmpc", "oracle")


def check_run(settings: LatticeSettings, out, scenarios=SCENARIOS, controllers=("deepc", "mpc", "none")) -> None:
    """Check a run before any simulation: what would only fail after the data collection.

    Parameters
    ----------
    settings : LatticeSettings
        The settings (validated on construction already).
    out : str or os.PathLike
        Output folder: it must be a folder (or not exist yet) under a writable parent.
    scenarios : sequence of str
        Scenarios to run.
    controllers : sequence of str
        Controllers to run.

    Raises
    ------
    ValueError
        Naming the problem: an unknown scenario or controller, an empty list, an output path
        that is a file or not writable, or data too short for the controllers' window.
    """
    if not scenarios or any(s not in SCENARIOS for s in scenarios):
        raise ValueError(f"scenarios must be taken from {', '.join(SCENARIOS)}, got {list(scenarios)}")
    if not controllers or any(c not in CONTROLLERS for c in controllers):
        raise ValueError(f"controllers must be taken from {', '.join(CONTROLLERS)}, got {list(controllers)}")
    if "oracle" in controllers and settings.plant != "mfd":
        raise ValueError(f"the oracle uses the plant's own equations: it needs plant='mfd', not {settings.plant!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output folder {out} exists and is not a folder")
    parent = out if out.exists() else next((q for q in out.absolute().parents if q.exists()), Path("/"))
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"output folder {out}: {parent} is not writable")
    probe = make_plant(settings, scenarios[0], settings.seed)
    try:
        m, p = probe.n_inputs + probe.n_exogenous, probe.n_outputs
        demand = getattr(probe.plant, "demand", None)
    finally:
        probe.close()
    if settings.duration is not None and hasattr(demand, "peak_time") and hasattr(demand, "base"):
        last = float(demand.peak_time + demand.base / 2)
        if settings.duration < last:
            raise ValueError(f"the controlled period (duration {settings.duration:g} s) ends before the last departures "
                             f"of the demand ({demand.peak_time - demand.base / 2:g}-{last:g} s): the input frozen then "
                             "would decide the result; leave duration unset to control until the network is empty")
    L = settings.T_ini + settings.horizon
    steps = int(round(settings.data_duration / _plant_dt(settings)))
    columns = (settings.data_runs - 1) * (steps - L + 1)
    need = m * L + 1
    if {"deepc", "mpc", "mpc_mfd", "nmpc"} & set(controllers) and columns < need:
        raise ValueError(f"too little data: {settings.data_runs - 1} training runs of {steps} samples give {columns} "
                         f"data-matrix columns for a window of T_ini + horizon = {L}, and {m} inputs need at least "
                         f"{need}; lengthen data_duration or add data_runs")


def run_lattice(settings: LatticeSettings, out, scenarios=SCENARIOS, controllers=("deepc", "mpc", "none")):
    """Run the whole comparison and write ``results.json``, ``trajectories.h5``, ``data.h5`` and PNGs into ``out``.

    ``controllers`` are taken from ``"deepc"``, ``"mpc"``, ``"none"`` (the fixed-time plan)
    and ``"gating"`` (PI feedback gating of the boundary lights on the inner density,
    :class:`toolbox.gating.FeedbackGating`, the classical perimeter-control baseline).

    Everything is checked first (:func:`check_run`), then written into a temporary folder
    beside ``out`` that replaces ``out`` only when the run is complete, with a
    ``manifest.json`` (run id, files, SHA-256) written last: an interrupted run leaves the
    earlier ``out`` as it was, and a folder never mixes two runs.

    Returns
    -------
    dict
        The content of ``results.json``.
    """
    check_run(settings, out, scenarios, controllers)
    out = Path(out)
    with run_folder(out) as work:
        summary = _run_lattice(settings, work, scenarios, controllers)
    return summary


def _run_lattice(settings, out, scenarios, controllers):
    t0 = time.perf_counter()
    data, road = collect_data(settings)
    t_data = time.perf_counter() - t0
    save_dataset(out / "data.h5", Dataset(data, metadata={"settings": dataclasses.asdict(settings)}))
    probe = make_plant(settings, "uncongested", settings.seed)
    regions = region_names(probe)
    fits = fit_lattice_mfd(road, regions, settings.mfd_degree, settings.mfd_method, settings.mfd_plateau_share)
    save_mfd_plot([fits[r] for r in regions], out / "mfd.png")
    ctrls, rho_cr, info = build_controllers(settings, data, fits, probe, controllers, road=road)
    probe.close()
    if "deepc" in ctrls:
        info["deepc_validation_nrmse"] = deepc_validation_error(ctrls["deepc"], data[-1], settings.horizon)
    log.info("MFD: rho_cr %s, rho_max %s (veh/km)", info["rho_cr"], info["rho_max"])
    results, summary = {}, {"scenarios": {}, "settings": dataclasses.asdict(settings), "info": info}
    trajs = []
    results = run_scenarios(settings, scenarios, ctrls, rho_cr)
    for scen in scenarios:
        summary["scenarios"][scen] = {k: {kk: _json_default(vv) if isinstance(vv, (np.generic, np.ndarray)) else vv
                                          for kk, vv in m.items()} for k, (m, _, _) in results[scen].items()}
        for k, (m, rec, rd) in results[scen].items():
            T = len(rec.y)  # road data past the controlled part (the run-out to empty) is left out here
            rd = {"density": np.asarray(rd["density"], float)[:T], "flow": np.asarray(rd["flow"], float)[:T]}
            trajs.append(Trajectory(u=rec.u_full, y=rec.y, dt=float(rec.t[1] - rec.t[0]) if len(rec.t) > 1 else 1.0,
                                    extra={"y_ref": rec.y_ref, "road_density": np.asarray(rd["density"], float),
                                           "road_flow": np.asarray(rd["flow"], float)},
                                    metadata={"scenario": scen, "controller": k, "failures": rec.failures}))
    save_dataset(out / "trajectories.h5", Dataset(trajs, metadata={"what": "closed-loop runs"}))
    plot_fig3(results, {s: rho_cr for s in results}, out / "fig3.png")
    summary["wall_s"] = time.perf_counter() - t0
    summary["wall_data_s"] = t_data
    save_json(summary, out / "results.json")
    return summary


@contextlib.contextmanager
def run_folder(out: Path):
    """Yield a fresh temporary folder beside ``out``; on success it replaces ``out`` whole.

    A ``manifest.json`` (run id, time, every file with its size and SHA-256) is written
    into it last. On any exception (SIGINT, SIGTERM turned into ``SystemExit`` by the CLI)
    the temporary folder is removed and ``out`` is left as it was.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    run_id = uuid.uuid4().hex[:12]
    work = out.parent / f".{out.name}.partial-{run_id}"
    work.mkdir()
    try:
        yield work
        files = sorted(q for q in work.rglob("*") if q.is_file())
        manifest = {"run_id": run_id, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    "files": {str(q.relative_to(work)): {"bytes": q.stat().st_size, "sha256": _sha256(q)}
                              for q in files}}
        save_json(manifest, work / "manifest.json")
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{run_id}"
            os.replace(out, old)
        os.replace(work, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
