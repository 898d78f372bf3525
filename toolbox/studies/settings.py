"""The settings of a comparison run (:class:`LatticeSettings`) and the case study they select (:func:`case_study`).

``plant`` selects a built-in case study: ``"sumo"`` (the lattice in SUMO), ``"mfd"`` (the
lattice as an MFD model) or ``"city"``: a user's SUMO scenario (``sumocfg``, with ``inner`` and
``demand_scales``), a SUMO network with generated inbound demand (``net_file``), or Bad
Hersfeld when neither is given (:mod:`toolbox.studies.city`); ``"city-scale"``: the generated
Zurich-sized city (:class:`toolbox.studies.city.CityScale`).
"""
from __future__ import annotations

import dataclasses
import functools
import shlex
from dataclasses import dataclass

import numpy as np

from models.aggregates import AGGREGATES
from models.scenario import TRAFFIC_MODELS, SumoScenario
from models.sumo import MAX_SIM_SEED_OFFSET

from .casestudy import CaseStudy

__all__ = ["LatticeSettings", "parse_overrides", "case_study", "check_timing", "PLANTS", "STUDY_FIELDS",
           "ADDED_FIELDS", "KEY_DEFAULTS", "key_fields"]

PLANTS = ("sumo", "mfd", "city", "city-scale")
STUDY_FIELDS = ("sumocfg", "net_file", "inner", "demand_scales")
"""The settings that describe a scenario city (left out of sweep keys at their defaults)."""

ADDED_FIELDS = ("reference_share", "gates_only", "gate_reference", "deepc_regimes", "tracking_below", "traffic_model",
                "tts_weight", "exclude_gates", "gate_stages", "gate_check", "gate_check_seed", "mfd_plateau",
                "density_aggregate", "plan_floor", "data_seed", "plan_hold", "hold_unsigned", "plan_band",
                "monitor", "monitor_ahead", "monitor_drift", "monitor_threshold", "deepc_ensemble", "deepc_risk",
                "deepc_pool", "mpc_pool", "rule_gains", "sim_seed_offset")
"""Settings added after data caches and sweeps were first keyed: left out of their keys at their
defaults, so the caches and sweep folders made before them still resume."""

KEY_DEFAULTS = {"density_aggregate": "mean"}
"""Settings whose default became None (resolved per case study) after they were keyed: the value
they had before, which the keys leave out as they left out the default (:func:`key_fields`), so
the lattice's keys stay what they were while a city's default moves."""


PLANT_REVISIONS = {"city": 2, "city-scale": 2}
"""Revisions of a plant's behaviour since the first keys, per ``plant`` (a fix that changes its
runs): keyed as ``plant_revision`` by :func:`key_fields`, so data and runs of the behaviour before
the fix are never read back. 2: the cities' gates meter the inflow into the inner region
(:func:`models.sumo_tls.read_plan`; before, 4 of Bad Hersfeld's 7 gates were re-timed the wrong
way round). The lattice's gates did not change, nor did its keys."""


def key_fields(settings: "LatticeSettings", leave_out=(), unset_at_default=()) -> dict:
    """The settings as the fields of a cache or run key.

    Parameters
    ----------
    settings : LatticeSettings
        The resolved settings.
    leave_out : collection of str
        Fields never in the key.
    unset_at_default : collection of str
        Fields in the key only where they differ from their defaults (those added after the
        first keys, :data:`ADDED_FIELDS`, and the like): earlier keys stay what they were. A
        field of :data:`KEY_DEFAULTS` counts as at its default at the value it had before its
        default became the case study's.

    Returns
    -------
    dict
        Field name -> value. ``traffic_model`` is keyed by the model that runs, not by the
        setting: a scenario city run microscopically has ``"micro"``, one run mesoscopically (as
        every scenario ran before the model became the configuration's) none, so the keys of
        earlier meso runs stay theirs and never name a micro run. ``gate_check_seed`` is left
        out when ``gate_check`` is ``"off"`` (no check, nothing it changes). ``plant_revision`` is
        the plant's :data:`PLANT_REVISIONS` entry, where it has one.
    """
    defaults = {f.name: KEY_DEFAULTS.get(f.name, f.default) for f in dataclasses.fields(settings)
                if f.name in unset_at_default}
    out = {k: v for k, v in dataclasses.asdict(settings).items()
           if k not in leave_out and not (k in defaults and v == defaults[k])}
    if "traffic_model" not in leave_out:
        out.pop("traffic_model", None)
        if settings.sumocfg is not None:
            try:
                if not _runs_meso(settings.sumocfg, settings.traffic_model):
                    out["traffic_model"] = "micro"
            except (OSError, ValueError):  # an unreadable configuration: its run fails and says why
                out["traffic_model"] = settings.traffic_model
    if settings.gate_check == "off":  # the check's seed matters only to a check
        out.pop("gate_check_seed", None)
    if settings.plant in PLANT_REVISIONS:
        out["plant_revision"] = PLANT_REVISIONS[settings.plant]
    return out


@dataclass
class LatticeSettings:
    """Settings of the lattice comparison."""

    plant: str = "sumo"
    """The built-in case study (:func:`case_study`): ``"sumo"`` (the lattice in SUMO mesoscopic,
    through libsumo), ``"mfd"`` (the synthetic MFD model) or ``"city"``: the scenario of
    ``sumocfg``, the network of ``net_file`` with generated inbound demand, or, when neither
    is given, Bad Hersfeld in SUMO (:mod:`models.city`: its 7 gates and 11 interior lights in
    two groups; first steps, not calibrated: ``docs/city.rst``); ``"city-scale"``: the generated
    Zurich-sized city (:mod:`models.citygen`, ``benchmarks/bench_city_scale.py``)."""
    sumocfg: str | None = None
    """``plant="city"``: a SUMO configuration run as it names its net, route and additional files
    and its time window (:class:`toolbox.studies.city.ScenarioCity`)."""
    net_file: str | None = None
    """``plant="city"``: a SUMO network run with generated inbound demand
    (:class:`toolbox.studies.city.NetCity`; None with no ``sumocfg``: Bad Hersfeld)."""
    inner: str | None = None
    """``sumocfg`` only: a file of the inner region's edge ids or its polygon
    (:func:`models.city.read_inner`); None: the loaded centre, found by a short no-control run."""
    demand_scales: tuple[float, ...] = (1.0,)
    """``sumocfg`` only: the demand scales (SUMO's ``--scale``), one scenario ``scale_<S>`` each."""
    traffic_model: str = "scenario"
    """``sumocfg`` only: SUMO's traffic model (:attr:`models.scenario.SumoScenario.traffic_model`):
    ``"scenario"`` the configuration's own (microscopic unless it sets ``mesosim``), so that no
    control is plain SUMO on the configuration; ``"meso"`` the mesoscopic model with junction
    control, as the lattice and the generated cities run (several times faster); ``"micro"``."""
    seed: int = 0
    """Seed of the evaluation runs (data runs use seeds derived from it, unless ``data_seed`` is set)."""
    data_seed: int | None = None
    """Seed the excitation runs derive theirs from; None: :attr:`seed`. Set, every seed of a sweep
    uses the one data set of ``data_seed`` (as data collected once and used on many days), which
    costs one set of data runs instead of one per seed; the results are then those of that data set.
    The data are those a run at ``seed = data_seed`` collects (the same cache entry)."""
    sim_seed_offset: int = 0
    """Added to each run's seed for the simulator's own randomness only (SUMO's ``--seed``: each
    vehicle's speed factor, departure details; a scenario's ``--scale`` sampling); the trips stay
    the seed's. ``0``: SUMO's seed is the run's. The controller ``"twin"`` runs the plan with this
    plus :data:`~toolbox.studies.controllers.TWIN_SEED_OFFSET`. The MFD plant has no randomness
    of its own: there it changes nothing."""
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
    gates_only: bool = False
    """The controllers' inputs: one green ratio for the gates (the ``boundary`` group) and one for
    the other controlled lights (``interior``), or, with True, the gates' alone, the other lights
    keeping their plan (one input: the same excitation in fewer directions)."""
    exclude_gates: tuple[str, ...] = ()
    """Gates (light ids) taken out of the ``boundary`` group and held at their plan, e.g. the
    ``non_metering`` list of ``deepc-traffic gates`` (:func:`toolbox.studies.gates.check_gates`):
    gates whose green does not meter the inflow. An id that is not a gate of the case study, or
    excluding every gate, is an error when the plant is built. ``--set exclude_gates=B2,B5``."""
    gate_stages: tuple[str, ...] = ()
    """Lights whose ratio is the share of a green stage chosen by hand, as ``"id=k"`` (``k``: the
    stage's index in the program, 0 the first), e.g. the ``recommended`` list of ``deepc-traffic
    gates --stages`` (the stage measured metering the inflow best). The other lights keep the rule
    of :mod:`models.sumo_tls`. ``--set gate_stages=J0=1,J30=0``."""
    gate_check: str = "off"
    """Check the gates in SUMO before the data runs (:func:`toolbox.studies.gates.check_gates`):
    ``"off"`` (default); ``"report"``: one pass of the check on the stages as re-timed, its verdict
    in ``results.json`` (``info["gate_check"]``) and ``gates.json``, ``gates.png`` in the output
    folder, a warning when no gate meters; ``"apply"``: the stage search as well (every green
    stage of every gate tried), and the comparison then runs on the recommended
    :attr:`gate_stages` and :attr:`exclude_gates` (when no gate meters on any stage, on the gates
    as they are, with a warning). It costs one set of data-level runs per pass (``"apply"``: one
    per stage index); with :attr:`data_cache` set its result is cached there and shared by the
    runs that need the same check."""
    gate_check_seed: int = 100
    """Seed of the gate check's runs (:attr:`gate_check`; default 100, a tuning seed): the check
    configures the inputs, so it is kept apart from the reported seeds, and is the same check for
    every seed of a sweep."""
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
    tracking: str | None = None
    """Density tracking of both controllers: ``"two_sided"`` (the paper) or ``"upper"`` (only
    densities above the critical one are penalised). None: the case study's
    (:attr:`CaseStudy.tracking`): the paper's two-sided cost on the MFD plant, ``"upper"`` on the
    SUMO lattice (with the two-sided cost no tuned DeePC point beat no control on the tuning seeds,
    ``docs/lattice.rst``) and on the cities, where the two-sided cost, pushing an uncongested
    centre up to its critical density, costs 7-34% of travel time on a test grid
    (``docs/city.rst``)."""
    tracking_outer: str | None = None
    """Tracking mode of the outer region alone (None: ``tracking``); e.g. ``"upper"`` with
    ``Q_outer > 0`` keeps the outer region from exceeding its critical density without
    rewarding vehicles held in it."""
    tracking_below: float = 0.0
    """With ``"upper"`` tracking, the weight of a density below the critical one relative to one
    above it (:attr:`~toolbox.predictive.PredictiveOptions.below_weight`): 0 (the default) leaves
    an uncongested prediction free, 1 is the two-sided cost; in between, an uncongested region is
    pulled up gently and a congested one pushed down at full weight."""
    tts_weight: float = 0.0
    """Economic weight of the vehicles in the network in the cost of DeePC, the ARX MPC and
    ``mpc_mfd`` (:attr:`~toolbox.predictive.PredictiveOptions.y_linear`): the predicted network
    mean density, each region's density weighted by its share of the lane-kilometres (veh/km,
    proportional to the vehicles in the network, whose sum over the horizon is the total time
    spent), costs this much per veh/km and sample, next to the density tracking. 0 (the default)
    leaves it out, as in the paper. Above ``y_soft`` divided by a region's lane share, it outweighs
    the soft density bounds and pushes that region's predictions below 0."""
    R: float | None = None
    """DeePC's weight of the green-ratio deviation from the nominal plan. None: the value tuned
    for the plant (:meth:`CaseStudy.tuned_values`, written by ``examples/tune_lattice.py --write``)."""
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
    deepc_online: int = 0
    """Online data updates of DeePC (:class:`toolbox.online.OnlineDeePC`): every this many solves,
    DeePC is rebuilt on the data runs plus the samples of the run so far; 0 (default): the data
    runs only, as in the paper."""
    deepc_ensemble: tuple[int, ...] = ()
    """Data seeds of further data sets for DeePC: with any, DeePC is an
    :class:`toolbox.ensemble.EnsembleDeePC` over the run's own data set (of ``data_seed``, or of
    ``seed``) and the data set of each seed here (collected, cached and keyed as with ``data_seed``,
    each with its last run held out). One input sequence is chosen for all their predictors, and the
    spread of their predictions costs :attr:`deepc_risk`: DeePC moves where the data sets agree. The
    MFD, the other controllers and the data gains use the run's own data set. Empty (default): one
    data set. ``--set deepc_ensemble=100,101,102``."""
    deepc_risk: float = 1.0
    """Weight of the spread of :attr:`deepc_ensemble`'s predictions (``risk`` of
    :class:`toolbox.ensemble.EnsembleDeePC`; 1 with two-sided tracking: the mean of the members' costs)."""
    deepc_pool: bool = False
    """With :attr:`deepc_ensemble`: pool the data sets (their training runs) into one DeePC's mosaic
    Hankel matrix instead of one predictor each, the other way to use the same data (a ``g`` may
    mix the sets' columns, and nothing weighs their disagreement)."""
    mpc_pool: bool = False
    """With :attr:`deepc_ensemble`: fit MPC's ARX model on the run's data set and the ensemble's
    sets pooled, so that MPC learns from the same data as the ensemble's DeePC (default: the run's
    own data set only)."""
    monitor: tuple[str, ...] = ()
    """Regions whose density a watch on DeePC's predictions follows (:class:`toolbox.monitor.PredictionMonitor`),
    e.g. ``outer``. Each is compared :attr:`monitor_ahead` samples on with what DeePC's data model predicted
    for the inputs applied, in units of its error on the held-out data run. When the
    measured densities run above the predictions by a one-sided CUSUM of :attr:`monitor_threshold`
    (allowance :attr:`monitor_drift` per sample), DeePC hands over to the plan for the rest of the run and
    the run says so (``monitor_switched_min``). Empty (default): no watch. ``--set monitor=outer``."""
    monitor_ahead: int = 5
    """Samples ahead of the predictions :attr:`monitor` compares (1 to the horizon, checked when
    :attr:`monitor` is set)."""
    monitor_drift: float = 0.5
    """The CUSUM's allowance per sample of :attr:`monitor`, in units of the held-out error."""
    monitor_threshold: float = 10.0
    """The CUSUM value at which :attr:`monitor` hands over to the plan."""
    deepc_regimes: float | None = None
    """DeePC with one predictor per regime (:class:`toolbox.regime.RegimeDeePC`): the data windows
    split at this share of the inner region's critical density, one DeePC from the windows below,
    one from those above, the one used chosen by the inner density of the last sample. None
    (default): one predictor from all the data, as in the paper."""
    arx_order: int | None = None
    """Lags of the ARX model identified for MPC; None: the value tuned for the plant."""
    gating_kp: float | None = None
    """Proportional gain of the feedback-gating baseline (``"gating"``; green ratio per veh/km);
    None: the value tuned for the plant."""
    gating_ki: float | None = None
    """Integral gain of the feedback-gating baseline (green ratio per veh/km and cycle); None:
    the value tuned for the plant."""
    rule_gains: tuple[float, ...] | None = None
    """Gains of the static rule (``"rule"``, :class:`toolbox.rule.ExcessFeedback`): one per chosen
    input in the plant's order (green ratio per veh/km of the inner density above its reference;
    any sign), added to the input reference. Needed by ``"rule"``; e.g. distilled from DeePC's runs
    on tuning seeds with ``examples/distil_rule.py``. Not tuned per plant."""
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
    mfd_plateau: str = "adjacent"
    """Binned MFD: which bins make the plateau (:func:`identification.mfd_fit.fit_mfd`).
    ``"adjacent"`` (default): the run of adjacent bins within ``mfd_plateau_share`` of the best
    one. ``"span"``: every bin from the first to the last within that share (an MFD is
    unimodal: a bin of few points dipping below the share between two that reach it is
    noise)."""
    reference_share: float = 1.0
    """Each region's density reference is this share of its critical density, for every
    controller that tracks one (DeePC, the ARX MPC and ``mpc_mfd``, the gating's set point). 1:
    the critical density itself, as in the paper; below 1 a margin for predictions that miss how
    fast a region fills (at most 2). ``mpc_mfd`` stays linearised at ``mpc_mfd_density`` times the
    critical density; nmpc and the oracle minimise the total time spent and take no reference."""
    gate_reference: float | None = None
    """The gates' input reference (a green ratio) in the input cost of every controller that has
    one (DeePC, the ARX MPC, ``mpc_mfd``, nmpc, the oracle): their input weight pulls the gates
    (the ``boundary`` group) towards it instead of towards the plan, the other lights staying
    pulled to theirs. None: the plan. Perimeter control's "open unless the centre fills": with the
    one-sided cost (``tracking="upper"``) an uncongested prediction costs nothing and the gates go to
    this value, a prediction above the critical density closes them. The gating and no control
    do not use it. On the lattice's tuning seeds (0.6) DeePC did no better than holding it
    (``docs/lattice.rst``)."""
    plan_floor: tuple[str, ...] = ()
    """Controller inputs (by name, e.g. ``interior``) that may open beyond the plan but never
    close below it: for every controller their lower bound is the plan's value, read from the
    plant after its reset (:func:`toolbox.studies.inputs.input_bounds`). The data runs keep the
    full box, and no control runs the plan. On Bad Hersfeld less interior green than the plan was
    measured to be a cliff in congestion (``docs/city.rst``). ``--set plan_floor=interior``."""
    plan_hold: tuple[str, ...] = ()
    """Controller inputs (by name) held at the plan: for every controller their lower and upper
    bounds are the plan's value, read from the plant after its reset (as :attr:`plan_floor`);
    the data runs still excite them. ``--set plan_hold=interior``."""
    plan_band: float | None = None
    """How far (in green ratio) every controller's inputs may move from the plan: their bounds are
    ``[plan - plan_band, plan + plan_band]`` within the plant's box, the plan read from the plant
    after its reset (:func:`toolbox.studies.inputs.input_bounds`; with :attr:`plan_floor` and
    :attr:`plan_hold` as well, the tighter bound holds). Adaptive signal control in the field works
    this way: it moves the splits of a base plan within set limits. The data runs keep the full
    box, and no control runs the plan. None: the plant's box. ``--set plan_band=0.1``."""
    hold_unsigned: bool = False
    """Add to :attr:`plan_hold`, after the data runs, every input whose effect on the inner
    density the data do not sign (:func:`toolbox.studies.data.data_gains`: a first-order ARX
    model's effect one sample on within two standard errors of zero). A data-driven controller
    then moves only the inputs whose lever the data show, and with none it runs the plan. The
    run's settings in ``results.json`` hold the inputs it held. At Bad Hersfeld it is no guard
    against harm (``docs/city.rst``, "Which data set DeePC learns from"): off by default."""
    mfd_degree: int = 2
    """Degree of the MFD polynomial (``mfd_method="polynomial"``) whose maximum is the critical
    density. 2 (a parabola, as Greenshields) gives a steadier critical density over the seeds
    than 3, whose maximum wanders along the flat top of the inner region's MFD."""
    y_soft: float | None = 1e3
    """Weight of the soft density bounds ``[0, rho_max]`` of both controllers (None: hard bounds,
    as in the paper; a prediction that cannot meet them is then an infeasible QP, and the loop
    falls back to the previous input: measured up to 18 of 49 MPC solves in congestion)."""
    density_aggregate: str | None = None
    """How a SUMO plant makes a region's density from its roads' sensors, for the controllers'
    outputs and the MFD fit alike (:class:`models.sumo.SumoPlant` ``aggregate``; the MFD's flow is
    aggregated the same way). ``"mean"``: the plain mean of the road densities, the paper's
    average of loop detectors. ``"length_weighted"``: weighted by each road's lane length, that is
    the region's vehicles per lane-km, the MFD literature's accumulation-based density. On a
    network built from OpenStreetMap the two differ: a third of Bad Hersfeld's centre roads are
    shorter than 30 m (junction connectors), whose densities reach 1,000 veh/km with one queued
    car, and they dominate the plain mean (``docs/city.rst``). None (default): the case study's
    (:attr:`CaseStudy.density_aggregate`): ``"mean"`` on the lattice, as the paper, and
    ``"length_weighted"`` on the cities, whose roads are a user's."""
    sensor_failure: float = 0.0
    """Fraction of road sensors returning no data (robustness study)."""
    forecast_bias: float = 1.0
    """Multiplier of the demand forecast given to the controllers (robustness study)."""
    sumo_options: str | None = None
    """Extra SUMO command-line options of the SUMO plants, as one string split like a shell
    does (e.g. ``"--meso-jam-threshold 0.6"``); options the plant sets itself are refused by
    SUMO when the first run starts. None: the plant's calibrated options
    (:attr:`CaseStudy.sumo_options`: the lattice runs with ``--meso-jam-threshold 0.6``, the regime in
    which no control drives the inner region into the congested branch of its MFD,
    ``docs/lattice.rst``; the city with none)."""
    cap: float = 7200.0
    """Simulation time at which a run is stopped at the latest (s)."""
    progress: bool = True
    """Show progress bars."""
    jobs: int = 0
    """Processes that run the excitation runs, and then the closed-loop runs (one per scenario
    and controller), side by side (libsumo runs one simulation per process); 0: one per run, at
    most the number of CPU cores; 1: in this process. The results are the same either way."""
    data_cache: str | None = None
    """A folder where the excitation runs' data are kept and shared (:mod:`toolbox.studies.data`):
    runs whose settings differ only in the controllers' (a tuning grid) run the data once. None:
    no cache (every run collects its own). A sweep sets it to its own ``DIR/data``."""

    def __post_init__(self):
        """Check every field before anything runs (a bad value fails here, not after the data runs).

        Fields left at None take the case study's defaults: its calibrated SUMO options and the
        controller values tuned for it (:meth:`CaseStudy.tuned_values`). The timing of a city
        (its sampling time needs its network) is checked by :func:`check_timing` at
        :func:`toolbox.studies.pipeline.check_run`.
        """
        def check(ok, msg):
            if not ok:
                raise ValueError(f"LatticeSettings: {msg}")

        if not isinstance(self.demand_scales, tuple):  # a list (from JSON) or one number
            self.demand_scales = tuple(self.demand_scales) if isinstance(self.demand_scales, list) else (self.demand_scales,)
        if isinstance(self.exclude_gates, (list, str)):  # a list (from JSON) or one id
            self.exclude_gates = tuple(self.exclude_gates) if isinstance(self.exclude_gates, list) else (self.exclude_gates,)
        check(isinstance(self.exclude_gates, tuple) and all(isinstance(g, str) and g for g in self.exclude_gates),
              f"exclude_gates must be light ids, got {self.exclude_gates!r}")
        for name in ("plan_floor", "plan_hold"):
            value = getattr(self, name)
            if isinstance(value, (list, str)):  # a list (from JSON) or one name
                value = tuple(value) if isinstance(value, list) else (value,)
                setattr(self, name, value)
            check(isinstance(value, tuple) and all(isinstance(g, str) and g for g in value),
                  f"{name} must be input names (e.g. interior), got {value!r}")
        check(isinstance(self.hold_unsigned, bool), f"hold_unsigned must be True or False, got {self.hold_unsigned!r}")
        if isinstance(self.monitor, (list, str)):  # a list (from JSON) or one region
            self.monitor = tuple(self.monitor) if isinstance(self.monitor, list) else (self.monitor,)
        check(isinstance(self.monitor, tuple) and all(isinstance(r, str) and r for r in self.monitor),
              f"monitor must be region names (e.g. outer), got {self.monitor!r}")
        check(is_int(self.monitor_ahead) and 1 <= self.monitor_ahead and (not self.monitor or not is_int(self.horizon)
                                                                    or self.monitor_ahead <= self.horizon),
              f"monitor_ahead must be an integer from 1 to the horizon {self.horizon} (with monitor set), got "
              f"{self.monitor_ahead!r}")
        check(is_num(self.monitor_drift) and self.monitor_drift >= 0,
              f"monitor_drift must be a non-negative number, got {self.monitor_drift!r}")
        check(is_num(self.monitor_threshold) and self.monitor_threshold > 0,
              f"monitor_threshold must be a positive number, got {self.monitor_threshold!r}")
        check(self.plan_band is None or (is_num(self.plan_band) and 0 < self.plan_band < 1),
              f"plan_band must be None (the plant's box) or a green ratio in (0, 1), got {self.plan_band!r}")
        if isinstance(self.gate_stages, (list, str)):
            self.gate_stages = tuple(self.gate_stages) if isinstance(self.gate_stages, list) else (self.gate_stages,)
        try:
            self.stage_map()
        except (TypeError, ValueError, AttributeError):
            check(False, f"gate_stages must be 'id=k' entries with k a stage index >= 0, got {self.gate_stages!r}")
        check(not self.gate_stages or self.plant != "mfd",
              "gate_stages choose the stage a SUMO light re-times; the MFD plant has no light programs")
        check(self.gate_check in ("off", "report", "apply"),
              f"gate_check must be 'off', 'report' or 'apply', got {self.gate_check!r}")
        check(self.gate_check == "off" or self.plant != "mfd",
              "gate_check measures the gates' flows in SUMO; the MFD plant has no light programs")
        check(is_int(self.gate_check_seed) and self.gate_check_seed >= 0,
              f"gate_check_seed must be a non-negative integer, got {self.gate_check_seed!r}")
        check(self.plant in PLANTS, f"plant must be one of {', '.join(map(repr, PLANTS))}, got {self.plant!r}")
        check(self.plant == "city" or (self.sumocfg is None and self.net_file is None),
              f"sumocfg and net_file describe a city: they need plant='city', not {self.plant!r}")
        check(self.sumocfg is None or self.net_file is None,
              "give sumocfg (a scenario with its routes) or net_file (generated demand), not both")
        check(self.sumocfg is not None or tuple(self.demand_scales) in ((1.0,), (1,)),
              f"demand_scales {list(self.demand_scales)} apply to a scenario city (sumocfg); the other studies "
              "set their demand with peak_flow")
        check(self.inner is None or self.sumocfg is not None,
              "inner applies to a scenario city (sumocfg); a network with generated demand takes the hull "
              "of its controlled lights as the inner region")
        check(self.traffic_model in TRAFFIC_MODELS,
              f"traffic_model must be one of {', '.join(map(repr, TRAFFIC_MODELS))}, got {self.traffic_model!r}")
        check(self.traffic_model == "scenario" or self.sumocfg is not None,
              "traffic_model applies to a scenario city (sumocfg); the lattice and the generated cities run "
              "SUMO's mesoscopic model")
        study = case_study(self)
        if self.sumo_options is None:
            self.sumo_options = study.sumo_options
        if self.tracking is None:
            self.tracking = study.tracking
        if self.density_aggregate is None:
            self.density_aggregate = study.density_aggregate
        for name, value in study.tuned_values().items():
            if getattr(self, name) is None:
                setattr(self, name, value)

        for name in ("samples_per_cycle", "T_ini", "horizon", "arx_order", "excitation_cycles", "nmpc_horizon",
                     "oracle_horizon"):
            v = getattr(self, name)
            check(is_int(v) and v >= 1, f"{name} must be a positive integer, got {v!r}")
        check(self.deepc_regimes is None or (is_num(self.deepc_regimes) and self.deepc_regimes > 0),
              f"deepc_regimes must be None or a positive share of the critical density, got {self.deepc_regimes!r}")
        check(not (self.deepc_regimes is not None and self.deepc_online),
              "deepc_regimes and deepc_online cannot be combined (the online rebuild keeps one predictor)")
        if isinstance(self.deepc_ensemble, (list, int)) and not isinstance(self.deepc_ensemble, bool):
            self.deepc_ensemble = tuple(self.deepc_ensemble) if isinstance(self.deepc_ensemble, list) \
                else (self.deepc_ensemble,)
        own = self.data_seed if self.data_seed is not None else self.seed
        check(isinstance(self.deepc_ensemble, tuple) and all(is_int(s) and s >= 0 for s in self.deepc_ensemble)
              and len(set(self.deepc_ensemble)) == len(self.deepc_ensemble) and own not in self.deepc_ensemble,
              f"deepc_ensemble must be distinct non-negative data seeds other than the run's own data seed {own!r}, "
              f"got {self.deepc_ensemble!r}")
        check(not (self.deepc_ensemble and (self.deepc_regimes is not None or self.deepc_online)),
              "deepc_ensemble cannot be combined with deepc_regimes or deepc_online (each keeps one data set)")
        check(isinstance(self.deepc_pool, bool) and (not self.deepc_pool or self.deepc_ensemble),
              f"deepc_pool must be True or False, and True only with deepc_ensemble, got {self.deepc_pool!r}")
        check(isinstance(self.mpc_pool, bool) and (not self.mpc_pool or self.deepc_ensemble),
              f"mpc_pool must be True or False, and True only with deepc_ensemble, got {self.mpc_pool!r}")
        check(is_num(self.deepc_risk) and np.isfinite(self.deepc_risk) and self.deepc_risk >= 0,
              f"deepc_risk must be a finite non-negative number, got {self.deepc_risk!r}")
        check(not (self.deepc_regimes is not None and self.monitor),
              "monitor and deepc_regimes cannot be combined (the watch needs one predictor's predict)")
        check(is_int(self.deepc_online) and self.deepc_online >= 0,
              f"deepc_online must be a non-negative integer (solves between rebuilds, 0: off), got {self.deepc_online!r}")
        check(is_int(self.data_runs) and self.data_runs >= 2,
              f"data_runs must be an integer >= 2 (one run is held out), got {self.data_runs!r}")
        check(is_int(self.mfd_degree) and self.mfd_degree >= 2, f"mfd_degree must be an integer >= 2, got {self.mfd_degree!r}")
        check(self.horizon >= self.samples_per_cycle,
              f"horizon ({self.horizon}) must cover at least one cycle ({self.samples_per_cycle} samples)")
        check(is_int(self.seed) and self.seed >= 0, f"seed must be a non-negative integer, got {self.seed!r}")
        check(is_int(self.sim_seed_offset) and 0 <= self.sim_seed_offset <= MAX_SIM_SEED_OFFSET,
              f"sim_seed_offset must be a non-negative integer (at most {MAX_SIM_SEED_OFFSET}), got "
              f"{self.sim_seed_offset!r}")
        check(self.sim_seed_offset == 0 or self.plant != "mfd",
              "sim_seed_offset moves SUMO's own seed; the MFD plant draws nothing of its own")
        check(self.data_seed is None or (is_int(self.data_seed) and self.data_seed >= 0),
              f"data_seed must be None or a non-negative integer, got {self.data_seed!r}")
        check(self.exogenous in ("inflow", "schedule"), f"exogenous must be 'inflow' or 'schedule', got {self.exogenous!r}")
        check(self.mfd_method in ("binned", "polynomial"),
              f"mfd_method must be 'binned' or 'polynomial', got {self.mfd_method!r}")
        check(is_num(self.reference_share) and 0 < self.reference_share <= 2,
              f"reference_share must be in (0, 2], got {self.reference_share!r}")
        check(self.gate_reference is None or (is_num(self.gate_reference) and 0 < self.gate_reference < 1),
              f"gate_reference must be None (the plan) or a green ratio in (0, 1), got {self.gate_reference!r}")
        check(self.density_aggregate in AGGREGATES,
              f"density_aggregate must be {' or '.join(map(repr, AGGREGATES))}, got {self.density_aggregate!r}")
        check(self.density_aggregate == "mean" or self.plant != "mfd",
              "density_aggregate weighs a SUMO plant's road sensors; the MFD plant's densities are its regions'")
        check(self.mfd_plateau in ("adjacent", "span"),
              f"mfd_plateau must be 'adjacent' or 'span', got {self.mfd_plateau!r}")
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
        check(self.rule_gains is None or (isinstance(self.rule_gains, tuple) and len(self.rule_gains) > 0
                                          and all(is_num(g) and np.isfinite(g) for g in self.rule_gains)),
              f"rule_gains must be None or a tuple of finite numbers (one per chosen input), got {self.rule_gains!r}")
        check(self.tracking_outer in (None, "two_sided", "upper"),
              f"tracking_outer must be None, 'two_sided' or 'upper', got {self.tracking_outer!r}")
        check(is_num(self.tracking_below) and 0 <= self.tracking_below <= 1,
              f"tracking_below must be a number in [0, 1], got {self.tracking_below!r}")
        check(is_num(self.tts_weight) and np.isfinite(self.tts_weight) and self.tts_weight >= 0,
              f"tts_weight must be a finite number >= 0, got {self.tts_weight!r}")
        check(self.tracking_below == 0 or "upper" in (self.tracking, self.tracking_outer),
              f"tracking_below={self.tracking_below!r} applies to densities tracked 'upper' (tracking or "
              f"tracking_outer), and tracking is {self.tracking!r}")
        check(isinstance(self.progress, bool), f"progress must be True or False, got {self.progress!r}")
        check(isinstance(self.gates_only, bool), f"gates_only must be True or False, got {self.gates_only!r}")
        check(is_int(self.jobs) and self.jobs >= 0, f"jobs must be a non-negative integer, got {self.jobs!r}")
        try:
            opts = shlex.split(self.sumo_options) if isinstance(self.sumo_options, str) else None
        except ValueError as exc:
            opts, why = None, str(exc)
        else:
            why = "expected a string of options"
        check(opts is not None, f"sumo_options {self.sumo_options!r}: {why}")
        check(not any(o.split("=")[0] in ("--random", "--seed") for o in opts or ()),
              f"sumo_options {self.sumo_options!r}: SUMO's seed is the run's (plus sim_seed_offset); --random or "
              "--seed would make the runs unrepeatable or all alike, and the twin meaningless")
        try:
            study.check(self)
        except ValueError as exc:
            raise ValueError(f"LatticeSettings: {exc}") from None
        if not study.builds_network:
            check_timing(self, study.dt(self))

    def stage_map(self) -> dict:
        """:attr:`gate_stages` as a dict, light id -> stage index (the plant's ``stages``).

        Raises
        ------
        ValueError
            For an entry that is not ``"id=k"`` with ``k`` an integer >= 0, or a light given twice.
        """
        out = {}
        for item in self.gate_stages:
            lid, sep, k = item.rpartition("=")
            if not sep or not lid or not k.strip().isdigit() or lid in out:
                raise ValueError(f"gate_stages entry {item!r}: expected 'id=k', each light once")
            out[lid] = int(k)
        return out


def is_int(v) -> bool:
    """Whether ``v`` is an integer (not a bool)."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def is_num(v) -> bool:
    """Whether ``v`` is a finite number (not a bool)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and np.isfinite(v)


def check_timing(settings: LatticeSettings, dt: float) -> None:
    """Check the settings that count samples against the case study's sampling time.

    Parameters
    ----------
    settings : LatticeSettings
        The settings.
    dt : float
        The sampling time (s) of the case study (:meth:`CaseStudy.dt`).

    Raises
    ------
    ValueError
        If the data runs are shorter than the controllers' window, or the cap or the controlled
        period leave no room for the warm-up.
    """
    def check(ok, msg):
        if not ok:
            raise ValueError(f"LatticeSettings: {msg}")

    window = settings.T_ini + settings.horizon
    steps = int(round(settings.data_duration / dt))
    check(steps > window, f"data_duration ({settings.data_duration:g} s = {steps} samples of {dt:g} s) must exceed "
                          f"T_ini + horizon ({window} samples)")
    check(settings.cap > (settings.T_ini + 1) * dt,
          f"cap ({settings.cap:g} s) must leave room for the warm-up of T_ini = {settings.T_ini} samples of {dt:g} s")
    if settings.duration is not None:
        check(settings.duration <= settings.cap, f"the controlled period (duration {settings.duration:g} s) is "
                                                 f"longer than the cap ({settings.cap:g} s)")
        check(settings.duration > (settings.T_ini + 1) * dt,
              f"duration ({settings.duration:g} s) must exceed the warm-up of T_ini = {settings.T_ini} samples "
              f"of {dt:g} s")


def case_study(settings: LatticeSettings) -> CaseStudy:
    """The case study the settings select (built once per process for each).

    Parameters
    ----------
    settings : LatticeSettings
        ``plant`` and, for a city, ``sumocfg`` / ``net_file``, ``inner``, ``demand_scales``.

    Returns
    -------
    CaseStudy
        :class:`~toolbox.studies.lattice.SumoLattice`, :class:`~toolbox.studies.lattice.MFDLattice`,
        :class:`~toolbox.studies.city.ScenarioCity` or :class:`~toolbox.studies.city.NetCity`.
    """
    return _study(settings.plant, settings.sumocfg, settings.net_file, settings.inner, tuple(settings.demand_scales),
                  settings.traffic_model)


@functools.lru_cache(maxsize=16)
def _runs_meso(sumocfg, traffic_model) -> bool:
    """Whether a scenario city runs mesoscopically (its configuration read alone, no network built)."""
    return SumoScenario.from_sumocfg(sumocfg, traffic_model=traffic_model).mesoscopic


@functools.lru_cache(maxsize=16)
def _study(plant, sumocfg, net_file, inner, demand_scales, traffic_model="scenario") -> CaseStudy:
    from .city import CityScale, NetCity, ScenarioCity
    from .lattice import MFDLattice, SumoLattice

    if plant == "sumo":
        return SumoLattice()
    if plant == "mfd":
        return MFDLattice()
    if plant == "city-scale":
        return CityScale()
    if plant != "city":
        raise ValueError(f"plant must be one of {', '.join(map(repr, PLANTS))}, got {plant!r}")
    if sumocfg is not None:
        return ScenarioCity(str(sumocfg), inner=inner, demand_scales=demand_scales, traffic_model=traffic_model)
    return NetCity(net_file)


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
        elif any(k.startswith("tuple[str") for k in kinds):
            out[key] = tuple(v.strip() for v in text.split(",") if v.strip())
        elif any(k.startswith("tuple[int") for k in kinds):
            try:
                out[key] = tuple(int(v) for v in text.split(",") if v.strip())
            except ValueError:
                raise ValueError(f"{item!r}: {key} takes integers separated by commas") from None
        elif any(k.startswith("tuple") for k in kinds):
            try:
                out[key] = tuple(float(v) for v in text.split(","))
            except ValueError:
                raise ValueError(f"{item!r}: {key} takes numbers separated by commas") from None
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


