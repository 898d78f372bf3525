"""Tune every controller of the lattice comparison by one procedure, on tuning seeds kept apart.

One procedure for every controller: the same tuning seeds (100 and up, never the reported
0-9), the same budget (a 3 x 3 grid, nine points each), run in closed loop on both
scenarios and every seed (each seed with its own data, MFD fit and controllers, as a
reported run). Each grid reaches no control at one end: the input weight's grid ends at a
weight so large that the plan barely moves (DeePC's ``R``, MPC's ``R_mpc``: the same grid),
and the gating's gains start next to zero (``K_P = 0``, ``K_I = 1e-5``: nearly the fixed plan). Second knobs:
DeePC's regulariser weight ``lambda_g``, MPC's ARX order, the gating's ``K_P``.

The score is the mean, over the scenarios and seeds, of the time in the system of every
vehicle of the demand (``time_in_system_min``: insertion delay plus travel time, vehicles
still running or never inserted counted up to the end) relative to no control (lower is
better): a controller gains nothing by holding vehicles out of the network, their wait
counts. Each controller takes its best point; ``--write`` stores them
for the plant in ``toolbox/tuned.json``, which the settings read
(:func:`toolbox.studies.casestudy.tuned_values`): re-tune for each plant.

Run: ``python examples/tune_lattice.py --plant sumo --seeds 100 101 --write``
(``--only deepc`` / ``--only mpc`` / ``--only gating`` runs one controller's grid, e.g. one per core).
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import logging

import numpy as np

from toolbox.studies.casestudy import INT_FIELDS, write_tuned_values
from toolbox.studies.lattice import SCENARIOS
from toolbox.studies.pipeline import (build_controllers, collect_data, fit_lattice_mfd, make_plant, region_names,
                                      run_scenario, unfinished_excess)
from toolbox.studies.settings import LatticeSettings, parse_overrides

log = logging.getLogger("tune_lattice")

SCORE = "time_in_system_min"

GRID_R = (20.0, 300.0, 1e5)  # 1e5: the plan barely leaves the fixed one (no control inside the grid)
GRID_LAMBDA_G = (30.0, 300.0, 1000.0)
GRID_ARX = (1, 2, 3)
GRID_GATING_KI = (1e-5, 0.01, 0.05)  # the feedback-gating baseline, green ratio per veh/km (and cycle)
GRID_GATING_KP = (0.0, 0.02, 0.05)  # K_P = 0, K_I = 1e-5: the fixed plan, nearly
GRID_MFD_DENSITY = (0.8, 1.0, 1.2)  # mpc_mfd: where the MFD model is linearised, in rho_cr
GRID_R_NMPC = (0.1, 1.0, 1e5)  # nmpc (total time spent, veh h): 1e5 keeps the fixed plan
GRID_NMPC_HORIZON = (6, 10, 20)
KNOBS = {"deepc": ("R", "lambda_g"), "mpc": ("R_mpc", "arx_order"), "gating": ("gating_ki", "gating_kp"),
         "mpc_mfd": ("R_mpc_mfd", "mpc_mfd_density"), "nmpc": ("R_nmpc", "nmpc_horizon")}
GRIDS = {"deepc": (GRID_R, GRID_LAMBDA_G), "mpc": (GRID_R, GRID_ARX), "gating": (GRID_GATING_KI, GRID_GATING_KP),
         "mpc_mfd": (GRID_R, GRID_MFD_DENSITY), "nmpc": (GRID_R_NMPC, GRID_NMPC_HORIZON)}
assert len({len(a) * len(b) for a, b in GRIDS.values()}) == 1, "every controller gets the same budget"


def _prepare(base):
    """Data, MFD fits, a probe plant and the no-control reference of one tuning seed."""
    data, road = collect_data(base)
    probe = make_plant(base, "uncongested", base.seed)
    regions = region_names(probe)
    fits = fit_lattice_mfd(road, regions, base.mfd_degree, base.mfd_method, base.mfd_plateau_share)
    ctrls, rho_cr, _ = build_controllers(base, data, fits, probe, ("none",))
    ref = {s: run_scenario(base, s, ctrls, rho_cr)["no_control"][0] for s in SCENARIOS}
    return data, fits, probe, ref, road


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=["sumo", "mfd", "city"], default="sumo",
                    help="the SUMO lattice, its MFD model, or the Bad Hersfeld city (models.city)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101],
                    help="tuning seeds (not among the reported seeds 0-4)")
    ap.add_argument("--tracking", choices=["two_sided", "upper"], default="two_sided")
    ap.add_argument("--only", choices=sorted(KNOBS), default=None, help="tune one controller only")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a LatticeSettings field")
    ap.add_argument("--write", action="store_true",
                    help="store each tuned controller's best point for the plant in toolbox/tuned.json")
    args = ap.parse_args(argv)
    if any(s < 100 for s in args.seeds):
        ap.error("tuning seeds must be 100 or more (seeds 0-9 are kept for reporting)")
    logging.basicConfig(level=logging.WARNING)
    try:
        over = {"tracking": args.tracking, **parse_overrides(args.set)}
        bases = [LatticeSettings(**{**over, "plant": args.plant, "seed": s, "progress": False}) for s in args.seeds]
    except ValueError as exc:
        ap.error(str(exc))
    prepared = [_prepare(b) for b in bases]
    for b, (_, _, _, ref, _) in zip(bases, prepared):
        print(f"seed {b.seed} no control (travel time / time in system, min): "
              + "  ".join(f"{sc}: {ref[sc]['travel_time_min']:.2f}/{ref[sc][SCORE]:.2f}"
                          for sc in SCENARIOS), flush=True)
    rows = []
    grids = {k: itertools.product(*g) for k, g in GRIDS.items()}
    for kind, R, knob in ((k,) + x for k, grid in grids.items() for x in grid):
        if args.only and kind != args.only:
            continue
        rel, cells = [], []
        for base, (data, fits, probe, ref, road) in zip(bases, prepared):
            first, second = KNOBS[kind]
            s = dataclasses.replace(base, **{first: R, second: int(knob) if second in INT_FIELDS else knob})
            c, rc, _ = build_controllers(s, data, fits, probe, (kind,), road=road)
            for scen in SCENARIOS:
                m = run_scenario(s, scen, c, rc)[kind][0]
                held = unfinished_excess(m, ref[scen])  # vehicles held out beyond no control's
                rel.append(m[SCORE] / ref[scen][SCORE])
                cells.append(f"{m['travel_time_min']:.2f}/{m[SCORE]:.2f}" + (f" (+{held:.0f} unfinished)" if held else ""))
        rows.append((kind, R, knob, float(np.mean(rel)), cells))
        print(f"{kind:6s} {KNOBS[kind][0]}={R:<6g} {KNOBS[kind][1]}={knob:<5g} score={np.mean(rel):.3f}  "
              + "  ".join(cells) + f"  (seed x scenario: {', '.join(f'{b.seed}/{sc[:3]}' for b in bases for sc in SCENARIOS)})",
              flush=True)
    tuned, kinds = {}, KNOBS if not args.only else (args.only,)
    for kind in kinds:
        best = min((r for r in rows if r[0] == kind), key=lambda r: r[3])
        print(f"best {kind}: {KNOBS[kind][0]}={best[1]:g}, {KNOBS[kind][1]}={best[2]:g}, score {best[3]:.3f}")
        tuned.update({KNOBS[kind][0]: best[1], KNOBS[kind][1]: best[2]})
    if args.write:
        command = (f"examples/tune_lattice.py --plant {args.plant} --seeds {' '.join(map(str, args.seeds))}"
                   + (f" --only {args.only}" if args.only else "")
                   + (f" --set {' --set '.join(args.set)}" if args.set else ""))
        path = write_tuned_values(args.plant, tuned, kinds, command)
        print(f"wrote the tuned {', '.join(sorted(tuned))} for plant {args.plant!r} to {path}")
    for _, _, probe, _, _ in prepared:
        probe.close()
    return rows



if __name__ == "__main__":
    main()
