"""The lattice comparison over several seeds, and its robustness to failed sensors and forecast errors.

Each case is a whole :func:`toolbox.studies.pipeline.run_study` (own data, MFD fit, controllers and
evaluation runs), run as a sweep on Dask (:func:`toolbox.studies.sweep.run_sweep`: a local cluster of
one process per core, ``--jobs`` workers, or ``--scheduler ADDRESS``); runs finished by an
earlier call are read back from ``--out``, not recomputed. Prints the mean and spread
(min..max) over the seeds, a paired comparison (the per-seed difference of travel times, DeePC
minus each other controller and each controller minus no control, with a t-based 95%
confidence interval of its mean), and the robustness table (the first seed with 20% of the
road sensors failing, and with the demand forecast off by -20% and +20%); writes
``sweep.csv``, ``robustness.csv`` and ``seeds.json`` into ``--out``.

Run: ``python examples/lattice_seeds.py --plant sumo --seeds 0 1 2 3 4 --out out/seeds``
(``--set horizon=6 --set R=20`` overrides any :class:`toolbox.studies.settings.LatticeSettings` field;
``--controllers deepc,mpc,none,gating`` adds the feedback-gating baseline).
"""
from __future__ import annotations

import argparse
import contextlib
import logging
from pathlib import Path

import numpy as np

from toolbox.studies.lattice import SCENARIOS
from toolbox.studies.controllers import CONTROLLER_KEYS
from toolbox.studies.report import save_json
from toolbox.studies.settings import PLANTS, parse_overrides
from toolbox.studies.sweep import (comparisons, dask_client, format_summary, grid_columns, paired_differences, run_sweep,
                           summarize)

KEYS = ("travel_time_min", "travel_time_with_delay_min", "co2_kg", "vehicles", "unfinished", "solver_failures")
ROBUSTNESS = {"base": {}, "sensors20": {"sensor_failure": 0.2}, "forecast-20": {"forecast_bias": 0.8},
              "forecast+20": {"forecast_bias": 1.2}}


def _metric(table, scen, ctrl, key, seed=None, point=None):
    """Values of a metric over the ``ok`` rows of a controller (of one seed and one grid point, if given)."""
    names = grid_columns(table)
    return np.array([r[key] for r in table if r["scenario"] == scen and r["controller"] == ctrl
                     and r["status"] == "ok" and (seed is None or r["seed"] == seed)
                     and (point is None or all(r[k] == str(point.get(k, "")) for k in names))], float)


def _gains(table, scen, ctrl, seeds, key="travel_time_min", point=None):
    """Per-seed gains (%) of a controller against no control."""
    out = []
    for s in seeds:
        c, n = _metric(table, scen, ctrl, key, s, point), _metric(table, scen, "no_control", key, s, point)
        if c.size and n.size:
            out.append(100.0 * (1.0 - c[0] / n[0]))
    return out


def _seed_summary(table, seeds):
    """Print the gains and paired comparisons per scenario; return ``{scenario: {...}}`` (``seeds.json``)."""
    summary = {scen: {} for scen in SCENARIOS}
    for row in summarize(table, KEYS):
        summary[row["scenario"]].setdefault(row["controller"], {})[row["metric"]] = {
            k: row[k] for k in ("mean", "min", "max", "values", "seeds")}
    keys = list(dict.fromkeys(r["controller"] for r in table))
    paired = {(a, b, m): {p["scenario"]: p for p in paired_differences(table, a, b, m)}
              for a, b in comparisons(keys) for m in ("travel_time_min", "co2_kg")}
    for scen in SCENARIOS:
        print(f"\n{scen}:")
        for ctrl in [k for k in keys if k != "no_control"]:
            g = _gains(table, scen, ctrl, seeds)
            gd = _gains(table, scen, ctrl, seeds, "travel_time_with_delay_min")
            if g:
                print(f"  {ctrl} gain vs no control: travel time {np.mean(g):+.1f}% [{min(g):+.1f}..{max(g):+.1f}], "
                      f"with insertion delay {np.mean(gd):+.1f}%")
        for a, b in comparisons(keys):
            tt, co2 = paired[a, b, "travel_time_min"][scen], paired[a, b, "co2_kg"][scen]
            summary[scen][f"{a}_minus_{b}"] = {
                "travel_time_min": {"mean": tt["mean"], "ci95": [tt["ci_low"], tt["ci_high"]]},
                f"{a}_at_or_below": {"tt": tt["a_at_or_below"], "co2": co2["a_at_or_below"]}}
            print(f"  {a} - {b}: travel time {tt['mean']:+.2f} min (95% CI {tt['ci_low']:+.2f}..{tt['ci_high']:+.2f}); "
                  f"{a} <= {b} in {tt['a_at_or_below']}/{tt['n']} seeds on travel time, "
                  f"{co2['a_at_or_below']}/{co2['n']} on CO2")
    return summary


def _robustness(table, seed):
    """Print the robustness table of one seed; return ``{case: {scenario: {...}}}``."""
    print(f"\nrobustness (seed {seed}): DeePC travel-time gain vs no control")
    out = {}
    for name, point in ROBUSTNESS.items():
        out[name], cells = {}, []
        for scen in SCENARIOS:
            tt = _metric(table, scen, "deepc", "travel_time_min", seed, point)
            fails = _metric(table, scen, "deepc", "solver_failures", seed, point)
            g = _gains(table, scen, "deepc", [seed], point=point)
            out[name][scen] = {"deepc_travel_time_min": tt.tolist(), "deepc_gain_percent": g}
            cells.append(f"{scen}: deepc {tt[0]:.2f} min ({g[0]:+.1f}%), failures {fails[0]:.0f}" if g
                         else f"{scen}: failed (see robustness.csv)")
        print(f"  {name if point else f'seed{seed}':12s} " + "; ".join(cells))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=list(PLANTS), default="sumo",
                    help="the SUMO lattice, its MFD model, or a city (models.city, models.citygen)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--no-robustness", action="store_true")
    ap.add_argument("--out", default="out/seeds")
    ap.add_argument("--jobs", type=int, default=None, help="workers of the local Dask cluster (default: the cores)")
    ap.add_argument("--scheduler", metavar="ADDRESS", default=None, help="a running Dask scheduler instead")
    ap.add_argument("--tracking", choices=["two_sided", "upper"], default=None,
                    help="default: the case study's (two-sided on the lattice, upper on the cities)")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a LatticeSettings field")
    ap.add_argument("--controllers", default="deepc,mpc,none",
                    help="comma-separated from deepc, mpc, none, gating (deepc and none are required)")
    args = ap.parse_args(argv)
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    if set(controllers) - set(CONTROLLER_KEYS) or not {"deepc", "none"} <= set(controllers):
        ap.error(f"--controllers: choose from {', '.join(CONTROLLER_KEYS)}, with deepc and none; got {args.controllers!r}")
    logging.basicConfig(level=logging.WARNING)
    out = Path(args.out)
    with contextlib.ExitStack() as stack:
        try:
            common = dict(plant=args.plant, scenarios=SCENARIOS, controllers=controllers,
                          fixed={**({"tracking": args.tracking} if args.tracking else {}), **parse_overrides(args.set)})
            # no client: each sweep starts a local cluster only if it has runs left to compute
            client = stack.enter_context(dask_client(args.scheduler)) if args.scheduler else None
            sweep = run_sweep(out, seeds=args.seeds, **common, client=client, workers=args.jobs)
            # the base case is the first seed's run of the sweep: read back, not run again
            robust = None if args.no_robustness else run_sweep(
                out, seeds=args.seeds[:1], grid=list(ROBUSTNESS.values()), **common, client=client,
                workers=args.jobs, table="robustness.csv")
        except ValueError as exc:
            ap.error(str(exc))
    if sweep.failed:
        print(f"{sweep.failed} of {len(sweep.runs)} runs failed: see the error column of {sweep.path}")
    print(format_summary(sweep.table, KEYS[:3]))
    summary = _seed_summary(sweep.table, args.seeds)
    if robust is not None:
        summary["robustness"] = _robustness(robust.table, args.seeds[0])
    save_json({"summary": summary, "tables": [str(sweep.path)] + ([str(robust.path)] if robust else [])},
              out / "seeds.json")
    return summary


if __name__ == "__main__":
    main()
