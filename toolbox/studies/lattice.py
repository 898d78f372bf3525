"""Case study 1 of the paper: the lattice, in SUMO (:class:`SumoLattice`) and as an MFD model (:class:`MFDLattice`).

Choices (documented, not from the paper): the 12 lights are driven by two shared green ratios,
one for the 8 lights on the outer/inner boundary and one for the 4 interior lights (12
independent inputs need far more data for the same excitation); the exogenous input is the one
non-zero demand entry ``d_outer_inner``.
"""
from __future__ import annotations

from models.demand import LATTICE_DEMAND_SCALE
from models.demand import SCENARIOS as PAPER_PEAK  # the paper's peak per origin road (veh/h)
from models.networks import LATTICE_CYCLE

from .casestudy import CaseStudy

__all__ = ["SumoLattice", "MFDLattice", "PAPER", "SCENARIOS", "DEFAULT_PEAK", "DATA_LEVELS", "BOUNDARY", "INTERIOR",
           "MFD_DT", "MFD_PEAK"]

SCENARIOS = ("uncongested", "congested")
DEFAULT_PEAK = {s: PAPER_PEAK[s] * LATTICE_DEMAND_SCALE for s in SCENARIOS}
"""Peak demand per origin road (veh/h) of the two scenarios (calibrated: 0.8125 x the paper's)."""
PAPER = {  # Tables I and II (per vehicle; minutes and kg)
    "uncongested": {"deepc": {"travel_time_min": 5.84, "waiting_time_min": 2.89, "co2_kg": 0.958},
                    "mpc": {"travel_time_min": 6.56, "waiting_time_min": 3.51, "co2_kg": 1.075},
                    "no_control": {"travel_time_min": 9.33, "waiting_time_min": 6.74, "co2_kg": 1.501}},
    "congested": {"deepc": {"travel_time_min": 18.41, "waiting_time_min": 15.56, "co2_kg": 2.892},
                  "mpc": {"travel_time_min": 20.55, "waiting_time_min": 18.35, "co2_kg": 3.241},
                  "no_control": {"travel_time_min": 20.63, "waiting_time_min": 18.43, "co2_kg": 3.254}},
}
DATA_LEVELS = (("uncongested", 1.0), ("congested", 0.6), ("congested", 1.0), ("uncongested", 2.0),
               ("congested", 0.8), ("uncongested", 1.5))
"""``(scenario, demand multiplier)`` of the excitation runs, in turn."""
BOUNDARY = ("n2_3", "n2_4", "n5_3", "n5_4", "n3_2", "n4_2", "n3_5", "n4_5")
INTERIOR = ("n3_3", "n4_3", "n3_4", "n4_4")
MFD_DT = 90.0  # the MFD plant samples once per 90 s cycle
MFD_PEAK = {"uncongested": 6000.0, "congested": 22000.0}  # network-wide veh/h of the MFD preset


class _Lattice(CaseStudy):
    """What both lattice plants share: scenarios, data levels, groups, the paper's tables."""

    regions = ("inner", "outer")
    scenarios = DEFAULT_PEAK
    demand_unit = "veh/h per origin road (peak)"
    data_levels = DATA_LEVELS
    paper = PAPER
    exogenous = "d_outer_inner"

    def peak_ratio(self, settings, scenario: str) -> float:
        """``settings.peak_flow`` over the scenario's calibrated peak (1 when not given)."""
        self.check_scenario(scenario)
        return 1.0 if settings.peak_flow is None else settings.peak_flow / self.scenarios[scenario]


class SumoLattice(_Lattice):
    """The paper's lattice in SUMO mesoscopic, through libsumo (calibrated: ``docs/calibration.md``)."""

    name = "sumo-lattice"
    tuned = "sumo"
    sumo_options = "--meso-jam-threshold 0.6"
    # only densities above the critical one cost (perimeter control's aim: keep the inner region
    # off the congested branch). With the paper's two-sided cost every DeePC point that moves the
    # plan scored worse than no control on the tuning seeds, the best 1.013 +- 0.102; with this
    # one the best scores 0.988 +- 0.012 (docs/lattice.rst, "Tuning after the fix")
    tracking = "upper"
    cycle = LATTICE_CYCLE

    def make_plant(self, settings, scenario, seed, scale=1.0, sensors=True, out_dir=None):
        """The lattice in SUMO, demand scaled by ``scale`` and ``settings.peak_flow`` (:class:`CaseStudy`)."""
        from models.sumo import SumoPlant

        scale = LATTICE_DEMAND_SCALE * scale * self.peak_ratio(settings, scenario)
        plant = SumoPlant.lattice(scenario, demand_scale=scale, **self.sumo_kwargs(settings, seed, sensors, out_dir))
        return self.group(plant, BOUNDARY, INTERIOR, settings)


class MFDLattice(_Lattice):
    """The lattice as a synthetic two-region MFD model (:meth:`models.mfd.MFDRegionPlant.lattice`).

    Its preset's network-wide peaks (:data:`MFD_PEAK`) are scaled by the ratio of
    ``settings.peak_flow`` to the SUMO lattice's calibrated peaks.
    """

    name = "mfd-lattice"
    tuned = "mfd"
    cycle = MFD_DT
    oracle = True
    draws = False

    def check(self, settings) -> None:
        """The MFD plant samples once per 90 s cycle and runs no SUMO.

        Raises
        ------
        ValueError
            For ``samples_per_cycle`` other than 1, or SUMO options.
        """
        if settings.samples_per_cycle != 1:
            raise ValueError("samples_per_cycle applies to the SUMO plants; the MFD plant samples once per 90 s cycle")
        if settings.sumo_options and settings.sumo_options.strip():
            raise ValueError("sumo_options apply to the SUMO plants, not plant='mfd'")

    def make_plant(self, settings, scenario, seed, scale=1.0, sensors=True, out_dir=None):
        """The MFD lattice; it writes no files (``out_dir`` is not used) (:class:`CaseStudy`)."""
        from models.mfd import MFDRegionPlant

        peak = self.peak_ratio(settings, scenario) * MFD_PEAK[scenario] * scale  # (the ratio checks the scenario)
        plant = MFDRegionPlant.lattice(scenario, seed=seed, peak=peak, forecast_bias=settings.forecast_bias,
                                       dt=MFD_DT, cycle=MFD_DT, sensor_failures=self.failures(settings, sensors), sensor_seed=seed,
                                       exogenous_mode=settings.exogenous)
        plant.cap = settings.cap
        return self.group(plant, BOUNDARY, INTERIOR, settings)
