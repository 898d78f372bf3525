"""What a case study is: a plant factory and the facts about it that the pipeline needs.

A case study (:class:`CaseStudy`) is data, not a switch in the pipeline: its name, how to make
its plant for a scenario (:meth:`CaseStudy.make_plant`, a
:class:`~models.wrappers.GroupedPlant` with the light groups ``boundary`` (the gates) and
``interior`` (the other controlled lights) and one exogenous input, the flow into the inner
region), its regions (inner first), its scenarios (name -> demand setting, in one unit per
study, :attr:`CaseStudy.demand_unit`), the demand levels of the excitation runs, its sampling
time, its defaults (the ``toolbox/tuned.json`` entry, calibrated SUMO options) and the paper's
values where there are any. :mod:`toolbox.studies.pipeline` runs any of them.

The built-in studies: :class:`~toolbox.studies.lattice.SumoLattice`,
:class:`~toolbox.studies.lattice.MFDLattice` (the paper's lattice in SUMO and as an MFD model),
:class:`~toolbox.studies.city.NetCity` (a SUMO network with generated inbound demand, Bad
Hersfeld by default) and :class:`~toolbox.studies.city.ScenarioCity` (a user's ``.sumocfg``).
:func:`toolbox.studies.settings.case_study` picks one from the settings.
"""
from __future__ import annotations

import abc
import json
import shlex
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["CaseStudy", "tuned_values", "tuned_overrides", "write_tuned_values", "TUNED_FILE", "TUNED_FIELDS", "INT_FIELDS", "GROUPS"]

TUNED_FILE = Path(__file__).resolve().parents[1] / "tuned.json"
"""Controller settings tuned per case study (``examples/tune_lattice.py --write`` writes them)."""
TUNED_FIELDS = ("R", "R_mpc", "lambda_g", "arx_order", "gating_kp", "gating_ki", "R_mpc_mfd", "mpc_mfd_density",
                "R_nmpc", "nmpc_horizon")
INT_FIELDS = ("arx_order", "nmpc_horizon")
GROUPS = ("boundary", "interior")
"""The light groups of every case study's plant, in input order: the gates, the other lights."""


def tuned_values(entry: str, path=None) -> dict:
    """The controller settings tuned for a case study (``examples/tune_lattice.py --write`` writes them).

    Parameters
    ----------
    entry : str
        The entry of the file (:attr:`CaseStudy.tuned`: ``"sumo"``, ``"mfd"``, ``"city"``).
    path : str or os.PathLike, optional
        The file; default :data:`TUNED_FILE` (``toolbox/tuned.json``).

    Returns
    -------
    dict
        Field name -> value, for the fields of :data:`TUNED_FIELDS`.

    Raises
    ------
    ValueError
        If the file lacks the entry or a field.
    """
    file = Path(TUNED_FILE if path is None else path)
    table = json.loads(file.read_text())
    found = table.get(entry)
    missing = [f for f in TUNED_FIELDS if found is None or f not in found]
    if missing:
        raise ValueError(f"{file.name}: no tuned {', '.join(missing)} for plant {entry!r}")
    return {f: _tuned_value(f, found[f]) for f in TUNED_FIELDS}


def tuned_overrides(path, entry: str) -> dict:
    """The tuned fields a file holds for an entry, those it holds only (none for a missing file).

    Parameters
    ----------
    path : str or os.PathLike
        A tuned file (written by :func:`write_tuned_values`), e.g. a scenario's own.
    entry : str
        Its entry.

    Returns
    -------
    dict
        Field name -> value, for the fields of :data:`TUNED_FIELDS` the entry has.

    Raises
    ------
    ValueError
        If the file is not readable JSON.
    """
    file = Path(path)
    if not file.is_file():
        return {}
    try:
        found = json.loads(file.read_text()).get(entry) or {}
    except (json.JSONDecodeError, AttributeError) as exc:
        raise ValueError(f"{file}: not a tuned-values file ({exc})") from None
    return {f: _tuned_value(f, found[f]) for f in TUNED_FIELDS if f in found}


def _tuned_value(field: str, value):
    """A tuned value as the settings type it (integers for :data:`INT_FIELDS`)."""
    return int(value) if field in INT_FIELDS else float(value)


def write_tuned_values(entry: str, values: dict, kinds, source: str, path=None) -> Path:
    """Store tuned values for a case study in the tuned file (atomically; other entries kept).

    Parameters
    ----------
    entry : str
        The entry of the file (``"sumo"``, ``"mfd"``, ``"city"``).
    values : dict
        Field name (of :data:`TUNED_FIELDS`) -> value.
    kinds : iterable of str
        The controllers these values were tuned for; ``source`` is recorded for each under
        ``sources``.
    source : str
        The command that tuned them.
    path : str or os.PathLike, optional
        The file; default :data:`TUNED_FILE`.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For a field that is not tuned.
    """
    from identification.atomic import write_text_atomic

    unknown = sorted(set(values) - set(TUNED_FIELDS))
    if unknown:
        raise ValueError(f"not tuned fields: {', '.join(unknown)}; tuned fields: {', '.join(TUNED_FIELDS)}")
    file = Path(TUNED_FILE if path is None else path)
    table = json.loads(file.read_text()) if file.is_file() else {}  # a scenario's own file starts empty
    found = dict(table.get(entry, {}))
    found.update({k: _tuned_value(k, v) for k, v in values.items()})
    found["sources"] = {**found.get("sources", {}), **{k: source for k in kinds}}
    table[entry] = found
    return write_text_atomic(file, json.dumps(table, indent=2) + "\n")


class CaseStudy(abc.ABC):
    """A case study: a plant factory and what the pipeline needs to know about it.

    Subclasses set the attributes (as class attributes, fields or properties) and implement
    :meth:`make_plant`; :meth:`dt` and :meth:`check` have defaults.

    Attributes
    ----------
    name : str
        Label (in ``results.json``, data sets and logs).
    tuned : str
        The ``toolbox/tuned.json`` entry of the controllers' defaults.
    regions : tuple of str
        Region names in output order, the inner region first.
    scenarios : Mapping[str, float]
        Scenario name -> demand setting, in :attr:`demand_unit`.
    demand_unit : str
        The one unit of the scenarios' demand settings.
    data_levels : tuple of (str, float)
        ``(scenario, demand multiplier)`` of the excitation runs, used in turn.
    cycle : float
        The lights' duty cycle (s): the sampling time at one sample per cycle.
    sumo_options : str
        Calibrated extra SUMO options (``""`` for none or a plant without SUMO).
    tracking : str
        The default density tracking of the controllers (``LatticeSettings.tracking``):
        ``"two_sided"`` (the paper) or ``"upper"`` (only densities above critical cost).
    density_aggregate : str
        The default aggregate of a region's road densities (``LatticeSettings.density_aggregate``):
        ``"mean"`` (the paper's loop-detector average) or ``"length_weighted"`` (per lane-km).
    paper : Mapping
        The paper's values, ``{scenario: {controller key: {metric: value}}}`` (empty: none).
    exogenous : str
        Name of the plant's exogenous input kept: the flow into the inner region.
    window : float or None
        Longest run the study's demand allows (s; e.g. a configuration's time window), None
        for no limit: data runs are shortened to it.
    oracle : bool
        Whether the plant's own equations are known (the ``oracle`` controller).
    draws : bool
        Whether the plant draws randomness of its own beyond the seed's demand (SUMO's
        ``--seed``, moved by ``settings.sim_seed_offset``). Without it no control's twin is no
        control exactly.
    builds_network : bool
        True when the study builds its network (seconds, or a SUMO probe run) before it knows
        its sampling time; the timing of the settings is then checked by
        :func:`toolbox.studies.pipeline.check_run` instead of on construction.
    """

    name: str = ""
    tuned: str = ""
    regions: tuple = ("inner", "outer")
    scenarios: Mapping[str, float] = {}
    demand_unit: str = ""
    data_levels: tuple = ()
    sumo_options: str = ""
    tracking: str = "two_sided"
    density_aggregate: str = "mean"
    paper: Mapping = {}
    exogenous: str = ""
    window: float | None = None
    oracle: bool = False
    draws: bool = True
    builds_network: bool = False

    @property
    @abc.abstractmethod
    def cycle(self) -> float:
        """The lights' duty cycle (s)."""

    @abc.abstractmethod
    def make_plant(self, settings, scenario: str, seed: int, scale: float = 1.0,
                   sensors: bool = True, out_dir=None) -> "models.wrappers.GroupedPlant":
        """The study's plant for one run.

        Parameters
        ----------
        settings : LatticeSettings
            Peak flow, cap, sensor failures, forecast bias, exogenous mode, SUMO options.
        scenario : str
            A key of :attr:`scenarios`.
        seed : int
            Seed of the run (trips, noise, failed sensors).
        scale : float
            Extra demand multiplier (the data runs use several, :attr:`data_levels`).
        sensors : bool
            Apply ``settings.sensor_failure`` (False for the data runs).
        out_dir : str or os.PathLike, optional
            Where a plant that writes files (SUMO) keeps them; None: nowhere.

        Returns
        -------
        models.wrappers.GroupedPlant
            Groups ``boundary`` (the gates) and ``interior`` (when there are other controlled
            lights), the exogenous input :attr:`exogenous`.
        """

    def dt(self, settings) -> float:
        """Sampling time (s): :attr:`cycle` over ``settings.samples_per_cycle``."""
        return self.cycle / settings.samples_per_cycle

    def check(self, settings) -> None:
        """Refuse settings the study cannot honour (default: none refused).

        Raises
        ------
        ValueError
            Naming the setting.
        """

    def check_scenario(self, scenario: str) -> None:
        """Refuse a scenario the study does not have.

        Raises
        ------
        ValueError
            Naming the scenario and the study's scenarios.
        """
        if scenario not in self.scenarios:
            raise ValueError(f"{self.name} has no scenario {scenario!r}; its scenarios: {', '.join(self.scenarios)}")

    def tuned_values(self) -> dict:
        """The controller settings tuned for this study (:func:`tuned_values` of :attr:`tuned`)."""
        return tuned_values(self.tuned)

    def describe(self) -> dict:
        """What ``results.json`` records of the study (name, regions, scenarios and their unit)."""
        return {"name": self.name, "regions": list(self.regions), "scenarios": dict(self.scenarios),
                "demand_unit": self.demand_unit, "tuned": self.tuned}

    def write_figures(self, folder) -> list:
        """Figures of the study's own network written into a run's folder (none by default).

        Parameters
        ----------
        folder : pathlib.Path
            The run's folder (:func:`toolbox.studies.pipeline.run_folder`).

        Returns
        -------
        list of str
            The names of the files written.
        """
        return []

    # -- helpers of the SUMO studies -------------------------------------------------------
    @staticmethod
    def failures(settings, sensors: bool) -> float | None:
        """The failed-sensor fraction of a run (None: every sensor works)."""
        return settings.sensor_failure if (sensors and settings.sensor_failure > 0) else None

    def sumo_kwargs(self, settings, seed: int, sensors: bool, out_dir=None) -> dict[str, Any]:
        """The :class:`models.sumo.SumoPlant` options every SUMO study shares."""
        dt = self.dt(settings)
        return dict(seed=seed, sim_seed_offset=settings.sim_seed_offset, cap=settings.cap, sensor_failures=self.failures(settings, sensors), sensor_seed=seed,
                    forecast_bias=settings.forecast_bias, dt=dt, exogenous_mode=settings.exogenous,
                    sumo_args=tuple(shlex.split(settings.sumo_options)),
                    sample_interval=5.0 if float(dt / 5.0).is_integer() else dt, out_dir=out_dir,
                    stages=settings.stage_map(), aggregate=settings.density_aggregate)

    def group(self, plant, gates, others, settings=None) -> "models.wrappers.GroupedPlant":
        """``plant`` with its lights in the groups ``boundary`` (``gates``) and ``interior`` (``others``).

        With ``settings.gates_only`` the interior lights are no input: they keep their plan; so do
        the gates of ``settings.exclude_gates``.
        """
        from models.wrappers import GroupedPlant

        if settings is not None and settings.gates_only:
            others = ()
        if settings is not None and settings.exclude_gates:
            unknown = sorted(set(settings.exclude_gates) - set(gates))
            if unknown:
                plant.close()
                raise ValueError(f"exclude_gates: {', '.join(unknown)} not among the gates of {self.name!r} "
                                 f"({', '.join(gates)})")
            gates = [g for g in gates if g not in set(settings.exclude_gates)]
            if not gates:
                plant.close()
                raise ValueError(f"exclude_gates leaves {self.name!r} no gate to control")
        groups = {"boundary": tuple(gates), "interior": tuple(others)} if len(others) else {"boundary": tuple(gates)}
        return GroupedPlant(plant, groups, exogenous=[self.exogenous])
