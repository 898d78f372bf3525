"""The lattice comparison over several seeds, and its robustness to failed sensors and forecast errors.

Each case is a whole :func:`toolbox.lattice.run_lattice` (own data, MFD fit,
controllers and evaluation runs), two at a time on the machine's two cores.
Prints the mean and spread (min..max) over the seeds, and the robustness table
(seed 0 with 20% of the road sensors failing, and with the demand forecast off
by -20% and +20%); writes ``seeds.json`` into ``--out``.

Run: ``python examples/lattice_seeds.py --plant sumo --seeds 0 1 2 3 4 --out out/seeds``
(``--set horizon=6 --set R=20`` overrides any :class:`toolbox.lattice.LatticeSettings` field).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from toolbox.lattice import LatticeSettings, parse_overrides, run_lattice, save_json

KEYS = ("travel_time_min", "travel_time_with_delay_min", "co2_kg", "vehicles", "unfinished", "solver_failures")


def _run(args):
    settings, out = args
    logging.basicConfig(level=logging.ERROR)
    return run_lattice(settings, out)


def _gain(s, scen, ctrl, key="travel_time_min"):
    c = s["scenarios"][scen]
    return 100.0 * (1.0 - c[ctrl][key] / c["no_control"][key])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=["sumo", "mfd"], default="sumo")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--no-robustness", action="store_true")
    ap.add_argument("--out", default="out/seeds")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tracking", choices=["two_sided", "upper"], default="two_sided")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a LatticeSettings field")
    args = ap.parse_args(argv)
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
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        res = dict(zip(cases, pool.map(_run, [(s, out / name) for name, s in cases.items()])))
    summary = {}
    for scen in ("uncongested", "congested"):
        print(f"\n{scen}: mean [min..max] over seeds {args.seeds}")
        summary[scen] = {}
        for ctrl in ("deepc", "mpc", "no_control"):
            row = {}
            for key in KEYS:
                vals = np.array([res[f"seed{s}"]["scenarios"][scen][ctrl][key] for s in args.seeds], float)
                row[key] = {"mean": vals.mean(), "min": vals.min(), "max": vals.max(), "values": vals.tolist()}
            summary[scen][ctrl] = row
            print(f"  {ctrl:11s} " + "  ".join(f"{k}={row[k]['mean']:.2f} [{row[k]['min']:.2f}..{row[k]['max']:.2f}]"
                                                for k in KEYS[:3]))
        for ctrl in ("deepc", "mpc"):
            g = [_gain(res[f"seed{s}"], scen, ctrl) for s in args.seeds]
            gd = [_gain(res[f"seed{s}"], scen, ctrl, "travel_time_with_delay_min") for s in args.seeds]
            wins = {k: sum(res[f"seed{s}"]["scenarios"][scen]["deepc"][k]
                           <= res[f"seed{s}"]["scenarios"][scen]["mpc"][k] for s in args.seeds)
                    for k in ("travel_time_min", "co2_kg")}
            print(f"  {ctrl} gain vs no control: travel time {np.mean(g):+.1f}% [{min(g):+.1f}..{max(g):+.1f}], "
                  f"with insertion delay {np.mean(gd):+.1f}%"
                  + (f"; DeePC <= MPC in {wins['travel_time_min']}/{len(args.seeds)} seeds on travel time, "
                     f"{wins['co2_kg']}/{len(args.seeds)} on CO2" if ctrl == "mpc" else ""))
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
