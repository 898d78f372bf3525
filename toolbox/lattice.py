"""The comparison pipeline under its first name: :mod:`toolbox.studies` re-exported.

The pipeline (:mod:`toolbox.studies.pipeline`) runs any case study; the lattice of the paper's
case study 1 is :mod:`toolbox.studies.lattice`, the settings :mod:`toolbox.studies.settings`.
Existing imports (``from toolbox.lattice import LatticeSettings, run_lattice``) keep working.
"""
from __future__ import annotations

from .studies.casestudy import INT_FIELDS, TUNED_FIELDS, TUNED_FILE, CaseStudy, tuned_values
from .studies.lattice import (BOUNDARY, DATA_LEVELS, DEFAULT_PEAK, INTERIOR, MFD_DT, MFD_PEAK, PAPER, SCENARIOS,
                              MFDLattice, SumoLattice)
from .studies.pipeline import (CONTROLLER_KEYS, CONTROLLERS, JAM_DENSITY, METRIC_KEYS, TABLE_ORDER, build_controllers,
                               check_run, collect_data, deepc_validation_error, fit_lattice_mfd, format_table,
                               make_plant, plot_fig3, regime_figures, region_names, run_folder, run_lattice,
                               run_scenario, run_scenarios, run_study, save_json, unfinished_excess)
from .studies.settings import LatticeSettings, case_study, parse_overrides

SUMO_OPTIONS = {"sumo": SumoLattice.sumo_options, "mfd": MFDLattice.sumo_options, "city": "", "city-scale": ""}
"""Calibrated extra SUMO options of the built-in plants (each study's ``sumo_options``)."""

__all__ = ["LatticeSettings", "run_lattice", "run_study", "make_plant", "parse_overrides", "case_study", "CaseStudy",
           "PAPER", "SCENARIOS", "METRIC_KEYS", "CONTROLLER_KEYS", "CONTROLLERS", "TABLE_ORDER", "SUMO_OPTIONS",
           "TUNED_FILE", "TUNED_FIELDS", "INT_FIELDS", "tuned_values", "check_run", "collect_data",
           "fit_lattice_mfd", "build_controllers", "run_scenario", "run_scenarios", "regime_figures",
           "format_table", "run_folder", "save_json", "region_names", "deepc_validation_error",
           "unfinished_excess", "plot_fig3", "BOUNDARY", "INTERIOR", "DATA_LEVELS", "DEFAULT_PEAK", "MFD_DT",
           "MFD_PEAK", "JAM_DENSITY", "SumoLattice", "MFDLattice"]
