"""Sweeps on Dask under their first name: :mod:`toolbox.studies.sweep` re-exported."""
from __future__ import annotations

from .studies.sweep import (FIXED_COLUMNS, RESERVED, Sweep, SweepRun, comparisons, dask_client, finished_results,
                            folder_lock, format_jams, format_paired, format_summary, grid_columns, grid_points,
                            jam_days, paired_differences, paired_figure, parse_grid, plan_sweep, plot_paired,
                            read_table, run_folders, run_key, run_sweep, seeds_for_power, signed_rank_p, summarize,
                            t_interval, write_table)

__all__ = ["SweepRun", "Sweep", "run_folders", "parse_grid", "grid_points", "plan_sweep", "run_key", "run_sweep",
           "folder_lock", "dask_client", "finished_results", "paired_figure", "plot_paired", "read_table",
           "write_table", "grid_columns", "paired_differences", "comparisons", "t_interval", "signed_rank_p",
           "seeds_for_power", "summarize", "format_summary", "format_paired", "jam_days", "format_jams", "FIXED_COLUMNS",
           "RESERVED"]
