"""The lattice comparison over several seeds, and its robustness to failed sensors and forecast errors.

Each case is a whole :func:`toolbox.lattice.run_lattice` (own data, MFD fit,
controllers and evaluation runs), two at a time on the machine's two cores.
Prints the mean and spread (min..max) over the seeds, a paired comparison (the
per-seed difference of travel times, DeePC minus each other controller and each
controller minus no control, with a t-based 95% confidence interval of its mean),
and the robustness table
(seed 0 with 20% of the road sensors failing, and with the demand forecast off
by -20% and +20%); writes ``seeds.json`` into ``--out``.

Run: ``python examples/lattice_seeds.py --plant sumo --seeds 0 1 2 3 4 --out out/seeds``
(``--set horizon=6 --set R=20`` overrides any :class:`toolbox.lattice.LatticeSettings` field;
``--controllers deepc,mpc,none,gating`` adds the feedback-gating baseline).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy import stats

from toolbox.lattice import CONTROLLER_KEYS, TABLE_ORDER, LatticeSettings, parse_overrides, run_lattice, save_json

KEYS = ("travel_time_min", "travel_time_with_delay_min", "co2_kg", "vehicles", "unfinished", "solver_failures")


def _run(args):
    settings, out, controllers = args
    logging.basicConfig(level=logging.ERROR)
    return run_lattice(settings, out, controllers=controllers)


def paired(a, b, level: float = 0.95):
    """Mean of ``a - b`` over the seeds and its t-based confidence interval ``(mean, lo, hi)``."""
    diff = np.asarray(a, float) - np.asarray(b, float)
    mean = float(diff.mean())
    if diff.size < 2:
        return mean, np.nan, np.nan
    half = float(stats.t.ppf(0.5 + level / 2, diff.size - 1) * diff.std(ddof=1) / np.sqrt(diff.size))
    return mean, mean - half, mean + half


def _gain(s, scen, ctrl, key="travel_time_min"):
    c = s["scenarios"][scen]
    return 100.0 * (1.0 - c[ctrl][key] / c["no_control"][key])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=["sumo", "mfd", "city"], default="sumo",
                    help="the SUMO lattice, its MFD model, or the Bad Hersfeld city (models.city)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--no-robustness", action="store_true")
    ap.add_argument("--out", default="out/seeds")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tracking", choices=["two_sided", "upper"], default="two_sided")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a LatticeSettings field")
    ap.add_argument("--controllers", default="deepc,mpc,none",
                    help="comma-separated from deepc, mpc, none, gating (deepc and none are required)")
    args = ap.parse_args(argv)
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    if set(controllers) - set(CONTROLLER_KEYS) or not {"deepc", "none"} <= set(controllers):
        ap.error(f"--controllers: choose from {', '.join(CONTROLLER_KEYS)}, with deepc and none; got {args.controllers!r}")
    keys = [k for k in TABLE_ORDER if k in {CONTROLLER_KEYS[c] for c in controllers}]
    others = [k for k in keys if k not in ("deepc", "no_control")]
    out = Path(args.out)
    try:
        over = {"tracking": args.tracking, **parse_overrides(args.set)}
        cases = {f"seed{s}": LatticeSettings(**{**over, "plant": args.plant, "seed": s, "progress": False})
                 for s in args.seeds}
    except ValueError as exc:
        ap.error(str(exc))
    if not args.no_robustness:
        base = cases[f"seed{args.seeds[0]}"]
        cases["sensors20"] = dataclasses.replace(base, sensor_failure=0.2)
        cases["forecast-20"] = dataclasses.replace(base, forecast_bias=0.8)
        cases["forecast+20"] = dataclasses.replace(base, forecast_bias=1.2)
    jobs = [(s, out / name, controllers) for name, s in cases.items()]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            res = dict(zip(cases, pool.map(_run, jobs)))
    else:  # in this process (also when the script is imported rather than run)
        res = dict(zip(cases, map(_run, jobs)))
    summary = {}
    for scen in ("uncongested", "congested"):
        print(f"\n{scen}: mean [min..max] over seeds {args.seeds}")
        summary[scen] = {}
        for ctrl in keys:
            row = {}
            for key in KEYS:
                vals = np.array([res[f"seed{s}"]["scenarios"][scen][ctrl][key] for s in args.seeds], float)
                row[key] = {"mean": vals.mean(), "min": vals.min(), "max": vals.max(), "values": vals.tolist()}
            summary[scen][ctrl] = row
            print(f"  {ctrl:11s} " + "  ".join(f"{k}={row[k]['mean']:.2f} [{row[k]['min']:.2f}..{row[k]['max']:.2f}]"
                                                for k in KEYS[:3]))
        for ctrl in keys[:-1]:
            g = [_gain(res[f"seed{s}"], scen, ctrl) for s in args.seeds]
            gd = [_gain(res[f"seed{s}"], scen, ctrl, "travel_time_with_delay_min") for s in args.seeds]
            print(f"  {ctrl} gain vs no control: travel time {np.mean(g):+.1f}% [{min(g):+.1f}..{max(g):+.1f}], "
                  f"with insertion delay {np.mean(gd):+.1f}%")
        tt = {k: summary[scen][k]["travel_time_min"]["values"] for k in keys}
        co2 = {k: summary[scen][k]["co2_kg"]["values"] for k in keys}
        pairs = [("deepc", o) for o in others + ["no_control"]] + [(o, "no_control") for o in others]
        for a, b in pairs:
            mean, lo, hi = paired(tt[a], tt[b])
            wins = {name: sum(x <= y for x, y in zip(v[a], v[b])) for name, v in (("tt", tt), ("co2", co2))}
            summary[scen][f"{a}_minus_{b}"] = {"travel_time_min": {"mean": mean, "ci95": [lo, hi]},
                                               f"{a}_at_or_below": wins}
            print(f"  {a} - {b}: travel time {mean:+.2f} min (95% CI {lo:+.2f}..{hi:+.2f}); "
                  f"{a} <= {b} in {wins['tt']}/{len(args.seeds)} seeds on travel time, "
                  f"{wins['co2']}/{len(args.seeds)} on CO2")
    if not args.no_robustness:
        print("\nrobustness (seed %d): DeePC travel-time gain vs no control" % args.seeds[0])
        for name in ("seed%d" % args.seeds[0], "sensors20", "forecast-20", "forecast+20"):
            cells = []
            for scen in ("uncongested", "congested"):
                c = res[name]["scenarios"][scen]
                cells.append(f"{scen}: deepc {c['deepc']['travel_time_min']:.2f} min ({_gain(res[name], scen, 'deepc'):+.1f}%), "
                             f"failures {c['deepc']['solver_failures']}")
            print(f"  {name:12s} " + "; ".join(cells))
    out.mkdir(parents=True, exist_ok=True)
    save_json({"summary": summary, "cases": res}, out / "seeds.json")
    return summary


if __name__ == "__main__":
    main()
