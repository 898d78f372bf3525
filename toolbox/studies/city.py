"""City case studies: a SUMO network with generated inbound demand (:class:`NetCity`), or a user's
SUMO scenario run as its ``.sumocfg`` names it (:class:`ScenarioCity`).

Both give the two-region set-up of :mod:`models.city`: an inner region, its gates (the
``boundary`` group) and the other controlled lights (``interior``), the flow into the inner
region as the exogenous input. Neither is calibrated (``docs/city.rst``); the controllers take
the ``"city"`` entry of ``toolbox/tuned.json``.

Networks are built once per process (:func:`net_city_network`, :func:`scenario_city_network`):
parsing a city takes seconds, and a scenario's automatic inner region a short SUMO run.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

from .casestudy import CaseStudy
from .lattice import DATA_LEVELS

__all__ = ["NetCity", "ScenarioCity", "CityScale", "scenario_key", "net_city_network", "scenario_city_network",
           "city_scale_network", "SCENARIO_DATA_MULTIPLIERS", "CITY_SCALE_PEAK"]

SCENARIO_DATA_MULTIPLIERS = (1.0, 0.5, 1.5)
"""Demand multipliers of a scenario city's excitation runs, each applied to every scenario's scale in turn."""


def scenario_key(scale: float) -> str:
    """The scenario name of a demand scale: ``scale_<S>`` with S formatted ``%g`` (``scale_1``, ``scale_1.5``)."""
    return f"scale_{float(scale):g}"


@functools.lru_cache(maxsize=4)
def net_city_network(net_file: str | None):
    """The two-region network of a SUMO network file (None: Bad Hersfeld), read once per process.

    Parameters
    ----------
    net_file : str or None
        ``.net.xml`` or ``.net.xml.gz``; None: :data:`models.city.BAD_HERSFELD_NET`.

    Returns
    -------
    models.networks.Network
        :func:`models.city.city_network` (the inner region: the hull of the controlled lights).
    """
    from models.city import bad_hersfeld, city_network

    return bad_hersfeld() if net_file is None else city_network(net_file)


@functools.lru_cache(maxsize=4)
def scenario_city_network(sumocfg: str, inner: str | None, traffic_model: str = "scenario"):
    """The scenario and its two-region network, built once per process.

    Parameters
    ----------
    sumocfg : str
        The ``.sumocfg``.
    inner : str or None
        A file overriding the automatic inner region (:func:`models.city.read_inner`).
    traffic_model : {"scenario", "meso", "micro"}
        SUMO's traffic model (:attr:`models.scenario.SumoScenario.traffic_model`), of the
        plant and of the no-control run that finds the loaded centre.

    Returns
    -------
    tuple of (models.scenario.SumoScenario, models.networks.Network)

    Raises
    ------
    FileNotFoundError
        If the configuration or a file it names is missing.
    models.scenario.ScenarioError
        If the configuration cannot be read or its network has no lights.
    ValueError
        If a region is empty or the inner region has no gates.
    """
    from models.city import scenario_network
    from models.scenario import SumoScenario

    scenario = SumoScenario.from_sumocfg(sumocfg, traffic_model=traffic_model)
    return scenario, scenario_network(scenario, inner=inner)


@functools.lru_cache(maxsize=1)
def city_scale_network():
    """The generated Zurich-sized city, partitioned (:func:`models.citygen.synthetic_city_network`), once per process."""
    from models.citygen import synthetic_city_network

    return synthetic_city_network()


CITY_SCALE_PEAK = {"uncongested": 15000.0, "congested": 30000.0}
"""Network-wide peak demand (veh/h) of the city-scale scenarios (triangle of base :data:`CITY_SCALE_BASE`,
from the ring into the centre; not calibrated: measured, no control, congested seed 0, nominal plans:
12,500 trips due, the centre's density at most 10.4 veh/km within the hour)."""
CITY_SCALE_BASE = 3000.0
"""Base (s) of the city-scale demand's triangle (peak at 1,800 s)."""


class _RegionMap:
    """The figure of a city case study: its region map (a mixin of a :class:`CaseStudy` with a ``network``)."""

    def write_figures(self, folder) -> list:
        """The region map, ``regions.png``: roads by region, gates, interior lights
        (:meth:`CaseStudy.write_figures`, :func:`models.city_plots.plot_regions`)."""
        from models.city_plots import plot_regions

        plot_regions(self.network, Path(folder) / "regions.png")
        return ["regions.png"]


class NetCity(_RegionMap, CaseStudy):
    """A SUMO network with generated inbound demand (default Bad Hersfeld, ``models.city.city_plant``).

    Parameters
    ----------
    net_file : str, optional
        The network; None: Bad Hersfeld, read in place.
    """

    tuned = "city"
    tracking = "upper"
    density_aggregate = "length_weighted"
    demand_unit = "veh/h network-wide (peak)"
    data_levels = DATA_LEVELS
    exogenous = "d_outer_inner"
    builds_network = True
    demand_base = 800.0
    """Base (s) of the demand's triangle (:func:`models.city.city_demand`)."""

    def __init__(self, net_file: str | None = None):
        from models.city import CITY_PEAK

        self.net_file = None if net_file is None else str(net_file)
        self.name = "bad-hersfeld" if net_file is None else Path(net_file).name.split(".")[0]
        self.scenarios = dict(CITY_PEAK)

    @property
    def network(self):
        """The network (:func:`net_city_network`)."""
        return net_city_network(self.net_file)

    @property
    def cycle(self) -> float:
        """The one cycle every controlled light is re-timed to (s)."""
        return float(self.network.meta["cycle"])

    def make_plant(self, settings, scenario, seed, scale=1.0, sensors=True, out_dir=None):
        """The city in SUMO with inbound demand peaking at the scenario's (or ``settings.peak_flow``) times ``scale``."""
        from models.city import city_plant, gate_lights

        self.check_scenario(scenario)
        peak = (self.scenarios[scenario] if settings.peak_flow is None else settings.peak_flow) * scale
        plant = city_plant(scenario, network=self.network, peak_total=peak, demand_base=self.demand_base,
                           **self.sumo_kwargs(settings, seed, sensors, out_dir))
        return self.group(plant, *gate_lights(self.network), settings)


@dataclass(eq=False)
class ScenarioCity(_RegionMap, CaseStudy):
    """A user's SUMO scenario (``.sumocfg``) run with its own routes and light programs.

    Its net, route and additional files are the ones the configuration names, its time window
    the configuration's; the run's cap (``LatticeSettings.cap``) counts from its begin. Each
    demand scale is a scenario (:func:`scenario_key`), SUMO's ``--scale`` on the
    configuration's demand. The excitation runs take every scenario at
    :data:`SCENARIO_DATA_MULTIPLIERS` times its scale, in turn.

    Parameters
    ----------
    sumocfg : str
        The configuration.
    inner : str, optional
        A file overriding the automatic inner region (edge ids or a polygon,
        :func:`models.city.read_inner`).
    demand_scales : tuple of float
        The scenarios' demand scales (> 0).
    traffic_model : {"scenario", "meso", "micro"}
        SUMO's traffic model (:attr:`models.scenario.SumoScenario.traffic_model`; default the
        configuration's own).
    """

    sumocfg: str
    inner: str | None = None
    demand_scales: tuple = (1.0,)
    traffic_model: str = "scenario"
    tuned = "city"
    tracking = "upper"
    density_aggregate = "length_weighted"
    demand_unit = "SUMO --scale of the configuration's demand"
    exogenous = "d_into_inner"
    builds_network = True
    name: str = field(init=False, default="")
    scenarios: dict = field(init=False, default_factory=dict)
    data_levels: tuple = field(init=False, default=())

    def __post_init__(self):
        from models.scenario import ScenarioError

        bad = [s for s in self.demand_scales if not (isinstance(s, (int, float)) and s > 0 and s < float("inf"))]
        if bad or not self.demand_scales:
            raise ScenarioError("demand scales must be positive numbers (SUMO's --scale), got "
                                f"{list(self.demand_scales)}")
        self.name = Path(self.sumocfg).name.split(".")[0]
        self.scenarios = {scenario_key(s): float(s) for s in self.demand_scales}
        self.data_levels = tuple((s, m) for m in SCENARIO_DATA_MULTIPLIERS for s in self.scenarios)

    @property
    def scenario(self):
        """The :class:`models.scenario.SumoScenario` (:func:`scenario_city_network`)."""
        return scenario_city_network(self.sumocfg, self.inner, self.traffic_model)[0]

    @property
    def network(self):
        """The two-region network (:func:`scenario_city_network`)."""
        return scenario_city_network(self.sumocfg, self.inner, self.traffic_model)[1]

    @property
    def window(self) -> float | None:
        """The configuration's time window (s), None without an end."""
        sc = self.scenario
        return None if sc.end is None else sc.end - sc.begin

    @functools.cached_property
    def cycle(self) -> float:
        """The scenario plant's own sampling time: the longest cycle of the controlled lights (s)."""
        from models.sumo import SumoPlant

        return float(SumoPlant(self.network, scenario=self.scenario).dt)

    @property
    def tuned_file(self) -> Path:
        """The scenario's own tuned values, beside its configuration (``city.sumocfg`` ->
        ``city.tuned.json``, written by ``examples/tune_lattice.py --plant city --set sumocfg=...
        --write``)."""
        path = Path(self.sumocfg)
        return path.with_name(path.name.split(".")[0] + ".tuned.json")

    def tuned_values(self) -> dict:
        """The ``"city"`` entry of ``toolbox/tuned.json``, with what :attr:`tuned_file` holds over it."""
        from .casestudy import tuned_overrides

        return {**super().tuned_values(), **tuned_overrides(self.tuned_file, self.tuned)}

    def sumo_kwargs(self, settings, seed, sensors, out_dir=None) -> dict:
        """:meth:`CaseStudy.sumo_kwargs` with the cap counted from the scenario's begin; the plant
        picks its own density sampling (it must divide the lights' cycles)."""
        kw = super().sumo_kwargs(settings, seed, sensors, out_dir)
        kw.update(cap=self.scenario.begin + settings.cap, sample_interval=5.0)
        return kw

    def make_plant(self, settings, scenario, seed, scale=1.0, sensors=True, out_dir=None):
        """The scenario at its scenario's demand scale times ``scale`` (:class:`CaseStudy`)."""
        from models.city import scenario_plant

        self.check_scenario(scenario)
        plant = scenario_plant(self.scenario, network=self.network, demand_scale=self.scenarios[scenario] * scale,
                               **self.sumo_kwargs(settings, seed, sensors, out_dir))
        return self.group(plant, self.network.meta["gates"], self.network.meta["interior"], settings)

    def describe(self) -> dict:
        """:meth:`CaseStudy.describe` with the configuration and the network's regions and lights."""
        meta = self.network.meta
        return {**super().describe(), "sumocfg": str(self.sumocfg), "inner": self.inner,
                "traffic_model": "meso" if self.scenario.mesoscopic else "micro",
                "tuned_file": str(self.tuned_file) if self.tuned_file.is_file() else None,
                "inner_region": meta.get("inner_region"), "gates": list(meta.get("gates", ())),
                "interior": list(meta.get("interior", ())),
                "roads": {r: len(v) for r, v in self.network.regions.items()}}


class CityScale(NetCity):
    """A generated city of Zurich's size (:mod:`models.citygen`): 14,720 edges, 6,000 junctions,
    120 lights, three regions (the lights' hull, the ring around it where the trips start, the
    periphery), inbound demand (:data:`CITY_SCALE_PEAK`). The case study of
    ``benchmarks/bench_city_scale.py``; not calibrated and not tuned (the ``"city"`` entry of
    ``toolbox/tuned.json``).
    """

    regions = ("inner", "outer", "periphery")
    demand_base = CITY_SCALE_BASE

    def __init__(self):
        self.net_file = None
        self.name = "city-scale"
        self.scenarios = dict(CITY_SCALE_PEAK)

    @property
    def network(self):
        """The partitioned network (:func:`city_scale_network`)."""
        return city_scale_network()

